"""Streaming G-code into the virtual printer: our streamer, a bare pyserial loop, Printrun's printcore.

Every run gets a fresh ``pentaslice-sim --time-scale 0`` (moves and heating take no simulated time,
so the figure is the host and the wire, not the print) and the same lines: the first ``--lines``
sendable lines of a real slice (3DBenchy by default, sliced once here; ``--gcode FILE`` to reuse
one). All three keep one line in flight and number and checksum every line:

- ours: ``Streamer.connect()`` then ``Streamer.run(file)`` (the file cut after the N-th sendable
  line, comments and layer markers kept; timed from ``run`` to its result);
- bare: ``serial.Serial``, ``write`` one numbered line, ``readline`` until ``ok``: the floor;
- printcore: ``printcore(port, 250000)``, ``startprint(LightGCode(lines))``, timed until it is no
  longer printing (Printrun 2.x, ``pip install --no-deps printrun``).

Rounds are interleaved and the order rotates, so drift in the machine's load falls on all three.
The sim's trace is kept for every run and checked: each line executed once, in order. Prints a
Markdown table; writes every figure to ``benchmarks/results/bench_agent_stream_*.json``.

    .venv/bin/python benchmarks/bench_agent_stream.py
    .venv/bin/python benchmarks/bench_agent_stream.py --lines 20000 --rounds 5 --hosts ours,bare
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from functools import reduce
from operator import xor
from pathlib import Path
from typing import Any

import serial
from bench_common import DEFAULT_MODELS, PENTASLICE, machine_info, spread, write_results

from pentaslice_agent.gcode import parse_gcode
from pentaslice_agent.streamer import Streamer
from pentaslice_agent.transport import SerialTransport
from pentaslice_sim.testing import SimProcess, spawn_sim

TARGET_LINES_S = 3000.0
TARGET_VS_PRINTCORE = 2.0
BAUD = 250000
HOSTS = ("ours", "bare", "printcore")


def slice_model(model: Path, out: Path) -> Path:
    print(f"slicing {model.name} for the lines to send ...", file=sys.stderr)
    subprocess.run([str(PENTASLICE), "slice", str(model), "-o", str(out)], check=True, capture_output=True)
    return out


def cut(source: Path, count: int, out: Path) -> list[str]:
    """Write ``source`` up to its ``count``-th sendable line to ``out``; the sendable lines."""
    raw = source.read_bytes().splitlines(keepends=True)
    kept: list[bytes] = []
    sendable = 0
    for line in raw:
        kept.append(line)
        if parse_gcode(line).lines:
            sendable += 1
            if sendable == count:
                break
    out.write_bytes(b"".join(kept))
    lines = [line.decode() for line in parse_gcode(b"".join(kept)).lines]
    if len(lines) < count:
        raise SystemExit(f"{source} has only {len(lines)} sendable lines; ask for --lines {len(lines)} or fewer")
    return lines


# --- the three hosts: each returns (wall s, host cpu s) for the lines alone ------------------------


def run_ours(port: str, gcode: Path, lines: list[str]) -> tuple[float, float]:
    streamer = Streamer(SerialTransport(port, BAUD))
    streamer.connect()
    wall, cpu = time.perf_counter(), time.process_time()
    result = streamer.run(gcode)
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    streamer.close()
    if result.state != "done" or result.checkpoint.line != len(lines):
        raise RuntimeError(f"our streamer ended {result.state} at line {result.checkpoint.line}: {result.reason}")
    return wall, cpu


def run_bare(port: str, gcode: Path, lines: list[str]) -> tuple[float, float]:
    link = serial.Serial(port, BAUD, timeout=5)

    def send(n: int, text: str) -> None:
        head = f"N{n} {text}".encode()
        link.write(b"%s*%d\n" % (head, reduce(xor, head, 0)))
        while True:
            reply = link.readline()
            if not reply:
                raise RuntimeError(f"no answer to line {n}")
            if reply.startswith(b"ok"):
                return

    send(0, "M110 N0")
    wall, cpu = time.perf_counter(), time.process_time()
    for n, text in enumerate(lines, start=1):
        send(n, text)
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    link.close()
    return wall, cpu


def run_printcore(port: str, gcode: Path, lines: list[str]) -> tuple[float, float]:
    from printrun import gcoder
    from printrun.printcore import printcore

    core = printcore(port, BAUD)
    deadline = time.monotonic() + 15
    while not core.online:
        if time.monotonic() > deadline:
            raise RuntimeError("printcore did not come online")
        time.sleep(0.01)
    program = gcoder.LightGCode(lines)
    wall, cpu = time.perf_counter(), time.process_time()
    core.startprint(program)
    while core.printing:
        time.sleep(0.005)
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    core.disconnect()
    return wall, cpu


RUNNERS: dict[str, Callable[[str, Path, list[str]], tuple[float, float]]] = {
    "ours": run_ours, "bare": run_bare, "printcore": run_printcore,
}  # fmt: skip


def check_trace(sim: SimProcess, lines: list[str], host: str) -> None:
    """Every line executed once, in order (the hosts' own handshake lines aside)."""
    wanted = set(lines)
    executed = [text for _, text in sim.trace() if text in wanted or text == lines[0]]
    start = executed.index(lines[0])
    if executed[start : start + len(lines)] != lines:
        raise RuntimeError(f"{host}: the printer's trace does not hold every line once and in order")


def measure(host: str, gcode: Path, lines: list[str], tmp: Path) -> dict[str, float]:
    trace = tmp / f"trace-{host}.tsv"
    with spawn_sim("--time-scale", "0", trace=trace) as sim:
        done: list[tuple[float, float]] = []
        errors: list[BaseException] = []

        def target() -> None:
            try:
                done.append(RUNNERS[host](sim.port, gcode, lines))
            except BaseException as error:  # reported below, in the main thread
                errors.append(error)

        worker = threading.Thread(target=target, daemon=True)
        worker.start()
        worker.join(1800)
        if errors:
            raise errors[0]
        if not done:
            raise RuntimeError(f"{host} did not finish within 30 minutes")
        sim.stop()
    check_trace(sim, lines, host)
    wall, cpu = done[0]
    return {"wall_s": wall, "cpu_s": cpu, "lines_s": len(lines) / wall, "cpu_us_line": 1e6 * cpu / len(lines)}


def table(results: dict[str, list[dict[str, float]]], count: int) -> str:
    medians = {host: statistics.median(r["lines_s"] for r in runs) for host, runs in results.items() if runs}
    rows = [
        "| host | lines/s median (min–max) | host CPU µs/line | runs | ours / this |",
        "|---|---|---|---|---|",
    ]
    for host, runs in results.items():
        if not runs:
            continue
        rates = [r["lines_s"] for r in runs]
        cpu = statistics.median(r["cpu_us_line"] for r in runs)
        ratio = f"{medians['ours'] / medians[host]:.2f}" if "ours" in medians else "—"
        rows.append(f"| {host} | {medians[host]:,.0f} ({min(rates):,.0f}–{max(rates):,.0f}) | {cpu:.0f} | {len(runs)}"
                    f" | {ratio} |")
    lines = [f"{count:,} lines, one in flight, `pentaslice-sim --time-scale 0`", "", *rows, ""]
    if "ours" in medians:
        ours = medians["ours"]
        verdict = "met" if ours >= TARGET_LINES_S else "MISSED"
        lines.append(f"- target ours >= {TARGET_LINES_S:,.0f} lines/s: {ours:,.0f} ({verdict})")
        if "printcore" in medians:
            ratio = ours / medians["printcore"]
            verdict = "met" if ratio >= TARGET_VS_PRINTCORE else "MISSED"
            lines.append(f"- target ours >= {TARGET_VS_PRINTCORE:g}x printcore: {ratio:.2f}x ({verdict})")
        if "bare" in medians:
            lines.append(f"- ours / bare pyserial loop: {ours / medians['bare']:.2f}")
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--gcode", type=Path, help="a G-code file to take the lines from (default: slice --model)")
    parser.add_argument("--model", type=Path, default=DEFAULT_MODELS / "3DBenchy.stl")
    parser.add_argument("--lines", type=int, default=100_000)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--hosts", default=",".join(HOSTS), help=f"comma-separated, of {', '.join(HOSTS)}")
    args = parser.parse_args()
    hosts = [h.strip() for h in args.hosts.split(",") if h.strip()]
    unknown = sorted(set(hosts) - set(HOSTS))
    if unknown or args.lines < 1 or args.rounds < 1:
        parser.error(f"unknown hosts {unknown}" if unknown else "--lines and --rounds must be 1 or more")
    if "printcore" in hosts:
        try:
            import printrun.printcore  # noqa: F401
        except ImportError:
            parser.error("printcore needs Printrun: .venv/bin/pip install --no-deps printrun (or --hosts ours,bare)")
    with tempfile.TemporaryDirectory(prefix="pentaslice-bench-stream-") as tmp_name:
        tmp = Path(tmp_name)
        source = args.gcode or slice_model(args.model, tmp / "source.gcode")
        lines = cut(source, args.lines, tmp / "cut.gcode")
        results: dict[str, list[dict[str, float]]] = {host: [] for host in hosts}
        for round_index in range(args.rounds):
            order = hosts[round_index % len(hosts) :] + hosts[: round_index % len(hosts)]
            for host in order:
                figures = measure(host, tmp / "cut.gcode", lines, tmp)
                results[host].append(figures)
                print(f"round {round_index + 1} {host}: {figures['lines_s']:,.0f} lines/s", file=sys.stderr)
    print(table(results, len(lines)))
    payload: dict[str, Any] = {
        "machine": machine_info(),
        "lines": len(lines),
        "source": str(args.gcode or args.model),
        "runs": results,
        "summary": {host: spread([r["lines_s"] for r in runs]) for host, runs in results.items()},
    }
    print(f"\nwrote {write_results('bench_agent_stream', payload)}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
