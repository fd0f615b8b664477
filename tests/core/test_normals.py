"""Five-axis cloud preparation: surface sampling, outliers, normal estimation and outward orientation."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import trimesh
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from pentaslice.fiveaxis.normals import estimate_normals, orient_normals, prepare_cloud, remove_outliers
from pentaslice.fiveaxis.sampling import sample_surface, with_noise
from pentaslice.geometry.types import Mesh, PointCloud
from pentaslice_contracts.errors import MeshError
from pentaslice_contracts.settings import FiveAxisSettings

FloatArray = NDArray[np.float64]
SETTINGS = FiveAxisSettings()
HALF = np.array([10.0, 15.0, 20.0])
RADIUS, HEIGHT = 8.0, 30.0


def as_mesh(mesh: trimesh.Trimesh) -> Mesh:
    return Mesh(np.asarray(mesh.vertices), np.asarray(mesh.faces))


def box() -> Mesh:
    return as_mesh(trimesh.creation.box(extents=2 * HALF))


def sphere(centre: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> Mesh:
    mesh = trimesh.creation.icosphere(subdivisions=5, radius=10.0)
    mesh.apply_translation(centre)
    return as_mesh(mesh)


def cylinder() -> Mesh:
    return as_mesh(trimesh.creation.cylinder(radius=RADIUS, height=HEIGHT, sections=256))


def box_truth(points: FloatArray) -> tuple[FloatArray, FloatArray]:
    """(outward normals (n, 3), mm to the nearest edge (n,)) of points on the box's surface."""
    rows = np.arange(len(points))
    face_axis = np.argmax(np.abs(points) / HALF, axis=1)
    normals = np.zeros_like(points)
    normals[rows, face_axis] = np.sign(points[rows, face_axis])
    gaps = HALF - np.abs(points)
    gaps[rows, face_axis] = np.inf
    return normals, gaps.min(axis=1)


def sphere_truth(points: FloatArray) -> tuple[FloatArray, FloatArray]:
    return points / np.linalg.norm(points, axis=1)[:, None], np.full(len(points), np.inf)


def cylinder_truth(points: FloatArray) -> tuple[FloatArray, FloatArray]:
    radial = np.linalg.norm(points[:, :2], axis=1)
    on_cap = np.abs(points[:, 2]) > HEIGHT / 2 - 1e-6
    normals = np.column_stack([points[:, :2] / radial[:, None], np.zeros(len(points))])
    normals[on_cap] = [0.0, 0.0, 1.0] * np.sign(points[on_cap, 2:3])
    return normals, np.hypot(RADIUS - radial, HEIGHT / 2 - np.abs(points[:, 2]))


def nearest(cloud: PointCloud, points: FloatArray) -> NDArray[np.int64]:
    """Index in ``cloud`` of each of ``points``, which prepare_cloud took from it unchanged."""
    distance, index = cKDTree(cloud.points).query(points)
    assert (distance == 0.0).all()
    return np.asarray(index, dtype=np.int64)


def true_normals(reference: PointCloud, points: FloatArray) -> FloatArray:
    """The sampled face normal of the reference point each of ``points`` is (prepare_cloud drops some)."""
    assert reference.normals is not None
    normals: FloatArray = reference.normals[nearest(reference, points)]
    return normals


Truth = Callable[[FloatArray], tuple[FloatArray, FloatArray]]
SHAPES = [(box, box_truth), (sphere, sphere_truth), (cylinder, cylinder_truth)]


# --- sampling -----------------------------------------------------------------------------------


def test_samples_are_on_the_surface_deterministic_and_area_weighted() -> None:
    cloud = sample_surface(box(), 60_000, seed=3)
    assert np.array_equal(cloud.points, sample_surface(box(), 60_000, seed=3).points)
    assert not np.array_equal(cloud.points, sample_surface(box(), 60_000, seed=4).points)
    on_face = np.isclose(np.abs(cloud.points), HALF, atol=1e-9)
    assert on_face.any(axis=1).all() and (np.abs(cloud.points) <= HALF + 1e-9).all()
    assert cloud.normals is not None
    axis = np.argmax(np.abs(cloud.normals), axis=1)
    np.testing.assert_allclose(np.abs(cloud.normals).max(axis=1), 1.0)
    # Outward face normals, and each face pair holds its share of the area.
    assert (np.sign(cloud.points[np.arange(len(axis)), axis]) == cloud.normals[np.arange(len(axis)), axis]).all()
    areas = np.array([HALF[1] * HALF[2], HALF[0] * HALF[2], HALF[0] * HALF[1]])
    np.testing.assert_allclose(np.bincount(axis, minlength=3) / len(axis), areas / areas.sum(), atol=0.01)


def test_noise_is_isotropic_gaussian_and_keeps_the_normals() -> None:
    cloud = sample_surface(sphere(), 20_000)
    noisy = with_noise(cloud, 0.05, seed=1)
    moved = noisy.points - cloud.points
    np.testing.assert_allclose(moved.std(axis=0), 0.05, rtol=0.05)
    assert noisy.normals is cloud.normals
    assert np.array_equal(noisy.points, with_noise(cloud, 0.05, seed=1).points)


def test_a_mesh_without_area_is_refused() -> None:
    flat = Mesh(np.zeros((3, 3)), np.array([[0, 1, 2]]))
    with pytest.raises(MeshError, match="no surface area"):
        sample_surface(flat, 10)


# --- normals -------------------------------------------------------------------------------------


def test_estimated_normals_of_a_sphere_are_radial() -> None:
    points = sample_surface(sphere(), 20_000).points
    normals = estimate_normals(points, 16)
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0)
    cosines = np.abs(np.einsum("ij,ij->i", normals, points / np.linalg.norm(points, axis=1)[:, None]))
    angles = np.degrees(np.arccos(np.minimum(cosines, 1.0)))
    assert np.percentile(angles, 99) < 3.0 and angles.max() < 5.0


def test_orient_normals_turns_random_signs_outward() -> None:
    points = sample_surface(sphere(), 20_000).points
    radial = points / np.linalg.norm(points, axis=1)[:, None]
    signs = np.where(np.random.default_rng(0).random(len(points)) < 0.5, -1.0, 1.0)
    oriented = orient_normals(points, radial * signs[:, None], 16)
    np.testing.assert_allclose(oriented, radial)


@pytest.mark.parametrize(("shape", "truth"), SHAPES, ids=["box", "sphere", "cylinder"])
@pytest.mark.parametrize("noise_mm", [0.0, 0.05])
def test_prepared_normals_are_accurate_and_all_outward(
    shape: Callable[[], Mesh], truth: Truth, noise_mm: float
) -> None:
    clean = sample_surface(shape(), 30_000, seed=1)
    noisy = with_noise(clean, noise_mm, seed=2)
    prepared = prepare_cloud(PointCloud(noisy.points), SETTINGS, "shape")
    assert prepared.normals_estimated and prepared.normals_flipped == 0
    assert prepared.cloud.normals is not None
    # Noise moves points off the faces: judge them by where they were sampled.
    expected, edge_mm = truth(clean.points[nearest(noisy, prepared.cloud.points)])
    angles = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", prepared.cloud.normals, expected), -1.0, 1.0)))
    # Noise blurs an edge by a few sigmas: there a point may take the other face's normal.
    away = edge_mm > prepared.spacing_mm + 3 * noise_mm
    assert (angles[away] < 90.0).all()  # every normal away from the edges points out
    if noise_mm:
        assert np.median(angles[away]) < 5.0 and np.percentile(angles[away], 95) < 10.0
    else:
        assert np.percentile(angles[away], 99) < 3.0 and np.median(angles[away]) < 1.0


def test_randomly_flipped_normals_are_repaired() -> None:
    reference = sample_surface(box(), 30_000, seed=1)
    assert reference.normals is not None
    flipped = np.random.default_rng(5).random(len(reference)) < 0.3
    given = np.where(flipped[:, None], -reference.normals, reference.normals)
    prepared = prepare_cloud(PointCloud(reference.points, given), SETTINGS, "scan.ply")
    assert not prepared.normals_estimated and prepared.cloud.normals is not None
    truth = true_normals(reference, prepared.cloud.points)
    away = box_truth(prepared.cloud.points)[1] > prepared.spacing_mm
    assert (np.einsum("ij,ij->i", prepared.cloud.normals, truth)[away] > 0.99).all()
    assert abs(prepared.normals_flipped - np.count_nonzero(flipped)) < 0.01 * len(reference)
    assert "pointed the wrong way and were reversed" in prepared.warnings[0]


def test_consistent_normals_are_kept_and_inward_ones_reversed() -> None:
    reference = sample_surface(cylinder(), 20_000, seed=1)
    assert reference.normals is not None
    kept = prepare_cloud(reference, SETTINGS, "scan.ply")
    assert kept.normals_flipped == 0 and not kept.warnings
    np.testing.assert_allclose(kept.cloud.normals, true_normals(reference, kept.cloud.points), atol=1e-12)
    inward = prepare_cloud(PointCloud(reference.points, -reference.normals), SETTINGS, "scan.ply")
    assert inward.normals_flipped == len(inward.cloud)
    assert "pointed into the solid" in inward.warnings[0]
    np.testing.assert_allclose(inward.cloud.normals, kept.cloud.normals, atol=1e-12)


# --- cleaning and refusals -----------------------------------------------------------------------


def test_far_outliers_are_removed() -> None:
    surface = sample_surface(sphere(), 20_000).points
    rng = np.random.default_rng(0)
    directions = rng.normal(size=(40, 3))
    far = directions / np.linalg.norm(directions, axis=1)[:, None] * rng.uniform(14.0, 40.0, (40, 1))
    clump = rng.normal(0.0, 0.3, (60, 3)) + np.array([30.0, 0.0, 0.0])  # too dense for the statistics, a speck apart
    points = np.vstack([surface, far, clump])
    assert not remove_outliers(points, 16, 2.5)[len(surface) : len(surface) + 40].any()
    prepared = prepare_cloud(PointCloud(points), SETTINGS, "scan.xyz")
    assert (np.linalg.norm(prepared.cloud.points, axis=1) < 10.01).all()
    assert prepared.outliers_removed >= 100


def test_two_separate_bodies_are_refused() -> None:
    first, second = sample_surface(sphere(), 10_000).points, sample_surface(sphere((25.0, 0.0, 0.0)), 8_000).points
    with pytest.raises(MeshError, match=r"two\.ply holds 2 separate bodies \(9,\d{3}, 7,\d{3} points\).*separate jobs"):
        prepare_cloud(PointCloud(np.vstack([first, second])), SETTINGS, "two.ply")


def test_a_scattered_cloud_is_refused() -> None:
    rng = np.random.default_rng(0)
    centres = np.stack(np.meshgrid(*[np.arange(7) * 50.0] * 3), axis=-1).reshape(-1, 3)  # 343 clusters
    points = (centres[:, None, :] + rng.normal(0.0, 0.2, (len(centres), 10, 3))).reshape(-1, 3)
    with pytest.raises(MeshError, match=r"dust\.xyz falls apart into 343 scattered pieces, none with 0\.5%"):
        prepare_cloud(PointCloud(points), SETTINGS, "dust.xyz")


def test_too_few_points_are_refused() -> None:
    points = sample_surface(sphere(), 500).points
    with pytest.raises(
        MeshError, match=r"few\.xyz has only 500 points; .* at least 2,000: sample the surface more densely"
    ):
        prepare_cloud(PointCloud(points), SETTINGS, "few.xyz")


def test_non_finite_points_are_dropped_with_a_warning() -> None:
    points = sample_surface(sphere(), 5_000).points.copy()
    points[:3] = np.nan
    prepared = prepare_cloud(PointCloud(points), SETTINGS, "scan.xyz")
    assert np.isfinite(prepared.cloud.points).all()
    assert "3 non-finite points were dropped" in prepared.warnings[0]


def test_zero_length_normals_are_replaced_by_estimates() -> None:
    reference = sample_surface(sphere(), 5_000)
    assert reference.normals is not None
    normals = reference.normals.copy()
    normals[0] = 0.0
    prepared = prepare_cloud(PointCloud(reference.points, normals), SETTINGS, "scan.ply")
    assert prepared.normals_estimated and "zero length" in prepared.warnings[0]


def open_hemisphere() -> FloatArray:
    points = sample_surface(sphere(), 20_000).points
    return points[points[:, 2] > 0.0]


def flat_sheet() -> FloatArray:
    rng = np.random.default_rng(0)
    return np.column_stack([rng.uniform(0.0, 20.0, (20_000, 2)), rng.normal(0.0, 0.01, 20_000)])


def noise_blob() -> FloatArray:
    return np.random.default_rng(0).uniform(0.0, 20.0, (20_000, 3))


@pytest.mark.parametrize(
    ("make", "reason"),
    [
        (open_hemisphere, "open sheet rather than the closed surface"),
        (flat_sheet, "outside cannot be told from its inside"),
        (noise_blob, "do not describe a smooth surface"),
    ],
)
def test_clouds_without_a_consistent_outside_are_refused(make: Callable[[], FloatArray], reason: str) -> None:
    with pytest.raises(MeshError, match=f"scan.xyz has no consistent normals: .*{reason}"):
        prepare_cloud(PointCloud(make()), SETTINGS, "scan.xyz")


def test_bunny_vertex_cloud_gets_outward_normals(models_dir: Path) -> None:
    bunny = trimesh.load(models_dir / "stanford_bunny.stl")
    prepared = prepare_cloud(PointCloud(np.asarray(bunny.vertices)), SETTINGS, "bunny.xyz")
    assert prepared.normals_estimated
    _, nearest = cKDTree(bunny.vertices).query(prepared.cloud.points)
    agree = np.einsum("ij,ij->i", prepared.cloud.normals, bunny.vertex_normals[nearest]) > 0.0
    assert agree.mean() > 0.95
