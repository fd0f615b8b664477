"""plan_supports and the support areas slicing cuts from it: volumes, bridges, modes, gaps, layers."""

from __future__ import annotations

import manifold3d
import numpy as np
import pytest

from pentaslice.geometry.tolerance import DEFAULT_TOLERANCE
from pentaslice.geometry.types import Mesh
from pentaslice.stages.slicing import slice_layers
from pentaslice.stages.supports import plan_supports
from pentaslice_contracts import Settings, SettingsError, SliceSettings, apply_overrides
from pentaslice_contracts.settings import SupportSettings


def solid(shape: manifold3d.Manifold) -> Mesh:
    mesh = shape.to_mesh()
    return Mesh(np.asarray(mesh.vert_properties)[:, :3], np.asarray(mesh.tri_verts))


def cube(size: tuple[float, float, float], at: tuple[float, float, float] = (0, 0, 0)) -> manifold3d.Manifold:
    return manifold3d.Manifold.cube(size).translate(at)


def t_shape() -> Mesh:
    """A 10 x 10 x 20 stem under a 30 x 10 x 5 bar: two 10 x 10 arms 20 mm above the bed."""
    return solid(cube((10, 10, 20), (-5, -5, 0)) + cube((30, 10, 5), (-15, -5, 20)))


def bridge(span: float) -> Mesh:
    """Two 10 x 10 x 20 towers ``span`` apart in X under a deck 5 mm thick across both."""
    left = cube((10, 10, 20), (0, 0, 0))
    right = cube((10, 10, 20), (10 + span, 0, 0))
    deck = cube((20 + span, 10, 5), (0, 0, 20))
    return solid(left + right + deck)


def support(**overrides: object) -> SupportSettings:
    return SupportSettings(**overrides)  # type: ignore[arg-type]


def test_t_shape_support_volume_and_contact_are_exact() -> None:
    plan = plan_supports(t_shape(), support(), 0.2)
    assert plan.volume_mm3 == pytest.approx(2 * 10 * 10 * 20, rel=0.03)
    assert plan.contact_mm2 == pytest.approx(2 * 10 * 10, rel=0.03)
    assert np.all(plan.columns.on_bed)
    assert np.allclose(plan.columns.bottom_mm, 0.0, atol=1e-9)
    assert np.allclose(plan.columns.top_mm, 20.0 - 0.2)


def test_a_box_or_a_self_supporting_slope_needs_no_support() -> None:
    assert plan_supports(solid(cube((20, 10, 8))), support(), 0.2).empty
    # A cone widening upwards at 30 degrees from vertical holds itself at a 45 degree threshold...
    cone = solid(manifold3d.Manifold.cylinder(10, 5, 5 + 10 * np.tan(np.radians(30)), 64))
    assert plan_supports(cone, support(overhang_angle_deg=45), 0.2).empty
    # ...and needs support when the threshold is stricter than its slope.
    assert not plan_supports(cone, support(overhang_angle_deg=20), 0.2).empty


def test_short_bridges_are_left_to_bridging_and_long_ones_supported() -> None:
    bridged = plan_supports(bridge(6), support(bridge_max_mm=10), 0.2)
    assert bridged.empty
    assert bridged.bridged_mm2 == pytest.approx(6 * 10, rel=0.1)
    held = plan_supports(bridge(6), support(bridge_max_mm=3), 0.2)
    assert held.volume_mm3 == pytest.approx(6 * 10 * 20, rel=0.05)
    assert held.bridged_mm2 == 0.0


@pytest.mark.parametrize(("span", "bridged"), [(10.0, True), (11.0, False)])
def test_a_span_of_the_bridge_length_is_bridged_and_a_longer_one_supported(span: float, bridged: bool) -> None:
    """"Up to" the bridge length, as the five-axis stage and the printability check read it."""
    plan = plan_supports(bridge(span), support(bridge_max_mm=10), 0.2)
    assert plan.empty is bridged
    assert plan.volume_mm3 == pytest.approx(0.0 if bridged else span * 10 * 20, rel=0.05)


def test_a_ledge_held_on_one_side_is_supported_even_when_short() -> None:
    ledge = solid(cube((10, 10, 20)) + cube((16, 10, 5), (0, 0, 20)))  # 6 mm cantilever
    plan = plan_supports(ledge, support(bridge_max_mm=10), 0.2)
    assert plan.volume_mm3 == pytest.approx(6 * 10 * 20, rel=0.05)


def test_buildplate_mode_drops_support_standing_on_the_part() -> None:
    # A C shape: base slab, back wall, and an arm over the slab.
    c_shape = solid(cube((30, 10, 5)) + cube((5, 10, 30)) + cube((30, 10, 5), (0, 0, 30)))
    everywhere = plan_supports(c_shape, support(mode="everywhere"), 0.2)
    assert everywhere.volume_mm3 == pytest.approx(25 * 10 * 25, rel=0.05)
    assert not np.any(everywhere.columns.on_bed)
    assert np.allclose(everywhere.columns.bottom_mm, 5.0)
    assert plan_supports(c_shape, support(mode="buildplate"), 0.2).empty
    assert plan_supports(t_shape(), support(mode="none"), 0.2).empty


def test_sliced_support_keeps_its_gaps_and_marks_the_interface() -> None:
    mesh = t_shape()
    settings = support(xy_gap_mm=0.6, z_gap_mm=0.2, interface_layers=2)
    stack = slice_layers(mesh, SliceSettings(), DEFAULT_TOLERANCE, None, plan_supports(mesh, settings, 0.2), settings)
    by_top = {round(layer.z_mm, 3): layer for layer in stack.layers}
    mid = by_top[10.0]
    # Each arm's 10 x 10 footprint less the XY gap beside the 10 x 10 stem.
    assert mid.support.area == pytest.approx(2 * (10 - 0.6) * 10, rel=0.05)
    assert mid.support_interface.is_empty
    assert by_top[19.6].support.is_empty and by_top[19.6].support_interface.area > 150
    assert by_top[19.8].support_interface.area > 150
    assert by_top[20.0].support.is_empty and by_top[20.0].support_interface.is_empty  # the Z gap
    for layer in stack.layers:
        assert not _overlaps(layer)


def test_horizontal_expansion_grows_the_support_where_the_part_leaves_room() -> None:
    mesh = t_shape()
    settings = support(xy_gap_mm=0.6, interface_layers=0, horizontal_expansion_mm=1.0)
    stack = slice_layers(mesh, SliceSettings(), DEFAULT_TOLERANCE, None, plan_supports(mesh, settings, 0.2), settings)
    mid = next(layer for layer in stack.layers if abs(layer.z_mm - 10.0) < 1e-6)
    # each arm's 10 x 10 shadow grown 1 mm outwards and sideways, still 0.6 mm from the stem
    assert mid.support.area == pytest.approx(2 * (10 + 1 - 0.6) * (10 + 2), rel=0.02)
    corners = np.concatenate([island.outer.points for island in mid.support.islands])
    cell = settings.resolution_mm  # the shadow is found on a grid of this pitch
    assert corners.min(axis=0) == pytest.approx([-16.0, -6.0], abs=cell)
    assert corners.max(axis=0) == pytest.approx([16.0, 6.0], abs=cell)
    for layer in stack.layers:
        assert not _overlaps(layer)


def _overlaps(layer: object) -> bool:
    from pentaslice.geometry.polygons import intersection

    part, body, roof = layer.area, layer.support, layer.support_interface  # type: ignore[attr-defined]
    return intersection(part, body).area > 1e-6 or intersection(part, roof).area > 1e-6


def test_columns_style_cuts_the_body_into_pillars() -> None:
    mesh = t_shape()
    settings = support(style="columns", column_size_mm=2.0, column_pitch_mm=4.0, interface_layers=0)
    stack = slice_layers(mesh, SliceSettings(), DEFAULT_TOLERANCE, None, plan_supports(mesh, settings, 0.2), settings)
    layer = next(layer for layer in stack.layers if abs(layer.z_mm - 10.0) < 1e-6)
    pillars = layer.support.islands
    assert len(pillars) >= 8
    assert all(island.area <= 4.0 + 1e-6 for island in pillars)


def test_support_settings_out_of_range_say_what_is_allowed() -> None:
    with pytest.raises(SettingsError, match=r"support.overhang_angle_deg.*<= 89"):
        apply_overrides(Settings(), {"support.overhang_angle_deg": 95})
    with pytest.raises(SettingsError, match=r"support\.mode"):
        apply_overrides(Settings(), {"support.mode": "sometimes"})
    with pytest.raises(SettingsError, match=r"column_size_mm"):
        apply_overrides(Settings(), {"support.column_size_mm": 5, "support.column_pitch_mm": 4})
