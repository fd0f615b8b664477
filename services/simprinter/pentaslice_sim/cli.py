"""``pentaslice-sim`` and ``pentaslice sim-printer``: serve a virtual printer on a new pty.

The first stdout line is the pty path a host opens; the printer serves until SIGTERM/SIGINT, or
until an injected disconnect, and exits 0. Bad options print one line on stderr and exit 2.
"""

from __future__ import annotations

import argparse
import signal
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NoReturn

from pentaslice_sim.faults import FaultPlan
from pentaslice_sim.firmware import FirmwareConfig
from pentaslice_sim.pty_server import PtyPrinter, SimOptions

EXIT_INPUT = 2
DESCRIPTION = (
    "A Marlin-like virtual printer (five axes by default) on a new pseudo-terminal. Prints the pty path, "
    "then serves until SIGTERM or Ctrl-C."
)


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_INPUT, f"{self.prog}: error: {message} (see --help)\n")


def _number(kind: str, low: float, high: float, low_open: bool = False) -> Any:
    def convert(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {kind}, got '{text}'") from None
        if not (low < value if low_open else low <= value) or value > high or value != value:
            raise argparse.ArgumentTypeError(f"expected {kind}, got {text}")
        return value

    return convert


def _line_number(text: str) -> int:
    if not text.strip().isdigit():
        raise argparse.ArgumentTypeError(f"expected a line number (0 or more), got '{text}'")
    return int(text)


def _blocks(text: str) -> int:
    if not text.strip().isdigit() or not 1 <= int(text) <= 4096:
        raise argparse.ArgumentTypeError(f"expected a whole number of blocks from 1 to 4096, got '{text}'")
    return int(text)


def _line_numbers(text: str) -> frozenset[int]:
    return frozenset(_line_number(part) for part in text.split(","))


def _stall(text: str) -> tuple[int, float]:
    line, colon, seconds = text.partition(":")
    if not colon:
        raise argparse.ArgumentTypeError(f"expected N:SECONDS (like 120:5), got '{text}'")
    return _line_number(line), _number("seconds (0 or more)", 0.0, 86400.0)(seconds)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--trace", type=Path, metavar="FILE",
                        help="write every executed line as '<N>\\t<command>' ('-' for lines without N)")
    parser.add_argument("--corrupt", type=_number("a fraction between 0 and 1", 0.0, 1.0), default=0.0,
                        metavar="FRACTION", help="corrupt this share of received numbered lines (default 0)")
    parser.add_argument("--seed", type=int, default=0, metavar="N", help="seed of the corruption (default 0)")
    parser.add_argument("--drop-ok-at", type=_line_numbers, default=frozenset(), metavar="N[,N...]",
                        help="execute these lines but never send their ok")
    parser.add_argument("--disconnect-at", type=_line_number, metavar="N",
                        help="after executing line N (its ok unsent) close the pty and exit 0")
    parser.add_argument("--stall-at", type=_stall, metavar="N:SECONDS",
                        help="after executing line N say nothing for SECONDS (its ok comes after)")
    parser.add_argument("--time-scale", type=_number("a time scale of 0 or more", 0.0, 1e6), default=1.0,
                        metavar="X", help="real seconds per simulated second: 1 real time (default), 0 instant")
    parser.add_argument("--axes", type=int, choices=[3, 5], default=5, help="XYZ or XYZAC (default 5)")
    parser.add_argument("--advanced-ok", action="store_true", help="answer 'ok N<n> P<blocks> B<slots>'")
    parser.add_argument("--no-autoreport", action="store_true", help="no M155 (hosts poll with M105)")
    parser.add_argument("--buffer", type=_blocks, default=16,
                        metavar="BLOCKS", help="planner blocks (default 16, Marlin's BLOCK_BUFFER_SIZE)")
    parser.add_argument("--heat-rate", type=_number("a heating rate above 0", 0.0, 1e6, low_open=True),
                        default=10.0, metavar="C_PER_S", help="hotend heating rate in °C/s (default 10; bed: a fifth)")
    parser.set_defaults(handler=run)


def register(subparsers: Any) -> None:
    """Add ``sim-printer`` to the ``pentaslice`` CLI (entry-point group ``pentaslice.commands``)."""
    parser = subparsers.add_parser("sim-printer", help="serve a virtual five-axis Marlin printer on a pty",
                                   description=DESCRIPTION)
    add_arguments(parser)


def options_from(args: argparse.Namespace) -> SimOptions:
    faults = FaultPlan(corrupt_ratio=args.corrupt, seed=args.seed, drop_ok_at=args.drop_ok_at,
                       disconnect_at=args.disconnect_at, stall_at=args.stall_at)
    firmware = FirmwareConfig(axes=args.axes, advanced_ok=args.advanced_ok, autoreport=not args.no_autoreport,
                              buffer_blocks=args.buffer, heat_rate_c_s=args.heat_rate)
    return SimOptions(trace=args.trace, faults=faults, time_scale=args.time_scale, firmware=firmware)


def run(args: argparse.Namespace) -> int:
    """The handler: open the pty, print its path, serve. Returns the exit code."""
    try:
        options = options_from(args)
        printer = PtyPrinter(options)
    except ValueError as exc:
        sys.stderr.write(f"pentaslice-sim: error: {exc}\n")
        return EXIT_INPUT
    except OSError as exc:
        what = f"write the trace file {exc.filename}" if exc.filename else "open a pseudo-terminal"
        sys.stderr.write(f"pentaslice-sim: error: cannot {what}: {exc.strerror}\n")
        return EXIT_INPUT
    for signum in (signal.SIGTERM, signal.SIGINT):
        signal.signal(signum, lambda _signum, _frame: printer.stop())
    sys.stdout.write(printer.port + "\n")
    sys.stdout.flush()
    return printer.serve()


def main(argv: Sequence[str] | None = None) -> int:
    parser = _Parser(prog="pentaslice-sim", description=DESCRIPTION)
    add_arguments(parser)
    args = parser.parse_args(argv)
    return run(args)
