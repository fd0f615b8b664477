#!/usr/bin/env python3
"""Whole-process slicing, ours against the peer slicers, run side by side and interleaved.

    .venv/bin/python benchmarks/bench_slice.py --models ../shared/models            # 3DBenchy, 5 runs each
    .venv/bin/python benchmarks/bench_slice.py --all --runs 3                       # every shared model
    .venv/bin/python benchmarks/bench_slice.py arc fandisk --peers prusa cura       # some models, some peers

Ours: `.venv/bin/pentaslice slice MODEL -o OUT.gcode --preset bench-baseline --report R.json --quiet`,
measured through /usr/bin/time (wall, user+sys CPU, peak RSS); layers, print time and filament come from
the report. Peers: ../shared/bench/peers/run_peers.sh one peer at a time (its /usr/bin/time figures
and its JSON line). Prints a Markdown table and writes every run to benchmarks/results/.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

from bench_common import (
    DEFAULT_MODELS,
    DEFAULT_PEERS_DIR,
    PENTASLICE,
    hms,
    machine_info,
    number,
    run_measured,
    spread,
    write_results,
)

OURS = "pentaslice"
PEER_COMMANDS = {"prusa": "prusa-slicer", "cura": "CuraEngine", "slic3r": "slic3r"}
PEER_LABELS = {OURS: "Pentaslice", "prusa": "PrusaSlicer 2.5", "cura": "CuraEngine 4.13", "slic3r": "Slic3r 1.3"}


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("models", nargs="*", help="model names in --models (without .stl) or STL paths")
    parser.add_argument("--models", dest="models_dir", type=Path, default=DEFAULT_MODELS, help="folder of STL models")
    parser.add_argument("--all", action="store_true", help="every .stl in the models folder")
    parser.add_argument("--runs", type=int, default=5, help="timed runs per slicer and model (default 5)")
    parser.add_argument("--warmup", type=int, default=1, help="untimed runs first, to fill the file cache")
    parser.add_argument("--peers", nargs="*", default=None, help="subset of prusa cura slic3r (default: all installed)")
    parser.add_argument("--no-ours", action="store_true", help="only the peers (to check the peer half)")
    parser.add_argument("--peers-dir", type=Path, default=DEFAULT_PEERS_DIR, help="folder holding run_peers.sh")
    parser.add_argument("--pentaslice", type=Path, default=PENTASLICE, help="our command")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="extra setting for our run (repeatable)")
    parser.add_argument("--timeout", type=float, default=900.0, help="seconds before a run is killed")
    return parser.parse_args(argv)


def pick_models(args: argparse.Namespace) -> list[Path]:
    if args.all:
        return sorted(args.models_dir.glob("*.stl"))
    names = args.models or ["3DBenchy"]
    paths = [Path(n) if n.endswith(".stl") else args.models_dir / f"{n}.stl" for n in names]
    missing = [str(p) for p in paths if not p.is_file()]
    if missing:
        sys.exit(f"no such model: {', '.join(missing)}")
    return paths


def installed_peers(wanted: list[str] | None, peers_dir: Path) -> list[str]:
    if not (peers_dir / "run_peers.sh").is_file():
        print(f"note: no run_peers.sh in {peers_dir}; peers skipped", file=sys.stderr)
        return []
    names = wanted if wanted is not None else list(PEER_COMMANDS)
    unknown = [n for n in names if n not in PEER_COMMANDS]
    if unknown:
        sys.exit(f"unknown peer {', '.join(unknown)}; choose from {' '.join(PEER_COMMANDS)}")
    found = [n for n in names if shutil.which(PEER_COMMANDS[n])]
    for name in sorted(set(names) - set(found)):
        hint = f"see {peers_dir}/setup_peers.sh"
        print(f"note: {PEER_COMMANDS[name]} not installed; {name} skipped ({hint})", file=sys.stderr)
    return found


def run_ours(args: argparse.Namespace, model: Path, work: Path, parse_gcode: bool) -> dict[str, Any]:
    gcode, report = work / "ours.gcode", work / "ours.report.json"
    for stale in (gcode, report):
        stale.unlink(missing_ok=True)
    cmd: list[str | os.PathLike[str]] = [args.pentaslice, "slice", model, "-o", gcode, "--preset", "bench-baseline",
                                         "--report", report, "--quiet"]
    for override in args.overrides:
        cmd += ["--set", override]
    m = run_measured(cmd, timeout_s=args.timeout)
    row: dict[str, Any] = {"rc": m.rc, "wall_s": m.wall_s, "cpu_s": m.cpu_s, "peak_rss_mb": m.peak_rss_mb}
    if m.rc != 0 or not report.is_file():
        # the last stderr line: the one-line reason, or a traceback's exception
        row["error"] = m.stderr_tail.split(" / ")[-1] if m.stderr_tail else f"exit {m.rc}, no report"
        return row
    data = json.loads(report.read_text())
    row.update(layers=data.get("layers"), est_print_s=data.get("print_time_s"), filament_mm=data.get("filament_mm"),
               filament_g=data.get("filament_g"), stage_seconds=data.get("stage_seconds"),
               warnings=len(data.get("warnings") or []), gcode_bytes=gcode.stat().st_size if gcode.is_file() else None)
    if parse_gcode and gcode.is_file():
        row["parsed"] = parse_with_peer_rules(args.peers_dir, gcode)
    return row


def parse_with_peer_rules(peers_dir: Path, gcode: Path) -> dict[str, Any] | None:
    """Layers and filament of our G-code counted by gcode_stats.py, the same rule the peers get."""
    script = peers_dir / "gcode_stats.py"
    if not script.is_file():
        return None
    done = subprocess.run([sys.executable, str(script), OURS, str(gcode), os.devnull, "", "", "0", "0"],
                          capture_output=True, text=True)
    if done.returncode != 0 or not done.stdout.strip():
        return None
    stats: dict[str, Any] = json.loads(done.stdout.strip().splitlines()[-1])
    return {"layers": stats.get("layers"), "filament_mm_parsed": stats.get("filament_mm_parsed")}


def run_peer(args: argparse.Namespace, peer: str, model: Path) -> dict[str, Any]:
    # `env PEERS=...` rather than a copied environment: the rest of the environment passes through
    cmd = ["env", f"PEERS={peer}", "bash", str(args.peers_dir / "run_peers.sh"), str(model)]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=args.timeout)
    lines = [ln for ln in done.stdout.splitlines() if ln.startswith("{")]
    if not lines:
        reason = (done.stderr.strip().splitlines() or ["no JSON from run_peers.sh"])[-1]
        return {"rc": done.returncode or 1, "error": reason}
    row: dict[str, Any] = json.loads(lines[-1])
    if row.get("rc") != 0 and not row.get("error"):
        row["error"] = f"exit {row.get('rc')}"
    return row


def bench_model(args: argparse.Namespace, model: Path, tools: list[str]) -> dict[str, list[dict[str, Any]]]:
    runs: dict[str, list[dict[str, Any]]] = {tool: [] for tool in tools}
    with tempfile.TemporaryDirectory(prefix="pentaslice-bench-") as tmp:
        work = Path(tmp)
        for index in range(-args.warmup, args.runs):
            # rotate the order each round so that no slicer always runs right after the same one
            shift = index % len(tools)
            for tool in tools[shift:] + tools[:shift]:
                first_timed = index == 0
                row = run_ours(args, model, work, first_timed) if tool == OURS else run_peer(args, tool, model)
                label = "warm-up" if index < 0 else f"run {index + 1}/{args.runs}"
                failed = row.get("wall_s") is None or row.get("error")
                status = "failed: " + str(row.get("error"))[:100] if failed else f"{row['wall_s']:.2f} s"
                print(f"  {model.stem} {tool:10s} {label}: {status}", file=sys.stderr, flush=True)
                if index >= 0:
                    runs[tool].append(row)
    return runs


def summarize(rows: list[dict[str, Any]]) -> dict[str, Any]:
    ok = [r for r in rows if r.get("rc") == 0 and not r.get("error")]
    if not ok:
        return {"ok": 0, "error": rows[-1].get("error") if rows else "not run"}
    last = ok[-1]
    parsed = next((r["parsed"] for r in ok if r.get("parsed")), None)
    return {
        "ok": len(ok),
        "failed": len(rows) - len(ok),
        "wall_s": spread([r["wall_s"] for r in ok if r.get("wall_s") is not None]),
        "cpu_s": spread([r["cpu_s"] for r in ok if r.get("cpu_s") is not None]),
        "peak_rss_mb": max((r["peak_rss_mb"] for r in ok if r.get("peak_rss_mb") is not None), default=None),
        "layers": last.get("layers"),
        "est_print_s": last.get("est_print_s"),
        "filament_mm": last.get("filament_mm"),
        "filament_mm_parsed": (parsed or {}).get("filament_mm_parsed", last.get("filament_mm_parsed")),
        "layers_parsed": (parsed or {}).get("layers", last.get("layers")),
        "gcode_bytes": last.get("gcode_bytes"),
    }


def table(results: dict[str, dict[str, dict[str, Any]]]) -> str:
    columns = ["model", "slicer", "n", "wall s median (min–max)", "wall / ours", "cpu s", "peak RSS MB", "layers",
               "est. print", "filament mm", "filament / PrusaSlicer"]
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    blank = " |" * (len(columns) - 4)
    for model, per_tool in results.items():
        ours_wall = _median(per_tool.get(OURS, {}).get("wall_s"))
        prusa_fil = per_tool.get("prusa", {}).get("filament_mm")
        for tool, s in per_tool.items():
            if not s.get("ok"):
                reason = str(s.get("error"))[:100].replace("|", "/")
                lines.append(f"| {model} | {PEER_LABELS[tool]} | 0 | failed: {reason} |{blank}")
                continue
            w = s["wall_s"]
            wall = f"{w['median']:.2f} ({w['min']:.2f}–{w['max']:.2f})"
            ratio = number(w["median"] / ours_wall) if ours_wall else "—"
            fil = s.get("filament_mm")
            fil_ratio = number(fil / prusa_fil) if fil and prusa_fil else "—"
            cpu = number(_median(s.get("cpu_s")))
            rss = number(s.get("peak_rss_mb"), 0)
            lines.append(f"| {model} | {PEER_LABELS[tool]} | {s['ok']} | {wall} | {ratio} | {cpu} | {rss} "
                         f"| {s.get('layers') if s.get('layers') is not None else '—'} | {hms(s.get('est_print_s'))} "
                         f"| {number(fil, 0)} | {fil_ratio} |")
    return "\n".join(lines)


def _median(stats: dict[str, float] | None) -> float | None:
    return stats["median"] if stats else None


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    machine = machine_info()
    models = pick_models(args)
    peers = installed_peers(args.peers, args.peers_dir)
    ours_ready = not args.no_ours and args.pentaslice.is_file()
    if not args.no_ours and not ours_ready:
        print(f"note: {args.pentaslice} not found; run `make install` first. Peers only.", file=sys.stderr)
    tools = ([OURS] if ours_ready else []) + peers
    if not tools:
        sys.exit("nothing to run: neither pentaslice nor any peer slicer is available")
    raw: dict[str, dict[str, list[dict[str, Any]]]] = {}
    results: dict[str, dict[str, dict[str, Any]]] = {}
    for model in models:
        raw[model.stem] = bench_model(args, model, tools)
        results[model.stem] = {tool: summarize(rows) for tool, rows in raw[model.stem].items()}
    text = table(results)
    print(text)
    machine["load_average_end"] = os.getloadavg()
    payload = {"machine": machine, "runs_per_tool": args.runs, "warmup": args.warmup, "tools": tools,
               "overrides": args.overrides, "summary": results, "runs": raw, "table_markdown": text}
    path = write_results("bench_slice", payload)
    print(f"\nresults: {path}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
