#!/usr/bin/env python3
"""Supports, ours against PrusaSlicer and CuraEngine: support filament, contact area, printability, time.

    .venv/bin/python benchmarks/bench_supports.py                        # the six support models, 3 runs each
    .venv/bin/python benchmarks/bench_supports.py arc gazebo --runs 1    # some models
    .venv/bin/python benchmarks/bench_supports.py --no-ours --json /tmp/peers.json    # the peer half alone

Per model, each slicer with and without supports, interleaved (one round runs every slicer once, the order
rotating from round to round):
  ours  `.venv/bin/pentaslice slice MODEL -o OUT --preset bench-supports --report R.json -q` (lines), the same
        with `--set support.style=tree`, and `--preset bench-baseline` without supports;
  ours warm: the lines slice again, the same arguments, in one process that stays up between slices
        (benchmarks/warm_runner.py), as the server's worker runs jobs: no interpreter start or imports;
  peers ../shared/bench/peers/run_peers.sh MODEL [--supports] with PEERS=<peer> and PEERS_OUT (G-code kept).
The G-code of each variant is then measured the same way for every slicer (tests/printability.py): support
filament (the ;TYPE: support roles), contact area and unsupported extrusion length. Prints a Markdown table
and writes everything to --json (default benchmarks/results/bench_supports_*.json).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from bench_common import (
    DEFAULT_MODELS,
    DEFAULT_PEERS_DIR,
    PENTASLICE,
    REPO,
    machine_info,
    number,
    run_measured,
    spread,
    write_results,
)
from bench_slice import PEER_LABELS, installed_peers

sys.path.insert(0, str(REPO / "tests"))  # the measuring helpers are the ones the tests use
from printability import check_printability, contact_area, role_filament_mm

from pentaslice.gcode_reader import read_gcode_file

MODELS = ("arc", "gazebo", "pi_3mm", "bridge_small", "topopt_bracket", "squirtle")
OURS_VARIANTS = {
    "ours-lines": ["--preset", "bench-supports"],
    "ours-tree": ["--preset", "bench-supports", "--set", "support.style=tree"],
    "ours-none": ["--preset", "bench-baseline"],
}
"""our runs: name -> CLI arguments"""
WARM = "ours-lines-warm"
"""the lines slice run by warm_runner.py: timed only, its G-code is ours-lines' own"""
ROWS = {"ours-lines": "Pentaslice lines", "ours-tree": "Pentaslice tree", "prusa": PEER_LABELS["prusa"],
        "cura": PEER_LABELS["cura"]}  # fmt: skip
STRICT_PART_MM = 0.5
"""part_distance_mm of the strict printability figure: over the part itself, 0.5 mm instead of 1.5 mm"""


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("models", nargs="*", help=f"model names in --models (default: {' '.join(MODELS)}) or STL paths")
    parser.add_argument("--models", dest="models_dir", type=Path, default=DEFAULT_MODELS, help="folder of STL models")
    parser.add_argument("--runs", type=int, default=3, help="timed runs per slicer, variant and model (default 3)")
    parser.add_argument("--peers", nargs="*", default=["prusa", "cura"], help="subset of prusa cura (default both)")
    parser.add_argument("--no-ours", action="store_true", help="only the peers")
    parser.add_argument("--no-tree", action="store_true", help="skip our tree-style run")
    parser.add_argument("--peers-dir", type=Path, default=DEFAULT_PEERS_DIR, help="folder holding run_peers.sh")
    parser.add_argument("--pentaslice", type=Path, default=PENTASLICE, help="our command")
    parser.add_argument("--keep", type=Path, default=None, help="keep every G-code and report in this folder")
    parser.add_argument("--json", type=Path, default=None, help="write the results here (default: benchmarks/results/)")
    parser.add_argument("--timeout", type=float, default=900.0, help="seconds before a run is killed")
    return parser.parse_args(argv)


def pick_models(args: argparse.Namespace) -> list[Path]:
    names = args.models or list(MODELS)
    paths = [Path(n) if n.endswith(".stl") else args.models_dir / f"{n}.stl" for n in names]
    missing = [str(p) for p in paths if not p.is_file()]
    if missing:
        sys.exit(f"no such model: {', '.join(missing)}")
    return paths


# --- running ------------------------------------------------------------------------------------------


def run_ours(args: argparse.Namespace, variant: str, model: Path, out: Path) -> dict[str, Any]:
    """One `pentaslice slice` of ``variant``; G-code and report land in ``out``."""
    gcode, report = out / f"{variant}.gcode", out / f"{variant}.report.json"
    for stale in (gcode, report):
        stale.unlink(missing_ok=True)
    cmd: list[str | os.PathLike[str]] = [args.pentaslice, "slice", model, "-o", gcode, *OURS_VARIANTS[variant],
                                         "--report", report, "-q"]  # fmt: skip
    m = run_measured(cmd, timeout_s=args.timeout)
    row: dict[str, Any] = {"rc": m.rc, "wall_s": m.wall_s, "cpu_s": m.cpu_s, "peak_rss_mb": m.peak_rss_mb}
    if m.rc != 0 or not report.is_file() or not gcode.is_file():
        row["error"] = m.stderr_tail.split(" / ")[-1] if m.stderr_tail else f"exit {m.rc}, no report"
        return row
    data = json.loads(report.read_text())
    row.update(filament_mm=data.get("filament_mm"), support_filament_mm=data.get("support_filament_mm"),
               support_contact_mm2=data.get("support_contact_mm2"), supports=data.get("supports"),
               layers=data.get("layers"), stage_seconds=data.get("stage_seconds"), gcode=str(gcode))  # fmt: skip
    return row


class WarmRunner:
    """benchmarks/warm_runner.py as a child that stays up: one slice per request, timed inside it."""

    def __init__(self) -> None:
        runner = Path(__file__).resolve().parent / "warm_runner.py"
        self.proc = subprocess.Popen([sys.executable, str(runner)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     text=True)  # fmt: skip

    def run(self, argv: list[str]) -> dict[str, Any]:
        assert self.proc.stdin is not None and self.proc.stdout is not None
        self.proc.stdin.write(json.dumps(argv) + "\n")
        self.proc.stdin.flush()
        line = self.proc.stdout.readline()
        if not line:
            return {"rc": 1, "error": f"warm_runner.py ended (exit {self.proc.poll()})"}
        answer: dict[str, Any] = json.loads(line)
        return answer

    def close(self) -> None:
        if self.proc.stdin is not None:
            self.proc.stdin.close()
        self.proc.wait(timeout=60)


def run_warm(warm: WarmRunner, model: Path, out: Path) -> dict[str, Any]:
    """The lines slice in the warm process; only its wall time counts (its G-code is ours-lines')."""
    gcode, report = out / f"{WARM}.gcode", out / f"{WARM}.report.json"
    argv = ["slice", str(model), "-o", str(gcode), *OURS_VARIANTS["ours-lines"], "--report", str(report), "-q"]
    row = warm.run(argv)
    if row.get("rc") != 0:
        row["error"] = row.get("error") or row.get("stderr_tail") or f"exit {row.get('rc')}"
    return row


def run_peer(args: argparse.Namespace, peer: str, supports: bool, model: Path, out: Path) -> dict[str, Any]:
    """One run_peers.sh run of one peer; its JSON line (the peer's own wall time and filament) + the G-code."""
    cmd = ["env", f"PEERS={peer}", f"PEERS_OUT={out}", "bash", str(args.peers_dir / "run_peers.sh"), str(model)]
    if supports:
        cmd.append("--supports")
    try:
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=args.timeout)
    except subprocess.TimeoutExpired:
        return {"rc": 124, "error": f"timed out after {args.timeout:.0f} s"}
    lines = [ln for ln in done.stdout.splitlines() if ln.startswith("{")]
    if not lines:
        reason = (done.stderr.strip().splitlines() or ["no JSON from run_peers.sh"])[-1]
        return {"rc": done.returncode or 1, "error": reason}
    row: dict[str, Any] = json.loads(lines[-1])
    gcode = out / f"{model.stem}{'_sup' if supports else ''}.{peer}.gcode"
    if row.get("rc") != 0 and not row.get("error"):
        row["error"] = f"exit {row.get('rc')}"
    elif not gcode.is_file():
        row["error"] = f"no G-code at {gcode}"
    else:
        row["gcode"] = str(gcode)
    return row


def variants(args: argparse.Namespace, peers: list[str]) -> list[tuple[str, str, bool]]:
    """(run key, tool, supports) of every run of a round, grouped by tool so the rotation moves whole tools."""
    out: list[tuple[str, str, bool]] = []
    if not args.no_ours:
        ours = [v for v in OURS_VARIANTS if not (args.no_tree and v == "ours-tree")]
        out += [(v, "ours", v != "ours-none") for v in ours]
        out.append((WARM, "ours-warm", True))
    for peer in peers:
        out += [(f"{peer}-sup", peer, True), (f"{peer}-none", peer, False)]
    return out


def bench_model(
    args: argparse.Namespace, model: Path, runs: list[tuple[str, str, bool]], work: Path, warm: WarmRunner | None
) -> dict[str, Any]:
    """Every run of one model, ``args.runs`` rounds, then the G-code of the last good run of each measured."""
    tools = list(dict.fromkeys(tool for _, tool, _ in runs))
    rows: dict[str, list[dict[str, Any]]] = {key: [] for key, _, _ in runs}
    out = work / model.stem
    for index in range(args.runs):
        shift = index % len(tools)
        for tool in tools[shift:] + tools[:shift]:
            for key, _, supports in (r for r in runs if r[1] == tool):
                place = out / key
                place.mkdir(parents=True, exist_ok=True)
                if tool == "ours":
                    row = run_ours(args, key, model, place)
                elif tool == "ours-warm":
                    assert warm is not None
                    row = run_warm(warm, model, place)
                else:
                    row = run_peer(args, tool, supports, model, place)
                rows[key].append(row)
                status = f"failed: {str(row['error'])[:100]}" if row.get("error") else f"{row.get('wall_s', 0):.2f} s"
                print(f"  {model.stem} {key:11s} run {index + 1}/{args.runs}: {status}", file=sys.stderr, flush=True)
    # measured after the timed runs, so the measuring does not load the machine while slicers are timed
    result: dict[str, Any] = {}
    for key, got in rows.items():
        if key == WARM:
            timed = [r for r in got if not r.get("error")]
            result[key] = {"runs": got, "ok": len(timed), "wall_s": spread([r["wall_s"] for r in timed])}
            continue
        ok = [r for r in got if not r.get("error") and r.get("gcode")]
        result[key] = {"runs": got, "ok": len(ok), "wall_s": spread([r["wall_s"] for r in ok if r.get("wall_s")]),
                       "cpu_s": spread([r["cpu_s"] for r in ok if r.get("cpu_s")])}  # fmt: skip
        if not ok:
            result[key]["error"] = got[-1].get("error") if got else "not run"
            continue
        last = ok[-1]
        result[key]["filament_mm"] = last.get("filament_mm")
        if key.startswith("ours"):
            result[key]["report"] = {k: last.get(k) for k in ("support_filament_mm", "support_contact_mm2", "supports")}
        started = time.perf_counter()
        result[key]["measured"] = measure(Path(last["gcode"]))
        took = time.perf_counter() - started
        print(f"  {model.stem} {key:11s} G-code measured in {took:.1f} s", file=sys.stderr, flush=True)
    return result


def measure(gcode: Path) -> dict[str, Any]:
    """The G-code figures every slicer gets alike."""
    moves = read_gcode_file(gcode)
    started = time.perf_counter()
    printable = check_printability(moves)
    check_s = time.perf_counter() - started
    strict = check_printability(moves, part_distance_mm=STRICT_PART_MM)
    contact = contact_area(moves)
    roles = role_filament_mm(moves)
    return {
        "gcode_bytes": gcode.stat().st_size,
        "extruded_mm": moves.extruded_mm,
        "support_role_mm": sum(mm for name, mm in roles.items() if "SUPPORT" in name.upper()),
        "roles_mm": {k: round(v, 1) for k, v in roles.items()},
        "printability": printable.as_dict(),
        "printability_summary": printable.summary(),
        "check_s": check_s,
        "strict_unsupported_mm": strict.unsupported_mm,
        "contact": contact.as_dict(),
    }


# --- summary ------------------------------------------------------------------------------------------


def summarize(per_run: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """Per table row (ours-lines, ours-tree, prusa, cura): the with-supports run against its without run."""
    pairs = {"ours-lines": ("ours-lines", "ours-none"), "ours-tree": ("ours-tree", "ours-none")}
    pairs.update({peer: (f"{peer}-sup", f"{peer}-none") for peer in ("prusa", "cura")})
    rows: dict[str, dict[str, Any]] = {}
    for row, (sup_key, none_key) in pairs.items():
        sup, none = per_run.get(sup_key), per_run.get(none_key)
        if sup is None:
            continue
        if not sup.get("ok"):
            rows[row] = {"error": sup.get("error")}
            continue
        m = sup["measured"]
        base = none.get("measured") if none and none.get("ok") else None
        with_fil = sup.get("filament_mm")
        without_fil = none.get("filament_mm") if none and base else None
        rows[row] = {
            "wall_s": _median(sup.get("wall_s")),
            "cpu_s": _median(sup.get("cpu_s")),
            "stages_s": _median_stages(sup.get("runs", [])),
            "wall_s_without": _median(none.get("wall_s")) if none else None,
            "support_filament_mm": with_fil - without_fil if with_fil is not None and without_fil is not None else None,
            "support_filament_mm_report": (sup.get("report") or {}).get("support_filament_mm"),
            "support_role_mm": m["support_role_mm"],
            "contact_mm2": m["contact"]["area_mm2"],
            "contact_reach_mm2": m["contact"]["reach_area_mm2"],
            "contact_by_dz": m["contact"]["by_dz"],
            "unsupported_mm": m["printability"]["unsupported_mm"],
            "unsupported_mm_without": base["printability"]["unsupported_mm"] if base else None,
            "strict_unsupported_mm": m["strict_unsupported_mm"],
            "strict_unsupported_mm_without": base["strict_unsupported_mm"] if base else None,
            "unsupported_roles": m["printability"]["roles"],
            "worst_layers": m["printability"]["worst"][:3],
        }
    warm = per_run.get(WARM)
    if "ours-lines" in rows and warm and warm.get("ok"):
        rows["ours-lines"]["warm_wall_s"] = _median(warm.get("wall_s"))
    prusa = rows.get("prusa", {})
    for values in rows.values():
        for name in ("wall_s", "warm_wall_s", "support_filament_mm", "contact_mm2", "contact_reach_mm2"):
            # PrusaSlicer has no warm mode: a warm slice of ours is set against its whole run
            mine, theirs = values.get(name), prusa.get("wall_s" if name == "warm_wall_s" else name)
            values[f"{name}_vs_prusa"] = mine / theirs if mine is not None and theirs else None
    return rows


def _median(stats: dict[str, float] | None) -> float | None:
    return stats["median"] if stats else None


def _median_stages(runs: list[dict[str, Any]]) -> float | None:
    """Ours: the median over runs of the stages' own seconds (the report's stage_seconds), which is what a
    warm worker spends on the job; the rest of the wall time is process start-up and imports."""
    sums = sorted(sum(r["stage_seconds"].values()) for r in runs if r.get("rc") == 0 and r.get("stage_seconds"))
    return sums[len(sums) // 2] if sums else None


def table(summary: dict[str, dict[str, dict[str, Any]]]) -> str:
    columns = ["model", "slicer", "wall s", "÷ Prusa", "warm s", "÷ Prusa", "cpu s", "stages s",
               "support filament mm", "÷ Prusa", "support role mm", "contact mm²", "÷ Prusa",
               "contact ≤1 mm mm²", "÷ Prusa", "unsupported mm", "without supports", "strict unsupported mm",
               "without"]  # fmt: skip
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    blank = " |" * (len(columns) - 3)
    for model, rows in summary.items():
        for row, v in rows.items():
            if v.get("error"):
                lines.append(f"| {model} | {ROWS[row]} | failed: {str(v['error'])[:90].replace('|', '/')} |{blank}")
                continue
            fil = number(v["support_filament_mm"], 0)
            if v.get("support_filament_mm_report") is not None:
                fil += f" (report {v['support_filament_mm_report']:.0f})"
            lines.append(
                f"| {model} | {ROWS[row]} | {number(v['wall_s'])} | {number(v['wall_s_vs_prusa'])} "
                f"| {number(v.get('warm_wall_s'))} | {number(v.get('warm_wall_s_vs_prusa'))} "
                f"| {number(v['cpu_s'])} | {number(v['stages_s'])} | {fil} "
                f"| {number(v['support_filament_mm_vs_prusa'])} | {number(v['support_role_mm'], 0)} "
                f"| {number(v['contact_mm2'], 0)} | {number(v['contact_mm2_vs_prusa'])} "
                f"| {number(v['contact_reach_mm2'], 0)} | {number(v['contact_reach_mm2_vs_prusa'])} "
                f"| {number(v['unsupported_mm'], 1)} "
                f"| {number(v['unsupported_mm_without'], 1)} | {number(v['strict_unsupported_mm'], 1)} "
                f"| {number(v['strict_unsupported_mm_without'], 1)} |"
            )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    machine = machine_info()
    models = pick_models(args)
    peers = installed_peers(args.peers, args.peers_dir)
    if not args.no_ours and not args.pentaslice.is_file():
        print(f"note: {args.pentaslice} not found; run `make install` first. Peers only.", file=sys.stderr)
        args.no_ours = True
    runs = variants(args, peers)
    if not runs:
        sys.exit("nothing to run: neither pentaslice nor any peer slicer is available")
    per_model: dict[str, dict[str, Any]] = {}
    summary: dict[str, dict[str, dict[str, Any]]] = {}
    work = Path(tempfile.mkdtemp(prefix="pentaslice-bench-supports-")) if args.keep is None else args.keep
    warm = WarmRunner() if any(tool == "ours-warm" for _, tool, _ in runs) else None
    try:
        for model in models:
            per_model[model.stem] = bench_model(args, model, runs, work, warm)
            summary[model.stem] = summarize(per_model[model.stem])
    finally:
        if warm is not None:
            warm.close()
        if args.keep is None:
            shutil.rmtree(work, ignore_errors=True)
    text = table(summary)
    print(text)
    machine["load_average_end"] = os.getloadavg()
    payload = {"machine": machine, "runs_per_variant": args.runs, "runs": [key for key, _, _ in runs],
               "strict_part_distance_mm": STRICT_PART_MM, "summary": summary, "per_model": per_model,
               "table_markdown": text}  # fmt: skip
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(payload, indent=1, default=str))
        path = args.json
    else:
        path = write_results("bench_supports", payload)
    print(f"\nresults: {path}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
