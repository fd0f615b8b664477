"""Parallel-line fill of a region by one vectorised scanline pass.

All lines of one direction are cut against every ring edge at once: each edge yields the
scanlines it crosses (half-open in the scan coordinate, so a line through a vertex is counted
once), the crossings are sorted along each scanline and paired inside/outside. This is the same
even-odd clip as ``shapely.intersection`` of a MultiLineString with the polygon, without
building geometries (about 15 times faster on 3DBenchy layers), and it keeps where each end lies
on the boundary (ring, edge, arc length), which the zigzag linker needs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pentaslice.geometry.types import FloatArray, IntArray


@dataclass(frozen=True)
class Boundary:
    """The rings of a region, concatenated.

    points: (m, 2) float64 mm; ring: (m,) int64 ring id per point; succ: (m,) int64 index of the
    next point of the same ring; arc_mm: (m,) float64 distance from the ring's first point;
    ring_length_mm: (r,) float64; ring_start, ring_count: (r,) int64 first point and point count
    of each ring.
    """

    points: FloatArray
    ring: IntArray
    succ: IntArray
    arc_mm: FloatArray
    ring_length_mm: FloatArray
    ring_start: IntArray
    ring_count: IntArray


def boundary(rings: list[FloatArray]) -> Boundary:
    counts = np.array([len(r) for r in rings], dtype=np.int64)
    points = np.concatenate(rings) if rings else np.zeros((0, 2))
    ring = np.repeat(np.arange(len(rings), dtype=np.int64), counts)
    start = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64) if rings else counts
    idx = np.arange(len(points), dtype=np.int64)
    succ = idx + 1
    if rings:
        succ[start + counts - 1] = start
    edge_len = np.linalg.norm(points[succ] - points, axis=1)
    cum = np.cumsum(edge_len) - edge_len
    arc = cum - np.repeat(cum[start], counts) if rings else cum
    ring_length = np.add.reduceat(edge_len, start) if rings else np.zeros(0)
    return Boundary(points, ring, succ, arc, ring_length, start, counts)


@dataclass(frozen=True)
class Hatch:
    """Segments of parallel lines inside a region.

    Crossing arrays have one entry per boundary crossing, sorted along scanlines, so crossings
    2j and 2j+1 are the two ends of segment j: xy (c, 2) float64 mm, line (c,) int64 scanline
    number, edge (c,) int64 boundary point index the crossing edge starts from, arc_mm (c,)
    float64 position along that ring. keep: (c // 2,) bool, False for segments shorter than the
    minimum length (their crossings still block links along the boundary).
    """

    boundary: Boundary
    xy: FloatArray
    line: IntArray
    edge: IntArray
    arc_mm: FloatArray
    keep: np.ndarray

    @property
    def segments(self) -> FloatArray:
        """(s, 2, 2) float64 mm: start and end of every kept segment."""
        out: FloatArray = self.xy.reshape(-1, 2, 2)[self.keep]
        return out


def hatch(bnd: Boundary, angle_deg: float, spacing_mm: float, phase_mm: float, min_length_mm: float) -> Hatch:
    """Lines at ``angle_deg`` through the points whose normal coordinate is phase + k * spacing."""
    theta = np.radians(angle_deg)
    normal = np.array([-np.sin(theta), np.cos(theta)])
    along = np.array([np.cos(theta), np.sin(theta)])
    v = bnd.points @ normal
    va, vb = v, v[bnd.succ]
    lo, hi = np.minimum(va, vb), np.maximum(va, vb)
    k_lo = np.ceil((lo - phase_mm) / spacing_mm).astype(np.int64)
    k_hi = np.ceil((hi - phase_mm) / spacing_mm).astype(np.int64)
    count = np.maximum(k_hi - k_lo, 0)
    edge = np.repeat(np.arange(len(v), dtype=np.int64), count)
    first = np.repeat(np.cumsum(count) - count, count)
    line = k_lo[edge] + (np.arange(len(edge), dtype=np.int64) - first)
    t = (phase_mm + line * spacing_mm - va[edge]) / (vb[edge] - va[edge])
    a, b = bnd.points[edge], bnd.points[bnd.succ[edge]]
    xy = a + t[:, None] * (b - a)
    order = np.lexsort((xy @ along, line))
    xy, line, edge, t = xy[order], line[order], edge[order], t[order]
    seg_len = np.linalg.norm(xy[1::2] - xy[0::2], axis=1)
    edge_len = np.linalg.norm(bnd.points[bnd.succ[edge]] - bnd.points[edge], axis=1)
    arc = bnd.arc_mm[edge] + t * edge_len
    return Hatch(bnd, xy, line, edge, arc, seg_len >= max(min_length_mm, 1e-9))
