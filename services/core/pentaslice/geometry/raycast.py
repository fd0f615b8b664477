"""Grid ray casting along a direction: where parallel rays cross a triangle mesh.

Rays run along a build direction ``d`` through the centres of a square grid laid in the plane
across ``d``. A ray crossing a face that looks along ``d`` (``n . d > 0``) leaves the solid, a face
looking against it enters. Support is needed in every outside interval of a ray below its last
inside interval (down to the bed, the lowest point of the mesh along ``d``).

The grid is offset by irrational fractions of a cell so that ray centres almost never fall exactly
on a mesh edge (an axis-aligned box's diagonals included), which would count a crossing twice.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pentaslice.geometry.types import FloatArray, IntArray

_GRID_OFFSET = (0.3183098861837907, 0.6180339887498949)
"""Fractions of a cell the grid is shifted by in u and v (1/pi and the golden ratio)."""
_MIN_PROJECTED_AREA_MM2 = 1e-12


def frame(direction: FloatArray) -> FloatArray:
    """(3, 3) float64: rows u, v, d, an orthonormal right-handed frame whose third axis is ``direction``."""
    d = np.asarray(direction, dtype=np.float64)
    d = d / np.linalg.norm(d)
    helper = np.array([1.0, 0.0, 0.0]) if abs(d[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(helper, d)
    u /= np.linalg.norm(u)
    return np.array([u, np.cross(d, u), d])


@dataclass(frozen=True)
class GridHits:
    """Every crossing of a grid of rays with a mesh, in no particular order.

    cell: (k,) int64 flat ray index (``row * columns + column``); depth: (k,) float64 mm along the
    direction; leaving: (k,) bool, True where the ray leaves the solid. bed_mm is the lowest depth of
    the mesh, columns/rows the grid size, cell_mm its spacing.
    """

    cell: IntArray
    depth: FloatArray
    leaving: np.ndarray
    bed_mm: float
    columns: int
    rows: int
    cell_mm: float

    def sorted(self) -> SortedHits:
        """The hits ordered by ray then depth, with each ray's slice."""
        order = np.lexsort((self.depth, self.cell))
        cell = self.cell[order]
        rays, starts = np.unique(cell, return_index=True)
        return SortedHits(rays, np.append(starts, len(cell)), self.depth[order], self.leaving[order], self)


@dataclass(frozen=True)
class SortedHits:
    """Hits of ``rays`` (r,) int64: ray i owns ``depth[starts[i]:starts[i + 1]]`` (ascending, mm)."""

    rays: IntArray
    starts: IntArray
    depth: FloatArray
    leaving: np.ndarray
    grid: GridHits


def cast_grid(vertices: FloatArray, faces: IntArray, direction: FloatArray, cell_mm: float) -> GridHits:
    """Cast a grid of rays of spacing ``cell_mm`` along ``direction`` through the mesh.

    vertices: (n, 3) float64 mm; faces: (m, 3) int64, counter-clockwise seen from outside.
    """
    basis = frame(direction)
    u, v, depth = (np.ascontiguousarray(column) for column in (vertices @ basis.T).T)
    if len(u) == 0:
        empty = np.zeros(0)
        return GridHits(empty.astype(np.int64), empty, empty.astype(bool), 0.0, 0, 0, cell_mm)
    u0 = float(u.min()) - _GRID_OFFSET[0] * cell_mm
    v0 = float(v.min()) - _GRID_OFFSET[1] * cell_mm
    columns = int((float(u.max()) - u0) // cell_mm) + 1
    rows = int((float(v.max()) - v0) // cell_mm) + 1
    # Grid units: ray centres sit on integer points.
    grid_u = (u - u0) / cell_mm - 0.5
    grid_v = (v - v0) / cell_mm - 0.5
    corners = tuple(np.ascontiguousarray(faces[:, i]) for i in range(3))
    cell, hit_depth, leaving = _rasterise(grid_u, grid_v, depth, corners, columns)
    return GridHits(cell, hit_depth, leaving, float(depth.min()), columns, rows, cell_mm)


def _rasterise(
    grid_u: FloatArray, grid_v: FloatArray, depth: FloatArray, corners: tuple[IntArray, ...], columns: int
) -> tuple[IntArray, FloatArray, np.ndarray]:
    """Ray centres (integer grid points) inside each projected face, with the depth there.

    np.take on 1-D columns is several times faster than fancy-indexing (n, 2) rows, and most faces
    of a fine mesh cover no ray centre at all, so they are dropped before any further work.
    """
    au, bu, cu = (np.take(grid_u, c) for c in corners)
    av, bv, cv = (np.take(grid_v, c) for c in corners)
    low_u = np.ceil(np.minimum(np.minimum(au, bu), cu))
    low_v = np.ceil(np.minimum(np.minimum(av, bv), cv))
    span_u = np.floor(np.maximum(np.maximum(au, bu), cu)) - low_u + 1
    span_v = np.floor(np.maximum(np.maximum(av, bv), cv)) - low_v + 1
    keep = np.flatnonzero((span_u > 0) & (span_v > 0))
    au, bu, cu, av, bv, cv = (x[keep] for x in (au, bu, cu, av, bv, cv))
    twice_area = (bu - au) * (cv - av) - (bv - av) * (cu - au)
    flat = np.abs(twice_area) > _MIN_PROJECTED_AREA_MM2
    keep, twice_area = keep[flat], twice_area[flat]
    au, bu, cu, av, bv, cv = (x[flat] for x in (au, bu, cu, av, bv, cv))
    width = span_u[keep].astype(np.int64)
    count = width * span_v[keep].astype(np.int64)
    slot = np.repeat(np.arange(len(keep)), count)
    local = np.arange(len(slot)) - np.repeat(np.cumsum(count) - count, count)
    pu = low_u[keep][slot] + local % width[slot]
    pv = low_v[keep][slot] + local // width[slot]
    area = twice_area[slot]
    w_a = _edge(bu[slot], bv[slot], cu[slot], cv[slot], pu, pv) / area
    w_b = _edge(cu[slot], cv[slot], au[slot], av[slot], pu, pv) / area
    w_c = 1.0 - w_a - w_b
    inside = (w_a > 0) & (w_b > 0) & (w_c > 0)
    slot = slot[inside]
    pu, pv, w_a, w_b, w_c = (x[inside] for x in (pu, pv, w_a, w_b, w_c))
    face = keep[slot]
    hit_depth = (
        w_a * np.take(depth, corners[0][face])
        + w_b * np.take(depth, corners[1][face])
        + w_c * np.take(depth, corners[2][face])
    )
    cell = pv.astype(np.int64) * columns + pu.astype(np.int64)
    return cell, hit_depth, twice_area[slot] > 0


def _edge(su: FloatArray, sv: FloatArray, eu: FloatArray, ev: FloatArray, pu: FloatArray, pv: FloatArray) -> FloatArray:
    """Twice the signed area of (start, end, point): > 0 when the point is left of start -> end."""
    return (eu - su) * (pv - sv) - (ev - sv) * (pu - su)


def support_volume_fast(hits: GridHits) -> float:
    """mm^3 of support below the part: per ray, top - bed - inside length, summed over rays x cell area.

    Equal to :func:`support_volume` for a closed mesh (every outside stretch below the last exit is
    the ray's height above the bed minus the solid it crosses) without sorting the hits.
    """
    if len(hits.cell) == 0:
        return 0.0
    top = np.full(hits.columns * hits.rows, -np.inf)
    np.maximum.at(top, hits.cell, hits.depth)
    tops = top[np.isfinite(top)]
    inside = float(np.where(hits.leaving, hits.depth, -hits.depth).sum())
    return max(0.0, (float((tops - hits.bed_mm).sum()) - inside) * hits.cell_mm**2)


def support_intervals(hits: SortedHits) -> tuple[IntArray, FloatArray, FloatArray]:
    """Outside intervals below each ray's last exit: (ray (s,) int64, bottom (s,) mm, top (s,) mm).

    A ray's hits alternate enter/exit on a closed mesh; the stretch from the bed (or the previous
    exit) up to each entry needs support. Stray crossings of open meshes are read in depth order.
    """
    depth, leaving = hits.depth, hits.leaving
    ray_of_hit = np.repeat(np.arange(len(hits.rays)), np.diff(hits.starts))
    first = np.zeros(len(depth), dtype=bool)
    first[hits.starts[:-1]] = True
    below = np.where(first, hits.grid.bed_mm, np.roll(depth, 1))
    entry = ~leaving & (first | np.roll(leaving, 1))
    gap = entry & (depth - below > 0)
    return hits.rays[ray_of_hit[gap]], below[gap], depth[gap]


def support_volume(hits: SortedHits) -> float:
    """mm^3: the summed length of :func:`support_intervals` times the cell area."""
    _, bottom, top = support_intervals(hits)
    return float((top - bottom).sum()) * hits.grid.cell_mm**2


def cluster_vertices(vertices: FloatArray, faces: IntArray, cell_mm: float) -> tuple[FloatArray, IntArray]:
    """A coarser copy of the mesh: vertices in the same ``cell_mm`` cube merged to their mean.

    Faces that collapse are dropped. The surface stays closed where it was, so casts with rays much
    farther apart than ``cell_mm`` give nearly the same crossings for a fraction of the faces.
    Returns (vertices (n', 3) float64 mm, faces (m', 3) int64).
    """
    if len(vertices) == 0:
        return vertices, faces
    keys = np.floor((vertices - vertices.min(axis=0)) / cell_mm).astype(np.int64)
    size = keys.max(axis=0) + 1
    flat = (keys[:, 0] * size[1] + keys[:, 1]) * size[2] + keys[:, 2]
    _, cluster = np.unique(flat, return_inverse=True)
    counts = np.bincount(cluster).astype(np.float64)
    merged = np.column_stack([np.bincount(cluster, weights=vertices[:, i]) / counts for i in range(3)])
    remapped = cluster[faces]
    alive = (remapped[:, 0] != remapped[:, 1]) & (remapped[:, 1] != remapped[:, 2]) & (remapped[:, 0] != remapped[:, 2])
    return merged, remapped[alive]
