"""Cutting a part into components, their frames, slicing and paths per component (five-axis)."""

from __future__ import annotations

import manifold3d as mf
import numpy as np
import pytest

from pentaslice.fiveaxis.components import split_components
from pentaslice.fiveaxis.frames import frame_rotation, table_angles
from pentaslice.fiveaxis.overhang import residual_overhang_mm2
from pentaslice.fiveaxis.types import CutPlane
from pentaslice.geometry.types import Mesh
from pentaslice.stages.paths.components import plan_component_paths
from pentaslice.stages.slicing.components import slice_components
from pentaslice.toolpaths import Extrusion, Role
from pentaslice_contracts import MeshError, Settings

SETTINGS = Settings()


def _mesh(solid: mf.Manifold) -> Mesh:
    m = solid.to_mesh64()
    return Mesh(np.asarray(m.vert_properties)[:, :3], np.asarray(m.tri_verts, dtype=np.int64))


def gamma() -> Mesh:
    """A 12 x 12 post 40 mm tall with a 12 x 12 arm reaching 34 mm out along +X from its top."""
    post = mf.Manifold.cube((12, 12, 40)).translate((-6, -6, 0))
    arm = mf.Manifold.cube((46, 12, 12)).translate((-6, -6, 28))
    return _mesh(post + arm)


def y_slab() -> Mesh:
    """A trunk with two arms leaning 45 degrees, like a Y, with the arms ending apart."""
    trunk = mf.Manifold.cube((10, 10, 20)).translate((-5, -5, 0))
    arm = mf.Manifold.cube((8, 10, 30)).translate((-4, -5, 0))
    left = arm.rotate((0, -45, 0)).translate((0, 0, 16))
    right = arm.rotate((0, 45, 0)).translate((0, 0, 16))
    return _mesh(trunk + left + right)


@pytest.mark.parametrize("direction", [(0, 0, 1), (1, 0, 0), (0, 1, 1), (-1, -1, 0.2), (0.3, -0.5, -0.6)])
def test_a_frame_turns_the_build_direction_up(direction: tuple[float, float, float]) -> None:
    n = np.array(direction, dtype=float)
    n /= np.linalg.norm(n)
    rotation = frame_rotation(n)
    assert np.allclose(rotation @ n, [0, 0, 1], atol=1e-12)
    assert np.allclose(rotation @ rotation.T, np.eye(3), atol=1e-12)
    a, _ = table_angles(n)
    assert np.isclose(np.cos(a), n[2])


def test_the_arm_of_a_gamma_is_cut_off_at_its_joint_and_printed_sideways() -> None:
    tree = split_components(gamma(), [CutPlane((6, 0, 34), (1, 0, 0), "concave")])
    base, arm = tree.components
    assert base.parent is None and arm.parent == 0
    assert np.allclose(base.build_direction, [0, 0, 1]) and np.allclose(arm.build_direction, [1, 0, 0])
    assert base.volume_mm3 == pytest.approx(12 * 12 * 40) and arm.volume_mm3 == pytest.approx(34 * 12 * 12)
    assert arm.mesh.bounds[0, 0] == pytest.approx(6.0)
    # seen from its own direction nothing of either piece overhangs; printed upright the arm would
    assert residual_overhang_mm2(tree, 45.0) == pytest.approx([0.0, 0.0], abs=1e-6)
    whole = split_components(gamma(), [])
    assert residual_overhang_mm2(whole, 45.0)[0] == pytest.approx(34 * 12)


def test_a_plane_that_would_cut_off_what_stands_on_the_bed_is_not_used() -> None:
    tree = split_components(gamma(), [CutPlane((0, 0, 10), (0, 0, -1), "concave")])
    assert len(tree.components) == 1 and "cuts off no branch" in tree.warnings[0]
    assert "(the piece beyond it stands on the bed)" in tree.warnings[0]


def test_a_plane_that_would_cut_off_a_sliver_says_so() -> None:
    tree = split_components(gamma(), [CutPlane((39.5, 0, 34), (1, 0, 0), "concave")])
    assert len(tree.components) == 1
    assert "(the piece beyond it is 0.7 % of the part)" in tree.warnings[0], tree.warnings


def test_a_plane_only_cuts_its_own_branch() -> None:
    # the plane of the left arm, extended, also crosses the right arm: that piece stays with the trunk
    d = np.array([-1.0, 0.0, 1.0]) / np.sqrt(2)
    tree = split_components(y_slab(), [CutPlane(np.array([0.0, 0.0, 20.0]) + 2 * d, d, "concave")])
    assert len(tree.components) == 2
    left = tree.components[1]
    assert left.mesh.bounds[1, 0] < 1.0 and left.mesh.bounds[0, 0] < -15.0


def test_children_move_to_the_piece_a_later_cut_gives_them() -> None:
    planes = [
        CutPlane((6, 0, 34), (1, 0, 0), "concave"),
        CutPlane((20, 0, 34), (1, 0, 0), "skeleton"),
        CutPlane((0, 0, 10), (0, 0, 1), "skeleton"),
    ]
    tree = split_components(gamma(), planes)
    parents = [c.parent for c in tree.components]
    assert parents == [None, 0, 1, 2]  # bed piece, post top, arm root, arm tip: each after its parent
    assert sum(c.volume_mm3 for c in tree.components) == pytest.approx(12 * 12 * 40 + 34 * 12 * 12)


def test_an_open_mesh_cannot_be_cut() -> None:
    m = gamma()
    with pytest.raises(MeshError, match="watertight"):
        split_components(Mesh(m.vertices, m.faces[:-2]), [])


def _extruded(layers: tuple, component: int, role: Role | None = None) -> float:
    return sum(
        move.length_mm
        for plan in layers
        if plan.component == component
        for move in plan.moves
        if isinstance(move, Extrusion) and (role is None or move.role is role)
    )


def test_components_are_sliced_in_their_own_frame_and_planned_back_in_part_coordinates() -> None:
    mesh = gamma()
    tree = split_components(mesh, [CutPlane((6, 0, 34), (1, 0, 0), "concave")])
    s = SETTINGS
    pieces = slice_components(tree, mesh, s.slice, s.path.top_layers, s.path.bottom_layers)
    assert [len(p.stack.layers) for p in pieces] == [200, 170]
    assert pieces[1].stack.layers[0].index == 200 and pieces[1].base_mm == pytest.approx(6.0)
    paths = plan_component_paths(pieces, s.path)
    arm = [plan for plan in paths.layers if plan.component == 1]
    assert all(np.allclose(plan.tool_axis, [1, 0, 0]) for plan in arm)
    points = np.concatenate([m.points for plan in arm for m in plan.moves if isinstance(m, Extrusion)])
    assert points[:, 0].min() > 6.0 and points[:, 0].max() <= 40.0 + 1e-6
    assert points[:, 2].min() > 28.0 and points[:, 2].max() < 40.0
    # each arm layer is a plane x = const: its points share x
    for plan in arm[::20]:
        xs = np.concatenate([m.points[:, 0] for m in plan.moves if isinstance(m, Extrusion)])
        assert np.ptp(xs) < 1e-6 and xs[0] == pytest.approx(plan.z_mm)


def test_faces_a_later_component_covers_get_no_skin() -> None:
    """The arm stands on the post's side: the arm's first layers are not bottom skin, its tip is top skin."""
    mesh = gamma()
    tree = split_components(mesh, [CutPlane((6, 0, 34), (1, 0, 0), "concave")])
    s = SETTINGS
    paths = plan_component_paths(slice_components(tree, mesh, s.slice, 4, 4), s.path)
    arm_layers = [plan for plan in paths.layers if plan.component == 1]
    first = _extruded(tuple(arm_layers[:4]), 1, Role.SKIN)
    last = _extruded(tuple(arm_layers[-4:]), 1, Role.SKIN)
    assert first == 0.0 and last > 4 * 0.8 * (10 * 10 / 0.45)
