"""Supports on the shared overhanging models: printable G-code, support material against PrusaSlicer, tree
against lines. The printability check reads our G-code back (tests/printability.py)."""

from __future__ import annotations

from pathlib import Path

import pytest
from printability import check_printability

from pentaslice.gcode_reader import read_gcode
from pentaslice.pipeline import SliceResult, slice_model
from pentaslice.stages.load import ModelSource
from pentaslice_contracts import Settings, apply_overrides, load_profile, preset

MODELS = Path(__file__).resolve().parents[2].parent / "shared" / "models"

# PrusaSlicer 2.5's support filament at the same support settings: filament with --supports minus
# without (../shared/bench/peers/BASELINE.md, run_peers.sh configs), in mm.
PRUSA_SUPPORT_FILAMENT_MM = {
    "arc": 4768.0 - 2263.0,
    "gazebo": 6578.0 - 3726.0,
    "pi_3mm": 1659.0 - 1416.0,
    "bridge_small": 14428.0 - 4583.0,
    "topopt_bracket": 53040.0 - 28794.0,
}


def slice_with_supports(name: str, **overrides: object) -> SliceResult:
    path = MODELS / f"{name}.stl"
    if not path.exists():
        pytest.skip(f"{path} not found")
    settings = apply_overrides(Settings(), {**preset("bench-supports"), **overrides})
    return slice_model([ModelSource(path.name, path.read_bytes())], settings, load_profile("generic-3axis"))


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(PRUSA_SUPPORT_FILAMENT_MM))
def test_supported_model_prints_nothing_in_the_air_with_less_support_than_prusaslicer(name: str) -> None:
    result = slice_with_supports(name)
    check = check_printability(read_gcode(result.gcode.text), bridge_max_mm=10.0)
    assert check.unsupported_mm == 0.0, check.summary()
    report = result.report
    assert 0 < report["support_filament_mm"] <= PRUSA_SUPPORT_FILAMENT_MM[name], report["support_filament_mm"]
    assert report["support_volume_mm3"] > 0 and report["support_contact_mm2"] > 0


@pytest.mark.slow
@pytest.mark.parametrize("name", ["topopt_bracket", "squirtle"])
def test_tree_support_takes_at_least_30_percent_less_than_lines(name: str) -> None:
    lines = slice_with_supports(name).report["support_filament_mm"]
    tree_result = slice_with_supports(name, **{"support.style": "tree"})
    tree = tree_result.report["support_filament_mm"]
    assert tree <= 0.7 * lines, (tree, lines)
    check = check_printability(read_gcode(tree_result.gcode.text), bridge_max_mm=10.0)
    assert check.unsupported_mm == 0.0, check.summary()
