"""The numpy / manifold3d / shapely stand-ins for scipy on the slicing path give scipy's answers,
and a cold planar slice never imports scipy (its import alone costs some 0.4 s of start-up).

scipy is imported here only as the reference the stand-ins are compared with.
"""

from __future__ import annotations

import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components as scipy_components
from scipy.spatial import ConvexHull
from scipy.spatial.transform import Rotation

from pentaslice.geometry.components import connected_components
from pentaslice.geometry.grids import dilate_8, label_8, max_8, within_distance
from pentaslice.geometry.hulls import convex_hull_2d, convex_hull_3d
from pentaslice.geometry.rotations import euler_xyz_deg, euler_xyz_matrix

EIGHT = np.ones((3, 3), dtype=bool)


# --- connected components ------------------------------------------------------------------------


def reference_components(nodes: int, first: np.ndarray, second: np.ndarray) -> tuple[int, np.ndarray]:
    graph = coo_matrix((np.ones(len(first), np.int8), (first, second)), shape=(nodes, nodes))
    count, labels = scipy_components(graph, directed=False)
    return int(count), labels


@st.composite
def graphs(draw: st.DrawFn) -> tuple[int, np.ndarray, np.ndarray]:
    nodes = draw(st.integers(0, 60))
    if nodes == 0:
        return 0, np.zeros(0, np.int64), np.zeros(0, np.int64)
    edges = draw(st.lists(st.tuples(st.integers(0, nodes - 1), st.integers(0, nodes - 1)), max_size=3 * nodes))
    pairs = np.array(edges, dtype=np.int64).reshape(-1, 2)
    return nodes, pairs[:, 0], pairs[:, 1]


@settings(max_examples=300, deadline=None)
@given(graphs())
def test_components_label_like_scipy(graph: tuple[int, np.ndarray, np.ndarray]) -> None:
    nodes, first, second = graph
    count, labels = connected_components(nodes, first, second)
    expected_count, expected = reference_components(nodes, first, second)
    assert count == expected_count
    np.testing.assert_array_equal(labels, expected)


@pytest.mark.parametrize("seed", range(4))
def test_components_of_large_shuffled_meshes_and_chains(seed: int) -> None:
    """Long paths (the worst case for pointer jumping) and grid graphs with shuffled node numbers."""
    rng = np.random.default_rng(seed)
    nodes = 20_000
    order = rng.permutation(nodes)
    chain = (order[:-1], order[1:])
    side = 100
    cells = np.arange(side * side).reshape(side, side)
    grid = (
        np.concatenate([cells[:, :-1].ravel(), cells[:-1, :].ravel()]),
        np.concatenate([cells[:, 1:].ravel(), cells[1:, :].ravel()]),
    )
    keep = rng.random(len(grid[0])) < 0.55  # broken into many pieces
    shuffle = rng.permutation(side * side)
    for first, second, count in ((*chain, nodes), (shuffle[grid[0][keep]], shuffle[grid[1][keep]], side * side)):
        got = connected_components(count, first, second)
        expected = reference_components(count, first, second)
        assert got[0] == expected[0]
        np.testing.assert_array_equal(got[1], expected[1])


def test_components_refuse_edges_outside_the_nodes() -> None:
    with pytest.raises(ValueError, match="nodes in"):
        connected_components(3, [0, 3], [1, 2])
    with pytest.raises(ValueError, match="differ in length"):
        connected_components(3, [0, 1], [1])


# --- rotations -----------------------------------------------------------------------------------


def scipy_angles(matrix: np.ndarray) -> np.ndarray:
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", "Gimbal lock detected", UserWarning)
        return np.asarray(Rotation.from_matrix(matrix).as_euler("xyz", degrees=True))


def same_angles(a: np.ndarray, b: np.ndarray, tol: float) -> bool:
    """Equal modulo 360 degrees (+180 and -180 are one angle)."""
    return bool(np.all(np.abs((np.asarray(a) - np.asarray(b) + 180.0) % 360.0 - 180.0) <= tol))


def test_euler_matrices_are_scipys() -> None:
    angles = np.random.default_rng(7).uniform(-360.0, 360.0, size=(2000, 3))
    for turn in angles:
        expected = Rotation.from_euler("xyz", turn, degrees=True).as_matrix()
        np.testing.assert_allclose(euler_xyz_matrix(turn), expected, rtol=0.0, atol=1e-12)


def test_euler_angles_of_random_rotations_are_scipys() -> None:
    for matrix in Rotation.random(5000, random_state=11).as_matrix():
        angles = np.array(euler_xyz_deg(matrix))
        assert same_angles(angles, scipy_angles(matrix), 1e-9)
        assert -90.0 <= angles[1] <= 90.0
        np.testing.assert_allclose(euler_xyz_matrix(angles), matrix, rtol=0.0, atol=1e-9)


@pytest.mark.parametrize("y", [90.0, -90.0, 90.0 - 1e-7, -90.0 + 1e-6])
@pytest.mark.parametrize("x", [0.0, 30.0, -170.0, 180.0])
@pytest.mark.parametrize("z", [0.0, 40.0, -120.0, 180.0])
def test_euler_angles_in_gimbal_lock_put_the_turn_in_x_like_scipy(x: float, y: float, z: float) -> None:
    """Within 1e-7 rad of +-90 degrees Z is set to 0, as scipy does; the matrix rebuilt from the
    angles is then off by up to that much (exact at +-90 itself), scipy's as well."""
    matrix = Rotation.from_euler("xyz", [x, y, z], degrees=True).as_matrix()
    angles = np.array(euler_xyz_deg(matrix))
    assert angles[2] == 0.0
    assert same_angles(angles, scipy_angles(matrix), 1e-9)
    off_lock_rad = np.radians(abs(abs(y) - 90.0))
    np.testing.assert_allclose(euler_xyz_matrix(angles), matrix, rtol=0.0, atol=1e-9 + 2.0 * off_lock_rad)


@pytest.mark.parametrize(
    "turn", [(0, 0, 0), (180, 0, 0), (0, 180, 0), (0, 0, 180), (90, 0, 0), (0, 90, 0), (-90, 45, 10), (180, 180, 0)]
)
def test_euler_angles_of_quarter_and_half_turns(turn: tuple[float, float, float]) -> None:
    matrix = euler_xyz_matrix(turn)
    angles = np.array(euler_xyz_deg(matrix))
    assert same_angles(angles, scipy_angles(matrix), 1e-9)
    np.testing.assert_allclose(euler_xyz_matrix(angles), matrix, rtol=0.0, atol=1e-9)


# --- convex hulls --------------------------------------------------------------------------------


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(3, 80), st.floats(0.01, 500.0))
def test_hull_2d_area_and_edge_distances_are_qhulls(seed: int, count: int, scale: float) -> None:
    rng = np.random.default_rng(seed)
    points = rng.normal(size=(count, 2)) * scale
    expected = ConvexHull(points)
    hull = convex_hull_2d(points)
    assert hull is not None
    assert hull.area_mm2 == pytest.approx(expected.volume, rel=1e-12)
    for probe in rng.normal(size=(5, 2)) * 2.0 * scale:
        want = float(np.max(expected.equations[:, :2] @ probe + expected.equations[:, 2]))
        assert float(np.max(hull.signed_distances(probe))) == pytest.approx(want, rel=1e-9, abs=1e-9 * scale)


@pytest.mark.parametrize(
    "points",
    [[[0, 0], [1, 1], [2, 2], [3, 3]], [[1, 1], [1, 1], [1, 1]], [[0, 0], [5, 0]], np.zeros((0, 2))],
)
def test_hull_2d_of_a_line_or_a_point_is_none(points: list[list[float]]) -> None:
    assert convex_hull_2d(np.asarray(points, dtype=np.float64)) is None


def test_hull_3d_holds_every_point_and_faces_out() -> None:
    rng = np.random.default_rng(3)
    points = rng.normal(size=(500, 3)) * [10.0, 20.0, 5.0]
    hull = convex_hull_3d(points)
    assert hull is not None
    expected = ConvexHull(points)
    assert {tuple(p) for p in hull.corners} == {tuple(p) for p in points[expected.vertices]}
    a, b, c = (hull.corners[hull.triangles[:, k]] for k in range(3))
    normals = np.cross(b - a, c - a)
    assert np.linalg.norm(normals, axis=1).sum() / 2.0 == pytest.approx(expected.area, rel=1e-9)
    unit = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    offsets = np.einsum("ij,ij->i", unit, a)
    assert np.all(unit @ hull.corners.mean(axis=0) < offsets)  # the inside is behind every face
    assert np.max(points @ unit.T - offsets) <= 1e-9


@pytest.mark.parametrize(
    "points",
    [
        [[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0], [0.5, 0.2, 0]],
        [[0, 0, 0], [1, 1, 1], [2, 2, 2], [3, 3, 3]],
        [[0, 0, 0], [1, 0, 0], [0, 1, 0]],
    ],
)
def test_hull_3d_of_flat_points_is_none(points: list[list[float]]) -> None:
    assert convex_hull_3d(np.asarray(points, dtype=np.float64)) is None


# --- 8-connected grids ---------------------------------------------------------------------------


@st.composite
def bool_grids(draw: st.DrawFn) -> np.ndarray:
    rows, columns = draw(st.integers(1, 24)), draw(st.integers(1, 24))
    fill = draw(st.floats(0.02, 0.8))
    seed = draw(st.integers(0, 2**32 - 1))
    return np.random.default_rng(seed).random((rows, columns)) < fill


@settings(max_examples=300, deadline=None)
@given(bool_grids())
def test_grid_labels_and_dilations_are_ndimages(grid: np.ndarray) -> None:
    expected, expected_count = ndimage.label(grid, structure=EIGHT)
    labels, count = label_8(grid)
    assert count == expected_count
    np.testing.assert_array_equal(labels, expected)
    np.testing.assert_array_equal(dilate_8(grid), ndimage.binary_dilation(grid, structure=EIGHT))
    np.testing.assert_array_equal(max_8(labels), ndimage.grey_dilation(expected, footprint=EIGHT))


@settings(max_examples=300, deadline=None)
@given(bool_grids(), st.one_of(st.floats(-2.0, 40.0), st.integers(0, 30).map(float), st.integers(0, 300).map(np.sqrt)))
def test_within_distance_is_the_distance_transform_compared(grid: np.ndarray, limit: float) -> None:
    expected = ndimage.distance_transform_edt(~grid) <= limit if grid.any() else np.zeros(grid.shape, dtype=bool)
    np.testing.assert_array_equal(within_distance(grid, float(limit)), expected)


# --- no scipy on a cold planar slice -------------------------------------------------------------

_SCIPY_MODULES = "print(sorted(m for m in sys.modules if m == 'scipy' or m.startswith('scipy.')))"


def test_importing_the_pipeline_imports_no_scipy() -> None:
    code = f"import sys; import pentaslice.cli, pentaslice.pipeline; {_SCIPY_MODULES}"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_a_supported_planar_slice_imports_no_scipy(tmp_path: Path) -> None:
    """A T-bar (its arms need support, bridges are checked) sliced by the CLI with bench-supports."""
    import manifold3d
    import trimesh

    shape = manifold3d.Manifold.cube((10, 10, 20)).translate((-5, -5, 0)) + manifold3d.Manifold.cube(
        (30, 10, 5)
    ).translate((-15, -5, 20))
    mesh = shape.to_mesh()
    model = tmp_path / "t.stl"
    trimesh.Trimesh(np.asarray(mesh.vert_properties)[:, :3], np.asarray(mesh.tri_verts)).export(model)
    code = (
        "import sys; import pentaslice.cli as cli\n"
        f"sys.argv = ['pentaslice', 'slice', {str(model)!r}, '-o', {str(tmp_path / 't.gcode')!r},"
        " '--preset', 'bench-supports', '-q']\n"
        "try:\n    cli.main()\nexcept SystemExit as stop:\n    assert not stop.code, stop.code\n"
        f"{_SCIPY_MODULES}"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip().splitlines()[-1] == "[]"
    assert (tmp_path / "t.gcode").stat().st_size > 0


@settings(max_examples=50, deadline=None)
@given(st.integers(4, 400), st.integers(0, 2**32 - 1))
def test_gap_fill_delaunay_is_qhulls_on_points_in_general_position(count: int, seed: int) -> None:
    """Random points have one Delaunay triangulation: GEOS's triangles and their neighbours are qhull's."""
    from scipy.spatial import Delaunay

    from pentaslice.stages.paths.gapfill import _delaunay

    pts = np.random.default_rng(seed).uniform(-20.0, 20.0, (count, 2))
    simplices, neighbours = _delaunay(pts)
    qhull = Delaunay(pts)

    def triangles(s: np.ndarray) -> set[tuple[int, ...]]:
        return {tuple(sorted(t)) for t in s.tolist()}

    assert triangles(simplices) == triangles(qhull.simplices)
    for t in range(len(simplices)):  # across the edge opposite each corner: the triangle sharing that edge
        for k in range(3):
            n = int(neighbours[t, k])
            edge = {int(simplices[t, (k + 1) % 3]), int(simplices[t, (k + 2) % 3])}
            if n >= 0:
                assert edge <= set(simplices[n].tolist()) and n != t
    assert int((neighbours < 0).sum()) == int((qhull.neighbors < 0).sum())


def test_gap_fill_delaunay_on_a_grid_is_a_valid_triangulation() -> None:
    """Samples along straight edges are cocircular by the four: any valid triangulation will do, each edge
    shared by at most two triangles and the triangles tiling the hull."""
    from pentaslice.stages.paths.gapfill import _delaunay

    xs, ys = np.meshgrid(np.arange(12) * 0.1, np.arange(5) * 0.1)
    pts = np.column_stack([xs.ravel(), ys.ravel()])
    simplices, neighbours = _delaunay(pts)
    corners = pts[simplices]
    u, v = corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]
    area = 0.5 * np.abs(u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]).sum()
    assert area == pytest.approx(1.1 * 0.4)
    assert int((neighbours < 0).sum()) == 2 * (11 + 4)  # one open edge per hull segment
