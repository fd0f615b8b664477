"""How fast the virtual printer answers: a bare pyserial send-a-line, wait-for-ok loop against it.

    .venv/bin/python benchmarks/bench_sim_wire.py                 # 20,000 lines, 3 runs per variant
    .venv/bin/python benchmarks/bench_sim_wire.py --lines 100000 --runs 1

The simulator runs as the real ``pentaslice-sim`` process with ``--time-scale 0`` (moves and heating
take no real time), so the figure is the wire's floor: what any host streaming one line in flight
can reach at most. Variants: plain ``ok``; ``--advanced-ok`` (longer answers); ``--corrupt 0.02``
(2 % of lines come back as Error/Resend and are sent again). Every run checks the trace: each
line executed exactly once, in order. Prints a Markdown table; results go to benchmarks/results/.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

import serial
from bench_common import machine_info, write_results

from pentaslice_sim import with_checksum
from pentaslice_sim.testing import spawn_sim

VARIANTS: dict[str, list[str]] = {
    "ok": [],
    "advanced ok": ["--advanced-ok"],
    "2 % corrupted (resend)": ["--corrupt", "0.02", "--seed", "7"],
}


def print_lines(count: int) -> list[bytes]:
    """Numbered, checksummed moves like a slicer's, from line 1; the hotend is heated by line 1."""
    body = ["M109 S210"]
    for i in range(1, count):
        x, y = 50.0 + (i * 7 % 1000) / 10.0, 50.0 + (i * 13 % 1000) / 10.0
        body.append(f"G1 X{x:.3f} Y{y:.3f} E{0.01 * (i % 7):.5f} F2400")
    return [(with_checksum(n, command) + "\n").encode() for n, command in enumerate(body, start=1)]


def stream(port: serial.Serial, lines: list[bytes]) -> int:
    """Send every line, one in flight; a Resend sends that line again. Returns the resends."""
    port.write((with_checksum(0, "M110 N0") + "\n").encode())
    while not port.readline().startswith(b"ok"):
        pass
    resends = 0
    index = 0
    while index < len(lines):
        port.write(lines[index])
        resend: int | None = None
        while True:
            reply = port.readline()
            if reply.startswith(b"ok"):
                break
            if reply.startswith(b"Resend:"):
                resend = int(reply[7:])
            elif not reply:
                raise TimeoutError(f"no ok for line {index + 1}")
        if resend is not None:
            resends += 1
            index = resend - 1
        else:
            index += 1
    return resends


def one_run(flags: list[str], lines: list[bytes], workdir: Path) -> dict[str, float]:
    trace = workdir / f"trace-{time.monotonic_ns()}.tsv"
    with spawn_sim("--time-scale", "0", *flags, trace=trace) as sim:
        port = serial.Serial(sim.port, 250000, timeout=5)
        started = time.perf_counter()
        resends = stream(port, lines)
        elapsed = time.perf_counter() - started
        port.close()
        code = sim.stop()
        executed = [number for number, _ in sim.trace() if number is not None]
    if code != 0 or executed != list(range(0, len(lines) + 1)):
        raise SystemExit(f"the trace does not hold every line once in order (exit code {code})")
    return {"lines_per_s": len(lines) / elapsed, "elapsed_s": elapsed, "resends": resends}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--lines", type=int, default=20000, help="lines per run (default 20000)")
    parser.add_argument("--runs", type=int, default=3, help="runs per variant (default 3)")
    args = parser.parse_args()
    lines = print_lines(args.lines)
    results: dict[str, list[dict[str, float]]] = {name: [] for name in VARIANTS}
    with tempfile.TemporaryDirectory(prefix="bench-sim-") as workdir:
        for _ in range(args.runs):  # interleaved, so load drift falls on every variant alike
            for name, flags in VARIANTS.items():
                results[name].append(one_run(flags, lines, Path(workdir)))
    print(f"\nbare pyserial loop, one line in flight, {args.lines} lines, {args.runs} runs, "
          f"load average {os.getloadavg()[0]:.2f}\n")
    print("| variant | median lines/s | min | max | resends |")
    print("|---|---:|---:|---:|---:|")
    for name, runs in results.items():
        rates = [run["lines_per_s"] for run in runs]
        print(f"| {name} | {statistics.median(rates):,.0f} | {min(rates):,.0f} | {max(rates):,.0f} | "
              f"{int(statistics.median(run['resends'] for run in runs))} |")
    path = write_results("bench_sim_wire", {"machine": machine_info(), "lines": args.lines, "results": results})
    print(f"\nresults: {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
