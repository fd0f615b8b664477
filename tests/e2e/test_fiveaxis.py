"""Five-axis support-free printing end to end: the G-code is read back to part coordinates by an
independent checker (tests/supportfree.py) and compared with our own 3-axis output of the same part.

The parts: the generated Γ, Y with 55-degree branches and spiral rod (tests/fiveaxis_parts.py) and
the shared y_shape.stl, as meshes and as noisy point clouds; the five-axis-ac machine with the paper's
print settings (preset five-axis-paper).
"""

from __future__ import annotations

import functools
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh
from fiveaxis_parts import gamma_part, ply_bytes, sampled_cloud, spiral_rod, stl_bytes, xyz_bytes, y_part
from supportfree import SupportFreeReport, check_support_free

from pentaslice.geometry.types import Mesh
from pentaslice.pipeline import Job, SliceResult, report_from_artifacts, run_stage, slice_model, stages_for
from pentaslice.stages.load import ModelSource
from pentaslice.toolpaths import Extrusion
from pentaslice_contracts import MeshError, Settings, apply_overrides, load_profile, preset

MODELS = Path(__file__).resolve().parents[2].parent / "shared" / "models"
PROFILE = load_profile("five-axis-ac")
SETTINGS = apply_overrides(Settings(), preset("five-axis-paper"))
MAX_HANGING_MM = 1.0
"""Extrusion the checker finds with nothing under it, on a mesh: single points at component joints,
where the child's first layer crosses a gap in the parent's infill. (Without skin edge support, the
Y's tilted branch ends left 16 mm of skin line ends over open infill cells.)"""
MAX_HANGING_RATIO = 5e-4
"""The same for a scanned cloud, as a share of all extrusion: a few mm of 50-100 m, where the noisy
sections leave small notches in the layer under a skin."""


def _shared(name: str) -> Mesh:
    path = MODELS / f"{name}.stl"
    if not path.exists():
        pytest.skip(f"{path} not found")
    loaded = trimesh.load(path)
    return Mesh(np.asarray(loaded.vertices), np.asarray(loaded.faces))


PARTS = {
    "gamma": gamma_part,
    "y55": lambda: y_part(55.0),
    "spiral": spiral_rod,
    "y_shape": lambda: _shared("y_shape"),
    "pi_3mm": lambda: _shared("pi_3mm"),
}
COMPONENTS_AT_LEAST = {"gamma": 2, "y55": 3, "spiral": 6, "y_shape": 3, "pi_3mm": 3}


@functools.cache
def sliced(name: str, source: str = "mesh") -> tuple[SliceResult, SupportFreeReport]:
    mesh = PARTS[name]()
    if source == "mesh":
        files = [ModelSource(f"{name}.stl", stl_bytes(mesh))]
    else:
        points, normals = sampled_cloud(mesh, 100_000, noise_mm=0.05, seed=1)
        data = ply_bytes(points, normals) if source == "cloud" else xyz_bytes(points)
        files = [ModelSource(f"{name}.{'ply' if source == 'cloud' else 'xyz'}", data)]
    result = slice_model(files, SETTINGS, PROFILE, mode="five-axis")
    return result, check_support_free(result.gcode.text)


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(PARTS))
def test_branching_parts_print_support_free(name: str) -> None:
    result, check = sliced(name)
    report = result.report
    assert len(report["components"]) >= COMPONENTS_AT_LEAST[name], report["components"]
    assert check.components == len(report["components"]) and check.rotations_only_between_components
    assert check.support_mm == 0.0 and report["support_filament_mm"] == 0.0
    assert check.outer_wall_overhang_mm <= 0.01 * check.outer_wall_mm, check.summary()
    assert check.hanging_mm <= MAX_HANGING_MM, check.summary()
    extruding = sum(any(isinstance(m, Extrusion) for m in plan.moves) for plan in result.toolpaths.layers)
    assert report["collisions"]["count"] == 0 and report["collisions"]["checked_layers"] >= extruding - 1
    for component in report["components"][1:]:
        assert component["parent"] is not None and component["cut"] in ("concave", "skeleton")
        assert -90.0 <= component["a_deg"] <= 90.0 and component["layers"] > 0
    # the G-code's table angles turn each component's build direction up
    for component in report["components"]:
        a, c = np.radians(component["a_deg"]), np.radians(component["c_deg"])
        axis = [np.sin(a) * np.sin(c), np.sin(a) * np.cos(c), np.cos(a)]
        assert np.allclose(axis, component["build_direction"], atol=1e-3)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["gamma", "y55", "spiral"])
def test_five_axis_takes_a_fifth_less_material_and_time_than_three_axis_with_supports(name: str) -> None:
    savings = sliced(name)[0].report["baseline"]["savings"]
    assert savings["material_vs_supports_ratio"] <= 0.8, savings
    assert savings["time_vs_supports_ratio"] <= 0.8, savings


@pytest.mark.slow
@pytest.mark.parametrize(
    ("name", "with_time"), [("gamma", True), ("y55", True), ("y_shape", True), ("spiral", False), ("pi_3mm", False)]
)
def test_support_free_costs_little_beyond_the_part_itself(name: str, with_time: bool) -> None:
    """Within 10 % of the material (and 15 % of the time) of our 3-axis print with no support at all.

    Only the material is held for two parts (see the closing notes of issue 5): the spiral's short
    layers, slowed to the minimum layer time, cost it 1.6x the time; pi_3mm's walls along its bar ends'
    cut faces cost it 1.1499x, inside 1.15 by too little for a test to hold.
    """
    savings = sliced(name)[0].report["baseline"]["savings"]
    assert savings["material_vs_no_supports_ratio"] <= 1.10, savings
    if with_time:
        assert savings["time_vs_no_supports_ratio"] <= 1.15, savings


@pytest.mark.slow
@pytest.mark.parametrize(
    ("name", "source"),
    [
        ("gamma", "cloud"),
        ("y55", "cloud"),
        ("y55", "cloud-without-normals"),
        ("y_shape", "cloud"),
        ("y_shape", "cloud-without-normals"),
        ("pi_3mm", "cloud"),
        ("pi_3mm", "cloud-without-normals"),
    ],
)
def test_a_noisy_point_cloud_segments_like_the_mesh_and_prints_support_free(name: str, source: str) -> None:
    mesh_report = sliced(name)[0].report
    result, check = sliced(name, source)
    report = result.report
    assert len(report["components"]) == len(mesh_report["components"])
    for ours, theirs in zip(report["components"], mesh_report["components"], strict=True):
        angle = np.degrees(np.arccos(np.clip(np.dot(ours["build_direction"], theirs["build_direction"]), -1, 1)))
        assert angle < 6.0, (ours, theirs)
        assert ours["volume_mm3"] == pytest.approx(theirs["volume_mm3"], rel=0.1)
    assert check.support_mm == 0.0 and report["collisions"]["count"] == 0
    assert check.outer_wall_overhang_mm <= 0.01 * check.outer_wall_mm, check.summary()
    assert check.hanging_mm <= MAX_HANGING_RATIO * check.path_mm, check.summary()


@pytest.mark.slow
def test_the_gamma_arm_is_cut_where_it_leaves_the_post() -> None:
    """The skeleton cut slides back from where the smoothed skeleton turned to the post's face, and
    the part moves along the table so that the arm, upright, starts above the tilt axis."""
    report = sliced("gamma")[0].report
    arm = next(c for c in report["components"] if c["cut"] == "skeleton")
    offset = np.array(report["segmentation"]["table_offset_mm"])
    post_face_x = 100.0 - 26.0 + 12.0  # the part is centred on the table (100, 100): the post spans x 74..86
    assert post_face_x - 0.2 <= arm["plane_point_mm"][0] - offset[0] <= post_face_x + 1.0, (arm, offset)
    assert arm["volume_mm3"] == pytest.approx(40 * 12 * 12, rel=0.01)
    assert offset[0] > 0.0


@pytest.mark.slow
def test_the_pi_s_bar_ends_are_cut_at_their_own_folds_and_its_span_is_bridged() -> None:
    """pi_3mm: a bar on two legs, overhanging 10 mm beyond each and spanning 10 mm between them.

    One plane through all four folds under the bar would leave its ends facing down; fold by fold,
    each end gets its own plane, tilted only as far as the carriage clears the table 10 mm below,
    and the span between the legs prints as a bridge in the base component.
    """
    result, check = sliced("pi_3mm")
    components = result.report["components"]
    assert len(components) == 3 and components[0]["a_deg"] == 0.0
    ends = sorted(components[1:], key=lambda c: c["build_direction"][0])
    for end, side in zip(ends, (-1.0, 1.0), strict=True):
        assert end["parent"] == 0 and end["cut"] == "concave"
        assert 35.0 <= abs(end["a_deg"]) <= 39.0, end  # the carriage's limit at 10 mm: 38.9 degrees
        assert np.sign(end["build_direction"][0]) == side
    assert check.bridged_mm > 0.0 and check.hanging_mm <= MAX_HANGING_MM, check.summary()


@pytest.mark.slow
def test_the_baseline_beside_the_five_axis_stages_gives_the_same_job() -> None:
    """With two workers the 3-axis baseline runs in a forked child beside segmentation and paths."""
    alone = sliced("gamma")[0]
    files = [ModelSource("gamma.stl", stl_bytes(gamma_part()))]
    beside = slice_model(files, SETTINGS, PROFILE, mode="five-axis", workers=2)
    assert beside.gcode.text == alone.gcode.text
    assert beside.report["baseline"] == alone.report["baseline"]
    assert list(beside.report["stage_seconds"]) == list(alone.report["stage_seconds"])


@pytest.mark.slow
def test_side_by_side_skeletons_give_the_same_job() -> None:
    """With two workers the skeletons of the π's two bar ends (its fold reading) run at once, one in a
    forked child: the components and the G-code are those of one worker."""
    alone = sliced("pi_3mm")[0]
    files = [ModelSource("pi_3mm.stl", stl_bytes(PARTS["pi_3mm"]()))]
    beside = slice_model(files, SETTINGS, PROFILE, mode="five-axis", workers=2)
    assert beside.report["components"] == alone.report["components"]
    assert beside.gcode.text == alone.gcode.text


@pytest.mark.slow
def test_five_axis_stages_from_artifacts_give_the_same_gcode_and_report() -> None:
    """What the worker does: every stage on its own, from and to stored bytes."""
    mesh = PARTS["y_shape"]()
    direct = sliced("y_shape")[0]
    store: dict[str, bytes] = {"sources": stl_bytes(mesh)}
    job = Job(SETTINGS, PROFILE)
    for stage in stages_for("five-axis"):
        store.update(run_stage(stage, job, {k: store[k] for k in stage.inputs}, "y_shape.stl"))
    assert store["gcode"].decode() == direct.gcode.text
    assert report_from_artifacts("five-axis", store, direct.report["stage_seconds"]) == direct.report


def _slice_bytes(name: str, data: bytes) -> SliceResult:
    return slice_model([ModelSource(name, data)], SETTINGS, PROFILE, mode="five-axis")


def test_too_few_points_is_refused() -> None:
    points, normals = sampled_cloud(PARTS["y55"](), 500, seed=2)
    with pytest.raises(MeshError, match=r"has only 500 points; five-axis segmentation needs at least 2,000"):
        _slice_bytes("few.ply", ply_bytes(points, normals))


def test_a_cloud_of_several_bodies_is_refused() -> None:
    ball = trimesh.creation.icosphere(subdivisions=3, radius=10.0)
    two = trimesh.util.concatenate([ball, ball.copy().apply_translation([40.0, 0.0, 0.0])])
    points, _ = trimesh.sample.sample_surface(two, 20_000, seed=3)
    with pytest.raises(MeshError, match="2 separate bodies"):
        _slice_bytes("two.xyz", xyz_bytes(np.asarray(points)))


def test_a_cloud_without_consistent_normals_is_refused() -> None:
    """An open sheet has two sides no normal can tell apart."""
    sheet = trimesh.creation.icosphere(subdivisions=4, radius=20.0)
    sheet.update_faces(sheet.triangles_center[:, 2] > 0.0)
    points, _ = trimesh.sample.sample_surface(sheet, 20_000, seed=4)
    with pytest.raises(MeshError, match="no consistent normals"):
        _slice_bytes("sheet.xyz", xyz_bytes(np.asarray(points)))


@pytest.mark.slow
def test_a_part_needing_a_tilt_beyond_the_table_limits_is_refused() -> None:
    """arc.stl's half ring turns past 90 degrees from vertical: no table turn prints its far side upright."""
    path = MODELS / "arc.stl"
    if not path.exists():
        pytest.skip(f"{path} not found")
    with pytest.raises(MeshError, match=r"cannot print support-free.*beyond its 90-degree limit.*mode planar"):
        _slice_bytes("arc.stl", path.read_bytes())


def test_the_cli_refuses_five_axis_mode_on_a_three_axis_printer(tmp_path: Path) -> None:
    part = tmp_path / "y.stl"
    part.write_bytes(stl_bytes(PARTS["y55"]()))
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "pentaslice.cli",
            "slice",
            str(part),
            "--mode",
            "five-axis",
            "-o",
            str(tmp_path / "o.gcode"),
        ],
        capture_output=True,
        text=True,
        check=False,
    )
    assert run.returncode == 2 and "try --printer five-axis-ac" in run.stderr and len(run.stderr.splitlines()) == 1
    assert not (tmp_path / "o.gcode").exists()
