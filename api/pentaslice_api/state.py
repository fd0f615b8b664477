"""What the routes share: Redis clients, stores, the Celery client, caches (one per app, no globals)."""

from __future__ import annotations

import asyncio
import time
from dataclasses import dataclass, field

import anyio.to_thread
from celery import Celery
from fastapi import Request
from redis import Redis
from redis.asyncio import Redis as AsyncRedis

from pentaslice_api.auth import TokenCache
from pentaslice_api.config import ApiConfig
from pentaslice_api.farm import Farm, FarmTimes
from pentaslice_contracts import PrinterProfile, builtin_profiles
from pentaslice_contracts.jobs import QUEUE, task_name
from pentaslice_store.artifacts import ArtifactStore, open_store
from pentaslice_store.embedded import celery_broker_url, connect, connect_async
from pentaslice_store.farm import FarmStore
from pentaslice_store.jobs import AsyncJobStore, JobStore
from pentaslice_store.tokens import AsyncTokenStore, TokenStore


def celery_client(redis_url: str) -> Celery:
    """A Celery app used only to send stage tasks by name and to ping workers."""
    client = Celery("pentaslice-api", broker=celery_broker_url(redis_url), set_as_current=False)
    client.conf.update(
        task_default_queue=QUEUE,
        task_ignore_result=True,
        broker_connection_retry_on_startup=True,
        broker_connection_timeout=2.0,
        broker_transport_options={"socket_timeout": 5.0, "socket_connect_timeout": 2.0},
    )
    return client


@dataclass
class WorkerProbe:
    """``celery control ping`` with a short timeout, its answer cached so /readyz stays cheap."""

    celery: Celery
    timeout_s: float
    cache_s: float
    _answer: tuple[float, int] | None = None
    _lock: asyncio.Lock = field(default_factory=asyncio.Lock)

    async def workers(self) -> int:
        async with self._lock:
            now = time.monotonic()
            if self._answer is not None and now - self._answer[0] < self.cache_s:
                return self._answer[1]
            count = await anyio.to_thread.run_sync(self._ping)
            self._answer = (time.monotonic(), count)
            return count

    def _ping(self) -> int:
        try:
            replies = self.celery.control.ping(timeout=self.timeout_s, limit=1)
        except Exception:  # any broker failure means "no worker reachable" to a readiness probe
            return 0
        return len(replies or [])


@dataclass
class Services:
    config: ApiConfig
    redis: Redis
    aredis: AsyncRedis
    jobs: JobStore
    ajobs: AsyncJobStore
    tokens: TokenStore
    artifacts: ArtifactStore
    celery: Celery
    token_cache: TokenCache
    probe: WorkerProbe
    profiles: dict[str, PrinterProfile]
    farm: Farm

    @classmethod
    def open(cls, config: ApiConfig) -> Services:
        # Short outage budgets: an API request waits a few seconds for Redis, then answers 503.
        sync_client = connect(config.redis_url, outage_s=config.redis_outage_s)
        async_client = connect_async(config.redis_url, outage_s=config.redis_outage_s)
        celery = celery_client(config.redis_url)
        return cls(
            config=config,
            redis=sync_client,
            aredis=async_client,
            jobs=JobStore(sync_client),
            ajobs=AsyncJobStore(async_client),
            tokens=TokenStore(sync_client),
            artifacts=open_store(config.artifacts_url),
            celery=celery,
            token_cache=TokenCache(AsyncTokenStore(async_client).verify, config.token_cache_s),
            probe=WorkerProbe(celery, config.worker_ping_timeout_s, config.ready_cache_s),
            profiles=builtin_profiles(),
            farm=Farm(
                FarmStore(async_client),
                FarmTimes(lease_s=config.lease_s, online_s=config.printer_online_s, tick_s=config.farm_tick_s),
            ),
        )

    def enqueue(self, job_id: str, stage: str, run: int) -> None:
        """Queue the job's ``stage`` task of submission ``run`` by name (the API never imports worker code)."""
        self.celery.send_task(task_name(stage), args=[job_id, run], queue=QUEUE)

    async def close(self) -> None:
        await self.farm.stop()
        await self.aredis.aclose()
        self.redis.close()
        self.celery.close()


def services(request: Request) -> Services:
    found: Services = request.app.state.services
    return found
