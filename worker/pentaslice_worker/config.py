"""The worker's configuration, read from the environment (the worker is an edge: it may read env vars).

| variable                          | default                          |
| --------------------------------- | -------------------------------- |
| PENTASLICE_REDIS_URL              | required (redis://, unix://...)  |
| PENTASLICE_DATA_DIR               | $XDG_DATA_HOME/pentaslice        |
| PENTASLICE_ARTIFACTS              | DATA_DIR/artifacts (or s3://...) |
| PENTASLICE_MAX_ATTEMPTS           | 3                                |
| PENTASLICE_SOFT_TIME_LIMIT_S      | 1500                             |
| PENTASLICE_TIME_LIMIT_S           | 1800 (hard: the process is killed) |
| PENTASLICE_VISIBILITY_TIMEOUT_S   | 3600                             |

The soft limit raises in the stage (the job fails with a reason); the hard limit kills the stage's
process when the soft one went unheeded (a long call in native code), and the job fails too.
The broker redelivers a task that was not acknowledged within the visibility timeout, so both time
limits must stay below it, or a long stage would be handed to a second worker while it still runs.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pentaslice_contracts.jobs import QUEUE
from pentaslice_store import celery_broker_url


class ConfigError(ValueError):
    """A missing or malformed environment variable; the message names it."""


def default_data_dir(env: Mapping[str, str]) -> Path:
    base = env.get("XDG_DATA_HOME") or str(Path(env.get("HOME") or Path.home()) / ".local" / "share")
    return Path(base) / "pentaslice"


def _number(env: Mapping[str, str], name: str, default: float, minimum: float) -> float:
    raw = env.get(name)
    if raw is None or raw.strip() == "":
        return default
    try:
        value = float(raw)
    except ValueError:
        raise ConfigError(f"{name}={raw!r} is not a number") from None
    if value < minimum:
        raise ConfigError(f"{name}={raw!r} must be at least {minimum:g}")
    return value


@dataclass(frozen=True)
class WorkerConfig:
    redis_url: str
    data_dir: Path
    artifacts_url: str
    max_attempts: int = 3
    soft_time_limit_s: float = 1500.0
    time_limit_s: float = 1800.0
    visibility_timeout_s: float = 3600.0
    progress_interval_s: float = 0.2
    """At most one progress event (and record update) per this many seconds of a stage."""

    @classmethod
    def from_env(cls, env: Mapping[str, str] | None = None) -> WorkerConfig:
        env = os.environ if env is None else env
        redis_url = env.get("PENTASLICE_REDIS_URL", "").strip()
        if not redis_url:
            raise ConfigError("PENTASLICE_REDIS_URL is not set: the worker needs the Redis that holds jobs and tasks")
        data_dir = Path(env.get("PENTASLICE_DATA_DIR") or default_data_dir(env)).expanduser()
        soft = _number(env, "PENTASLICE_SOFT_TIME_LIMIT_S", 1500.0, 0.1)
        hard = _number(env, "PENTASLICE_TIME_LIMIT_S", max(1800.0, soft), 0.1)
        return cls(
            redis_url=redis_url,
            data_dir=data_dir,
            artifacts_url=env.get("PENTASLICE_ARTIFACTS") or str(data_dir / "artifacts"),
            max_attempts=int(_number(env, "PENTASLICE_MAX_ATTEMPTS", 3, 1)),
            soft_time_limit_s=soft,
            time_limit_s=hard,
            visibility_timeout_s=_number(env, "PENTASLICE_VISIBILITY_TIMEOUT_S", 3600.0, 1.0),
        )

    @property
    def limits_below_visibility(self) -> bool:
        return self.time_limit_s < self.visibility_timeout_s


def celery_settings(config: WorkerConfig) -> dict[str, Any]:
    """The Celery configuration for reliable stage tasks on a Redis broker."""
    vt = config.visibility_timeout_s
    return {
        "broker_url": celery_broker_url(config.redis_url),
        "broker_transport_options": {
            "visibility_timeout": vt,
            # look for abandoned (unacknowledged) tasks often enough that a short timeout takes effect
            "unacked_restore_interval": max(1.0, min(10.0, vt / 5)),
            "unacked_restore_throttle": 1,
            # a worker killed during a restore sweep must not block sweeps for long
            "unacked_mutex_expire": int(max(5.0, min(300.0, vt))),
            "socket_timeout": 30,
            "socket_connect_timeout": 5,
            "health_check_interval": 10,
        },
        "broker_connection_retry": True,
        "broker_connection_retry_on_startup": True,
        "broker_connection_max_retries": None,
        "task_acks_late": True,
        "task_reject_on_worker_lost": True,
        "worker_prefetch_multiplier": 1,
        "worker_cancel_long_running_tasks_on_connection_loss": False,
        "task_default_queue": QUEUE,
        "task_ignore_result": True,
        "result_backend": None,
        "task_soft_time_limit": config.soft_time_limit_s,
        "task_time_limit": config.time_limit_s,
        "worker_send_task_events": False,
        "task_send_sent_event": False,
        "task_serializer": "json",
        "accept_content": ["json"],
        "task_publish_retry": True,
        "task_publish_retry_policy": {"max_retries": 60, "interval_start": 0, "interval_step": 0.2, "interval_max": 1},
        "include": ["pentaslice_worker.tasks"],
    }
