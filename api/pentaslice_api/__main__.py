"""``python -m pentaslice_api --host 127.0.0.1 --port 8000``: the API under uvicorn (config from env)."""

from __future__ import annotations

import argparse
import sys

import uvicorn

from pentaslice_api.app import create_app
from pentaslice_api.config import ApiConfig, ConfigError


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m pentaslice_api", description=__doc__)
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--port", type=int, default=8000)
    parser.add_argument("--log-level", default="info", choices=["critical", "error", "warning", "info", "debug"])
    parser.add_argument("--access-log", action="store_true", help="log every request (off: it costs throughput)")
    args = parser.parse_args(argv)
    try:
        config = ApiConfig.from_env()
    except ConfigError as exc:
        sys.stderr.write(f"pentaslice-api: {exc}\n")
        return 2
    uvicorn.run(
        create_app(config),
        host=args.host,
        port=args.port,
        log_level=args.log_level,
        access_log=args.access_log,
        proxy_headers=False,
        timeout_graceful_shutdown=5,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
