"""load_model: every format, units, validation errors, repairs and placement, on small generated meshes."""

from __future__ import annotations

import io
import struct
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from pentaslice.geometry.types import Mesh
from pentaslice.stages.load import LoadedModel, MeshRepairs, ModelSource, load_model, load_parts
from pentaslice.stages.load.arrays import group_rows
from pentaslice.stages.load.readers import read_mesh
from pentaslice.stages.load.repair import _index_exact
from pentaslice.stages.load.winding import EdgeTopology, _relative_orientation, edge_topology, orient_bodies
from pentaslice_contracts.errors import InputError, MeshError
from pentaslice_contracts.profiles import PrinterProfile
from pentaslice_contracts.settings import LoadSettings

PROFILE = PrinterProfile(name="test-250", bed_x_mm=250.0, bed_y_mm=250.0, height_mm=250.0)
BED_CENTRE = np.array([125.0, 125.0])


Triple = tuple[float, float, float]


def box(size: Triple = (10.0, 20.0, 30.0), centre: Triple = (0.0, 0.0, 0.0)) -> trimesh.Trimesh:
    mesh: trimesh.Trimesh = trimesh.creation.box(extents=size)
    mesh.apply_translation(centre)
    return mesh


def export(geometry: Any, file_type: str, **options: Any) -> bytes:
    """Bytes of a trimesh geometry (mesh, scene or point cloud) in one of trimesh's export formats."""
    data = geometry.export(file_type=file_type, **options)
    return data.encode() if isinstance(data, str) else bytes(data)


def stl(vertices: NDArray[np.float64], faces: NDArray[np.int64]) -> bytes:
    """A binary STL written by hand, so tests control every corner's exact value."""
    corners = np.asarray(vertices, dtype=np.float64)[np.asarray(faces)]
    records = b"".join(struct.pack("<12fH", 0.0, 0.0, 0.0, *triangle.reshape(-1), 0) for triangle in corners)
    return b"test".ljust(80, b" ") + struct.pack("<I", len(corners)) + records


def load(*sources: tuple[str, bytes], **options: object) -> LoadedModel:
    return load_model([ModelSource(name, data) for name, data in sources], LoadSettings(**options), PROFILE)


def volume(mesh: Mesh) -> float:
    a, b, c = (mesh.vertices[mesh.faces[:, k]] for k in range(3))
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def size_of(mesh: Mesh) -> NDArray[np.float64]:
    size: NDArray[np.float64] = mesh.bounds[1] - mesh.bounds[0]
    return size


def assert_consistently_wound(mesh: Mesh) -> None:
    """Every edge of a closed mesh is run once in each direction."""
    directed = np.concatenate([mesh.faces[:, [0, 1]], mesh.faces[:, [1, 2]], mesh.faces[:, [2, 0]]])
    forward = {tuple(edge) for edge in directed}
    assert len(forward) == len(directed)
    assert all((b, a) in forward for a, b in forward)


# --- formats -----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("name", "file_type"),
    [("box.stl", "stl"), ("box.stl", "stl_ascii"), ("box.obj", "obj"), ("box.ply", "ply"), ("box.3mf", "3mf")],
)
def test_every_format_loads_the_same_closed_box(name: str, file_type: str) -> None:
    model = load((name, export(box(), file_type)))
    assert len(model.mesh.faces) == 12
    assert len(model.mesh.vertices) == 8
    np.testing.assert_allclose(size_of(model.mesh), [10, 20, 30], atol=1e-6)
    assert volume(model.mesh) == pytest.approx(6000.0)
    assert model.repairs.open_edges == 0
    assert model.repairs.non_manifold_edges == 0
    assert model.repairs.bodies == 1
    assert_consistently_wound(model.mesh)


def test_ascii_ply_and_obj_quads_and_several_ascii_solids() -> None:
    ascii_ply = export(box(), "ply", encoding="ascii")
    assert len(load(("box.ply", ascii_ply)).mesh.faces) == 12
    quads = b"v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0 0 1\nv 1 0 1\nv 1 1 1\nv 0 1 1\n" + (
        b"f 1 4 3 2\nf 5 6 7 8\nf 1 2 6 5\nf 2 3 7 6\nf 3 4 8 7\nf 4 1 5 8\n"
    )
    cube = load(("cube.obj", quads)).mesh
    assert len(cube.faces) == 12
    assert volume(cube) == pytest.approx(1.0)
    two_solids = export(box(centre=(0, 0, 0)), "stl_ascii") + export(box(centre=(50, 0, 0)), "stl_ascii").upper()
    model = load(("two.stl", two_solids))
    assert model.repairs.bodies == 2
    assert volume(model.mesh) == pytest.approx(12000.0)


def test_3mf_with_several_objects_and_a_declared_unit() -> None:
    scene = trimesh.Scene([box(), box(centre=(40, 0, 0))])
    model = load(("two.3mf", export(scene, "3mf")))
    assert model.repairs.bodies == 2
    np.testing.assert_allclose(size_of(model.mesh), [50, 20, 30], atol=1e-6)
    in_inches = export(box((1.0, 2.0, 3.0)), "3mf")
    archive = zipfile.ZipFile(io.BytesIO(in_inches))
    rewritten = io.BytesIO()
    with zipfile.ZipFile(rewritten, "w") as out:
        for item in archive.namelist():
            content = archive.read(item)
            out.writestr(item, content.replace(b'unit="millimeter"', b'unit="inch"'))
    model = load(("inches.3mf", rewritten.getvalue()), units="m")
    np.testing.assert_allclose(size_of(model.mesh), [25.4, 50.8, 76.2], atol=1e-6)
    assert any("declares its own unit" in warning for warning in model.warnings)


@pytest.mark.parametrize(("units", "factor"), [("mm", 1.0), ("in", 25.4), ("m", 1000.0)])
def test_units_then_scale(units: str, factor: float) -> None:
    data = export(box((0.01, 0.02, 0.03)), "stl")
    model = load(("small.stl", data), units=units, scale_ratio=2.0)
    np.testing.assert_allclose(size_of(model.mesh), np.array([0.02, 0.04, 0.06]) * factor, rtol=1e-6)
    tiny_warning = any("only 0.06 mm across" in warning for warning in model.warnings)
    assert tiny_warning == (units == "mm")


# --- validation --------------------------------------------------------------------------------


def expect(error: type[Exception], *sources: tuple[str, bytes], **options: object) -> str:
    with pytest.raises(error) as caught:
        load(*sources, **options)
    message = str(caught.value)
    assert "\n" not in message
    return message


def test_truncated_files_are_refused() -> None:
    data = export(box(), "stl")
    assert "box.stl is truncated: expected 12 triangles, found 11" in expect(InputError, ("box.stl", data[:-30]))
    assert "truncated" in expect(InputError, ("box.stl", data[:60]))
    ascii_stl = export(box(), "stl_ascii")
    assert "truncated" in expect(InputError, ("box.stl", ascii_stl[: len(ascii_stl) // 2]))
    ascii_ply = export(box(), "ply", encoding="ascii")
    assert "truncated: expected 12 face" in expect(InputError, ("box.ply", ascii_ply[:-30]))
    assert "truncated" in expect(InputError, ("box.ply", export(box(), "ply")[:-30]))
    assert "3MF" in expect(InputError, ("box.3mf", export(box(), "3mf")[:-40]))


def test_unreadable_and_unknown_files_are_refused() -> None:
    png = b"\x89PNG\r\n\x1a\n" + bytes(100)
    assert "is not a supported mesh (STL, OBJ, PLY, 3MF)" in expect(InputError, ("photo.png", png))
    assert "empty" in expect(InputError, ("empty.stl", b""))
    noise = np.random.default_rng(1).bytes(5000)
    assert "noise.stl" in expect(InputError, ("noise.stl", noise))
    assert "could not be read as OBJ" in expect(InputError, ("bad.obj", b"v 0 0 x\nv 1 0 0\nv 0 1 0\nf 1 2 3\n"))
    bad_index = export(box(), "ply", encoding="ascii").replace(b"\n3 1 3 0\n", b"\n3 1 3 99\n")
    assert "refers to vertex 99" in expect(InputError, ("bad.ply", bad_index))
    with pytest.raises(InputError, match="no input model"):
        load_model([], LoadSettings(), PROFILE)


def test_meshes_that_cannot_be_printed_are_refused() -> None:
    assert "contains no triangles" in expect(MeshError, ("empty.stl", b"solid empty\nendsolid empty\n"))
    assert "contains no triangles" in expect(MeshError, ("zero.stl", stl(np.zeros((0, 3)), np.zeros((0, 3), int))))
    square = np.array([[0, 0, 0], [10, 0, 0], [10, 10, 0], [0, 10, 0]], dtype=float)
    two_triangles = np.array([[0, 1, 2], [0, 2, 3]])
    message = expect(MeshError, ("flat.stl", stl(square, two_triangles)))
    assert "zero volume" in message and "flat" in message and "in Z" in message
    turn = np.array([[1.0, 0.0, 0.0], [0.0, np.cos(0.5), -np.sin(0.5)], [0.0, np.sin(0.5), np.cos(0.5)]])
    tilted = square @ turn.T
    assert "enclose no space" in expect(MeshError, ("sheet.stl", stl(tilted, two_triangles)))
    with_nan = box().vertices.copy()
    with_nan[3, 1] = np.nan
    assert "non-finite coordinates" in expect(MeshError, ("nan.stl", stl(with_nan, box().faces)))
    assert "degenerate" in expect(MeshError, ("needles.stl", stl(square, np.array([[0, 0, 1], [2, 3, 3]]))))


@pytest.mark.parametrize("file_type", ["ply", "xyz"])
def test_a_point_cloud_with_too_few_points_is_refused(file_type: str) -> None:
    points = np.random.default_rng(0).random((50, 3))
    if file_type == "ply":
        header = "ply\nformat ascii 1.0\nelement vertex 50\nproperty float x\nproperty float y\nproperty float z\n"
        data = (header + "end_header\n" + "".join(f"{x} {y} {z}\n" for x, y, z in points)).encode()
    else:
        data = "".join(f"{x} {y} {z}\n" for x, y, z in points).encode()
    message = expect(MeshError, (f"scan.{file_type}", data))
    assert f"scan.{file_type} has only 50 points" in message and "sample the surface more densely" in message


def test_a_point_cloud_becomes_the_closed_surface_through_its_samples() -> None:
    solid = box((30.0, 20.0, 10.0))
    points, index = trimesh.sample.sample_surface(solid, 40_000, seed=3)
    normals = solid.face_normals[index]
    rows = np.hstack([points, normals])
    data = "".join(" ".join(f"{v:.5f}" for v in row) + "\n" for row in rows).encode()
    part = load_parts([ModelSource("scan.xyz", data)], LoadSettings()).parts[0]
    assert part.cloud is not None and len(part.cloud) == pytest.approx(40_000, rel=0.01)
    tm = trimesh.Trimesh(part.mesh.vertices, part.mesh.faces, process=False)
    assert tm.is_watertight and tm.volume == pytest.approx(6000.0, rel=0.03)
    assert np.allclose(tm.bounds, solid.bounds, atol=0.5)  # sharp edges come out slightly rounded
    # Its neighbour queries on two threads find the same neighbours: the same surface.
    threaded = load_parts([ModelSource("scan.xyz", data)], LoadSettings(), workers=2).parts[0]
    assert np.array_equal(threaded.mesh.vertices, part.mesh.vertices)
    assert np.array_equal(threaded.mesh.faces, part.mesh.faces)


def test_too_large_for_the_build_volume_says_by_how_much() -> None:
    message = expect(MeshError, ("model.stl", export(box((312.0, 40.0, 20.0)), "stl")))
    assert "model.stl is 312.0 x 40.0 x 20.0 mm, 62.0 mm wider than the 250 x 250 x 250 mm build volume in X" in message
    message = expect(MeshError, ("tower.stl", export(box((10.0, 260.0, 300.0)), "stl")))
    assert "10.0 mm deeper in Y and 50.0 mm taller in Z than the 250 x 250 x 250 mm build volume" in message
    message = expect(MeshError, ("small.stl", export(box((10.0, 10.0, 10.0)), "stl")), scale_ratio=30.0)
    assert "50.0 mm wider" in message
    exactly = load(("full.stl", export(box((250.0, 250.0, 250.0)), "stl")))
    np.testing.assert_allclose(exactly.mesh.bounds, [[0, 0, 0], [250, 250, 250]], atol=1e-4)


# --- repairs -----------------------------------------------------------------------------------


def test_indexed_duplicates_and_near_duplicates_are_merged() -> None:
    cube = box((10, 10, 10))
    soup_vertices = cube.vertices[cube.faces].reshape(-1, 3)
    soup_faces = np.arange(36).reshape(-1, 3)
    obj = "".join(f"v {x:.9f} {y:.9f} {z:.9f}\n" for x, y, z in soup_vertices)
    obj += "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in soup_faces)
    model = load(("soup.obj", obj.encode()))
    assert model.repairs.merged_vertices == 28
    assert len(model.mesh.vertices) == 8
    assert model.repairs.open_edges == 0
    # In STL shared corners repeat by design; only near-duplicates count, even across rounding-grid borders.
    nudged = soup_vertices.copy()
    nudged[0] += [4e-6, -3e-6, 0.0]
    nudged[-1] += [0.0, 0.0, 2e-6]
    model = load(("nudged.stl", stl(nudged, soup_faces)))
    assert model.repairs.merged_vertices == 2
    assert model.repairs.open_edges == 0
    far = soup_vertices.copy()
    far[0] += [0.01, 0.0, 0.0]
    assert load(("far.stl", stl(far, soup_faces))).repairs.open_edges == 4


def test_flipped_faces_and_inside_out_bodies_are_fixed() -> None:
    cube = box((10, 10, 10))
    one_flipped = cube.faces.copy()
    one_flipped[3] = one_flipped[3, ::-1]
    model = load(("one.stl", stl(cube.vertices, one_flipped)))
    assert model.repairs.flipped_faces == 1
    assert_consistently_wound(model.mesh)
    assert volume(model.mesh) == pytest.approx(1000.0)
    inside_out = load(("inside_out.stl", stl(cube.vertices, cube.faces[:, ::-1])))
    assert inside_out.repairs.flipped_faces == 12
    assert volume(inside_out.mesh) == pytest.approx(1000.0)
    flipped = "Flipped 12 faces so every body is wound counter-clockwise seen from outside."
    assert inside_out.repairs.summary() == [flipped]


def test_a_cavity_stays_wound_inwards() -> None:
    outer, inner = box((20, 20, 20)), box((10, 10, 10))
    vertices = np.vstack([outer.vertices, inner.vertices])
    faces = np.vstack([outer.faces, inner.faces[:, ::-1] + len(outer.vertices)])
    hollow = load(("hollow.stl", stl(vertices, faces)))
    assert hollow.repairs.flipped_faces == 0
    assert hollow.repairs.bodies == 2
    assert volume(hollow.mesh) == pytest.approx(8000.0 - 1000.0)
    # The whole model inside out: both shells are flipped back, the void stays a void.
    reversed_hollow = load(("reversed.stl", stl(vertices, faces[:, ::-1])))
    assert reversed_hollow.repairs.flipped_faces == 24
    assert volume(reversed_hollow.mesh) == pytest.approx(7000.0)


def test_degenerate_faces_are_dropped_unless_they_hold_the_surface_together() -> None:
    cube = box((10, 10, 10))
    repeated = np.vstack([cube.faces, [[0, 0, 1]]])
    model = load(("repeated.stl", stl(cube.vertices, repeated)))
    assert model.repairs.dropped_degenerate_faces == 1
    assert (model.repairs.open_edges, model.repairs.non_manifold_edges) == (0, 0)
    loose = np.vstack([cube.vertices, [[20, 0, 0], [21, 0, 0], [22, 0, 0]]])
    model = load(("loose.stl", stl(loose, np.vstack([cube.faces, [[8, 9, 10]]]))))
    assert model.repairs.dropped_degenerate_faces == 1
    assert len(model.mesh.vertices) == 8
    # A vertex on an edge (a T-junction) closed by a zero-area sliver: dropping it would open a hole.
    a, b = cube.faces[0, 0], cube.faces[0, 1]
    c = cube.faces[0, 2]
    vertices = np.vstack([cube.vertices, (cube.vertices[a] + cube.vertices[b]) / 2])
    d = len(cube.vertices)
    faces = np.vstack([cube.faces[1:], [[a, d, c], [d, b, c], [a, b, d]]])
    model = load(("sliver.stl", stl(vertices, faces)))
    assert model.repairs.dropped_degenerate_faces == 0
    assert (model.repairs.open_edges, model.repairs.non_manifold_edges) == (0, 0)
    assert volume(model.mesh) == pytest.approx(1000.0)


def test_duplicate_faces_collapse_and_back_to_back_pairs_cancel() -> None:
    cube = box((10, 10, 10))
    model = load(("twice.stl", stl(cube.vertices, np.vstack([cube.faces, cube.faces[[2]][:, [1, 2, 0]]]))))
    assert model.repairs.dropped_duplicate_faces == 1
    assert (model.repairs.open_edges, model.repairs.non_manifold_edges) == (0, 0)
    # A fin: one triangle sticking out of the cube, written as a face and its reversed copy.
    fin_vertices = np.vstack([cube.vertices, [[0, 0, 20]]])
    top = [i for i in range(8) if cube.vertices[i, 2] > 0][:2]
    fin = [[top[0], top[1], 8], [top[1], top[0], 8]]
    model = load(("fin.stl", stl(fin_vertices, np.vstack([cube.faces, fin]))))
    assert model.repairs.dropped_duplicate_faces == 2
    assert len(model.mesh.faces) == 12
    assert model.repairs.non_manifold_edges == 0


def test_open_non_manifold_and_separate_bodies_are_counted_not_fixed() -> None:
    cube = box((10, 10, 10))
    open_cube = load(("open.stl", stl(cube.vertices, cube.faces[1:])))
    assert open_cube.repairs.open_edges == 3
    assert len(open_cube.mesh.faces) == 11
    corner_to_corner = trimesh.util.concatenate([cube, box((10, 10, 10), centre=(10, 10, 0))])
    touching = load(("touching.stl", export(corner_to_corner, "stl")))
    assert touching.repairs.non_manifold_edges == 1
    assert touching.repairs.bodies == 2
    assert "Found 1 non-manifold edge (shared by more than two faces)." in touching.repairs.summary()
    assert load(("clean.stl", export(cube, "stl"))).repairs.summary() == []


def test_repairs_add_up_over_parts() -> None:
    total = MeshRepairs(merged_vertices=1, open_edges=2, bodies=1) + MeshRepairs(flipped_faces=3, bodies=2)
    assert total == MeshRepairs(merged_vertices=1, flipped_faces=3, open_edges=2, bodies=3)


@settings(max_examples=25, deadline=None)
@given(st.lists(st.booleans(), min_size=80, max_size=80))
def test_any_set_of_flipped_faces_is_wound_back_outwards(flips: list[bool]) -> None:
    sphere = trimesh.creation.icosphere(subdivisions=1, radius=10.0)
    faces = sphere.faces.copy()
    mask = np.array(flips)
    faces[mask] = faces[mask][:, ::-1]
    mesh = load(("sphere.stl", stl(sphere.vertices, faces))).mesh
    corners = mesh.vertices[mesh.faces]
    normals = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    outwards = corners.mean(axis=1) - mesh.vertices.mean(axis=0)
    assert np.all(np.einsum("ij,ij->i", normals, outwards) > 0)


def _orientation_by_doubled_face_graph(pairs: NDArray[np.int32], same: NDArray[np.bool_], count: int) -> Any:
    """The reference: every face twice (as stored, flipped) in one graph, as the winding module explains."""
    first, second = pairs[:, 0].astype(np.int64), pairs[:, 1].astype(np.int64)
    rows = np.concatenate([first, first + count])
    cols = np.concatenate([second + count * same, second + count * ~same])
    graph = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(2 * count, 2 * count))
    _, labels = connected_components(graph, directed=False)
    as_stored, flipped = labels[:count], labels[count:]
    used = np.zeros(2 * count, dtype=bool)
    used[np.minimum(as_stored, flipped)] = True
    body = (np.cumsum(used) - 1)[np.minimum(as_stored, flipped)]
    return body, as_stored < flipped, int(np.count_nonzero(np.bincount(body, weights=as_stored == flipped)))


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 30), st.lists(st.tuples(st.integers(0, 29), st.integers(0, 29), st.booleans()), max_size=60))
def test_patch_graph_orientation_matches_the_doubled_face_graph(count: int, edges: list[tuple[int, int, bool]]) -> None:
    kept = [(f, g, s) for f, g, s in edges if f < count and g < count and f != g]
    pairs = np.array([(f, g) for f, g, _ in kept], dtype=np.int32).reshape(-1, 2)
    same = np.array([s for _, _, s in kept], dtype=bool)
    topology = EdgeTopology(0, 0, pairs, same, np.zeros((count, 3), np.int32))
    body, in_lower, non_orientable = _relative_orientation(topology, count)
    expected_body, expected_lower, expected_non_orientable = _orientation_by_doubled_face_graph(pairs, same, count)
    assert np.array_equal(body, expected_body) and np.array_equal(in_lower, expected_lower)
    assert non_orientable == expected_non_orientable


@settings(max_examples=40, deadline=None)
@given(
    st.lists(st.tuples(*[st.integers(-3, 3)] * 3), min_size=1, max_size=60),
    st.sampled_from([np.int64, np.float32, np.float64]),
    st.sampled_from([None, 2]),
)
def test_group_rows_matches_numpy_unique_even_when_hashes_collide(
    rows: list[tuple[int, int, int]], dtype: type, hash_bits: int | None
) -> None:
    array: NDArray[Any] = np.array(rows, dtype=dtype)
    first, inverse = group_rows(array, hash_bits=hash_bits)
    _, expected_first, expected_inverse = np.unique(array, axis=0, return_index=True, return_inverse=True)
    assert np.array_equal(first, np.sort(expected_first))
    assert np.array_equal(array[first][inverse], array)
    assert len(set(zip(inverse.tolist(), expected_inverse.reshape(-1).tolist(), strict=True))) == len(first)


# --- placement ---------------------------------------------------------------------------------


@settings(max_examples=20, deadline=None)
@given(st.tuples(*[st.floats(-1000, 1000)] * 3))
def test_a_part_is_centred_on_the_bed_and_dropped_to_z0_wherever_it_was(offset: tuple[float, float, float]) -> None:
    model = load(("box.stl", export(box(centre=offset), "stl")))
    low, high = model.mesh.bounds
    np.testing.assert_allclose((low[:2] + high[:2]) / 2, BED_CENTRE, atol=1e-3)
    assert low[2] == pytest.approx(0.0, abs=1e-3)
    (part,) = model.parts
    assert part.triangles == 12
    np.testing.assert_allclose(part.size_mm, [10, 20, 30], atol=1e-3)
    np.testing.assert_allclose(np.array(offset) + part.offset_mm, [125, 125, 15], atol=1e-3)


def footprints(model: LoadedModel) -> list[tuple[NDArray[np.float64], NDArray[np.float64]]]:
    boxes = []
    for part in model.parts:
        size = np.array(part.size_mm)
        low = np.array(part.offset_mm) - size / 2  # the test parts are centred on their origin
        boxes.append((low, low + size))
    return boxes


def assert_apart(model: LoadedModel, gap: float) -> None:
    boxes = footprints(model)
    for i, (low_a, high_a) in enumerate(boxes):
        for low_b, high_b in boxes[i + 1 :]:
            separation = np.maximum(low_b[:2] - high_a[:2], low_a[:2] - high_b[:2]).max()
            assert separation >= gap - 1e-6


def test_several_parts_stand_side_by_side_centred_as_a_group() -> None:
    sizes = [(10, 20, 30), (40, 10, 5), (20, 20, 20)]
    sources = [(f"part{i}.stl", export(box(size), "stl")) for i, size in enumerate(sizes)]
    model = load(*sources, arrange_spacing_mm=5.0)
    assert [part.name for part in model.parts] == ["part0.stl", "part1.stl", "part2.stl"]
    assert len(model.mesh.faces) == 36
    low, high = model.mesh.bounds
    np.testing.assert_allclose(high[0] - low[0], 10 + 40 + 20 + 2 * 5, atol=1e-6)
    np.testing.assert_allclose((low[:2] + high[:2]) / 2, BED_CENTRE, atol=1e-6)
    assert low[2] == pytest.approx(0.0)
    x_order = [part.offset_mm[0] for part in model.parts]
    assert x_order == sorted(x_order)
    assert_apart(model, 5.0)
    assert model.warnings == ()


def test_parts_too_wide_for_one_row_are_packed_on_shelves() -> None:
    sources = [(f"plate{i}.stl", export(box((100, 40 + i, 5)), "stl")) for i in range(5)]
    model = load(*sources, arrange_spacing_mm=10.0)
    low, high = model.mesh.bounds
    assert np.all(low >= -1e-6) and np.all(high[:2] <= 250 + 1e-6)
    np.testing.assert_allclose((low[:2] + high[:2]) / 2, BED_CENTRE, atol=1e-6)
    assert_apart(model, 10.0)
    assert any("packed in 3 rows" in warning for warning in model.warnings)
    too_many = [(f"plate{i}.stl", export(box((100, 60, 5)), "stl")) for i in range(10)]
    message = expect(MeshError, *too_many)
    assert message.startswith("the 10 parts arranged on the bed take 205.0 x 320.0 x 5.0 mm, 70.0 mm deeper than")
    assert "slice fewer of them at once" in message


def test_outputs_are_frozen_and_inputs_untouched() -> None:
    data = export(box(), "stl")
    source = ModelSource("box.stl", data)
    model = load_model([source], LoadSettings(), PROFILE)
    assert source.data == data
    assert not model.mesh.vertices.flags.writeable and not model.mesh.faces.flags.writeable
    with pytest.raises(AttributeError):
        model.repairs.bodies = 3  # type: ignore[misc]  # frozen on purpose


# --- shared real-world models ------------------------------------------------------------------


def raw_topology(path: Path) -> tuple[int, int, int]:
    """(open edges, non-manifold edges, face-connected pieces) of the file as stored, before repair."""
    vertices, faces, _ = _index_exact(read_mesh(path.name, path.read_bytes(), "stl"))
    topology = edge_topology(faces, len(vertices))
    pieces = orient_bodies(vertices.astype(float), faces, topology).bodies
    return topology.open_edges, topology.non_manifold_edges, pieces


def load_file(path: Path) -> LoadedModel:
    return load_model([ModelSource(path.name, path.read_bytes())], LoadSettings(), PROFILE)


def test_bunny_keeps_its_open_base(models_dir: Path) -> None:
    model = load_file(models_dir / "stanford_bunny.stl")
    assert model.repairs == MeshRepairs(open_edges=223, bodies=1)
    assert len(model.mesh.faces) == 69_451


def test_benchy_is_closed_once_its_needle_faces_are_dropped(models_dir: Path) -> None:
    assert raw_topology(models_dir / "3DBenchy.stl")[:2] == (0, 6)  # as ../shared/models/SOURCES.md says
    model = load_file(models_dir / "3DBenchy.stl")
    assert model.repairs == MeshRepairs(dropped_degenerate_faces=8, bodies=1)
    np.testing.assert_allclose(size_of(model.mesh), [60.0, 31.0, 48.0], atol=0.05)


def test_dragon_double_walls_cancel(models_dir: Path) -> None:
    assert raw_topology(models_dir / "dragon_res2.stl") == (0, 2534, 1646)  # as SOURCES.md says
    model = load_file(models_dir / "dragon_res2.stl")
    assert model.repairs == MeshRepairs(dropped_duplicate_faces=2818, non_manifold_edges=117, bodies=45)
    assert volume(model.mesh) > 0


@pytest.mark.slow
def test_subdivided_dragon_loads(models_dir: Path) -> None:
    model = load_file(models_dir / "dragon_res2_subdiv4x.stl")
    assert len(model.mesh.faces) == 810_080 - model.repairs.dropped_duplicate_faces
    assert model.repairs.open_edges == 0
    assert model.repairs.bodies == 45
    assert model.repairs.flipped_faces == 0


@pytest.mark.slow
def test_every_shared_model_loads_and_fits(models_dir: Path) -> None:
    for path in sorted(models_dir.glob("*.stl")):
        if path.name == "dragon_res2_subdiv4x.stl":
            continue  # has its own test
        model = load_file(path)
        assert volume(model.mesh) > 0, path.name
        assert model.mesh.bounds[0][2] == pytest.approx(0.0), path.name
