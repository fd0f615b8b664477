# Pentaslice, distributed form: one Redis, one API, N workers sharing one artifact volume.
#
#   docker compose up --build                      # http://localhost:8000, docs at /docs
#   docker compose up --build --scale worker=4     # four worker containers, one process per core each
#   docker compose logs api | grep "admin token"   # the generated admin token (or set PENTASLICE_ADMIN_TOKEN)
#
# Workers on other hosts join by pointing PENTASLICE_REDIS_URL at this Redis (or a Sentinel setup)
# and PENTASLICE_ARTIFACTS at one shared S3-compatible bucket (s3://bucket/prefix) instead of the
# local volume.
#
# A printer attached to this host (profile "printer"): add the printer once, then start its agent.
#   curl -H "Authorization: Bearer $ADMIN" -d '{"name":"mk3"}' -H 'Content-Type: application/json' \
#        http://localhost:8000/v1/printers              # answers the printer id and its agent key
#   PRINTER_ID=... PENTASLICE_AGENT_KEY=... PRINTER_DEVICE=/dev/ttyACM0 docker compose --profile printer up -d
# On a separate printer host, run only the agent image with --api pointing at this server.

x-pentaslice-env: &pentaslice-env
  PENTASLICE_REDIS_URL: redis://redis:6379/0
  PENTASLICE_DATA_DIR: /data
  PENTASLICE_ARTIFACTS: /data/artifacts

services:
  redis:
    image: redis:7
    # AOF on: job records survive a Redis restart (fsync once a second).
    command: ["redis-server", "--appendonly", "yes", "--appendfsync", "everysec"]
    volumes:
      - redis-data:/data
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 5s
      timeout: 3s
      retries: 10
    restart: unless-stopped

  api:
    build:
      context: .
      dockerfile: api/Dockerfile
    environment:
      <<: *pentaslice-env
      # Passed through from the host when set; otherwise generated at first start, saved with mode
      # 0600 in the data volume (/data/admin_token) and printed once in the API's log.
      PENTASLICE_ADMIN_TOKEN:
    ports:
      - "${PENTASLICE_PORT:-8000}:8000"
    volumes:
      - pentaslice-data:/data
    depends_on:
      redis:
        condition: service_healthy
    healthcheck:
      # python:3.11-slim has no curl; the standard library does the probe.
      test: ["CMD", "python", "-c",
             "import sys, urllib.request; sys.exit(urllib.request.urlopen('http://127.0.0.1:8000/healthz', timeout=3).status != 200)"]
      interval: 10s
      timeout: 5s
      retries: 5
      start_period: 10s
    restart: unless-stopped

  worker:
    build:
      context: .
      dockerfile: worker/Dockerfile
    environment:
      <<: *pentaslice-env
    volumes:
      - pentaslice-data:/data
    depends_on:
      redis:
        condition: service_healthy
    # docker stop sends SIGTERM = Celery's warm shutdown: running stages may finish in this time;
    # a stage cut off after it is redelivered to another worker (late acks).
    stop_grace_period: 2m
    healthcheck:
      test: ["CMD-SHELL", "celery -A pentaslice_worker.app inspect ping --destination celery@$$HOSTNAME --timeout 10 > /dev/null"]
      interval: 60s
      timeout: 30s
      retries: 3
      start_period: 30s
    restart: unless-stopped
    # No container_name and no published port, so `--scale worker=N` can run N of them.

  printer-agent:
    profiles: ["printer"]
    build:
      context: .
      dockerfile: printer-agent/Dockerfile
    environment:
      PENTASLICE_AGENT_KEY: ${PENTASLICE_AGENT_KEY:?set PENTASLICE_AGENT_KEY to the key POST /v1/printers answered}
    command:
      - "--api"
      - "http://api:8000"
      - "--printer-id"
      - "${PRINTER_ID:?set PRINTER_ID to the id POST /v1/printers answered}"
      - "--port"
      - "/dev/printer"
      - "--baud"
      - "${PRINTER_BAUD:-250000}"
      - "--kinematics"
      - "${PRINTER_KINEMATICS:-xyz}"
      - "--build-volume"
      - "${PRINTER_BUILD_VOLUME:-220,220,250}"
      - "--nozzle"
      - "${PRINTER_NOZZLE:-0.4}"
      - "--material"
      - "${PRINTER_MATERIAL:-PLA}"
    devices:
      - "${PRINTER_DEVICE:-/dev/ttyUSB0}:/dev/printer"
    volumes:
      - agent-state:/state
    depends_on:
      api:
        condition: service_healthy
    # A stop lets the agent hand its print back as interrupted (it never resumes one by itself).
    stop_grace_period: 30s
    restart: unless-stopped

volumes:
  agent-state:
  redis-data:
  pentaslice-data:
