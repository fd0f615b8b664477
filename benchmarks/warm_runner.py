#!/usr/bin/env python3
"""Run `pentaslice` commands one after another in one warm process, as the server's worker does.

    .venv/bin/python benchmarks/warm_runner.py        # then one JSON list of CLI arguments per stdin line

A Celery worker imports the pipeline once when it starts; every job after that pays only the slice
itself. This process does the same: it imports the CLI and the pipeline, slices one model to warm
them, then for each line `["slice", "MODEL", "-o", ...]` calls `pentaslice.cli.main` with it and
answers one JSON line `{"rc": 0, "wall_s": 0.41}` (the call's wall time, reading the model and
writing the G-code and report included). bench_supports.py drives it beside the peer slicers.
"""

from __future__ import annotations

import contextlib
import io
import json
import sys
import tempfile
import time
from pathlib import Path

import trimesh

from pentaslice import cli, pipeline  # noqa: F401  (imported once, as by the worker)


def warm_up() -> None:
    """One slice of a 10 mm cube with an overhanging tab: every stage's lazy imports and first-call set-up done."""
    with tempfile.TemporaryDirectory(prefix="pentaslice-warm-") as tmp:
        model = Path(tmp) / "warm.stl"
        part = trimesh.util.concatenate([trimesh.creation.box((10, 10, 10)), trimesh.creation.box((6, 4, 2))])
        part.vertices[-8:] += (8.0, 0.0, 4.0)
        part.export(model)
        with contextlib.redirect_stderr(io.StringIO()):
            cli.main(["slice", str(model), "-o", str(Path(tmp) / "warm.gcode"), "--preset", "bench-supports", "-q"])


def serve(lines: io.TextIOBase, answers: io.TextIOBase) -> None:
    for line in lines:
        if not line.strip():
            continue
        argv = [str(a) for a in json.loads(line)]
        errors = io.StringIO()
        started = time.perf_counter()
        with contextlib.redirect_stderr(errors):
            try:
                rc = cli.main(argv)
            except SystemExit as stop:  # argparse refusing the arguments
                rc = stop.code if isinstance(stop.code, int) else 2
        wall = time.perf_counter() - started
        tail = [x for x in errors.getvalue().splitlines() if x.strip()][-1:]
        answers.write(json.dumps({"rc": rc, "wall_s": wall, "stderr_tail": " / ".join(tail)}) + "\n")
        answers.flush()


if __name__ == "__main__":
    warm_up()
    serve(sys.stdin, sys.stdout)
