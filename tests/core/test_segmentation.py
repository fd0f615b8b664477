"""Five-axis segmentation steps 2 and 3: voxels, VCCS supervoxels, concave joints and their planes."""

from __future__ import annotations

from pathlib import Path

import manifold3d
import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from pentaslice.fiveaxis.concavity import concave_joints
from pentaslice.fiveaxis.supervoxels import supervoxels
from pentaslice.fiveaxis.voxels import voxel_adjacency, voxelize
from pentaslice_contracts import InputError
from pentaslice_contracts.settings import FiveAxisSettings

MODELS = Path(__file__).resolve().parents[3] / "shared" / "models"
SAMPLES = 60_000
NOISE_MM = 0.05


def solid(shape: manifold3d.Manifold) -> trimesh.Trimesh:
    mesh = shape.to_mesh()
    return trimesh.Trimesh(np.asarray(mesh.vert_properties)[:, :3], np.asarray(mesh.tri_verts))


def cloud(mesh: trimesh.Trimesh, noise_mm: float = 0.0, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Area-weighted surface samples with their faces' normals, optionally with Gaussian noise."""
    points, faces = trimesh.sample.sample_surface(mesh, SAMPLES, seed=seed)
    if noise_mm:
        points = points + np.random.default_rng(seed).normal(0.0, noise_mm, points.shape)
    return points, mesh.face_normals[faces]


def y_slab() -> trimesh.Trimesh:
    path = MODELS / "y_shape.stl"
    if not path.exists():
        pytest.skip(f"{path} is not there")
    return trimesh.load(path)


def gamma() -> trimesh.Trimesh:
    """A 10 x 10 x 40 post under a 40 mm arm 10 mm thick, both in y 0..10: the corner at x 10, z 40."""
    post = manifold3d.Manifold.cube([10, 10, 45])  # reaches into the arm so the union is one solid
    return solid(post + manifold3d.Manifold.cube([40, 10, 10]).translate([0, 0, 40]))


def y_cylinders() -> trimesh.Trimesh:
    """A trunk r 5 x 30 with two branches r 4 x 30 from its top centre, leaning 55 degrees either way in XZ."""

    def branch(angle_deg: float) -> manifold3d.Manifold:
        return manifold3d.Manifold.cylinder(30, 4, 4, 64).rotate([0, angle_deg, 0]).translate([0, 0, 30])

    return solid(manifold3d.Manifold.cylinder(30, 5, 5, 64) + branch(55) + branch(-55))


def tilt_deg(normal: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip(normal[2], -1.0, 1.0))))


def assert_separates(planes, tips, bottom, joint, near_mm) -> None:  # type: ignore[no-untyped-def]
    """Each tip on the positive side of exactly one plane, the bottom behind all, every plane near the joint."""
    sides = np.array([plane.side(np.array(tips)) for plane in planes])
    assert ((sides > 0).sum(axis=0) == 1).all(), sides
    assert (sides > 0).sum(axis=1).tolist() == [1] * len(planes), sides
    for plane in planes:
        assert plane.kind == "concave"
        assert plane.side(np.array([bottom]))[0] < 0
        assert abs(plane.side(np.array([joint]))[0]) < near_mm


# --- voxels ----------------------------------------------------------------------------------


def test_voxelize_bins_every_point_and_averages_normals() -> None:
    rng = np.random.default_rng(1)
    points = rng.uniform(0, 10, (5_000, 3))
    normals = np.tile([0.0, 0.0, 1.0], (5_000, 1))
    normals[:2_500] = [1.0, 0.0, 0.0]
    voxels = voxelize(points, normals, 2.0)
    assert voxels.counts.sum() == len(points)
    assert len(voxels) == len(np.unique(np.floor((points - points.min(0)) / 2.0), axis=0))
    key_of_point = voxels.keys[voxels.point_voxel]
    assert (key_of_point == np.floor((points - voxels.origin) / 2.0)).all()
    for v in (0, len(voxels) // 2, len(voxels) - 1):
        mine = voxels.point_voxel == v
        assert np.allclose(voxels.centroids[v], points[mine].mean(axis=0))
        mean = normals[mine].sum(axis=0)
        assert np.allclose(voxels.normals[v], mean / np.linalg.norm(mean))


def test_voxel_adjacency_is_the_26_neighbourhood() -> None:
    rng = np.random.default_rng(2)
    points = rng.uniform(0, 6, (400, 3))
    voxels = voxelize(points, np.tile([0.0, 0.0, 1.0], (400, 1)), 1.0)
    edges = voxel_adjacency(voxels)
    keys = voxels.keys
    chebyshev = np.abs(keys[:, None, :] - keys[None, :, :]).max(axis=2)
    expected = np.argwhere(np.triu(chebyshev == 1))
    assert sorted(map(tuple, edges.tolist())) == sorted(map(tuple, expected.tolist()))


def test_a_cloud_without_one_normal_per_point_is_refused() -> None:
    with pytest.raises(InputError, match="normals"):
        voxelize(np.zeros((10, 3)), np.zeros((9, 3)), 1.0)


# --- supervoxels -----------------------------------------------------------------------------


def test_supervoxels_cover_the_cloud_in_seed_sized_patches_of_one_face() -> None:
    box = solid(manifold3d.Manifold.cube([40, 30, 20]))
    points, normals = cloud(box)
    cells = supervoxels(points, normals, FiveAxisSettings())
    diagonal = float(np.linalg.norm(np.ptp(points, axis=0)))
    assert cells.voxel_resolution_mm == pytest.approx(diagonal / 100)
    assert cells.seed_resolution_mm == pytest.approx(diagonal / 25)
    assert cells.point_label.min() == 0 and cells.point_label.max() == len(cells) - 1
    assert np.bincount(cells.point_label).sum() == len(points)
    area = 2 * (40 * 30 + 40 * 20 + 30 * 20)
    assert 0.3 < len(cells) * cells.seed_resolution_mm**2 / area < 3.0
    # The normal term keeps supervoxels from wrapping round the box's edges.
    agreement = np.sum(normals * cells.normals[cells.point_label], axis=1)
    assert np.mean(agreement > 0.99) > 0.9
    assert (cells.adjacency[:, 0] < cells.adjacency[:, 1]).all()
    radius = np.linalg.norm(points - cells.centroids[cells.point_label], axis=1)
    assert np.percentile(radius, 99) < 2.0 * cells.seed_resolution_mm


def test_supervoxel_resolutions_follow_the_settings() -> None:
    points, normals = cloud(solid(manifold3d.Manifold.sphere(10, 64)))
    cells = supervoxels(points, normals, FiveAxisSettings(voxel_resolution_mm=0.5, seed_resolution_mm=4.0))
    assert (cells.voxel_resolution_mm, cells.seed_resolution_mm) == (0.5, 4.0)
    # A seed spacing finer than two voxels would make every supervoxel a single voxel.
    cells = supervoxels(points, normals, FiveAxisSettings(voxel_resolution_mm=1.0, seed_resolution_mm=0.5))
    assert cells.seed_resolution_mm == 2.0


# --- concave joints --------------------------------------------------------------------------


@pytest.mark.parametrize("noise_mm", [0.0, NOISE_MM])
def test_y_slab_gets_one_plane_per_arm_through_the_crotch(noise_mm: float) -> None:
    points, normals = cloud(y_slab(), noise_mm)
    joints = concave_joints(points, normals, FiveAxisSettings())
    assert len(joints.planes) == 2
    # Arms end at z 40 round x = +-20; the crotch is the line x 0, z 25; the outer bends x +-5, z 20.
    assert_separates(joints.planes, [(-20, 0, 40), (20, 0, 40)], (0, 0, 0), (0, 0, 25), near_mm=2.0)
    for plane in joints.planes:
        assert abs(plane.side(np.array([(np.sign(plane.normal[0]) * 5.0, 0, 20)]))[0]) < 2.0
        assert tilt_deg(plane.normal) <= 45.0 + 1e-9
    # The crotch is shared: both planes explain edge points near it.
    crotch = np.abs(joints.edge_points[:, 0]) < 1.5
    assert {0, 1} <= set(joints.groups[crotch].tolist())
    assert len(joints.groups) == len(joints.edge_points)
    assert joints.fitted_normals.shape == (2, 3)


@pytest.mark.parametrize("noise_mm", [0.0, NOISE_MM])
def test_gamma_gets_one_plane_at_the_inner_corner(noise_mm: float) -> None:
    points, normals = cloud(gamma(), noise_mm)
    joints = concave_joints(points, normals, FiveAxisSettings())
    assert len(joints.planes) == 1
    assert_separates(joints.planes, [(38, 5, 45)], (5, 5, 0), (10, 5, 40), near_mm=1.5)
    # A single straight fold fixes only the axis: the plane bisects the corner, tilted 45 degrees to +X.
    normal = joints.planes[0].normal
    assert abs(normal[1]) < 0.1 and normal[0] > 0.6 and normal[2] > 0.6


@pytest.mark.parametrize("noise_mm", [0.0, NOISE_MM])
def test_y_of_cylinders_gets_two_planes_clamped_to_the_tilt_limit(noise_mm: float) -> None:
    points, normals = cloud(y_cylinders(), noise_mm)
    settings = FiveAxisSettings()
    joints = concave_joints(points, normals, settings)
    assert len(joints.planes) == 2
    assert joints.clamped == (True, True)
    assert_separates(joints.planes, [(-22, 0, 45), (22, 0, 45)], (0, 0, 0), (0, 0, 33), near_mm=2.0)
    for plane, fitted in zip(joints.planes, joints.fitted_normals, strict=True):
        assert tilt_deg(fitted) > settings.tilt_limit_deg
        assert tilt_deg(plane.normal) == pytest.approx(settings.tilt_limit_deg)
        # Clamping tilts the normal back towards +Z only, keeping its direction round Z.
        assert np.cross(fitted, plane.normal) @ np.array([0.0, 0.0, 1.0]) == pytest.approx(0.0, abs=1e-9)


def test_a_lower_tilt_limit_clamps_the_y_slab_planes_to_it() -> None:
    points, normals = cloud(y_slab())
    joints = concave_joints(points, normals, FiveAxisSettings(tilt_limit_deg=30.0))
    assert len(joints.planes) == 2 and joints.clamped == (True, True)
    assert [round(tilt_deg(plane.normal), 6) for plane in joints.planes] == [30.0, 30.0]


@pytest.mark.parametrize("shape", ["box", "sphere"])
@pytest.mark.parametrize("noise_mm", [0.0, NOISE_MM])
def test_convex_parts_have_no_concave_joints(shape: str, noise_mm: float) -> None:
    mesh = solid(manifold3d.Manifold.cube([20, 30, 10]) if shape == "box" else manifold3d.Manifold.sphere(15, 96))
    points, normals = cloud(mesh, noise_mm)
    joints = concave_joints(points, normals, FiveAxisSettings())
    assert joints.planes == ()
    assert joints.supervoxels > 100


def test_the_same_cloud_gives_the_same_planes() -> None:
    points, normals = cloud(y_slab(), seed=3)
    first = concave_joints(points, normals, FiveAxisSettings())
    second = concave_joints(points, normals, FiveAxisSettings())
    assert [p.normal.tolist() for p in first.planes] == [p.normal.tolist() for p in second.planes]


def pca_normals(points: np.ndarray, outward: np.ndarray, neighbours: int = 16) -> np.ndarray:
    """Normals estimated as a scanner's cloud would have them (PCA), turned to the side of ``outward``."""
    near = points[cKDTree(points).query(points, k=neighbours)[1]]
    centred = near - near.mean(axis=1, keepdims=True)
    normals = np.linalg.eigh(np.einsum("nki,nkj->nij", centred, centred))[1][:, :, 0]
    return normals * np.sign(np.sum(normals * outward, axis=1))[:, None]


@pytest.mark.parametrize("shape", ["y_slab", "y_cylinders"])
def test_estimated_normals_give_the_same_two_joints(shape: str) -> None:
    mesh = y_slab() if shape == "y_slab" else y_cylinders()
    points, face_normals = cloud(mesh, NOISE_MM, seed=1)
    joints = concave_joints(points, pca_normals(points, face_normals), FiveAxisSettings())
    assert len(joints.planes) == 2
    tips, joint = (
        ([(-20, 0, 40), (20, 0, 40)], (0, 0, 25)) if shape == "y_slab" else ([(-22, 0, 45), (22, 0, 45)], (0, 0, 33))
    )
    assert_separates(joints.planes, tips, (0, 0, 0), joint, near_mm=2.0)
