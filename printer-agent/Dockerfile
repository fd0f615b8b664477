# syntax=docker/dockerfile:1
# The printer agent's image: pentaslice-contracts + pentaslice-agent (pyserial, httpx, pydantic) only.
# No numpy, no slicer, no Redis client: it runs on the small board next to a printer.
# Build context is the repository root:  docker build -f printer-agent/Dockerfile -t pentaslice-agent .

FROM python:3.11-slim AS build
ENV PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
WORKDIR /src
COPY services/contracts services/contracts
COPY printer-agent printer-agent
RUN pip wheel --wheel-dir /wheels ./services/contracts ./printer-agent

FROM python:3.11-slim
ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
RUN --mount=type=bind,from=build,source=/wheels,target=/wheels \
    pip install --no-index --find-links /wheels pentaslice-agent
# The serial device belongs to group dialout on Debian hosts; the agent joins it instead of running as root.
RUN useradd --system --uid 10002 --groups dialout --create-home --home-dir /state --shell /usr/sbin/nologin agent
USER agent
WORKDIR /state
VOLUME ["/state"]
ENTRYPOINT ["pentaslice-agent", "--state-dir", "/state"]
