"""API configuration: read from the environment once, at the edge (``ApiConfig.from_env``)."""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

DEFAULT_MAX_UPLOAD_BYTES = 256 * 1024 * 1024
DEFAULT_WEB_VENDOR = Path(__file__).resolve().parent.parent / "node_modules"
"""Where ``npm ci --prefix api`` puts three.js in a source checkout: ``api/node_modules``, next to the package."""


class ConfigError(ValueError):
    """A missing or malformed environment variable; the message names it."""


def default_data_dir(env: Mapping[str, str]) -> Path:
    """``$XDG_DATA_HOME/pentaslice``, else ``~/.local/share/pentaslice``."""
    base = env.get("XDG_DATA_HOME") or str(Path.home() / ".local" / "share")
    return Path(base) / "pentaslice"


@dataclass(frozen=True)
class ApiConfig:
    redis_url: str
    data_dir: Path
    artifacts_url: str
    admin_token: str | None = None
    max_upload_bytes: int = DEFAULT_MAX_UPLOAD_BYTES
    token_cache_s: float = 5.0
    """How long a verified token is trusted without asking Redis (a revoked token works this long)."""
    ready_cache_s: float = 2.0
    """How long the /readyz answer (Redis ping and worker ping) is reused."""
    worker_ping_timeout_s: float = 1.0
    sse_heartbeat_s: float = 15.0
    """Idle time after which an event stream sends a comment line, so proxies keep it open."""
    redis_outage_s: float = 5.0
    """How long a request retries through a Redis outage (a restart) before answering 503."""
    lease_s: float = 60.0
    """A print assignment's lease; every agent report renews it, and when it runs out the print is interrupted."""
    printer_online_s: float = 40.0
    """A printer whose agent has not called for this long shows as offline and gets no work."""
    farm_tick_s: float = 1.0
    """How often each API process looks for expired leases and unmatched prints."""
    web_vendor_dir: Path = DEFAULT_WEB_VENDOR
    """A node_modules folder holding ``three``: the browser frontend's only dependency (PENTASLICE_WEB_VENDOR)."""

    @classmethod
    def from_env(cls, env: Mapping[str, str] | None = None) -> ApiConfig:
        """Configuration from ``PENTASLICE_*`` variables (``env`` defaults to ``os.environ``)."""
        env = os.environ if env is None else env  # noqa: TID251 - the API's edge: the one place it reads env
        redis_url = env.get("PENTASLICE_REDIS_URL", "").strip()
        if not redis_url:
            raise ConfigError("PENTASLICE_REDIS_URL is not set: give the Redis URL (redis://host:6379/0 or unix:///path)")
        data_dir = Path(env.get("PENTASLICE_DATA_DIR") or default_data_dir(env)).expanduser()
        artifacts_url = env.get("PENTASLICE_ARTIFACTS") or str(data_dir / "artifacts")
        vendor = env.get("PENTASLICE_WEB_VENDOR", "").strip()
        return cls(
            redis_url=redis_url,
            data_dir=data_dir,
            artifacts_url=artifacts_url,
            admin_token=env.get("PENTASLICE_ADMIN_TOKEN") or None,
            max_upload_bytes=_positive_int(env, "PENTASLICE_MAX_UPLOAD_BYTES", DEFAULT_MAX_UPLOAD_BYTES),
            lease_s=_positive_seconds(env, "PENTASLICE_LEASE_S", cls.lease_s),
            printer_online_s=_positive_seconds(env, "PENTASLICE_PRINTER_ONLINE_S", cls.printer_online_s),
            farm_tick_s=_positive_seconds(env, "PENTASLICE_FARM_TICK_S", cls.farm_tick_s),
            web_vendor_dir=Path(vendor).expanduser() if vendor else DEFAULT_WEB_VENDOR,
        )


def _positive_int(env: Mapping[str, str], name: str, default: int) -> int:
    raw = env.get(name)
    if raw is None or not raw.strip():
        return default
    try:
        value = int(raw.strip().replace("_", ""))
    except ValueError:
        raise ConfigError(f"{name} must be a whole number of bytes, got {raw!r}") from None
    if value <= 0:
        raise ConfigError(f"{name} must be positive, got {value}")
    return value


def _positive_seconds(env: Mapping[str, str], name: str, default: float) -> float:
    raw = env.get(name)
    if raw is None or not raw.strip():
        return default
    try:
        value = float(raw.strip())
    except ValueError:
        raise ConfigError(f"{name} must be a number of seconds, got {raw!r}") from None
    if not 0.0 < value <= 86_400.0:
        raise ConfigError(f"{name} must be between 0 and 86400 seconds, got {value:g}")
    return value
