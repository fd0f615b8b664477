"""choose_orientation: ray-cast support volume, objectives, presets, stability, and real parts."""

from __future__ import annotations

from pathlib import Path

import manifold3d
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pentaslice.geometry.raycast import cast_grid, support_intervals, support_volume, support_volume_fast
from pentaslice.geometry.types import Mesh
from pentaslice.stages.load import ModelSource, load_model
from pentaslice.stages.orient import choose_orientation, score_orientation
from pentaslice.stages.orient.candidates import rotation_to_z, uniform_directions
from pentaslice.stages.orient.objectives import evaluate, mesh_facts
from pentaslice.stages.orient.presets import weights_for
from pentaslice_contracts import LoadSettings, MeshError, Settings, SettingsError, apply_overrides, load_profile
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


def cast_volume(mesh: Mesh, direction: np.ndarray, cell_mm: float = 0.25) -> tuple[float, float]:
    hits = cast_grid(mesh.vertices, mesh.faces, direction, cell_mm)
    return support_volume_fast(hits), support_volume(hits.sorted())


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
    leaning = manifold3d.Manifold.extrude(manifold3d.CrossSection([[(0, 0), (4, 0), (34, 20), (30, 20)]]), 10)
    mesh = solid(leaning.rotate((90, 0, 0)))
    result = choose_orientation(mesh, OrientSettings(directions=42))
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


def rotated(mesh: Mesh, rotation: np.ndarray) -> Mesh:
    return Mesh(mesh.vertices @ rotation.T, mesh.faces)


@pytest.mark.parametrize("name", ["featuretype.stl", "adis16480.stl"])
def test_chosen_support_is_near_the_best_of_642_directions(models_dir: Path, name: str) -> None:
    source = ModelSource(name, (models_dir / name).read_bytes())
    mesh = load_model([source], LoadSettings(), load_profile("generic-3axis")).mesh
    # A coarser ray grid than the default keeps 10 x (~210 + 642) casts quick; the claim is per grid.
    settings = OrientSettings(ray_grid_cells=64)
    for rotation in Rotation.random(10, random_state=7).as_matrix():
        part = rotated(mesh, rotation)
        result = choose_orientation(part, settings)
        facts = mesh_facts(part, settings.ray_grid_cells)
        uniform = evaluate(facts, uniform_directions(642), settings, 0.2, weights_for(settings))
        best_uniform = min(s.support_volume_mm3 for s in uniform)
        chosen = result.best.support_volume_mm3
        assert chosen <= 1.05 * best_uniform + 1e-6, (chosen, best_uniform)
        assert chosen <= result.input_score.support_volume_mm3 + 1e-6
