"""Where a skeleton cut settles (slid back to where its branch is straight) and where the part sits on
the table so that every component prints within the machine's travel (five-axis)."""

from __future__ import annotations

import manifold3d as mf
import numpy as np
import pytest

from pentaslice.artifacts_fiveaxis import decode_segmentation, encode_segmentation
from pentaslice.fiveaxis.components import Component, ComponentTree, split_components
from pentaslice.fiveaxis.segmentation import Segmentation
from pentaslice.fiveaxis.slide import BACKOFF_MM, CLEAR_OF_PLANE_MM, slide_back
from pentaslice.fiveaxis.table_fit import table_offset
from pentaslice.fiveaxis.types import CutPlane
from pentaslice.geometry.types import Mesh
from pentaslice.kinematics.table_ac import TableAC
from pentaslice_contracts import load_profile

TABLE = TableAC.from_profile(load_profile("five-axis-ac"))


def _mesh(solid: mf.Manifold) -> Mesh:
    m = solid.to_mesh64()
    return Mesh(np.asarray(m.vert_properties)[:, :3], np.asarray(m.tri_verts, dtype=np.int64))


def _corner() -> mf.Manifold:
    """What a Γ's 45-degree joint cut leaves above its post: the triangle over the post (x in -6..6)
    and the 12 x 12 arm from x = 6 to 40, its underside at z = 28."""
    top = mf.Manifold.cube((12, 12, 12)).translate((-6, -6, 28))
    wedge = top.trim_by_plane((0.7071, 0.0, 0.7071), 0.7071 * 34.0)
    return wedge + mf.Manifold.cube((34, 12, 12)).translate((6, -6, 28))


def test_a_cut_past_a_sharp_corner_slides_back_to_the_corner() -> None:
    late = CutPlane((21.0, 0.0, 34.0), (1.0, 0.0, 0.0), "skeleton")
    slid = slide_back(late, _corner())
    assert 6.0 <= slid.point[0] <= 6.0 + BACKOFF_MM + 0.1
    assert np.allclose(slid.point[1:], [0.0, 34.0]) and np.allclose(slid.normal, late.normal)


def test_a_cut_hardly_slides_where_the_branch_narrows_or_bends() -> None:
    # the cone's radius shrinks 0.1 mm per mm: its outline leaves the tolerance within a millimetre
    cone = mf.Manifold.cylinder(30.0, 6.0, 3.0, circular_segments=64).rotate((0.0, 90.0, 0.0))
    at = CutPlane((15.0, 0.0, 0.0), (1.0, 0.0, 0.0), "skeleton")
    assert 14.0 < slide_back(at, cone).point[0] <= 15.0
    bend = mf.Manifold.revolve(mf.CrossSection.circle(3.0, 64).translate((20.0, 0.0)), 64, 90.0)
    # the ring's tube runs round the z axis at radius 20; at 45 degrees its tangent is (-1, 1, 0) / sqrt 2
    point = np.array([20.0 / np.sqrt(2.0), 20.0 / np.sqrt(2.0), 0.0])
    slid = slide_back(CutPlane(point, (-1.0, 1.0, 0.0), "skeleton"), bend)
    assert float(np.linalg.norm(slid.point - point)) < 3.0


def test_a_cut_stays_clear_of_the_cut_its_component_stands_on() -> None:
    arm = mf.Manifold.cube((30.0, 12.0, 12.0)).translate((0.0, -6.0, 28.0))
    base = CutPlane((4.0, 0.0, 34.0), (1.0, 0.0, 0.0), "concave")
    slid = slide_back(CutPlane((20.0, 0.0, 34.0), (1.0, 0.0, 0.0), "skeleton"), arm, [base])
    assert slid.point[0] == pytest.approx(4.0 + CLEAR_OF_PLANE_MM)


def _gamma_tree(arm_from_x: float) -> ComponentTree:
    """A Γ on the table centre (100, 100): post x 74..86, arm cut off at ``arm_from_x`` along +X."""
    post = mf.Manifold.cube((12, 12, 40)).translate((74, 94, 0))
    arm = mf.Manifold.cube((40, 12, 12)).translate((86, 94, 28))
    plane = CutPlane((arm_from_x, 100.0, 34.0), (1.0, 0.0, 0.0), "skeleton")
    return split_components(_mesh(post + arm), [plane])


def test_a_branch_starting_below_the_tilt_axis_moves_the_part_along_it() -> None:
    tree = _gamma_tree(86.5)
    offset = table_offset(tree, TABLE)
    assert offset[0] == pytest.approx(13.5, abs=0.05) and abs(offset[1]) < 0.05 and offset[2] == 0.0
    for component in tree.components:
        a, c = TABLE.angles_for(component.build_direction)
        machine = TABLE.to_machine(component.mesh.vertices + offset, a, c)
        assert machine[:, 2].min() >= -1e-6


def test_a_part_that_fits_stays_where_it_is_and_one_that_cannot_is_left_to_the_limit_check() -> None:
    assert np.array_equal(table_offset(_gamma_tree(101.0), TABLE), np.zeros(3))
    # a base 110 mm long fills the 60 mm table: it cannot move 40 mm to bring its arm above the tilt axis
    base_solid = mf.Manifold.cube((110, 12, 20)).translate((45, 94, 0))
    arm_solid = mf.Manifold.cube((40, 12, 12)).translate((60, 94, 20))
    base = Component(0, None, None, np.array([0.0, 0.0, 1.0]), _mesh(base_solid), base_solid.volume())
    plane = CutPlane((60.0, 100.0, 26.0), (1.0, 0.0, 0.0), "skeleton")
    arm = Component(1, 0, plane, np.array([1.0, 0.0, 0.0]), _mesh(arm_solid), arm_solid.volume())
    assert np.array_equal(table_offset(ComponentTree((base, arm)), TABLE), np.zeros(3))


def test_a_moved_segmentation_keeps_its_offset_through_the_artifact_codec() -> None:
    tree = _gamma_tree(86.5)
    seg = Segmentation(tree, tuple(c.plane for c in tree.components if c.plane is not None), 0, 0, 0, (0.0, 0.0), ())
    moved = seg.moved(np.array([13.5, -0.25, 0.0]))
    assert moved.table_offset_mm == (13.5, -0.25, 0.0)
    arm = moved.tree.components[1]
    assert arm.plane is not None and np.allclose(arm.plane.point, [100.0, 99.75, 34.0])
    assert np.allclose(arm.mesh.vertices.min(axis=0), [100.0, 93.75, 28.0])
    back = decode_segmentation(encode_segmentation(moved))
    assert back.table_offset_mm == moved.table_offset_mm
    assert np.allclose(back.tree.components[1].mesh.vertices, arm.mesh.vertices)
