# syntax=docker/dockerfile:1
# The worker image: pentaslice-contracts + pentaslice (the geometry core) + pentaslice-store +
# pentaslice-worker and their dependencies only (no FastAPI, no API code).
# Build context is the repository root:  docker build -f worker/Dockerfile -t pentaslice-worker .

FROM python:3.11-slim AS build
ENV PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
WORKDIR /src
COPY services/contracts services/contracts
COPY services/core services/core
COPY services/store services/store
COPY worker worker
RUN pip wheel --wheel-dir /wheels ./services/contracts ./services/core "./services/store[s3]" ./worker

FROM python:3.11-slim
ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PENTASLICE_DATA_DIR=/data PENTASLICE_ARTIFACTS=/data/artifacts
RUN --mount=type=bind,from=build,source=/wheels,target=/wheels \
    pip install --no-index --find-links /wheels pentaslice-worker "pentaslice-store[s3]"
# The same uid as the API image, so both may write the shared /data volume.
RUN useradd --system --uid 10001 --no-create-home --home-dir /data --shell /usr/sbin/nologin pentaslice \
    && mkdir -p /data/artifacts && chown -R pentaslice:pentaslice /data
USER pentaslice
WORKDIR /data
# One pool process per core of the container (Celery's default); override with --concurrency N.
# SIGTERM (docker stop) is Celery's warm shutdown: running stages finish, within stop_grace_period.
CMD ["celery", "-A", "pentaslice_worker.app", "worker", "-Q", "pentaslice", "--loglevel", "INFO"]
