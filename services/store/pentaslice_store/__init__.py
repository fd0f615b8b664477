"""Pentaslice storage shared by the API and the worker: artifacts, job records, tokens, Redis.

No geometry here (import-linter keeps the core and numpy out), so the API can use it.
"""

from pentaslice_store.artifacts import (
    ArtifactStore,
    ArtifactTooLarge,
    ArtifactWriter,
    DirectoryStore,
    open_store,
)
from pentaslice_store.embedded import (
    EmbeddedRedis,
    RedisNotFound,
    celery_broker_url,
    connect,
    connect_async,
    find_redis_server,
)
from pentaslice_store.jobs import AsyncJobStore, JobExists, JobStore
from pentaslice_store.s3 import S3Store
from pentaslice_store.tokens import AsyncTokenStore, TokenInfo, TokenStore, ensure_admin

__all__ = [
    "ArtifactStore",
    "ArtifactTooLarge",
    "ArtifactWriter",
    "AsyncJobStore",
    "AsyncTokenStore",
    "DirectoryStore",
    "EmbeddedRedis",
    "JobExists",
    "JobStore",
    "RedisNotFound",
    "S3Store",
    "TokenInfo",
    "TokenStore",
    "celery_broker_url",
    "connect",
    "connect_async",
    "ensure_admin",
    "find_redis_server",
    "open_store",
]
