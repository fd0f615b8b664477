"""The path stage on forked processes gives exactly what it gives in one, and fails the same way."""

from __future__ import annotations

import pickle
import time
from pathlib import Path

import pytest

from pentaslice.model import ModelSource
from pentaslice.pipeline import slice_to_layers
from pentaslice.stages.paths import layer_pool, plan_paths
from pentaslice.stages.paths.layer_pool import in_order
from pentaslice_contracts import MeshError, Settings, apply_overrides, load_profile, preset


def test_forked_path_planning_is_identical_to_one_process(models_dir: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """arc.stl with supports: 300 layers of walls, skins, infill, bridges and support lines."""
    monkeypatch.setattr(layer_pool, "FORK_WORTH_S", 0.0)  # fork whatever the probe layers took
    settings = apply_overrides(Settings(), preset("bench-supports"))
    source = ModelSource("arc.stl", (models_dir / "arc.stl").read_bytes())
    stack = slice_to_layers([source], settings, load_profile("generic-3axis")).stack
    done: list[float] = []
    alone = plan_paths(stack, settings.path, support=settings.support, workers=1)
    forked = plan_paths(stack, settings.path, support=settings.support, workers=2, progress=done.append)
    assert len(forked.layers) == len(stack.layers) == 300
    assert pickle.dumps(forked) == pickle.dumps(alone)
    assert done == sorted(done) and done[-1] == 1.0 and len(done) == 300


def _slow_square(n: int) -> int:
    time.sleep(0.005)  # 92 layers left after the probe: 0.46 s in one process, worth forking for
    return n * n


def _fails_at_40(n: int) -> int:
    if n == 40:
        raise MeshError("layer 40 cannot be planned")
    return _slow_square(n)


def test_results_come_back_in_order_and_a_child_error_is_raised_here() -> None:
    seen: list[int] = []

    def square_here(n: int) -> int:
        seen.append(n)
        return _slow_square(n)

    assert list(in_order(square_here, 100, workers=2)) == [n * n for n in range(100)]
    assert seen == list(range(layer_pool.PROBE_LAYERS))  # the rest ran in the children
    got: list[int] = []
    with pytest.raises(MeshError, match="layer 40 cannot be planned"):
        got.extend(in_order(_fails_at_40, 100, workers=2))
    assert got == [n * n for n in range(40)]
    # the pool is gone: another one can start
    assert list(in_order(lambda n: -_slow_square(n), 64, workers=2)) == [-n * n for n in range(64)]


def test_layers_too_quick_to_fork_for_run_in_this_process() -> None:
    """The probe layers take microseconds: the 92 left would take far less than forking costs."""
    seen: list[int] = []
    assert list(in_order(lambda n: seen.append(n) or n, 100, workers=2)) == list(range(100))
    assert seen == list(range(100))


def test_few_layers_run_in_this_process() -> None:
    """Under MIN_LAYERS_PER_WORKER layers per worker nothing is forked: the task's side effects happen here."""
    seen: list[int] = []
    assert list(in_order(lambda n: seen.append(n) or n, 20, workers=2)) == list(range(20))
    assert seen == list(range(20))
