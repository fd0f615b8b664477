"""Five-axis segmentation: flat spans a component bridges, and tilts the carriage can take near the table."""

from __future__ import annotations

import manifold3d as mf
import numpy as np
import pytest

from pentaslice.fiveaxis.bridges import bridged_mm2
from pentaslice.fiveaxis.components import Component
from pentaslice.fiveaxis.table_clearance import FOLD_DEPTH_MM, allowed_tilt, clear_of_table
from pentaslice.fiveaxis.types import CutPlane
from pentaslice.geometry.types import Mesh
from pentaslice.stages.segment.stage import PRINTABLE_OVERHANG_DEG
from pentaslice_contracts import load_profile

UP = np.array([0.0, 0.0, 1.0])


def _component(solid: mf.Manifold, direction: np.ndarray = UP) -> Component:
    mesh = solid.to_mesh()
    return Component(
        0,
        None,
        None,
        direction,
        Mesh(np.asarray(mesh.vert_properties)[:, :3], np.asarray(mesh.tri_verts)),
        solid.volume(),
    )


def _pi(gap_mm: float, wing_mm: float = 0.0) -> mf.Manifold:
    """Two 10 mm legs ``gap_mm`` apart under a 10 mm bar that overhangs each leg by ``wing_mm``."""
    leg = mf.Manifold.cube((10.0, 10.0, 10.0))
    legs = leg + leg.translate((10.0 + gap_mm, 0.0, 0.0))
    bar = mf.Manifold.cube((20.0 + gap_mm + 2 * wing_mm, 10.0, 10.0)).translate((-wing_mm, 0.0, 10.0))
    return legs + bar


def test_the_span_between_two_legs_is_bridged() -> None:
    assert bridged_mm2(_component(_pi(10.0)), [], PRINTABLE_OVERHANG_DEG, 10.0) == pytest.approx(100.0, rel=1e-6)


def test_a_span_longer_than_the_bridge_length_is_not_bridged() -> None:
    assert bridged_mm2(_component(_pi(24.0)), [], PRINTABLE_OVERHANG_DEG, 10.0) == 0.0
    assert bridged_mm2(_component(_pi(10.0)), [], PRINTABLE_OVERHANG_DEG, 0.0) == 0.0


def test_an_end_held_on_one_side_only_is_not_bridged() -> None:
    """The bar's overhanging ends hang from one side: only the span between the legs is a bridge."""
    assert bridged_mm2(_component(_pi(10.0, wing_mm=5.0)), [], PRINTABLE_OVERHANG_DEG, 10.0) == pytest.approx(100.0)


def test_bridges_are_found_in_the_component_s_own_frame() -> None:
    """The same π lying on its side, its component printed along +X, still bridges its span."""
    turned = _pi(10.0).rotate((0.0, 90.0, 0.0))  # the bar's top now faces +X
    assert bridged_mm2(
        _component(turned, np.array([1.0, 0.0, 0.0])), [], PRINTABLE_OVERHANG_DEG, 10.0
    ) == pytest.approx(100.0)


def test_the_carriage_limits_the_tilt_of_a_joint_near_the_table() -> None:
    body = load_profile("five-axis-ac").nozzle_body  # cone 8 mm long, carriage radius 25 mm
    allowed = np.degrees(allowed_tilt(10.0, body, 0.5))
    assert allowed == pytest.approx(38.9, abs=0.1)
    t = np.radians(allowed)  # at that tilt the carriage's rim just keeps its clearance
    assert 10.0 + body.cone_length_mm * np.cos(t) - body.carriage_radius_mm * np.sin(t) == pytest.approx(0.5)
    assert allowed_tilt(40.0, body, 0.5) == pytest.approx(np.pi)  # high up, any tilt clears the table
    low = CutPlane(np.array([0.0, 0.0, 10.0]), np.array([-1.0, 0.0, 1.0]), "concave")
    tilted = clear_of_table(low, body, 0.5)  # allowing for the fold's lowest point below its plane's point
    assert np.arccos(tilted.normal[2]) == pytest.approx(allowed_tilt(10.0 - FOLD_DEPTH_MM, body, 0.5))
    assert tilted.normal[0] < 0.0 and abs(tilted.normal[1]) < 1e-12  # tilted back in its own vertical plane
    high = CutPlane(np.array([0.0, 0.0, 30.0]), np.array([-1.0, 0.0, 1.0]), "concave")
    assert clear_of_table(high, body, 0.5) is high
