# syntax=docker/dockerfile:1
# The API image: pentaslice-contracts + pentaslice-store + pentaslice-api and their dependencies
# only. No geometry core and no numpy: the API enqueues stage tasks by name and never imports them.
# Build context is the repository root:  docker build -f api/Dockerfile -t pentaslice-api .

# three.js for the web frontend, exactly as pinned in api/package-lock.json (no build step: the page
# imports its ES modules as they are).
FROM node:20-slim AS web
WORKDIR /web
COPY api/package.json api/package-lock.json ./
RUN npm ci --omit=dev --no-audit --no-fund

FROM python:3.11-slim AS build
ENV PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
WORKDIR /src
COPY services/contracts services/contracts
COPY services/store services/store
COPY api api
# Wheels of our three packages and of every dependency they pull in (the s3 extra lets several
# hosts share one S3-compatible bucket); the runtime stage installs from here without sources.
RUN pip wheel --wheel-dir /wheels ./services/contracts "./services/store[s3]" ./api

FROM python:3.11-slim
ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PENTASLICE_DATA_DIR=/data PENTASLICE_ARTIFACTS=/data/artifacts PENTASLICE_WEB_VENDOR=/opt/pentaslice/web-vendor
RUN --mount=type=bind,from=build,source=/wheels,target=/wheels \
    pip install --no-index --find-links /wheels pentaslice-api "pentaslice-store[s3]"
# Only the parts of three the page loads (the module build and the add-ons), not its sources and examples.
COPY --from=web /web/node_modules/three/package.json /web/node_modules/three/LICENSE /opt/pentaslice/web-vendor/three/
COPY --from=web /web/node_modules/three/build /opt/pentaslice/web-vendor/three/build
COPY --from=web /web/node_modules/three/examples/jsm /opt/pentaslice/web-vendor/three/examples/jsm
# The same uid as the worker image, so both may write the shared /data volume.
RUN useradd --system --uid 10001 --no-create-home --home-dir /data --shell /usr/sbin/nologin pentaslice \
    && mkdir -p /data/artifacts && chown -R pentaslice:pentaslice /data
USER pentaslice
WORKDIR /data
EXPOSE 8000
CMD ["python", "-m", "pentaslice_api", "--host", "0.0.0.0", "--port", "8000"]
