"""Grid ray casting along a direction: where parallel rays cross a triangle mesh.

Rays run along a build direction ``d`` through the centres of a square grid laid in the plane
across ``d``. A ray crossing a face that looks along ``d`` (``n . d > 0``) leaves the solid, a face
looking against it enters. Support is needed in every outside interval of a ray below its last
inside interval (down to the bed, the lowest point of the mesh along ``d``); with an overhang
threshold, only in those below an entering face steeper than it (:func:`support_intervals`).

A ray centre exactly on an edge shared by two faces crosses one of them, not both or neither (see
:func:`_rasterise`). The grid is also offset by irrational fractions of a cell so that centres
almost never fall exactly on a vertex or an edge (an axis-aligned box's diagonals included).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from pentaslice.geometry.types import FloatArray, IntArray

_GRID_OFFSET = (0.3183098861837907, 0.6180339887498949)
"""Fractions of a cell the grid is shifted by in u and v (1/pi and the golden ratio)."""
_MIN_PROJECTED_AREA_MM2 = 1e-12
_AT_ANGLE_TOLERANCE = 1e-5
"""Margin of :func:`overhang_limit` (~0.001 degree): above float32 and float64 rounding of unit normals."""


def frame(direction: FloatArray) -> FloatArray:
    """(3, 3) float64: rows u, v, d, an orthonormal right-handed frame whose third axis is ``direction``.

    Plain float arithmetic: np.cross and np.linalg.norm on 3-vectors cost more in call overhead
    than the orientation stage's casts spend on some small parts.
    """
    x, y, z = (float(c) for c in np.asarray(direction, dtype=np.float64).reshape(3))
    length = math.sqrt(x * x + y * y + z * z)
    x, y, z = x / length, y / length, z / length
    # u = helper x d, with helper X unless d is nearly along X.
    ux, uy, uz = (0.0, -z, y) if abs(x) < 0.9 else (z, 0.0, -x)
    length = math.sqrt(ux * ux + uy * uy + uz * uz)
    ux, uy, uz = ux / length, uy / length, uz / length
    return np.array([[ux, uy, uz], [y * uz - z * uy, z * ux - x * uz, x * uy - y * ux], [x, y, z]])


@dataclass(frozen=True)
class GridHits:
    """Every crossing of a grid of rays with a mesh, in no particular order.

    cell: (k,) int64 flat ray index (``row * columns + column``); depth: (k,) float64 mm along the
    direction; leaving: (k,) bool, True where the ray leaves the solid; face: (k,) int64 the face
    crossed. bed_mm is the lowest depth of the mesh, columns/rows the grid size, cell_mm its spacing;
    ray (column c, row r) runs through ``origin_uv + (c, r) * cell_mm`` in the (u, v) plane of the frame.
    """

    cell: IntArray
    depth: FloatArray
    leaving: np.ndarray
    bed_mm: float
    columns: int
    rows: int
    cell_mm: float
    face: IntArray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    origin_uv: tuple[float, float] = (0.0, 0.0)

    def sorted(self) -> SortedHits:
        """The hits ordered by ray then depth, with each ray's slice."""
        order = np.lexsort((self.depth, self.cell))
        cell = self.cell[order]
        # Each ray's first hit in the sorted order (np.unique would hash them all again).
        starts = np.flatnonzero(np.diff(cell, prepend=-1))
        rays = cell[starts]
        face = self.face[order] if len(self.face) == len(order) else self.face
        return SortedHits(rays, np.append(starts, len(cell)), self.depth[order], self.leaving[order], self, face)


@dataclass(frozen=True)
class SortedHits:
    """Hits of ``rays`` (r,) int64: ray i owns ``depth[starts[i]:starts[i + 1]]`` (ascending, mm)."""

    rays: IntArray
    starts: IntArray
    depth: FloatArray
    leaving: np.ndarray
    grid: GridHits
    face: IntArray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))


def cast_grid(
    vertices: FloatArray, faces: IntArray, direction: FloatArray, cell_mm: float, basis: FloatArray | None = None
) -> GridHits:
    """Cast a grid of rays of spacing ``cell_mm`` along ``direction`` through the mesh.

    vertices: (n, 3) float64 mm; faces: (m, 3) int64, counter-clockwise seen from outside. basis:
    the (3, 3) frame whose rows are u, v, direction (default :func:`frame`); pass the identity to
    cast straight up with the grid's columns along X and rows along Y.
    """
    basis = frame(direction) if basis is None else np.asarray(basis, dtype=np.float64)
    u, v, depth = (_along(vertices, axis) for axis in basis)
    if len(u) == 0:
        empty = np.zeros(0)
        return GridHits(empty.astype(np.int64), empty, empty.astype(bool), 0.0, 0, 0, cell_mm, empty.astype(np.int64))
    u0 = float(u.min()) - _GRID_OFFSET[0] * cell_mm
    v0 = float(v.min()) - _GRID_OFFSET[1] * cell_mm
    columns = int((float(u.max()) - u0) // cell_mm) + 1
    rows = int((float(v.max()) - v0) // cell_mm) + 1
    # Grid units: ray centres sit on integer points.
    grid_u = (u - u0) / cell_mm - 0.5
    grid_v = (v - v0) / cell_mm - 0.5
    corners = tuple(np.ascontiguousarray(faces[:, i]) for i in range(3))
    cell, hit_depth, leaving, face = _rasterise(grid_u, grid_v, depth, corners, columns)
    origin = (u0 + 0.5 * cell_mm, v0 + 0.5 * cell_mm)
    return GridHits(cell, hit_depth, leaving, float(depth.min()), columns, rows, cell_mm, face, origin)


def _along(points: FloatArray, axis: FloatArray) -> FloatArray:
    """(n,) float64 ``points @ axis`` of (n, 3) points, as three plain passes.

    Not matmul: OpenBLAS threads even this thin product, which runs several times slower while
    another process keeps the other core busy (the orientation stage casts hundreds of times).
    """
    x, y, z = (float(c) for c in axis)
    out: FloatArray = points[:, 0] * x
    out += points[:, 1] * y
    out += points[:, 2] * z
    return out


def _rasterise(
    grid_u: FloatArray, grid_v: FloatArray, depth: FloatArray, corners: tuple[IntArray, ...], columns: int
) -> tuple[IntArray, FloatArray, np.ndarray, IntArray]:
    """Ray centres (integer grid points) inside each projected face, with the depth there.

    Scanline: each face is cut along the grid rows it spans and only the centres between its two
    edges on each row are produced (a bounding box would try several times as many on long thin
    faces). A centre belongs to a face when ``row in [v_low, v_high)`` and ``column in [u_left,
    u_right)``; an edge's crossing with a row is computed by a formula symmetric in its endpoints,
    so two faces sharing an edge compute it bit for bit alike and a centre on it belongs to exactly
    one of them. np.take on 1-D columns is several times faster than fancy-indexing (n, 2) rows,
    and most faces of a fine mesh cover no centre at all, so they are dropped first.
    """
    au, bu, cu = (np.take(grid_u, c) for c in corners)
    av, bv, cv = (np.take(grid_v, c) for c in corners)
    low_v = np.ceil(np.minimum(np.minimum(av, bv), cv))
    row_count = np.ceil(np.maximum(np.maximum(av, bv), cv)) - low_v
    column_span = np.ceil(np.maximum(np.maximum(au, bu), cu)) - np.ceil(np.minimum(np.minimum(au, bu), cu))
    keep = np.flatnonzero((row_count > 0) & (column_span > 0))
    au, bu, cu, av, bv, cv = (x[keep] for x in (au, bu, cu, av, bv, cv))
    twice_area = (bu - au) * (cv - av) - (bv - av) * (cu - au)
    flat = np.abs(twice_area) > _MIN_PROJECTED_AREA_MM2
    keep, twice_area = keep[flat], twice_area[flat]
    au, bu, cu, av, bv, cv = (x[flat] for x in (au, bu, cu, av, bv, cv))
    # Corners ordered by v (low, mid, high): the long edge low-high spans every row, low-mid the
    # rows below mid and mid-high the rest.
    (lu, lv), (mu, mv), (hu, hv) = _by_v((au, av), (bu, bv), (cu, cv))
    rows = row_count[keep].astype(np.int64)
    slot = np.repeat(np.arange(len(keep)), rows)
    v: FloatArray = np.add(low_v[keep][slot], np.arange(len(slot)) - np.repeat(np.cumsum(rows) - rows, rows))
    long_u = _crossing(lu[slot], lv[slot], hu[slot], hv[slot], v)
    upper = v >= mv[slot]
    short_u = _crossing(
        np.where(upper, mu[slot], lu[slot]),
        np.where(upper, mv[slot], lv[slot]),
        np.where(upper, hu[slot], mu[slot]),
        np.where(upper, hv[slot], mv[slot]),
        v,
    )
    first = np.ceil(np.minimum(long_u, short_u))
    count = np.maximum(np.ceil(np.maximum(long_u, short_u)) - first, 0.0).astype(np.int64)
    row = np.repeat(np.arange(len(slot)), count)
    pu = first[row] + (np.arange(len(row)) - np.repeat(np.cumsum(count) - count, count))
    pv = v[row]
    hit_slot = slot[row]
    face = keep[hit_slot]
    # Depth on the face's plane, from corner a: d = d_a + (pu - u_a) dd/du + (pv - v_a) dd/dv.
    da, db, dc = (np.take(depth, c[keep]) for c in corners)
    du = ((db - da) * (cv - av) - (dc - da) * (bv - av)) / twice_area
    dv = ((dc - da) * (bu - au) - (db - da) * (cu - au)) / twice_area
    hit_depth = da[hit_slot] + (pu - au[hit_slot]) * du[hit_slot] + (pv - av[hit_slot]) * dv[hit_slot]
    cell = pv.astype(np.int64) * columns + pu.astype(np.int64)
    return cell, hit_depth, twice_area[hit_slot] > 0, face


def _by_v(*corners: tuple[FloatArray, FloatArray]) -> list[tuple[FloatArray, FloatArray]]:
    """The three (u, v) corner columns of each face reordered so that v ascends (a sorting network)."""
    ordered = list(corners)
    for i, j in ((0, 1), (1, 2), (0, 1)):
        (iu, iv), (ju, jv) = ordered[i], ordered[j]
        swap = jv < iv
        ordered[i] = (np.where(swap, ju, iu), np.where(swap, jv, iv))
        ordered[j] = (np.where(swap, iu, ju), np.where(swap, iv, jv))
    return ordered


def _crossing(pu: FloatArray, pv: FloatArray, qu: FloatArray, qv: FloatArray, v: FloatArray) -> FloatArray:
    """u where edge p-q crosses the row at v: ``(p_u (q_v - v) + q_u (v - p_v)) / (q_v - p_v)``.

    Swapping p and q negates every term exactly, so the result is the same bits either way round.
    """
    with np.errstate(divide="ignore", invalid="ignore"):
        out: FloatArray = (pu * (qv - v) + qu * (v - pv)) / (qv - pv)
    return out


def overhang_limit(overhang_angle_deg: float) -> float:
    """The ``n . d`` below which an entering face needs support: ``-sin(angle)``.

    The angle is measured from vertical, as support.overhang_angle_deg is: a wall (``n . d = 0``)
    never needs support, a ceiling (``n . d = -1``) always, and a face tilted less than the angle
    from vertical is a self-supporting slope. A face at the angle itself (a CAD chamfer) is one too,
    whatever the rounding of its normal: the limit sits _AT_ANGLE_TOLERANCE below ``-sin(angle)``.
    """
    return -float(np.sin(np.radians(overhang_angle_deg))) - _AT_ANGLE_TOLERANCE


def support_volume_fast(hits: GridHits, entry_normal_dot: FloatArray | None = None, limit: float = 0.0) -> float:
    """mm^3 of support below the part: :func:`support_volume` for a closed mesh, mostly without sorting.

    Without ``entry_normal_dot``: per ray, top - bed - inside length, summed over rays x cell area
    (on a closed mesh every outside stretch below the last exit is the ray's height above the bed
    minus the solid it crosses). With it, only the stretches below an entering face steeper than
    ``limit`` count (see :func:`support_intervals`): rays whose entries all count telescope the same
    way, rays with none add nothing, and only the rays with both kinds are sorted.
    """
    if len(hits.cell) == 0:
        return 0.0
    if entry_normal_dot is None:
        top = np.full(hits.columns * hits.rows, -np.inf)
        np.maximum.at(top, hits.cell, hits.depth)
        tops = top[np.isfinite(top)]
        inside = float(np.where(hits.leaving, hits.depth, -hits.depth).sum())
        return max(0.0, (float((tops - hits.bed_mm).sum()) - inside) * hits.cell_mm**2)
    size = hits.columns * hits.rows
    steep = _steep_entries(hits.face, hits.leaving, entry_normal_dot, limit)
    entries = np.bincount(hits.cell[~hits.leaving], minlength=size)
    steep_entries = np.bincount(hits.cell[steep], minlength=size)
    every = (steep_entries == entries) & (entries > 0)
    volume = 0.0
    if every.any():
        # On a closed mesh a ray's hits alternate enter/exit from the bed up, so the stretches
        # below its entries add up to its top - bed - the length inside.
        top = np.full(size, -np.inf)
        np.maximum.at(top, hits.cell, hits.depth)
        within = np.bincount(hits.cell, weights=np.where(hits.leaving, hits.depth, -hits.depth), minlength=size)
        volume += float((top[every] - hits.bed_mm - within[every]).sum())
    mixed = (steep_entries > 0) & (steep_entries < entries)
    if mixed.any():
        own = np.flatnonzero(mixed[hits.cell])
        _, bottom, top_mm = support_intervals(_sorted_subset(hits, own), entry_normal_dot, limit)
        volume += float((top_mm - bottom).sum())
    return max(0.0, volume * hits.cell_mm**2)


def _sorted_subset(hits: GridHits, own: IntArray) -> SortedHits:
    """The hits ``own`` ordered by ray then depth, like :meth:`GridHits.sorted` (ties in any order).

    One argsort of ``ray x span + depth`` (float64 keeps ~1e-8 mm of depth for 10^5 rays) rather
    than a two-key lexsort: several times faster.
    """
    cell, depth = hits.cell[own], hits.depth[own]
    low = float(depth.min())
    span = 2.0 * (float(depth.max()) - low) + 1.0
    order = np.argsort(cell * span + (depth - low))
    cell = cell[order]
    starts = np.flatnonzero(np.diff(cell, prepend=-1))
    part = GridHits(cell, depth[order], hits.leaving[own][order], hits.bed_mm, hits.columns, hits.rows, hits.cell_mm)
    return SortedHits(cell[starts], np.append(starts, len(cell)), part.depth, part.leaving, part, hits.face[own][order])


def support_intervals(
    hits: SortedHits, entry_normal_dot: FloatArray | None = None, limit: float = 0.0
) -> tuple[IntArray, FloatArray, FloatArray]:
    """Outside intervals below each ray's last exit: (ray (s,) int64, bottom (s,) mm, top (s,) mm).

    A ray's hits alternate enter/exit on a closed mesh; the stretch from the bed (or the previous
    exit) up to each entry needs support. Stray crossings of open meshes are read in depth order.
    entry_normal_dot: (m,) float64 per face of the cast mesh, its unit normal . the cast direction
    (``normals[:, 2]`` for a cast straight up); when given, only the stretches below an entering
    face with ``entry_normal_dot < limit`` are kept: ``limit = overhang_limit(angle)`` keeps those
    under overhangs steeper than the threshold, so self-supporting slopes get none.
    """
    gap, below, _ = entry_stretches(hits, entry_normal_dot, limit)
    ray_of_hit = np.repeat(np.arange(len(hits.rays)), np.diff(hits.starts))
    return hits.rays[ray_of_hit[gap]], below[gap], hits.depth[gap]


def entry_stretches(
    hits: SortedHits, entry_normal_dot: FloatArray | None = None, limit: float = 0.0
) -> tuple[np.ndarray, FloatArray, np.ndarray]:
    """Which hits have a stretch of air needing support below them, per hit: (needs (k,) bool,
    below (k,) mm the depth the stretch starts from, first (k,) bool the ray's lowest hit, whose
    stretch starts on the bed). ``entry_normal_dot``/``limit`` as in :func:`support_intervals`."""
    depth, leaving = hits.depth, hits.leaving
    first = np.zeros(len(depth), dtype=bool)
    first[hits.starts[:-1]] = True
    below = np.where(first, hits.grid.bed_mm, np.roll(depth, 1))
    entry = ~leaving & (first | np.roll(leaving, 1))
    gap = entry & (depth - below > 0)
    if entry_normal_dot is not None:
        gap &= _steep_entries(hits.face, leaving, entry_normal_dot, limit)
    return gap, below, first


def _steep_entries(face: IntArray, leaving: np.ndarray, entry_normal_dot: FloatArray, limit: float) -> np.ndarray:
    """(k,) bool: hits entering the solid through a face whose ``entry_normal_dot`` is below ``limit``."""
    if len(face) != len(leaving):
        raise ValueError("these hits do not record the faces they cross; cast them with cast_grid")
    return ~leaving & (np.take(entry_normal_dot, face) < limit)


def support_footprint(hits: GridHits, entry_normal_dot: FloatArray | None = None, limit: float = 0.0) -> IntArray:
    """(f,) int64 flat indices of the rays that stand on the bed: their lowest hit enters the solid.

    There the part rests on the bed itself, or on support built from the bed up (with
    ``entry_normal_dot``/``limit`` as in :func:`support_intervals`, only through a face steeper
    than the threshold: a ray first meeting a self-supporting slope gets no support and stands on
    nothing). No sorting: each ray's lowest depth is found by a scatter-minimum.
    """
    if len(hits.cell) == 0:
        return np.zeros(0, dtype=np.int64)
    lowest = np.full(hits.columns * hits.rows, np.inf)
    np.minimum.at(lowest, hits.cell, hits.depth)
    entering = (
        ~hits.leaving if entry_normal_dot is None else _steep_entries(hits.face, hits.leaving, entry_normal_dot, limit)
    )
    standing = np.zeros(hits.columns * hits.rows, dtype=bool)
    standing[hits.cell[entering & (hits.depth == lowest[hits.cell])]] = True
    return np.flatnonzero(standing)


def support_volume(hits: SortedHits, entry_normal_dot: FloatArray | None = None, limit: float = 0.0) -> float:
    """mm^3: the summed length of :func:`support_intervals` (same arguments) times the cell area."""
    _, bottom, top = support_intervals(hits, entry_normal_dot, limit)
    return float((top - bottom).sum()) * hits.grid.cell_mm**2


def cluster_vertices(vertices: FloatArray, faces: IntArray, cell_mm: float) -> tuple[FloatArray, IntArray]:
    """A coarser copy of the mesh: vertices in the same ``cell_mm`` cube merged to their mean.

    Faces that collapse are dropped. The surface stays closed where it was, so casts with rays much
    farther apart than ``cell_mm`` give nearly the same crossings for a fraction of the faces.
    Returns (vertices (n', 3) float64 mm, faces (m', 3) int64).
    """
    merged, kept, _ = cluster_mesh(vertices, faces, cell_mm)
    return merged, kept


def cluster_mesh(vertices: FloatArray, faces: IntArray, cell_mm: float) -> tuple[FloatArray, IntArray, IntArray]:
    """:func:`cluster_vertices`, with the (m',) int64 index of the input face each kept face comes from.

    The source faces' normals are the surface's own, where a clustered face can be tilted by up to
    the cluster size over its (short) length.
    """
    if len(vertices) == 0:
        return vertices, faces, np.zeros(0, dtype=np.int64)
    keys = np.floor((vertices - vertices.min(axis=0)) / cell_mm).astype(np.int64)
    size = keys.max(axis=0) + 1
    flat = (keys[:, 0] * size[1] + keys[:, 1]) * size[2] + keys[:, 2]
    _, cluster = np.unique(flat, return_inverse=True)
    counts = np.bincount(cluster).astype(np.float64)
    merged = np.column_stack([np.bincount(cluster, weights=vertices[:, i]) / counts for i in range(3)])
    remapped = cluster[faces]
    alive = (remapped[:, 0] != remapped[:, 1]) & (remapped[:, 1] != remapped[:, 2]) & (remapped[:, 0] != remapped[:, 2])
    return merged, remapped[alive], np.flatnonzero(alive)
