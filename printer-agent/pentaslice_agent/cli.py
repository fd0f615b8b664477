"""The ``pentaslice-agent`` command: flags to settings, logging, signals, then the daemon.

Bad flags and unreadable files end the command at once with one line on stderr and exit code 2;
so does an API that refuses the agent key. The key may come from ``PENTASLICE_AGENT_KEY`` so it
does not show in ``ps``.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import re
import signal
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import Any, NoReturn

from pydantic import ValidationError

from pentaslice_agent import __version__
from pentaslice_agent.client import AgentClient
from pentaslice_agent.daemon import AgentSettings, AgentStopped, Daemon
from pentaslice_agent.streamer import Streamer
from pentaslice_agent.transport import SerialTransport
from pentaslice_contracts.errors import SettingsError
from pentaslice_contracts.farm import AGENT_KEY_PREFIX, TAG_PATTERN, PrinterCapabilities
from pentaslice_contracts.profiles import builtin_profiles

KEY_ENV = "PENTASLICE_AGENT_KEY"
log = logging.getLogger("pentaslice_agent")


class UsageError(Exception):
    """A flag or a file the agent cannot start with; the message says what to change."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        raise UsageError(message)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="pentaslice-agent",
        description="Pull print assignments from a Pentaslice API and stream them to a Marlin printer over serial.",
    )
    parser.add_argument("--api", required=True, metavar="URL", help="the API's base URL, e.g. http://farm:8000")
    parser.add_argument("--key", metavar="AGENT_KEY", help=f"the printer's agent key (pa_...); default ${KEY_ENV}")
    parser.add_argument("--printer-id", required=True, metavar="ID", help="the printer's id (from POST /v1/printers)")
    parser.add_argument("--port", required=True, help="the serial port, e.g. /dev/ttyUSB0")
    parser.add_argument("--baud", type=int, default=250000, help="the serial speed (default 250000)")
    parser.add_argument("--state-dir", type=Path, metavar="DIR", help="journals and downloads (kept across restarts)")
    parser.add_argument("--capabilities", type=Path, metavar="FILE.json", help="the capabilities as a JSON object")
    parser.add_argument("--kinematics", choices=["xyz", "xyzac-trt"])
    parser.add_argument("--build-volume", metavar="X,Y,Z", help="the build volume in mm")
    parser.add_argument("--nozzle", type=float, metavar="MM", help="the nozzle diameter in mm")
    parser.add_argument("--material", help="the filament loaded now, e.g. PLA")
    parser.add_argument("--tag", action="append", default=[], metavar="T", help="a tag the scheduler matches (repeat)")
    parser.add_argument("--profile", metavar="NAME", help="the Pentaslice printer profile this printer matches")
    parser.add_argument("--poll-wait", type=float, default=25.0, metavar="S", help="long-poll wait (default 25 s)")
    parser.add_argument("--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING", "ERROR"])
    parser.add_argument("--version", action="version", version=f"pentaslice-agent {__version__}")
    return parser


@dataclass(frozen=True)
class AgentOptions:
    api_url: str
    agent_key: str
    printer_id: str
    port: str
    baud: int
    state_dir: Path
    capabilities: PrinterCapabilities
    poll_wait_s: float
    log_level: str


def default_state_dir(env: Mapping[str, str]) -> Path:
    """``$XDG_STATE_HOME/pentaslice-agent``, else ``~/.local/state/pentaslice-agent``."""
    base = env.get("XDG_STATE_HOME") or str(Path.home() / ".local" / "state")
    return Path(base) / "pentaslice-agent"


def parse_options(argv: Sequence[str] | None, env: Mapping[str, str]) -> AgentOptions:
    """The checked options; ``UsageError`` names the first thing wrong."""
    args = build_parser().parse_args(argv)
    if not args.api.startswith(("http://", "https://")):
        raise UsageError(f"--api must be an http:// or https:// URL, got {args.api!r}")
    if args.baud <= 0:
        raise UsageError(f"--baud must be positive, got {args.baud}")
    if args.poll_wait <= 0:
        raise UsageError(f"--poll-wait must be positive, got {args.poll_wait:g}")
    state_dir = (args.state_dir or default_state_dir(env)).expanduser()
    try:
        state_dir.mkdir(parents=True, exist_ok=True)
        if not os.access(state_dir, os.W_OK):
            raise PermissionError("not writable")
    except OSError as error:
        raise UsageError(f"--state-dir {state_dir}: {error.strerror or error}") from None
    return AgentOptions(
        api_url=args.api,
        agent_key=_agent_key(args.key, env),
        printer_id=args.printer_id,
        port=args.port,
        baud=args.baud,
        state_dir=state_dir,
        capabilities=capabilities_from(args),
        poll_wait_s=args.poll_wait,
        log_level=args.log_level,
    )


def _agent_key(flag: str | None, env: Mapping[str, str]) -> str:
    key = (flag or env.get(KEY_ENV, "")).strip()
    if not key:
        raise UsageError(f"no agent key: give --key or set {KEY_ENV} (it is shown once when the printer is created)")
    if key.startswith("ps_"):
        raise UsageError("that is a user token (ps_...), not an agent key: use the printer's agent_key (pa_...)")
    if not key.startswith(AGENT_KEY_PREFIX):
        raise UsageError(f"an agent key starts with {AGENT_KEY_PREFIX!r}: use the agent_key shown for the printer")
    return key


def capabilities_from(args: argparse.Namespace) -> PrinterCapabilities:
    """From ``--capabilities FILE`` or the single flags; ``--profile`` fills what they leave out."""
    single = {"--kinematics": args.kinematics, "--build-volume": args.build_volume, "--nozzle": args.nozzle,
              "--material": args.material, "--tag": args.tag or None}  # fmt: skip
    given = [flag for flag, value in single.items() if value is not None]
    data: dict[str, Any] = {}
    if args.profile is not None:
        data.update(_profile_defaults(args.profile))
    if args.capabilities is not None:
        if given:
            raise UsageError(f"--capabilities and {given[0]} exclude each other: put everything in the file")
        data.update(_read_capabilities_file(args.capabilities))
    else:
        if args.kinematics is not None:
            data["kinematics"] = args.kinematics
        if args.build_volume is not None:
            data["build_volume_mm"] = _build_volume(args.build_volume)
        if args.nozzle is not None:
            data["nozzle_diameter_mm"] = args.nozzle
        if args.material is not None:
            data["material"] = args.material
        data["tags"] = _tags(args.tag)
    try:
        return PrinterCapabilities.model_validate(data)
    except ValidationError as error:
        first = error.errors()[0]
        where = ".".join(str(part) for part in first["loc"]) or "capabilities"
        raise UsageError(f"capabilities: {where}: {first['msg']}") from None


def _profile_defaults(name: str) -> dict[str, Any]:
    """A built-in profile gives kinematics, build volume and nozzle; any other name is only recorded."""
    try:
        profile = builtin_profiles().get(name)
    except (SettingsError, ValidationError, OSError):
        profile = None
    if profile is None:
        return {"profile": name}
    return {
        "profile": name,
        "kinematics": profile.kinematics,
        "build_volume_mm": (profile.bed_x_mm, profile.bed_y_mm, profile.height_mm),
        "nozzle_diameter_mm": profile.nozzle_diameter_mm,
    }


def _read_capabilities_file(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text())
    except OSError as error:
        raise UsageError(f"--capabilities {path}: {error.strerror or error}") from None
    except UnicodeDecodeError:
        raise UsageError(f"--capabilities {path}: not a text file") from None
    except json.JSONDecodeError as error:
        raise UsageError(f"--capabilities {path}: not valid JSON: {error.msg} at line {error.lineno}") from None
    if not isinstance(data, dict):
        raise UsageError(f"--capabilities {path}: must be a JSON object (kinematics, build_volume_mm, ...)")
    return data


def _build_volume(text: str) -> tuple[float, float, float]:
    try:
        x, y, z = (float(part) for part in text.split(","))
    except ValueError:
        raise UsageError(f"--build-volume must be X,Y,Z in mm, e.g. 220,220,250; got {text!r}") from None
    if min(x, y, z) <= 0:
        raise UsageError(f"--build-volume must be positive, got {text!r}")
    return x, y, z


def _tags(values: list[str]) -> list[str]:
    bad = [tag for tag in values if not re.match(TAG_PATTERN, tag)]
    if bad:
        raise UsageError(f"--tag {bad[0]!r}: letters, digits and _.:- only (up to 64, starting with a letter or digit)")
    return values


def main(argv: Sequence[str] | None = None) -> int:
    try:
        options = parse_options(argv, os.environ)  # noqa: TID251 - the command line is the agent's edge
    except UsageError as error:
        print(f"pentaslice-agent: {error}", file=sys.stderr)  # noqa: T201 - the command's one-line error
        return 2
    logging.basicConfig(level=options.log_level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    for chatty in ("httpx", "httpcore"):  # a line per request would drown the agent's own
        logging.getLogger(chatty).setLevel(max(logging.WARNING, logging.getLogger().level))
    return run_agent(options)


def run_agent(options: AgentOptions) -> int:
    printer = Streamer(SerialTransport(options.port, options.baud))
    settings = AgentSettings(options.capabilities, options.state_dir, options.poll_wait_s)
    with (
        AgentClient(options.api_url, options.agent_key, options.printer_id) as client,
        AgentClient(options.api_url, options.agent_key, options.printer_id, timeout_s=30.0) as download_client,
    ):
        daemon = Daemon(settings, client, download_client, printer)

        def on_signal(signum: int, _frame: FrameType | None) -> None:
            log.info("%s: stopping", signal.Signals(signum).name)
            if daemon.request_stop():
                raise AgentStopped  # leave an idle long poll now rather than after its wait

        signal.signal(signal.SIGTERM, on_signal)
        signal.signal(signal.SIGINT, on_signal)
        return daemon.run()
