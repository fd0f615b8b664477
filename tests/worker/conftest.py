"""Fixtures of the worker tests (the harness itself is in worker_harness.py)."""

from collections.abc import Iterator
from pathlib import Path

import pytest
import redis
from worker_harness import Harness


@pytest.fixture
def harness(redis_url: str, data_dir: Path, clean_redis: redis.Redis) -> Iterator[Harness]:
    client = Harness(redis_url, data_dir)
    yield client
    client.close()
