"""API fixtures: a real app under uvicorn on a free port, backed by the session's real Redis."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from apikit import ADMIN_TOKEN, RunningApi, ServerThread, StartApi

from pentaslice_api import ApiConfig, create_app
from pentaslice_store.embedded import connect


@pytest.fixture
def start_api(redis_url: str, clean_redis: Any, data_dir: Path) -> Iterator[StartApi]:
    """Factory: start an API whose config takes ``overrides`` (max_upload_bytes=...); all stopped after."""
    servers: list[tuple[ServerThread, httpx.Client]] = []

    def start(**overrides: Any) -> RunningApi:
        settings: dict[str, Any] = {
            "redis_url": redis_url,
            "data_dir": data_dir,
            "artifacts_url": str(data_dir / "artifacts"),
            "admin_token": ADMIN_TOKEN,
        }
        config = ApiConfig(**(settings | overrides))
        server = ServerThread(create_app(config))
        server.start()
        client = httpx.Client(base_url=server.url, timeout=30.0)
        servers.append((server, client))
        return RunningApi(server.url, config, client, connect(redis_url))

    yield start
    for server, client in servers:
        client.close()
        server.stop()


@pytest.fixture
def api(start_api: StartApi) -> RunningApi:
    return start_api()
