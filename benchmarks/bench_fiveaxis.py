#!/usr/bin/env python3
"""Five-axis support-free printing against our own 3-axis output, and the time it takes.

    .venv/bin/python benchmarks/bench_fiveaxis.py                 # every part, meshes and 100k-point clouds
    .venv/bin/python benchmarks/bench_fiveaxis.py y55 y55-cloud   # some inputs

Each input is sliced by the CLI in its own process, as a user would:
  `.venv/bin/pentaslice slice FILE --printer five-axis-ac --mode five-axis --preset five-axis-paper -o OUT --report R`
The job's report carries the baseline: the same part sliced 3-axis by our pipeline with support
everywhere and with none, same printer and settings. The G-code is read back to part coordinates by
tests/supportfree.py (outer-wall overhang beyond tan(55 deg) x layer height, extrusion in the air,
support). Inputs: the generated Γ, Y with 55-degree branches and spiral rod (tests/fiveaxis_parts.py),
the shared y_shape.stl, arc.stl and pi_3mm.stl, the same parts as 100k-point clouds with 0.05 mm noise
(PLY with normals, XYZ without), and the raw vertices of stanford_bunny.stl. Prints a Markdown table and writes
everything to --json (default benchmarks/results/bench_fiveaxis_*.json).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import trimesh
from bench_common import DEFAULT_MODELS, PENTASLICE, REPO, machine_info, number, run_measured, write_results

sys.path.insert(0, str(REPO / "tests"))
from fiveaxis_parts import gamma_part, ply_bytes, sampled_cloud, spiral_rod, stl_bytes, xyz_bytes, y_part
from supportfree import check_support_free

from pentaslice.geometry.types import Mesh

CLOUD_POINTS = 100_000


def _shared(models: Path, name: str) -> Mesh:
    loaded = trimesh.load(models / f"{name}.stl")
    return Mesh(np.asarray(loaded.vertices), np.asarray(loaded.faces))


def inputs(models: Path) -> dict[str, Callable[[], tuple[str, bytes]]]:
    """Input name -> a maker of (file name, file bytes)."""
    meshes: dict[str, Callable[[], Mesh]] = {
        "gamma": gamma_part,
        "y55": lambda: y_part(55.0),
        "spiral": spiral_rod,
        "y_shape": lambda: _shared(models, "y_shape"),
        "arc": lambda: _shared(models, "arc"),
        "pi_3mm": lambda: _shared(models, "pi_3mm"),
    }
    out: dict[str, Callable[[], tuple[str, bytes]]] = {}
    for name, make in meshes.items():
        out[name] = lambda name=name, make=make: (f"{name}.stl", stl_bytes(make()))
    for name in ("gamma", "y55", "spiral", "y_shape", "pi_3mm"):
        make = meshes[name]

        def with_normals(name: str = name, make: Callable[[], Mesh] = make) -> tuple[str, bytes]:
            points, normals = sampled_cloud(make(), CLOUD_POINTS, noise_mm=0.05, seed=1)
            return f"{name}.ply", ply_bytes(points, normals)

        def without_normals(name: str = name, make: Callable[[], Mesh] = make) -> tuple[str, bytes]:
            points, _ = sampled_cloud(make(), CLOUD_POINTS, noise_mm=0.05, seed=1)
            return f"{name}.xyz", xyz_bytes(points)

        out[f"{name}-cloud"] = with_normals
        out[f"{name}-cloud-nonormals"] = without_normals
    out["bunny-vertices"] = lambda: (
        "bunny.xyz",
        xyz_bytes(np.asarray(trimesh.load(models / "stanford_bunny.stl").vertices)),
    )
    return out


def run(name: str, make: Callable[[], tuple[str, bytes]], tmp: Path) -> dict[str, Any]:
    file_name, data = make()
    source = tmp / file_name
    source.write_bytes(data)
    gcode, report_path = tmp / f"{name}.gcode", tmp / f"{name}.json"
    cmd = [PENTASLICE, "slice", source, "--printer", "five-axis-ac", "--mode", "five-axis"]
    cmd += ["--preset", "five-axis-paper", "-o", gcode, "--report", report_path, "-q"]
    measured = run_measured(cmd)
    row: dict[str, Any] = {"input": name, "exit": measured.rc, "wall_s": measured.wall_s}
    row.update(cpu_s=measured.cpu_s, rss_mb=measured.peak_rss_mb)
    if measured.rc != 0:
        row["error"] = measured.stderr_tail
        return row
    report = json.loads(report_path.read_text())
    check = check_support_free(gcode.read_text())
    row.update(
        components=len(report["components"]),
        stage_seconds=report["stage_seconds"],
        print_time_s=report["print_time_s"],
        filament_mm=report["filament_mm"],
        baseline=report["baseline"],
        collisions=report["collisions"]["count"],
        residual_overhang_mm2=report["residual_overhang_mm2"],
        support_mm=check.support_mm,
        outer_wall_overhang_ratio=check.overhang_ratio,
        hanging_mm=check.hanging_mm,
        path_mm=check.path_mm,
    )
    return row


def table(rows: list[dict[str, Any]]) -> str:
    head = (
        "| input | comps | wall s | segment s | ingest s | material / supports | time / supports |"
        " material / no supports | time / no supports | wall overhang % | hanging mm | collisions |"
    )
    lines = [head, "|" + "---|" * 12]
    for r in rows:
        if r["exit"] != 0:
            lines.append(f"| {r['input']} | refused: {r['error'][:140]} |" + " |" * 10)
            continue
        s = r["baseline"]["savings"]
        lines.append(
            f"| {r['input']} | {r['components']} | {number(r['wall_s'])} | {number(r['stage_seconds']['segment'])}"
            f" | {number(r['stage_seconds']['ingest'])} | {number(s['material_vs_supports_ratio'])}"
            f" | {number(s['time_vs_supports_ratio'])} | {number(s['material_vs_no_supports_ratio'])}"
            f" | {number(s['time_vs_no_supports_ratio'])} | {number(100 * r['outer_wall_overhang_ratio'])}"
            f" | {number(r['hanging_mm'], 1)} | {r['collisions']} |"
        )
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("inputs", nargs="*", help="input names (default: all)")
    parser.add_argument("--models", type=Path, default=DEFAULT_MODELS)
    parser.add_argument("--json", type=Path, help="where to write the results")
    args = parser.parse_args()
    available = inputs(args.models)
    names = args.inputs or list(available)
    unknown = sorted(set(names) - set(available))
    if unknown:
        parser.error(f"unknown inputs {', '.join(unknown)}; known: {', '.join(available)}")
    rows = []
    with tempfile.TemporaryDirectory(prefix="pentaslice-bench-5x-") as tmp:
        for name in names:
            rows.append(run(name, available[name], Path(tmp)))
            sys.stderr.write(f"{name}: exit {rows[-1]['exit']}, {rows[-1]['wall_s']:.1f} s\n")
    sys.stdout.write(table(rows) + "\n")
    payload = {"machine": machine_info(), "rows": rows}
    if args.json:
        args.json.write_text(json.dumps(payload, indent=2))
    else:
        sys.stderr.write(f"results: {write_results('bench_fiveaxis', payload)}\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
