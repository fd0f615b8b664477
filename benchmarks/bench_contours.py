#!/usr/bin/env python3
"""Contour slicing alone: ``slice_layers`` against trimesh's ``section_multiplane``, same mesh and planes.

    .venv/bin/python benchmarks/bench_contours.py                          # dragon_res2_subdiv4x, median of 3
    .venv/bin/python benchmarks/bench_contours.py ../shared/models/3DBenchy.stl --repeats 5

Both run in this process, interleaved, on the mesh ``load_model`` makes (placed on the bed, so the
planes are the same for both: the middle of each 0.2 mm layer). Each repeat gets a fresh trimesh
object, so trimesh's caches do not carry over. The peak memory figures come from child processes,
one per measurement (peak RSS from /usr/bin/time): imports + load alone, + contour slicing, and the
whole ``pentaslice slice`` of the model (target: under 500 MB).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from bench_common import DEFAULT_MODELS, PENTASLICE, VENV_PYTHON, machine_info, run_measured, write_results

DEFAULT_MODEL = DEFAULT_MODELS / "dragon_res2_subdiv4x.stl"
SLICE_TARGET_S = 1.5
SPEEDUP_TARGET = 5.0
MEMORY_TARGET_MB = 500.0


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("model", nargs="?", type=Path, default=DEFAULT_MODEL, help="STL model")
    parser.add_argument("--layer-height", type=float, default=0.2, help="mm, first layer included")
    parser.add_argument("--repeats", type=int, default=3, help="timed repeats of each (the median is reported)")
    parser.add_argument("--no-memory", action="store_true", help="skip the child-process memory measurements")
    parser.add_argument("--child", choices=["load", "contours", "trimesh"], help=argparse.SUPPRESS)
    return parser.parse_args(argv)


def load_mesh(path: Path) -> tuple[np.ndarray, np.ndarray, str]:
    """(vertices (n, 3) float64 mm, faces (m, 3) int64, how it was loaded), placed as we slice it."""
    try:
        from pentaslice.stages.load import ModelSource, load_model
        from pentaslice_contracts import LoadSettings, load_profile
    except ImportError:
        return (*_load_with_trimesh(path), "trimesh (pentaslice.stages.load not importable)")
    model = load_model([ModelSource(path.name, path.read_bytes())], LoadSettings(), load_profile("generic-3axis"))
    return np.asarray(model.mesh.vertices), np.asarray(model.mesh.faces), "pentaslice load_model"


def _load_with_trimesh(path: Path) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    mesh = trimesh.load_mesh(path, process=True)
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    centre = (vertices.min(axis=0) + vertices.max(axis=0)) / 2
    vertices = vertices - [centre[0] - 125.0, centre[1] - 125.0, vertices[:, 2].min()]
    return vertices, np.asarray(mesh.faces, dtype=np.int64)


def mid_layer_planes(vertices: np.ndarray, layer_height: float) -> np.ndarray:
    """z of the middle of each uniform layer, the last one clipped to the model's top."""
    top = float(vertices[:, 2].max())
    count = math.ceil(top / layer_height - 1e-9)
    bottoms = np.arange(count) * layer_height
    planes: np.ndarray = (bottoms + np.minimum(bottoms + layer_height, top)) / 2
    return planes


def time_trimesh(vertices: np.ndarray, faces: np.ndarray, planes: np.ndarray) -> tuple[float, int]:
    import trimesh

    fresh = trimesh.Trimesh(vertices=vertices, faces=faces, process=False)
    start = time.perf_counter()
    sections = fresh.section_multiplane(plane_origin=[0.0, 0.0, 0.0], plane_normal=[0.0, 0.0, 1.0], heights=planes)
    elapsed = time.perf_counter() - start
    return elapsed, sum(1 for s in sections if s is not None)


def time_ours(vertices: np.ndarray, faces: np.ndarray, layer_height: float) -> tuple[float, int, float] | None:
    """(seconds, non-empty layers, total area mm²), or None while slice_layers does not exist."""
    try:
        from pentaslice.geometry.types import Mesh
        from pentaslice.stages.slicing import slice_layers
        from pentaslice_contracts import SliceSettings
    except ImportError:
        return None
    mesh = Mesh(vertices, faces)
    settings = SliceSettings(layer_height_mm=layer_height, first_layer_height_mm=layer_height)
    start = time.perf_counter()
    stack = slice_layers(mesh, settings)
    elapsed = time.perf_counter() - start
    non_empty = sum(1 for layer in stack.layers if not layer.area.is_empty)
    return elapsed, non_empty, sum(layer.area.area for layer in stack.layers)


def compare(vertices: np.ndarray, faces: np.ndarray, layer_height: float, repeats: int) -> dict[str, Any]:
    planes = mid_layer_planes(vertices, layer_height)
    ours_s: list[float] = []
    theirs_s: list[float] = []
    ours_layers = theirs_layers = 0
    area = None
    for index in range(repeats):
        # alternate which goes first so that neither always runs on a warmer cache
        for which in ("ours", "trimesh") if index % 2 == 0 else ("trimesh", "ours"):
            if which == "trimesh":
                seconds, theirs_layers = time_trimesh(vertices, faces, planes)
                theirs_s.append(seconds)
            else:
                result = time_ours(vertices, faces, layer_height)
                if result is not None:
                    seconds, ours_layers, area = result
                    ours_s.append(seconds)
            print(f"  repeat {index + 1}/{repeats} {which}: {seconds:.3f} s", file=sys.stderr, flush=True)
    out: dict[str, Any] = {
        "planes": len(planes),
        "trimesh_section_multiplane_s": theirs_s,
        "trimesh_median_s": statistics.median(theirs_s),
        "trimesh_nonempty_layers": theirs_layers,
    }
    if ours_s:
        out.update(ours_slice_layers_s=ours_s, ours_median_s=statistics.median(ours_s),
                   ours_nonempty_layers=ours_layers, ours_total_area_mm2=area,
                   speedup=statistics.median(theirs_s) / statistics.median(ours_s))
    return out


def memory(model: Path) -> dict[str, Any]:
    """Peak RSS of a child per measurement; 'load' is the floor the other two share."""
    script = Path(__file__).resolve()
    python = VENV_PYTHON if VENV_PYTHON.is_file() else Path(sys.executable)
    out: dict[str, Any] = {}
    for child in ("load", "contours", "trimesh"):
        m = run_measured([python, script, model, "--child", child])
        out[child] = {"rc": m.rc, "peak_rss_mb": m.peak_rss_mb, "wall_s": m.wall_s, "error": _last(m.stderr_tail)}
        if m.rc == 0 and m.stdout.strip():
            out[child].update(json.loads(m.stdout.strip().splitlines()[-1]))
        print(f"  child {child}: {m.peak_rss_mb:.0f} MB, {m.wall_s:.2f} s, rc {m.rc}", file=sys.stderr, flush=True)
    if PENTASLICE.is_file():
        with tempfile.TemporaryDirectory(prefix="pentaslice-bench-") as tmp:
            gcode = Path(tmp) / "out.gcode"
            cmd: list[str | Path] = [PENTASLICE, "slice", model, "-o", gcode, "--preset", "bench-baseline", "--quiet"]
            m = run_measured(cmd)
        out["full_slice"] = {"rc": m.rc, "peak_rss_mb": m.peak_rss_mb, "wall_s": m.wall_s, "cpu_s": m.cpu_s,
                             "error": _last(m.stderr_tail) if m.rc else None}
        print(f"  pentaslice slice: {m.peak_rss_mb:.0f} MB, {m.wall_s:.2f} s, rc {m.rc}", file=sys.stderr, flush=True)
    return out


def _last(tail: str) -> str | None:
    """The last line of a stderr tail: for a traceback, the exception."""
    return tail.split(" / ")[-1][:160] if tail else None


def run_child(args: argparse.Namespace) -> int:
    """One measurement in a fresh process; prints the resident set before the step and the peak
    during it (the high-water mark is reset after loading, so loading's own peak is left out)."""
    vertices, faces, _ = load_mesh(args.model)
    before = _proc_status_mb("VmRSS")
    _reset_peak_rss()
    if args.child == "contours" and time_ours(vertices, faces, args.layer_height) is None:
        print("slice_layers is not importable", file=sys.stderr)
        return 3
    if args.child == "trimesh":
        time_trimesh(vertices, faces, mid_layer_planes(vertices, args.layer_height))
    print(json.dumps({"rss_before_mb": before, "peak_during_mb": _proc_status_mb("VmHWM")}))
    return 0


def _proc_status_mb(field: str) -> float | None:
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith(field + ":"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return None


def _reset_peak_rss() -> None:
    # writing 5 to clear_refs resets VmHWM to the current resident set (Linux >= 4.0)
    with contextlib.suppress(OSError):
        Path("/proc/self/clear_refs").write_text("5")


def report(model: Path, tris: int, loaded_by: str, timing: dict[str, Any], mem: dict[str, Any] | None) -> str:
    lines = [f"## Contour slicing: {model.name} ({tris:,} triangles, {timing['planes']} planes, {loaded_by})", ""]
    lines.append("| what | median s | runs s |")
    lines.append("|---|---|---|")
    runs = ", ".join(f"{s:.3f}" for s in timing["trimesh_section_multiplane_s"])
    lines.append(f"| trimesh section_multiplane | {timing['trimesh_median_s']:.3f} | {runs} |")
    if "ours_median_s" in timing:
        runs = ", ".join(f"{s:.3f}" for s in timing["ours_slice_layers_s"])
        lines.append(f"| pentaslice slice_layers | {timing['ours_median_s']:.3f} | {runs} |")
        lines.append("")
        ok_time = "yes" if timing["ours_median_s"] < SLICE_TARGET_S else "NO"
        ok_ratio = "yes" if timing["speedup"] >= SPEEDUP_TARGET else "NO"
        lines.append(f"speed-up over trimesh: {timing['speedup']:.1f}x (target >= {SPEEDUP_TARGET:g}x: {ok_ratio}); "
                     f"under {SLICE_TARGET_S:g} s: {ok_time}")
        ours_n, theirs_n = timing["ours_nonempty_layers"], timing["trimesh_nonempty_layers"]
        lines.append(f"non-empty layers: ours {ours_n}, trimesh {theirs_n}")
    else:
        lines.append("| pentaslice slice_layers | not available yet | |")
    if mem:
        lines += ["", "| child process | peak RSS MB | RSS after load MB | peak during the step MB | wall s |",
                  "|---|---|---|---|---|"]
        names = {"load": "imports + load_model", "contours": "imports + load + slice_layers",
                 "trimesh": "imports + load + section_multiplane", "full_slice": "pentaslice slice (whole process)"}
        for key, label in names.items():
            if key in mem:
                m = mem[key]
                status = "" if m["rc"] == 0 else f" (failed: {m.get('error')})"
                before, during = _mb(m.get("rss_before_mb")), _mb(m.get("peak_during_mb"))
                lines.append(f"| {label}{status} | {m['peak_rss_mb']:.0f} | {before} | {during} | {m['wall_s']:.2f} |")
        if "full_slice" in mem and mem["full_slice"]["rc"] == 0:
            ok = "yes" if mem["full_slice"]["peak_rss_mb"] < MEMORY_TARGET_MB else "NO"
            lines.append(f"\nfull slice under {MEMORY_TARGET_MB:g} MB: {ok}")
    return "\n".join(lines)


def _mb(value: float | None) -> str:
    return "—" if value is None else f"{value:.0f}"


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    if not args.model.is_file():
        sys.exit(f"no such model: {args.model}")
    if args.child:
        return run_child(args)
    machine = machine_info()
    vertices, faces, loaded_by = load_mesh(args.model)
    timing = compare(vertices, faces, args.layer_height, args.repeats)
    mem = None if args.no_memory else memory(args.model)
    text = report(args.model, len(faces), loaded_by, timing, mem)
    print(text)
    machine["load_average_end"] = os.getloadavg()
    payload = {"machine": machine, "model": str(args.model), "triangles": len(faces), "loaded_by": loaded_by,
               "layer_height_mm": args.layer_height, "timing": timing, "memory": mem, "report_markdown": text}
    print(f"\nresults: {write_results('bench_contours', payload)}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
