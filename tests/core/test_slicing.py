"""slice_layers on generated shapes (exact areas known) and on the shared real models."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st

from pentaslice.geometry.types import Mesh
from pentaslice.stages.slicing import slice_layers
from pentaslice.stages.slicing.heights import uniform_tops
from pentaslice_contracts import MeshError, SliceSettings

MODELS = Path(__file__).resolve().parents[2].parent / "shared" / "models"


def as_mesh(tm: trimesh.Trimesh) -> Mesh:
    v = np.asarray(tm.vertices, dtype=np.float64)
    return Mesh(v - [0.0, 0.0, v[:, 2].min()], np.asarray(tm.faces))


def box(x: float, y: float, z: float) -> trimesh.Trimesh:
    return trimesh.creation.box((x, y, z))


def test_box_layers_have_exact_area_and_count() -> None:
    stack = slice_layers(as_mesh(box(20, 10, 5.1)), SliceSettings())
    assert len(stack.layers) == math.ceil(5.1 / 0.2)
    for layer in stack.layers:
        assert len(layer.area.islands) == 1
        assert layer.area.area == pytest.approx(200.0, rel=1e-6)
        assert not layer.area.islands[0].holes
    assert stack.layers[0].z_mm == pytest.approx(0.2)
    assert not stack.repairs.any


def test_first_layer_height_and_count() -> None:
    tops = uniform_tops(10.0, 0.3, 0.2)
    assert tops[0] == pytest.approx(0.3)
    assert np.allclose(np.diff(tops), 0.2)
    assert tops[-1] >= 10.0 - 1e-9 and tops[-2] < 10.0


def test_tube_has_hole_with_clockwise_winding() -> None:
    tube = trimesh.creation.annulus(r_min=3.0, r_max=5.0, height=4.0, sections=64)
    stack = slice_layers(as_mesh(tube), SliceSettings())
    ring_area = trimesh.path.polygons.Polygon(
        [(5 * math.cos(a), 5 * math.sin(a)) for a in np.linspace(0, 2 * math.pi, 64, endpoint=False)]
    ).area - trimesh.path.polygons.Polygon(
        [(3 * math.cos(a), 3 * math.sin(a)) for a in np.linspace(0, 2 * math.pi, 64, endpoint=False)]
    ).area
    for layer in stack.layers:
        (island,) = layer.area.islands
        assert island.outer.area > 0
        assert len(island.holes) == 1 and island.holes[0].area < 0
        assert layer.area.area == pytest.approx(ring_area, rel=1e-4)


def test_contour_modes_order_on_a_sphere() -> None:
    mesh = as_mesh(trimesh.creation.icosphere(subdivisions=4, radius=10.0))
    mid, inside, outside = (
        slice_layers(mesh, SliceSettings(contour_mode=m)) for m in ("mid", "inside", "outside")
    )
    for a, b, c in zip(inside.layers, mid.layers, outside.layers, strict=True):
        assert a.area.area <= b.area.area + 1e-6 <= c.area.area + 2e-6
    # below the equator the top section is the larger one; above it the bottom section is
    lower = len(mid.layers) // 4
    assert outside.layers[lower].area.area > mid.layers[lower].area.area * 1.001


def test_adaptive_layers_follow_the_slope() -> None:
    mesh = as_mesh(trimesh.creation.icosphere(subdivisions=5, radius=10.0))
    s = SliceSettings(adaptive_layers=True, adaptive_min_height_mm=0.05, adaptive_max_height_mm=0.3,
                      adaptive_cusp_height_mm=0.1)
    stack = slice_layers(mesh, s)
    heights = np.array([layer.height_mm for layer in stack.layers[1:-1]])
    assert heights.min() >= 0.05 - 1e-9 and heights.max() <= 0.3 + 1e-9
    z = np.array([layer.z_mm for layer in stack.layers[1:-1]])
    near_equator = heights[np.abs(z - 10.0) < 1.0]
    near_pole = heights[(z > 18.5) | (z < 1.5)]
    assert near_equator.mean() > 2 * near_pole.mean()
    assert stack.layers[-1].z_mm >= 20.0 - 1e-6
    # far fewer layers than slicing everything at the minimum height
    assert len(stack.layers) < 20.0 / 0.05 / 2


def test_open_mesh_is_closed_and_reported() -> None:
    tm = box(10, 10, 4)
    keep = np.abs(tm.face_normals[:, 0] - 1.0) > 1e-9  # remove the +X side: a hole through every layer
    opened = trimesh.Trimesh(tm.vertices, tm.faces[keep], process=False)
    stack = slice_layers(as_mesh(opened), SliceSettings(gap_close_mm=20.0))
    assert stack.repairs.closed_gaps == len(stack.layers)
    for layer in stack.layers:
        assert layer.area.area == pytest.approx(100.0, rel=1e-6)


def test_wide_gap_is_closed_with_a_warning() -> None:
    tm = box(10, 10, 4)
    keep = np.abs(tm.face_normals[:, 0] - 1.0) > 1e-9
    opened = trimesh.Trimesh(tm.vertices, tm.faces[keep], process=False)
    stack = slice_layers(as_mesh(opened), SliceSettings(gap_close_mm=2.0))
    assert stack.repairs.wide_gaps == len(stack.layers)
    assert stack.repairs.widest_gap_mm == pytest.approx(10.0)
    assert any("holes" in w for w in stack.warnings)
    assert all(layer.area.area == pytest.approx(100.0, rel=1e-6) for layer in stack.layers)


def test_overlapping_shells_are_unioned() -> None:
    a = box(10, 10, 4)
    b = box(10, 10, 4)
    b.apply_translation([5, 0, 0])
    stack = slice_layers(as_mesh(trimesh.util.concatenate([a, b])), SliceSettings())
    assert all(layer.area.area == pytest.approx(150.0, rel=1e-6) for layer in stack.layers)


def test_inside_out_shell_still_counts_as_material() -> None:
    a = box(10, 10, 4)
    b = box(4, 4, 4)
    b.apply_translation([20, 0, 0])
    b.invert()  # clockwise contours, filled by the non-zero rule
    stack = slice_layers(as_mesh(trimesh.util.concatenate([a, b])), SliceSettings())
    assert all(layer.area.area == pytest.approx(116.0, rel=1e-6) for layer in stack.layers)
    assert all(len(layer.area.islands) == 2 for layer in stack.layers)


def test_non_manifold_edge_between_two_boxes() -> None:
    a = box(10, 10, 4)
    b = box(10, 10, 4)
    b.apply_translation([10, 10, 0])  # touches a along one vertical edge
    tm = trimesh.util.concatenate([a, b])
    tm.merge_vertices()
    stack = slice_layers(as_mesh(tm), SliceSettings())
    assert all(layer.area.area == pytest.approx(200.0, rel=1e-6) for layer in stack.layers)


def test_plane_through_vertices_is_nudged() -> None:
    # box corners sit exactly at z = 0.1 multiples' mid-layer heights
    tm = box(10, 10, 0.6)
    tm.apply_translation([0, 0, 0.3])
    stack = slice_layers(as_mesh(tm), SliceSettings(layer_height_mm=0.3, first_layer_height_mm=0.3))
    assert len(stack.layers) == 2
    assert all(layer.area.area == pytest.approx(100.0) for layer in stack.layers)


def test_empty_mesh_is_refused() -> None:
    with pytest.raises(MeshError, match="no triangles"):
        slice_layers(Mesh(np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)), SliceSettings())


def test_input_mesh_is_not_mutated() -> None:
    mesh = as_mesh(box(5, 5, 5))
    before = mesh.vertices.copy()
    slice_layers(mesh, SliceSettings())
    assert np.array_equal(before, mesh.vertices)
    assert not mesh.vertices.flags.writeable


@settings(max_examples=25, deadline=None)
@given(
    angle=st.floats(0, 2 * math.pi),
    dx=st.floats(-50, 50),
    dy=st.floats(-50, 50),
    dz=st.floats(-20, 20),
)
def test_layer_areas_invariant_under_rotation_about_z_and_translation(
    angle: float, dx: float, dy: float, dz: float
) -> None:
    tm = trimesh.creation.annulus(r_min=2.0, r_max=6.0, height=3.0, sections=24)
    tm = trimesh.util.concatenate([tm, trimesh.creation.box((3, 14, 1.4))])
    base = slice_layers(as_mesh(tm), SliceSettings())
    moved = tm.copy()
    moved.apply_transform(trimesh.transformations.rotation_matrix(angle, [0, 0, 1]))
    moved.apply_translation([dx, dy, dz])
    other = slice_layers(as_mesh(moved), SliceSettings())
    assert len(base.layers) == len(other.layers)
    for a, b in zip(base.layers, other.layers, strict=True):
        assert b.area.area == pytest.approx(a.area.area, rel=0.005)


REAL = ["3DBenchy", "stanford_bunny", "dragon_res2", "fandisk", "topopt_bracket", "featuretype"]


@pytest.mark.slow
@pytest.mark.parametrize("name", REAL)
def test_real_models_slice_to_closed_contours_on_every_layer(name: str) -> None:
    path = MODELS / f"{name}.stl"
    if not path.exists():
        pytest.skip(f"{path} not found")
    tm = trimesh.load(path, process=False)
    tm.merge_vertices()
    mesh = as_mesh(tm)
    stack = slice_layers(mesh, SliceSettings())
    height = float(mesh.bounds[1, 2])
    assert len(stack.layers) == math.ceil(height / 0.2 - 1e-6)
    assert all(layer.area.area > 0 for layer in stack.layers), "a layer lost its contour"
    # Nothing is dropped: the sliced volume is the mesh's own (signed) volume.
    sliced = sum(layer.area.area * layer.height_mm for layer in stack.layers)
    assert sliced == pytest.approx(float(tm.volume), rel=0.01)


def test_cutting_in_plane_blocks_gives_the_same_chains(monkeypatch: pytest.MonkeyPatch) -> None:
    from pentaslice.stages.slicing import sections

    mesh = as_mesh(trimesh.creation.icosphere(subdivisions=4, radius=10.0))
    whole = slice_layers(mesh, SliceSettings())
    monkeypatch.setattr(sections, "_BLOCK_CROSSINGS", 500)
    assert len(sections._plane_blocks(*_face_extent(mesh), np.linspace(0.1, 19.9, 100))) > 5
    blocked = slice_layers(mesh, SliceSettings())
    for a, b in zip(whole.layers, blocked.layers, strict=True):
        assert a.area.area == pytest.approx(b.area.area, rel=1e-12)


def _face_extent(mesh: Mesh) -> tuple[np.ndarray, np.ndarray]:
    z = mesh.vertices[:, 2][mesh.faces]
    return z.min(axis=1), z.max(axis=1)


@settings(max_examples=200, deadline=None)
@given(st.integers(1, 60), st.randoms(use_true_random=False))
def test_chain_labelling_matches_scipy_on_paths_and_rings(k: int, rnd: object) -> None:
    """The segment graph of a section (paths and rings, each segment at most one successor) is labelled
    as scipy's weak components label it."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    from pentaslice.geometry.components import connected_components as ours

    order = list(range(k))
    rnd.shuffle(order)  # type: ignore[attr-defined]
    nxt = np.full(k, -1, dtype=np.int64)
    i = 0
    while i < k:  # cut the shuffled order into pieces; each becomes a path or a ring
        size = rnd.randint(1, k - i)  # type: ignore[attr-defined]
        piece = order[i : i + size]
        for a, b in itertools.pairwise(piece):
            nxt[a] = b
        if rnd.random() < 0.5:  # type: ignore[attr-defined]
            nxt[piece[-1]] = piece[0]
        i += size
    has = nxt >= 0
    count, labels = ours(k, np.flatnonzero(has), nxt[has])
    graph = coo_matrix((np.ones(int(has.sum())), (np.flatnonzero(has), nxt[has])), shape=(k, k))
    n_comp, label = connected_components(graph, directed=True, connection="weak")
    assert count == n_comp
    assert np.array_equal(labels, label)
