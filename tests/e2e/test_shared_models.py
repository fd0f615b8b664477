"""Every shared real model through the whole pipeline, checked on the G-code read back."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import shapely
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st

from pentaslice.gcode_reader import read_gcode
from pentaslice.geometry.types import Area
from pentaslice.pipeline import SliceResult, slice_model, slice_to_layers
from pentaslice.stages.load import ModelSource
from pentaslice_contracts import Settings, apply_overrides, load_profile, preset

MODELS = Path(__file__).resolve().parents[2].parent / "shared" / "models"
ALL_MODELS = sorted(p.stem for p in MODELS.glob("*.stl")) if MODELS.is_dir() else []

# PrusaSlicer 2.5's own filament figures at the bench-baseline settings
# (../shared/bench/peers/BASELINE.md, measured with run_peers.sh on this kind of machine).
PRUSA_FILAMENT_MM = {"3DBenchy": 4120.0, "arc": 2263.0, "featuretype": 26922.0, "fandisk": 5365.0}

BENCH = apply_overrides(Settings(), preset("bench-baseline"))


def slice_shared(name: str) -> SliceResult:
    path = MODELS / f"{name}.stl"
    if not path.exists():
        pytest.skip(f"{path} not found")
    return slice_model([ModelSource(path.name, path.read_bytes())], BENCH, load_profile("generic-3axis"))


def area_polygon(area: Area) -> shapely.Geometry:
    polys = [shapely.Polygon(i.outer.points, [h.points for h in i.holes]) for i in area.islands]
    return shapely.union_all(polys)


@pytest.mark.slow
@pytest.mark.parametrize("name", ALL_MODELS)
def test_shared_model_gives_sound_gcode(name: str) -> None:
    result = slice_shared(name)
    moves = read_gcode(result.gcode.text)
    height = float(result.model.mesh.bounds[1, 2])
    expected_layers = math.ceil(height / 0.2 - 1e-6)
    assert len(result.stack.layers) == expected_layers
    extruding = moves.extruding
    layers_with_extrusion = np.unique(moves.layer[extruding])
    assert len(layers_with_extrusion) == expected_layers, "a layer has no extrusion"
    # No extrusion outside the layer's own contour grown by one line width.
    starts, ends = moves.start[extruding], moves.end[extruding]
    layer_of = moves.layer[extruding]
    for layer in result.stack.layers:
        allowed = shapely.buffer(area_polygon(layer.area), 0.4 + 1e-3)
        shapely.prepare(allowed)
        mask = layer_of == layer.index
        pts = np.vstack([starts[mask, :2], ends[mask, :2]])
        outside = ~shapely.contains_xy(allowed, pts[:, 0], pts[:, 1])
        assert not outside.any(), f"layer {layer.index}: {int(outside.sum())} extrusion points off the part"
    # The report and the G-code agree on filament.
    assert moves.extruded_mm == pytest.approx(result.report["filament_mm"], rel=0.01)


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(PRUSA_FILAMENT_MM))
def test_filament_within_ten_percent_of_prusaslicer(name: str) -> None:
    result = slice_shared(name)
    assert result.report["filament_mm"] == pytest.approx(PRUSA_FILAMENT_MM[name], rel=0.10)


@pytest.mark.slow
@settings(max_examples=6, deadline=None)
@given(angle=st.floats(0, 2 * math.pi), shift=st.tuples(*[st.floats(-500, 500)] * 3))
def test_rotated_and_moved_copy_gives_the_same_layer_areas(angle: float, shift: tuple[float, float, float]) -> None:
    path = MODELS / "fandisk.stl"
    if not path.exists():
        pytest.skip(f"{path} not found")
    profile = load_profile("generic-3axis")
    base = slice_to_layers([ModelSource(path.name, path.read_bytes())], BENCH, profile).stack
    moved = trimesh.load(path, process=False)
    moved.apply_transform(trimesh.transformations.rotation_matrix(angle, [0, 0, 1]))
    moved.apply_translation(shift)
    data = moved.export(file_type="stl")
    other = slice_to_layers([ModelSource("moved.stl", data)], BENCH, profile).stack
    assert len(other.layers) == len(base.layers)
    for a, b in zip(base.layers, other.layers, strict=True):
        assert b.area.area == pytest.approx(a.area.area, rel=0.005), f"layer {a.index}"
