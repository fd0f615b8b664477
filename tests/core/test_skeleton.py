"""The L1-medial skeleton and the planes where it turns: a tilted cylinder, arc.stl, a spiral rod, a Y."""

from __future__ import annotations

from itertools import pairwise
from pathlib import Path

import manifold3d
import numpy as np
import pytest
import trimesh

from pentaslice.fiveaxis.skeleton import (
    START_GAP_SHARE,
    Skeleton,
    l1_medial_skeleton,
    skeleton_direction_changes,
    skeleton_walk,
    turn_planes,
)
from pentaslice.geometry.types import FloatArray, IntArray
from pentaslice_contracts.errors import MeshError

MODELS = Path("/work/shared/models")
AXIS = np.array([1.0, 0.5, 2.0]) / np.linalg.norm([1.0, 0.5, 2.0])
CYLINDER_CENTRE = np.array([10.0, -5.0, 40.0])
HELIX_RADIUS, HELIX_PITCH, HELIX_TURNS, ROD_RADIUS = 15.0, 25.0, 1.5, 3.0


def surface_points(mesh: trimesh.Trimesh, count: int, noise_mm: float = 0.0, seed: int = 0) -> FloatArray:
    points, _faces = trimesh.sample.sample_surface(mesh, count, seed=seed)
    points = np.asarray(points, dtype=np.float64)
    return points + np.random.default_rng(seed).normal(0.0, noise_mm, points.shape) if noise_mm else points


def unit(vector: FloatArray) -> FloatArray:
    out: FloatArray = vector / np.linalg.norm(vector, axis=-1, keepdims=True)
    return out


def angle_deg(a: FloatArray, b: FloatArray | list[float]) -> float:
    return float(np.degrees(np.arccos(np.clip(float(unit(a) @ unit(np.asarray(b, dtype=np.float64))), -1.0, 1.0))))


def degrees(skeleton: Skeleton) -> IntArray:
    return np.bincount(skeleton.edges.ravel(), minlength=len(skeleton.nodes))


def branch_length(branch: FloatArray) -> float:
    return float(np.linalg.norm(np.diff(branch, axis=0), axis=1).sum())


def helix(t: FloatArray) -> FloatArray:
    return np.column_stack([HELIX_RADIUS * np.cos(t), HELIX_RADIUS * np.sin(t), HELIX_PITCH * t / (2.0 * np.pi)])


def spiral_rod(segments: int = 300, ring: int = 24) -> trimesh.Trimesh:
    """A tube of ROD_RADIUS around the helix: rings of vertices joined by quads, fan caps at the ends."""
    t = np.linspace(0.0, 2.0 * np.pi * HELIX_TURNS, segments)
    centre = helix(t)
    tangent = unit(np.gradient(centre, axis=0))
    outward = np.column_stack([np.cos(t), np.sin(t), np.zeros_like(t)])
    outward = unit(outward - np.einsum("ij,ij->i", outward, tangent)[:, None] * tangent)
    binormal = np.cross(tangent, outward)
    phase = np.linspace(0.0, 2.0 * np.pi, ring, endpoint=False)
    rings = centre[:, None] + ROD_RADIUS * (
        np.cos(phase)[None, :, None] * outward[:, None] + np.sin(phase)[None, :, None] * binormal[:, None]
    )
    i, j = np.arange(segments - 1)[:, None], np.arange(ring)[None, :]
    a0, a1 = i * ring + j, i * ring + (j + 1) % ring
    sides = np.concatenate(
        [np.stack([a0, a1, a1 + ring], -1).reshape(-1, 3), np.stack([a0, a1 + ring, a0 + ring], -1).reshape(-1, 3)]
    )
    first, last = segments * ring, segments * ring + 1
    around = np.arange(ring)
    caps = np.vstack(
        [
            np.column_stack([np.full(ring, first), (around + 1) % ring, around]),
            np.column_stack(
                [np.full(ring, last), (segments - 1) * ring + around, (segments - 1) * ring + (around + 1) % ring]
            ),
        ]
    )
    mesh = trimesh.Trimesh(np.vstack([rings.reshape(-1, 3), centre[[0, -1]]]), np.vstack([sides, caps]))
    trimesh.repair.fix_normals(mesh)
    return mesh


def y_of_cylinders(branch_deg: float = 55.0) -> trimesh.Trimesh:
    """A trunk of radius 5 and length 40 on z = 0 with two arms of radius 4 and length 35 leaving its top
    at +-branch_deg from +Z in the XZ plane."""
    trunk = manifold3d.Manifold.cylinder(40.0, 5.0, 5.0, 48)
    arm = manifold3d.Manifold.cylinder(35.0, 4.0, 4.0, 48)
    shape = trunk
    for sign in (1.0, -1.0):
        shape = shape + arm.rotate([0.0, sign * branch_deg, 0.0]).translate([0.0, 0.0, 38.0])
    mesh = shape.to_mesh()
    return trimesh.Trimesh(np.asarray(mesh.vert_properties)[:, :3], np.asarray(mesh.tri_verts))


@pytest.fixture(scope="module")
def cylinder_skeleton() -> Skeleton:
    mesh = trimesh.creation.cylinder(radius=5.0, height=60.0, sections=64)
    pose = trimesh.geometry.align_vectors([0.0, 0.0, 1.0], AXIS)
    pose[:3, 3] = CYLINDER_CENTRE
    mesh.apply_transform(pose)
    return l1_medial_skeleton(surface_points(mesh, 40_000))


@pytest.fixture(scope="module")
def arc() -> tuple[trimesh.Trimesh, Skeleton]:
    mesh = trimesh.load_mesh(MODELS / "arc.stl")
    assert isinstance(mesh, trimesh.Trimesh)
    return mesh, l1_medial_skeleton(surface_points(mesh, 50_000))


@pytest.fixture(scope="module")
def spiral_skeleton() -> Skeleton:
    return l1_medial_skeleton(surface_points(spiral_rod(), 50_000, noise_mm=0.05))


@pytest.fixture(scope="module")
def y_skeleton() -> Skeleton:
    return l1_medial_skeleton(surface_points(y_of_cylinders(), 50_000))


def test_cylinder_is_one_straight_branch_on_its_axis(cylinder_skeleton: Skeleton) -> None:
    skeleton = cylinder_skeleton
    assert len(skeleton.branches) == 1
    assert len(skeleton.edges) == len(skeleton.nodes) - 1
    offset = skeleton.nodes - CYLINDER_CENTRE
    along = offset @ AXIS
    assert np.linalg.norm(offset - along[:, None] * AXIS, axis=1).max() < 1.0
    # The L1 skeleton stops about a radius short of flat end caps; it still spans most of the 60 mm.
    assert np.ptp(along) > 40.0
    assert np.median(skeleton.radius_mm) == pytest.approx(5.0, abs=0.3)
    assert skeleton.branch_ratio > 0.8
    base = CYLINDER_CENTRE - 30.0 * AXIS
    assert turn_planes(skeleton, base, AXIS) == ()
    # Built sideways the whole rod is one turn away from the build direction: a single plane near
    # the base, whose normal is the axis and points away from it.
    sideways = turn_planes(skeleton, base, unit(np.cross(AXIS, [0.0, 0.0, 1.0])))
    assert len(sideways) == 1
    assert angle_deg(sideways[0].normal, AXIS) < 5.0


def arc_centre(mesh: trimesh.Trimesh) -> FloatArray:
    """The arch's centre: midway between its feet, 50 mm (its outer radius) below its top."""
    low, high = mesh.bounds
    return np.array([(low[0] + high[0]) / 2.0, (low[1] + high[1]) / 2.0, high[2] - 50.0])


def test_arc_skeleton_follows_the_mid_radius(arc: tuple[trimesh.Trimesh, Skeleton]) -> None:
    mesh, skeleton = arc
    centre = arc_centre(mesh)
    assert len(skeleton.branches) == 1
    offset = skeleton.nodes - centre
    radius = np.hypot(offset[:, 0], offset[:, 2])
    assert np.abs(radius - 47.5).max() < 1.5
    assert np.abs(offset[:, 1]).max() < 1.5
    # From foot to foot: both ends low, the middle at the top of the arch.
    ends = skeleton.branches[0][[0, -1]]
    assert sorted(np.sign(ends[:, 0] - centre[0]).tolist()) == [-1.0, 1.0]
    assert (ends[:, 2] < centre[2]).all()
    assert skeleton.nodes[:, 2].max() == pytest.approx(centre[2] + 47.5, abs=1.5)


def test_arc_turn_planes_every_45_degrees(arc: tuple[trimesh.Trimesh, Skeleton]) -> None:
    mesh, skeleton = arc
    centre = arc_centre(mesh)
    left_foot = np.array([mesh.bounds[0][0] + 2.5, centre[1], 0.0])
    planes = turn_planes(skeleton, left_foot, np.array([0.0, 0.0, 1.0]))
    # Up the left foot (+Z), over the arch, down to the right foot (-Z): turns at about 45, 90 and
    # 135 degrees of arc; the right foot is only 45 degrees from the last one, so no fourth.
    assert len(planes) == 3
    arc_deg = []
    for plane in planes:
        offset = plane.point - centre
        phi = np.arctan2(offset[2], -offset[0])
        tangent = np.array([np.sin(phi), 0.0, np.cos(phi)])
        assert angle_deg(plane.normal, tangent) < 10.0
        assert plane.kind == "skeleton"
        arc_deg.append(np.degrees(phi))
    assert np.allclose(arc_deg, [45.0, 90.0, 135.0], atol=10.0)


def test_arc_planes_keep_the_minimum_length(arc: tuple[trimesh.Trimesh, Skeleton]) -> None:
    mesh, skeleton = arc
    left_foot = np.array([mesh.bounds[0][0] + 2.5, 0.0, 0.0])
    up = np.array([0.0, 0.0, 1.0])
    planes = turn_planes(skeleton, left_foot, up, min_length_mm=60.0)
    assert 1 <= len(planes) < len(turn_planes(skeleton, left_foot, up))
    walk = skeleton_walk(skeleton, left_foot)
    at = [int(np.argmin(np.linalg.norm(skeleton.nodes - plane.point, axis=1))) for plane in planes]
    # the first plane may come nearer the start (it slides back to the corner later), the others may not
    steps = np.diff(np.concatenate([[0.0], walk.along_mm[at]]))
    assert steps[0] >= (1.0 - START_GAP_SHARE) * 60.0 and (steps[1:] >= 60.0).all()
    assert (walk.onwards_mm[at] >= 60.0).all()
    # After each plane the build direction is the plane's normal, so the turn in force stays small.
    changes = skeleton_direction_changes(skeleton, left_foot, up)
    assert changes.shape == (len(skeleton.nodes),)
    assert np.isnan(changes[walk.root])
    assert np.nanmax(changes) < 60.0


def helix_tangent_at(point: FloatArray) -> tuple[FloatArray, float]:
    """The unit tangent of the helix at its point nearest ``point`` and the distance to it."""
    t = np.linspace(0.0, 2.0 * np.pi * HELIX_TURNS, 20_000)
    curve = helix(t)
    nearest = int(np.argmin(np.linalg.norm(curve - point, axis=1)))
    tangent = unit(
        np.array([-HELIX_RADIUS * np.sin(t[nearest]), HELIX_RADIUS * np.cos(t[nearest]), HELIX_PITCH / (2 * np.pi)])
    )
    return tangent, float(np.linalg.norm(curve[nearest] - point))


def test_spiral_rod_gets_planes_tangent_to_the_helix(spiral_skeleton: Skeleton) -> None:
    skeleton = spiral_skeleton
    assert len(skeleton.branches) == 1
    assert max(helix_tangent_at(node)[1] for node in skeleton.nodes[::5]) < 1.5
    planes = turn_planes(skeleton, helix(np.zeros(1))[0], np.array([0.0, 0.0, 1.0]))
    # The helix turns its tangent 45 degrees every ~47 degrees of its 540 (about 12.6 mm of 146 mm).
    assert 8 <= len(planes) <= 12
    for plane in planes:
        tangent, distance = helix_tangent_at(plane.point)
        assert distance < 1.5
        assert angle_deg(plane.normal, tangent) < 10.0
    steps = [angle_deg(a.normal, b.normal) for a, b in pairwise(planes)]
    assert min(steps) > 40.0
    assert max(steps) < 70.0


def test_y_has_three_branches_at_one_junction(y_skeleton: Skeleton) -> None:
    skeleton = y_skeleton
    assert len(skeleton.branches) == 3
    degree = degrees(skeleton)
    assert (degree == 3).sum() == 1
    assert (degree > 3).sum() == 0
    assert (degree == 1).sum() == 3
    junction = skeleton.nodes[int(np.flatnonzero(degree == 3)[0])]
    assert np.linalg.norm(junction - [0.0, 0.0, 38.0]) < 5.0
    directions = sorted(
        (
            unit(far - near)
            for near, far in (sorted(b[[0, -1]], key=lambda p: np.linalg.norm(p - junction)) for b in skeleton.branches)
        ),
        key=lambda d: float(d[0]),
    )
    assert angle_deg(directions[0], [-np.sin(np.radians(55.0)), 0.0, np.cos(np.radians(55.0))]) < 10.0
    assert angle_deg(directions[1], [0.0, 0.0, -1.0]) < 10.0
    assert angle_deg(directions[2], [np.sin(np.radians(55.0)), 0.0, np.cos(np.radians(55.0))]) < 10.0
    assert all(branch_length(branch) > 20.0 for branch in skeleton.branches)
    # Up the trunk nothing turns; each arm turns 55 degrees from +Z and gets its own plane.
    planes = turn_planes(skeleton, np.array([0.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0]))
    assert len(planes) == 2
    assert sorted(np.sign([plane.normal[0] for plane in planes]).tolist()) == [-1.0, 1.0]


def test_a_ball_is_no_curve_and_gets_no_planes() -> None:
    ball = trimesh.creation.icosphere(subdivisions=4, radius=20.0)
    skeleton = l1_medial_skeleton(surface_points(ball, 20_000))
    assert skeleton.branch_ratio < 0.2
    assert turn_planes(skeleton, np.array([0.0, 0.0, -20.0]), np.array([1.0, 0.0, 0.0])) == ()


def test_same_seed_same_skeleton_and_too_few_points_is_an_error() -> None:
    points = surface_points(trimesh.creation.cylinder(radius=3.0, height=30.0), 5_000)
    first, second = l1_medial_skeleton(points, seed=3), l1_medial_skeleton(points, seed=3)
    assert np.array_equal(first.nodes, second.nodes)
    assert not first.nodes.flags.writeable
    with pytest.raises(MeshError, match="too few"):
        l1_medial_skeleton(points[:10])
