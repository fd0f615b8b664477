"""Orientation and support in the whole planar pipeline: stage order, report, G-code roles, bad input."""

from __future__ import annotations

import manifold3d
import numpy as np
import pytest
import trimesh

from pentaslice.gcode_reader import read_gcode
from pentaslice.pipeline import PLANAR_STAGES, slice_model
from pentaslice.stages.load import ModelSource
from pentaslice_contracts import MeshError, Settings, apply_overrides, load_profile, preset
from pentaslice_contracts.jobs import PLANAR_STAGES as CONTRACT_STAGES

PROFILE = load_profile("generic-3axis")


def stl(shape: manifold3d.Manifold) -> bytes:
    mesh = shape.to_mesh()
    data: bytes = trimesh.Trimesh(np.asarray(mesh.vert_properties)[:, :3], np.asarray(mesh.tri_verts)).export(
        file_type="stl"
    )
    return data


def t_bar(upside_down: bool = False) -> bytes:
    stem = manifold3d.Manifold.cube((10, 10, 20)).translate((-5, -5, 0))
    bar = manifold3d.Manifold.cube((30, 10, 5)).translate((-15, -5, 20))
    shape = stem + bar
    if upside_down:
        shape = shape.rotate((180.0, 0.0, 0.0))
    return stl(shape)


def run(data: bytes, **overrides: object) -> dict[str, object]:
    settings = apply_overrides(Settings(), {**preset("bench-baseline"), **overrides})
    return slice_model([ModelSource("t.stl", data)], settings, PROFILE).report


def test_stage_order_is_the_contracts_order() -> None:
    assert tuple(stage.name for stage in PLANAR_STAGES) == CONTRACT_STAGES
    assert CONTRACT_STAGES == ("ingest", "orient", "support", "slice", "path", "gcode")


def test_overhang_gets_support_lines_with_support_roles() -> None:
    settings = apply_overrides(Settings(), {**preset("bench-supports")})
    result = slice_model([ModelSource("t.stl", t_bar())], settings, PROFILE)
    report = result.report
    assert report["support_volume_mm3"] == pytest.approx(4000, rel=0.05)
    assert report["support_contact_mm2"] == pytest.approx(200, rel=0.05)
    moves = read_gcode(result.gcode.text)
    roles = {moves.roles[r] for r in np.unique(moves.role[moves.extruding])}
    assert "SUPPORT" in roles
    support_e = float(moves.e[moves.extruding & np.isin(moves.role, [moves.roles.index("SUPPORT")])].sum())
    assert report["support_filament_mm"] == pytest.approx(support_e, rel=0.02)
    assert 0 < report["support_filament_mm"] < report["filament_mm"]


def test_no_support_when_turned_off_or_not_needed() -> None:
    off = run(t_bar(), **{"support.mode": "none"})
    assert off["support_filament_mm"] == 0 and off["support_volume_mm3"] == 0
    box = stl(manifold3d.Manifold.cube((20, 20, 10)))
    on = run(box, **{"support.mode": "everywhere"})
    assert on["support_filament_mm"] == 0 and on["supports"]["columns"] == 0  # type: ignore[index]


def test_auto_orientation_turns_an_upside_down_t_onto_its_bar() -> None:
    # Upside down the bar is on the bed, so as given it needs no support; the other way round it would.
    report = run(t_bar(upside_down=True), **{"orient.mode": "auto", "support.mode": "everywhere"})
    assert report["support_volume_mm3"] == pytest.approx(0.0, abs=1.0)
    upright = run(t_bar(), **{"orient.mode": "auto", "support.mode": "everywhere"})
    assert upright["support_volume_mm3"] == pytest.approx(0.0, abs=1.0)
    [part] = upright["orientation"]  # type: ignore[misc]
    assert part["mode"] == "auto" and part["chosen"]["support_volume_mm3"] < part["input"]["support_volume_mm3"]
    assert part["direction"][2] < 0.5  # turned over or onto its side: no longer the file's +Z


def test_rotate_by_hand_is_applied_and_recorded() -> None:
    report = run(t_bar(), **{"orient.rotate_deg": [180, 0, 0], "support.mode": "everywhere"})
    assert report["support_volume_mm3"] == pytest.approx(0.0, abs=1.0)
    assert report["parts"][0]["rotation_deg"] == pytest.approx((180.0, 0.0, 0.0))  # type: ignore[index]


def test_a_part_that_cannot_stand_is_refused() -> None:
    # A cone on its tip: a point on the bed, which no support under an overhang can hold.
    tip_down = stl(manifold3d.Manifold.cylinder(20, 0.0, 10.0, 48))
    for mode in ("none", "everywhere"):
        with pytest.raises(MeshError, match="cannot stand"):
            run(tip_down, **{"support.mode": mode})
    turned = run(tip_down, **{"orient.mode": "auto"})
    assert turned["orientation"][0]["direction"][2] < -0.99  # type: ignore[index]  # stood on its base
    # A ball stands on the small disc its first layer makes.
    assert run(stl(manifold3d.Manifold.sphere(10, 48)), **{"support.mode": "none"})["layers"] == 100
