"""Edge topology and consistent winding per connected body, without per-face Python loops.

Faces are connected through manifold edges (exactly two faces). Making a body's winding
consistent is a two-colouring of that face graph: each face is a node twice, as stored (f) and
flipped (f + m); an adjacency whose faces agree links f-g and f'-g', one whose faces disagree
links f-g' and f'-g. Connected components of that doubled graph then give, in C calls, every
face's orientation relative to the rest of its body; a body whose two copies fall into one
component is non-orientable (a Moebius-like mesh) and is left as it is. The doubled graph is
built on patches of faces already wound alike, not on faces, which halves its memory.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from pentaslice.geometry.components import connected_components
from pentaslice.geometry.types import FloatArray, IntArray
from pentaslice.stages.load.arrays import chunks, sort_keys

BoolArray = NDArray[np.bool_]
Float32Array = NDArray[np.float32]

_RAY = np.array([1.0, 0.0123, 0.0157]) / np.linalg.norm([1.0, 0.0123, 0.0157])
"""Nearly +X, so few faces need the exact test, but off-axis so rays do not run along CAD edges."""
_MAX_BOUNDARY_RATIO = 0.05
"""A body is flipped by the sign of its volume only when at most this share of its edges are open
or non-manifold: for scraps of surface the sign of a volume says nothing."""
_MAX_RAY_TESTS = 64
"""Ray tests for voids are O(faces) each; a model with more suspect bodies than this is rare."""


@dataclass(frozen=True)
class EdgeTopology:
    """How faces meet along edges.

    pair_faces: (p, 2) int32 the two faces of every manifold edge; pair_same_direction: (p,) bool,
    True when both faces run that edge the same way (their windings disagree); edge_face_counts:
    (m, 3) int32 how many faces share edge k (corner k to corner k+1) of every face.
    """

    open_edges: int
    non_manifold_edges: int
    pair_faces: NDArray[np.int32]
    pair_same_direction: BoolArray
    edge_face_counts: NDArray[np.int32]

    @property
    def face_boundary_edges(self) -> IntArray:
        """(m,) int64 how many edges of each face are open or non-manifold."""
        counts: IntArray = np.count_nonzero(self.edge_face_counts != 2, axis=1).astype(np.int64)
        return counts


@dataclass(frozen=True)
class Orientation:
    """flip: (m,) bool faces to reverse; volume_mm3: signed volume of the mesh once they are reversed."""

    flip: BoolArray
    bodies: int
    non_orientable_bodies: int
    volume_mm3: float


def edge_topology(faces: IntArray, vertex_count: int) -> EdgeTopology:
    """Topology of an (m, 3) int64 face array without repeated indices in a face."""
    starts = faces.reshape(-1)
    ends = faces[:, [1, 2, 0]].reshape(-1)
    forward = starts < ends
    keys = np.minimum(starts, ends)
    keys *= vertex_count
    keys += np.maximum(starts, ends, out=ends)
    del ends
    order, sorted_keys = sort_keys(keys, vertex_count * vertex_count)
    del keys
    new_run = np.empty(len(order), dtype=bool)
    new_run[0] = True
    np.not_equal(sorted_keys[1:], sorted_keys[:-1], out=new_run[1:])
    del sorted_keys
    run_starts = np.flatnonzero(new_run)
    del new_run
    run_lengths = np.diff(run_starts, append=len(order))
    pairs = run_starts[run_lengths == 2]
    del run_starts
    first_edge = order[pairs]
    pairs += 1
    second_edge = order[pairs]
    del pairs
    pair_same_direction = forward[first_edge] == forward[second_edge]
    del forward
    pair_faces = np.empty((len(first_edge), 2), np.int32)
    np.floor_divide(first_edge, 3, out=pair_faces[:, 0], casting="unsafe")
    np.floor_divide(second_edge, 3, out=pair_faces[:, 1], casting="unsafe")
    del first_edge, second_edge
    edge_face_counts = np.empty(len(order), np.int32)
    edge_face_counts[order] = np.repeat(run_lengths.astype(np.int32), run_lengths)
    return EdgeTopology(
        open_edges=int(np.count_nonzero(run_lengths == 1)),
        non_manifold_edges=int(np.count_nonzero(run_lengths > 2)),
        pair_faces=pair_faces,
        pair_same_direction=pair_same_direction,
        edge_face_counts=edge_face_counts.reshape(-1, 3),
    )


def orient_bodies(vertices: FloatArray, faces: IntArray, topology: EdgeTopology) -> Orientation:
    """Faces to flip so each body is consistently wound and encloses positive volume (cavities negative)."""
    body, in_lower, non_orientable = _relative_orientation(topology, len(faces))
    faces_per_body = np.bincount(body)
    # Keep the majority's winding inside a body: the fewest faces change.
    keep_lower = 2 * np.bincount(body, weights=in_lower) >= faces_per_body
    flip = in_lower != keep_lower[body]
    del in_lower
    volumes = _body_volumes(vertices, faces, flip, body, len(faces_per_body))
    reverse = _bodies_to_reverse(vertices, faces, body, volumes, topology, faces_per_body)
    flip ^= reverse[body]
    volumes[reverse] *= -1.0
    return Orientation(flip, len(faces_per_body), non_orientable, float(volumes.sum()))


def _relative_orientation(topology: EdgeTopology, count: int) -> tuple[IntArray, BoolArray, int]:
    """Components of the doubled face graph.

    Returns body: (m,) int64 body of every face, numbered from 0; in_lower: (m,) bool whether the
    face as stored belongs to the lower-numbered of its body's two orientation classes; and the
    number of non-orientable bodies (whose faces are in neither class: in_lower is all False).

    Faces joined by edges whose windings agree first form patches wound alike (one graph on the
    faces, half the size of the doubled one); only the few edges whose windings disagree then link
    the patches, in a doubled graph of patches. Components are numbered by their lowest node in both
    graphs, so bodies and classes come out exactly as from the doubled face graph.
    """
    first, second = topology.pair_faces[:, 0], topology.pair_faces[:, 1]
    disagree = topology.pair_same_direction
    agree = ~disagree
    patches, patch = connected_components(count, first[agree], second[agree])
    del agree
    a, b = patch[first[disagree]], patch[second[disagree]]
    _, labels = connected_components(2 * patches, np.concatenate([a, a + patches]), np.concatenate([b + patches, b]))
    as_stored, flipped = labels[patch], labels[patch + patches]
    del patch
    body_label = np.minimum(as_stored, flipped)
    used = np.zeros(int(labels.max()) + 1, dtype=bool)
    used[body_label] = True
    body: IntArray = (np.cumsum(used) - 1)[body_label]
    non_orientable = int(np.count_nonzero(np.bincount(body, weights=as_stored == flipped)))
    return body, as_stored < flipped, non_orientable


def _body_volumes(vertices: FloatArray, faces: IntArray, flip: BoolArray, body: IntArray, bodies: int) -> FloatArray:
    """(b,) float64 mm^3 signed volume of each body, taken about the body's own centre.

    For a closed body the centre does not matter; for a body with a few holes its own centre keeps
    the sign meaningful.
    """
    faces_per_body = np.bincount(body, minlength=bodies)
    sums = [np.bincount(body, weights=np.take(vertices[:, k], faces[:, 0]), minlength=bodies) for k in range(3)]
    centre: FloatArray = np.stack(sums, axis=1) / faces_per_body[:, None]
    six_volumes = np.zeros(bodies)
    for chunk in chunks(len(faces)):
        offset = np.take(centre, body[chunk], axis=0)
        a, b, c = (np.take(vertices, faces[chunk, k], axis=0) - offset for k in range(3))
        determinant = (
            a[:, 0] * (b[:, 1] * c[:, 2] - b[:, 2] * c[:, 1])
            + a[:, 1] * (b[:, 2] * c[:, 0] - b[:, 0] * c[:, 2])
            + a[:, 2] * (b[:, 0] * c[:, 1] - b[:, 1] * c[:, 0])
        )
        determinant[flip[chunk]] *= -1.0
        six_volumes += np.bincount(body[chunk], weights=determinant, minlength=bodies)
    return six_volumes / 6.0


def _bodies_to_reverse(
    vertices: FloatArray,
    faces: IntArray,
    body: IntArray,
    volumes: FloatArray,
    topology: EdgeTopology,
    faces_per_body: IntArray,
) -> BoolArray:
    """(b,) bool bodies wound inside out.

    A model whose solids add up to a negative volume was exported inside out as a whole: every
    body is reversed. Then each solid that still has a negative volume is reversed too, unless it
    lies inside another solid: that is a void, meant to be wound inwards. Open scraps of surface
    only follow the whole-model decision.
    """
    boundary_per_body = np.bincount(body, weights=topology.face_boundary_edges, minlength=len(volumes))
    solid = (faces_per_body >= 4) & (boundary_per_body <= _MAX_BOUNDARY_RATIO * 3 * faces_per_body)
    inside_out = bool(volumes[solid].sum() < 0.0)
    reverse = np.full(len(volumes), inside_out)
    candidates = solid & ((-volumes if inside_out else volumes) < 0.0)
    if not candidates.any():
        return reverse
    face_low, face_high = _face_bounds(vertices, faces)
    low, high = _body_bounds(face_low, face_high, body, len(volumes))
    ray_tests = 0
    for candidate in np.flatnonzero(candidates):
        containers = solid & np.all(low <= low[candidate], axis=1) & np.all(high >= high[candidate], axis=1)
        containers[candidate] = False
        if containers.any():
            # Past _MAX_RAY_TESTS a body inside another's box is taken for a void without a ray.
            if ray_tests >= _MAX_RAY_TESTS:
                continue
            ray_tests += 1
            point = _sample_point(vertices, faces[body == candidate])
            reach = float(high[containers, 0].max()) - point[0]
            nearby = containers[body] & _near_ray(face_low, face_high, point, reach)
            if _crossings_per_body(vertices, faces, body, nearby, point, len(volumes)) % 2 == 1:
                continue  # a void inside a solid
        reverse[candidate] = not reverse[candidate]
    return reverse


def _face_bounds(vertices: FloatArray, faces: IntArray) -> tuple[Float32Array, Float32Array]:
    """(m, 3) float32 min and max corner of every face's box, rounded outwards (half the memory)."""
    low = np.empty((len(faces), 3), np.float32)
    high = np.empty((len(faces), 3), np.float32)
    for chunk in chunks(len(faces)):
        for axis in range(3):
            # Column-wise minimum: numpy's min(axis=1) over rows of three is several times slower.
            a, b, c = (np.take(vertices[:, axis], faces[chunk, corner]) for corner in range(3))
            low[chunk, axis] = np.nextafter(np.minimum(np.minimum(a, b), c).astype(np.float32), np.float32(-np.inf))
            high[chunk, axis] = np.nextafter(np.maximum(np.maximum(a, b), c).astype(np.float32), np.float32(np.inf))
    return low, high


def _body_bounds(
    face_low: Float32Array, face_high: Float32Array, body: IntArray, bodies: int
) -> tuple[Float32Array, Float32Array]:
    """(b, 3) min and max corner of every body's box."""
    order = np.argsort(body, kind="stable")
    starts = np.searchsorted(body[order], np.arange(bodies))
    low = np.empty((bodies, 3), np.float32)
    high = np.empty((bodies, 3), np.float32)
    for axis in range(3):
        low[:, axis] = np.minimum.reduceat(face_low[order, axis], starts)
        high[:, axis] = np.maximum.reduceat(face_high[order, axis], starts)
    return low, high


def _sample_point(vertices: FloatArray, faces: IntArray) -> FloatArray:
    """(3,) centre of the largest face: off every edge, and on no other body's surface if they only touch."""
    corners = np.take(vertices, faces, axis=0)
    areas = np.linalg.norm(np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]), axis=1)
    centre: FloatArray = corners[int(np.argmax(areas))].mean(axis=0)
    return centre


def _near_ray(face_low: Float32Array, face_high: Float32Array, point: FloatArray, reach_mm: float) -> BoolArray:
    """(m,) bool faces whose bounding box the ray from ``point`` can meet within reach_mm along X."""
    drift = _RAY[1:] / _RAY[0] * max(reach_mm, 0.0)
    near: BoolArray = (
        (face_high[:, 0] >= point[0])
        & (face_high[:, 1] >= point[1])
        & (face_low[:, 1] <= point[1] + drift[0])
        & (face_high[:, 2] >= point[2])
        & (face_low[:, 2] <= point[2] + drift[1])
    )
    return near


def _crossings_per_body(
    vertices: FloatArray, faces: IntArray, body: IntArray, selected: BoolArray, point: FloatArray, bodies: int
) -> int:
    """How many bodies the ray from ``point`` crosses an odd number of times (Moeller-Trumbore)."""
    corners = np.take(vertices, faces[selected], axis=0)
    edge1 = corners[:, 1] - corners[:, 0]
    edge2 = corners[:, 2] - corners[:, 0]
    p = np.cross(_RAY, edge2)
    det = np.einsum("ij,ij->i", edge1, p)
    with np.errstate(divide="ignore", invalid="ignore"):
        inverse_det = 1.0 / det
        offset = point - corners[:, 0]
        u = np.einsum("ij,ij->i", offset, p) * inverse_det
        q = np.cross(offset, edge1)
        v = (q @ _RAY) * inverse_det
        distance = np.einsum("ij,ij->i", edge2, q) * inverse_det
    hits = (det != 0.0) & (u >= 0.0) & (v >= 0.0) & (u + v <= 1.0) & (distance > 0.0)
    crossings = np.bincount(body[selected][hits], minlength=bodies)
    return int(np.count_nonzero(crossings % 2 == 1))
