"""choose_orientation: ray-cast support volume, objectives, presets, stability, and real parts."""

from __future__ import annotations

import manifold3d
import numpy as np
import pytest

from pentaslice.geometry.raycast import (
    cast_grid,
    overhang_limit,
    support_footprint,
    support_intervals,
    support_volume,
    support_volume_fast,
)
from pentaslice.geometry.types import Mesh
from pentaslice.stages.orient import choose_orientation, score_orientation
from pentaslice.stages.orient.candidates import (
    rotation_to_z,
    snapped_to_cones,
    threshold_cones,
    threshold_directions,
)
from pentaslice.stages.orient.presets import weights_for
from pentaslice_contracts import MeshError, Settings, SettingsError, apply_overrides
from pentaslice_contracts.settings import OrientSettings

Z = np.array([0.0, 0.0, 1.0])


def solid(shape: manifold3d.Manifold) -> Mesh:
    mesh = shape.to_mesh()
    return Mesh(np.asarray(mesh.vert_properties)[:, :3], np.asarray(mesh.tri_verts))


def box(x: float, y: float, z: float) -> Mesh:
    return solid(manifold3d.Manifold.cube((x, y, z)))


def t_shape() -> Mesh:
    """A 10 x 10 x 20 stem under a 30 x 10 x 5 bar: 2 x (10 x 10 x 20) mm^3 of overhang under the arms."""
    stem = manifold3d.Manifold.cube((10, 10, 20)).translate((-5, -5, 0))
    bar = manifold3d.Manifold.cube((30, 10, 5)).translate((-15, -5, 20))
    return solid(stem + bar)


def leaning_block() -> Mesh:
    """A 4 x 10 foot under a block leaning 56 degrees from vertical: its centre of mass is far off the foot."""
    leaning = manifold3d.Manifold.extrude(manifold3d.CrossSection([[(0, 0), (4, 0), (34, 20), (30, 20)]]), 10)
    return solid(leaning.rotate((90, 0, 0)))


def flared() -> Mesh:
    """A 10 x 10 foot whose sides flare out over 10 mm: 30 degrees from vertical on -X, 60 on +X."""
    top_left, top_right = -10 * np.tan(np.radians(30)), 10 + 10 * np.tan(np.radians(60))
    profile = manifold3d.CrossSection([[(0, 0), (10, 0), (top_right, 10), (top_left, 10)]])
    return solid(manifold3d.Manifold.extrude(profile, 10).rotate((90, 0, 0)))


def normals(mesh: Mesh) -> np.ndarray:
    corners = mesh.triangles
    cross = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    unit: np.ndarray = cross / np.linalg.norm(cross, axis=1, keepdims=True)
    return unit


def cast_volume(
    mesh: Mesh, direction: np.ndarray, cell_mm: float = 0.25, overhang_deg: float | None = None
) -> tuple[float, float]:
    """(fast, sorted) support volume, every outside interval or only those under steeper faces."""
    hits = cast_grid(mesh.vertices, mesh.faces, direction, cell_mm)
    if overhang_deg is None:
        return support_volume_fast(hits), support_volume(hits.sorted())
    dots, limit = normals(mesh) @ direction, overhang_limit(overhang_deg)
    return support_volume_fast(hits, dots, limit), support_volume(hits.sorted(), dots, limit)


def test_box_on_its_base_needs_no_support() -> None:
    for direction in (Z, -Z, np.array([1.0, 0, 0]), np.array([0, -1.0, 0])):
        fast, exact = cast_volume(box(20, 10, 8), direction)
        assert fast == pytest.approx(0.0, abs=1e-6) and exact == pytest.approx(0.0, abs=1e-6)


def test_box_on_an_edge_needs_the_two_wedges_below_it() -> None:
    # Cross-section 10 x 8 turned 45 degrees: the area below the lower sides is (10^2 + 8^2) / 4.
    direction = np.array([0.0, 1.0, 1.0]) / np.sqrt(2)
    fast, exact = cast_volume(box(20, 10, 8), direction)
    assert fast == pytest.approx(exact, rel=1e-9)
    assert fast == pytest.approx(20 * (100 + 64) / 4, rel=0.01)


def test_t_shape_overhang_volume() -> None:
    fast, exact = cast_volume(t_shape(), Z)
    assert fast == pytest.approx(2 * 10 * 10 * 20, rel=0.01) and exact == pytest.approx(fast, rel=1e-9)
    upside_down, _ = cast_volume(t_shape(), -Z)
    assert upside_down == pytest.approx(0.0, abs=1e-6)


def test_support_intervals_run_from_bed_to_the_arms() -> None:
    hits = cast_grid(t_shape().vertices, t_shape().faces, Z, 0.5).sorted()
    _, bottom, top = support_intervals(hits)
    assert np.allclose(bottom, 0.0) and np.allclose(top, 20.0)


def test_self_supporting_slopes_need_no_support() -> None:
    # The wedges under the flared sides: 0.5 x 10 x 10 tan(angle) x 10 deep.
    wedge_30, wedge_60 = (500 * np.tan(np.radians(a)) for a in (30, 60))
    for overhang_deg, expected in ((None, wedge_30 + wedge_60), (20, wedge_30 + wedge_60), (45, wedge_60), (70, 0.0)):
        fast, exact = cast_volume(flared(), Z, 0.2, overhang_deg)
        assert fast == pytest.approx(exact, rel=1e-9, abs=1e-9)
        assert fast == pytest.approx(expected, rel=0.01, abs=1e-6), overhang_deg


def test_thresholded_fast_volume_equals_the_sorted_one_in_any_direction() -> None:
    # Mixed rays (a steep and a self-supporting entry on one ray) take the sorted path.
    rng = np.random.default_rng(3)
    for mesh in (t_shape(), flared(), solid(manifold3d.Manifold.sphere(8, 64))):
        for direction in rng.normal(size=(6, 3)):
            d = direction / np.linalg.norm(direction)
            fast, exact = cast_volume(mesh, d, 0.3, 45.0)
            assert fast == pytest.approx(exact, rel=1e-9, abs=1e-9)


def test_a_face_at_the_angle_is_self_supporting() -> None:
    # On an edge at 45 degrees both lower faces sit at the threshold: no support, whatever the rounding.
    fast, exact = cast_volume(box(20, 10, 8), np.array([0.0, 1.0, 1.0]) / np.sqrt(2), overhang_deg=45.0)
    assert fast == exact == 0.0
    assert overhang_limit(45.0) < -np.sin(np.radians(45.0)) < overhang_limit(45.0) + 1e-4


def test_upright_intervals_keep_only_those_under_steep_faces() -> None:
    mesh = flared()
    hits = cast_grid(mesh.vertices, mesh.faces, Z, 0.5, basis=np.eye(3)).sorted()
    ray, bottom, top = support_intervals(hits, normals(mesh)[:, 2], overhang_limit(45.0))
    x = hits.grid.origin_uv[0] + (ray % hits.grid.columns) * hits.grid.cell_mm
    assert len(ray) > 0 and np.all(x > 10.0) and np.allclose(bottom, 0.0)
    assert np.allclose(top, (x - 10.0) / np.tan(np.radians(60)), atol=1e-9)  # on the 60-degree side
    _, every_bottom, _ = support_intervals(hits)
    assert len(every_bottom) > len(ray)  # the 30-degree side counts without the threshold


def test_footprint_is_where_the_part_or_its_support_meets_the_bed() -> None:
    mesh, cell = t_shape(), 0.5
    hits = cast_grid(mesh.vertices, mesh.faces, Z, cell, basis=np.eye(3))
    dots = normals(mesh)[:, 2]
    # Stem (10 x 10) and the support under both arms: the bar's whole 30 x 10 outline.
    assert len(support_footprint(hits, dots, overhang_limit(45.0))) * cell**2 == pytest.approx(300, rel=0.05)
    flat = flared()
    rays = support_footprint(cast_grid(flat.vertices, flat.faces, Z, cell), normals(flat) @ Z, overhang_limit(45.0))
    assert len(rays) * cell**2 == pytest.approx(100 + 100 * np.tan(np.radians(60)), rel=0.05)  # no 30-degree side


def test_a_supported_part_stands_on_its_support() -> None:
    alone = score_orientation(leaning_block(), Z, OrientSettings())
    supported = score_orientation(leaning_block(), Z, OrientSettings(), supported=True)
    assert alone.stability_ratio < 0 < supported.stability_ratio
    assert supported.support_volume_mm3 == alone.support_volume_mm3 > 0


def test_contact_is_summed_over_every_face() -> None:
    # A coarse ray grid clusters the cast copy of this ball to a seventh of its faces; the contact
    # (area of the faces steeper than 45 degrees, more than half a layer above the bed) uses them all.
    ball = solid(manifold3d.Manifold.sphere(10, 200))
    score = score_orientation(ball, Z, OrientSettings(ray_grid_cells=16), layer_height_mm=0.2, overhang_angle_deg=45.0)
    corners = ball.triangles
    cross = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    area = np.linalg.norm(cross, axis=1) / 2
    above = corners.mean(axis=1)[:, 2] - ball.vertices[:, 2].min() > 0.1
    steep = cross[:, 2] / (2 * area) < -np.sin(np.radians(45))
    assert score.support_contact_mm2 == pytest.approx(float(area[steep & above].sum()), rel=1e-4)
    cap = 2 * np.pi * 10 * (10 * (1 - np.cos(np.radians(45))) - 0.1)  # the zone between 0.1 mm and 45 degrees
    assert score.support_contact_mm2 == pytest.approx(cap, rel=0.01)


def test_threshold_candidates_tilt_faces_onto_the_threshold() -> None:
    faces = np.array([[0.3, 0.0, -1.0], [0.0, 0.4, -1.0], [-0.2, -0.3, -1.0], [0.5, 0.5, -1.0]])
    faces /= np.linalg.norm(faces, axis=1, keepdims=True)
    slope = -np.sin(np.radians(45))
    pairs = threshold_directions(faces, slope)
    assert len(pairs) == 12  # 6 pairs less than 90 degrees apart: 2 directions each
    on_both = np.sort(np.abs(pairs @ faces.T - slope) < 1e-9, axis=1)[:, ::-1]
    assert np.all(on_both[:, :2]) and np.allclose(np.linalg.norm(pairs, axis=1), 1.0)
    cones = threshold_cones(faces[:2], slope, 12)
    assert cones.shape == (24, 3) and np.allclose(np.concatenate([cones[:12] @ faces[0], cones[12:] @ faces[1]]), slope)
    # A direction that makes a face a little too steep turns the least to put it on the threshold.
    d = np.array([0.0, np.sin(np.radians(40)), np.cos(np.radians(40))])
    snapped = snapped_to_cones(d[None, :], np.array([[0.0, 0.0, -1.0]]), -np.cos(np.radians(45)), 0.2)
    assert np.allclose(snapped, [[0.0, np.sin(np.radians(45)), np.cos(np.radians(45))]])


def test_rotation_turns_the_direction_to_z() -> None:
    rng = np.random.default_rng(1)
    for d in [*rng.normal(size=(20, 3)), Z, -Z]:
        r = rotation_to_z(d)
        assert np.allclose(r @ (d / np.linalg.norm(d)), Z) and np.allclose(r @ r.T, np.eye(3))
        assert np.linalg.det(r) == pytest.approx(1.0)


def test_t_shape_is_printed_upside_down_or_flat() -> None:
    result = choose_orientation(t_shape(), OrientSettings())
    no_support = [-Z, np.array([0, 1.0, 0]), np.array([0, -1.0, 0])]
    assert any(np.allclose(result.best.direction, d, atol=1e-6) for d in no_support)
    assert result.best.support_volume_mm3 == pytest.approx(0.0, abs=1e-6)
    assert result.best.support_contact_mm2 == pytest.approx(0.0, abs=1e-6)
    assert result.input_score.support_volume_mm3 == pytest.approx(4000, rel=0.01)
    assert result.input_score.support_contact_mm2 == pytest.approx(2 * 10 * 10)
    assert result.input_score.build_height_mm == pytest.approx(25.0)
    scores = [c.score for c in result.candidates if c.stability_ratio > 0]
    assert scores == sorted(scores) and result.candidates[0] is result.best


def test_objectives_of_a_box() -> None:
    upright = score_orientation(box(20, 10, 8), Z, OrientSettings(), layer_height_mm=0.2)
    assert upright.support_volume_mm3 == pytest.approx(0.0, abs=1e-6)
    assert upright.surface_error_mm2 == pytest.approx(0.0, abs=1e-9)  # flat and vertical faces only
    assert upright.stability_ratio == pytest.approx(5.0 / np.sqrt(200 / np.pi))  # 5 mm from the nearest edge
    assert upright.build_height_mm == pytest.approx(8.0)
    settings = OrientSettings()
    expected_time = 40 * settings.layer_overhead_s + 1600 / settings.volumetric_flow_mm3_s
    assert upright.build_time_s == pytest.approx(expected_time)
    tilted = score_orientation(box(20, 10, 8), [0, 1, 1], OrientSettings())
    assert tilted.surface_error_mm2 == pytest.approx(0.5 * 2 * (20 * 10 + 20 * 8))
    assert tilted.stability_ratio < 0  # on an edge: cannot stand


def test_a_part_that_cannot_stand_is_never_chosen() -> None:
    # A leaning block: its centre of mass is far outside its 4 x 10 foot when upright.
    result = choose_orientation(leaning_block(), OrientSettings(directions=42))
    assert result.input_score.stability_ratio < 0
    assert result.best.stability_ratio > 0
    standing = [c.stability_ratio > 0 for c in result.candidates]
    assert standing == sorted(standing, reverse=True)  # every standing candidate ranks above the others


def test_a_ball_cannot_stand_at_all() -> None:
    ball = solid(manifold3d.Manifold.sphere(10, 48))
    with pytest.raises(MeshError, match="cannot stand"):
        choose_orientation(ball, OrientSettings(directions=42, hull_faces=0, refine=False, min_stability_ratio=0.99))


def test_strongest_keeps_layers_along_the_load() -> None:
    mesh = box(30, 10, 10)
    result = choose_orientation(mesh, OrientSettings(preset="strongest", load_direction=(1.0, 0.0, 0.0)))
    assert result.best.strength_penalty == pytest.approx(0.0, abs=1e-6)
    with pytest.raises(SettingsError, match="load_direction"):
        choose_orientation(mesh, OrientSettings(preset="strongest"))


def test_custom_weights_and_bad_settings() -> None:
    settings = apply_overrides(Settings(), {"orient.weights": '{"height": 1}'}).orient
    assert weights_for(settings) == {"height": 1.0}
    result = choose_orientation(box(30, 10, 6), settings)
    assert result.best.build_height_mm == pytest.approx(6.0)
    for key, value in (("orient.weights", '{"supprt": 1}'), ("support.overhang_angle_deg", "90"),
                       ("orient.directions", "100"), ("orient.load_direction", "[0, 0, 0]")):  # fmt: skip
        with pytest.raises(SettingsError, match=key.split(".")[1]):
            apply_overrides(Settings(), {key: value})


@pytest.mark.parametrize(("count", "subdivisions"), [(12, 0), (42, 1), (162, 2), (642, 3)])
def test_uniform_directions_are_trimesh_icosphere_vertices(count: int, subdivisions: int) -> None:
    """The numpy subdivision gives trimesh's icosphere, to the bit (the candidates did not move)."""
    import trimesh

    from pentaslice.stages.orient.candidates import uniform_directions

    vertices = trimesh.creation.icosphere(subdivisions=subdivisions).vertices
    expected = vertices / np.linalg.norm(vertices, axis=1, keepdims=True)
    assert np.array_equal(uniform_directions(count), expected)
