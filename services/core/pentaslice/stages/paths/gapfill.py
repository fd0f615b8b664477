"""Single lines along the centre of regions too thin for a wall (a discrete medial axis).

The boundary is sampled every quarter line width; Voronoi edges between samples from opposite
sides of the region (not neighbours along the same ring) that lie inside it approximate its
medial axis. Each region's lines get one width: its area over its centreline length, capped at
a line width.
"""

from __future__ import annotations

from dataclasses import dataclass

import manifold3d as mf
import numpy as np
import shapely

from pentaslice.geometry.types import FloatArray, IntArray
from pentaslice.stages.paths.sections import inset, parts, rings, to_shapely


@dataclass(frozen=True)
class GapLine:
    points: FloatArray
    """(n, 2) float64 mm, open."""
    width_mm: float


def clean_gaps(gap: mf.CrossSection, min_feature_mm: float, min_area_mm2: float) -> list[mf.CrossSection]:
    """Pieces of ``gap`` wider than ``min_feature_mm`` (narrower ones are offset noise) and with at
    least ``min_area_mm2`` (smaller ones are corner slivers not worth a line)."""
    half = 0.5 * max(min_feature_mm, 1e-4)
    return [p for p in parts(inset(inset(gap, -half), half)) if p.area() >= min_area_mm2]


def _densify(ring: FloatArray, step_mm: float) -> FloatArray:
    closed = np.vstack([ring, ring[:1]])
    seg = np.diff(closed, axis=0)
    n = np.maximum(np.ceil(np.linalg.norm(seg, axis=1) / step_mm).astype(np.int64), 1)
    start = np.repeat(closed[:-1], n, axis=0)
    frac = (np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)) / np.repeat(n, n)
    out: FloatArray = start + frac[:, None] * np.repeat(seg, n, axis=0)
    return out


def _samples(regions: list[mf.CrossSection], step_mm: float) -> tuple[FloatArray, np.ndarray, np.ndarray, np.ndarray]:
    """Boundary samples with, per sample, its region, ring and position along the ring."""
    pts, region_ids, ring_ids, index = [], [], [], []
    ring_no = 0
    for r_id, region in enumerate(regions):
        for ring in rings(region):
            dense = _densify(ring, step_mm)
            pts.append(dense)
            region_ids.append(np.full(len(dense), r_id))
            ring_ids.append(np.full(len(dense), ring_no))
            index.append(np.arange(len(dense)))
            ring_no += 1
    return np.concatenate(pts), np.concatenate(region_ids), np.concatenate(ring_ids), np.concatenate(index)


def _circumcentres(tri: FloatArray) -> tuple[FloatArray, np.ndarray]:
    """Circumcentres of (t, 3, 2) float64 mm triangles, and which triangles are not degenerate."""
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    d = 2.0 * (a[:, 0] * (b[:, 1] - c[:, 1]) + b[:, 0] * (c[:, 1] - a[:, 1]) + c[:, 0] * (a[:, 1] - b[:, 1]))
    ok = np.abs(d) > 1e-12
    d = np.where(ok, d, 1.0)
    a2, b2, c2 = (a**2).sum(axis=1), (b**2).sum(axis=1), (c**2).sum(axis=1)
    ux = (a2 * (b[:, 1] - c[:, 1]) + b2 * (c[:, 1] - a[:, 1]) + c2 * (a[:, 1] - b[:, 1])) / d
    uy = (a2 * (c[:, 0] - b[:, 0]) + b2 * (a[:, 0] - c[:, 0]) + c2 * (b[:, 0] - a[:, 0])) / d
    return np.column_stack([ux, uy]), ok


def _medial_edges(regions: list[mf.CrossSection], step_mm: float) -> tuple[FloatArray, np.ndarray]:
    """Medial-axis segments ((e, 2, 2) float64 mm) and the region each lies in.

    The Voronoi edges are built as the duals of Delaunay edges (circumcentre to circumcentre of the
    two triangles sharing an edge), which is several times faster than qhull's own Voronoi.
    """
    pts, region_id, ring_id, index = _samples(regions, step_mm)
    if len(pts) < 4:
        return np.zeros((0, 2, 2)), np.zeros(0, dtype=np.int64)
    origin = pts.mean(axis=0)
    pts = pts - origin
    simplices, neighbours = _delaunay(pts)
    centres, ok = _circumcentres(pts[simplices])
    t = np.repeat(np.arange(len(simplices)), 3)
    k = np.tile(np.arange(3), len(simplices))
    other = neighbours.ravel()
    pair = (other > t) & ok[t] & ok[np.maximum(other, 0)]
    t, k, other = t[pair], k[pair], other[pair]
    p, q = simplices[t, (k + 1) % 3], simplices[t, (k + 2) % 3]
    ring_size = np.bincount(ring_id)[ring_id[p]]
    apart = np.abs(index[p] - index[q])
    apart = np.minimum(apart, ring_size - apart)
    keep = ((ring_id[p] != ring_id[q]) | (apart > 2)) & (region_id[p] == region_id[q])
    segs = np.stack([centres[t[keep]], centres[other[keep]]], axis=1) + origin
    owner = region_id[p[keep]]
    inside = shapely.contains_xy(to_shapely(_union(regions)), segs.reshape(-1, 2)).reshape(-1, 2).all(axis=1)
    return segs[inside], owner[inside]


def _delaunay(pts: FloatArray) -> tuple[IntArray, IntArray]:
    """GEOS's Delaunay triangulation of ``pts`` ((n, 2), distinct): (m, 3) corner indices, and (m, 3)
    the triangle across the edge opposite each corner (-1 on the hull).

    GEOS rather than qhull: scipy's import alone costs 0.4 s of start-up, in every process that plans
    a layer with gaps. GEOS hands the triangles back as polygons of the input coordinates, which are
    matched to their indices exactly.
    """
    triangles = shapely.get_parts(shapely.delaunay_triangles(shapely.multipoints(pts)))
    corners = shapely.get_coordinates(triangles).reshape(-1, 4, 2)[:, :3].reshape(-1, 2)
    count = len(pts)
    _, group = np.unique(np.concatenate([pts, corners]), axis=0, return_inverse=True)
    group = group.reshape(-1)
    point_of = np.empty(int(group.max()) + 1, dtype=np.int64)
    point_of[group[:count]] = np.arange(count)
    index = point_of[group[count:]]
    simplices = index.reshape(-1, 3)
    a, b = simplices[:, [1, 2, 0]].ravel(), simplices[:, [2, 0, 1]].ravel()
    edge = np.minimum(a, b) * count + np.maximum(a, b)
    by_edge = np.argsort(edge, kind="stable")
    same = np.flatnonzero(edge[by_edge][1:] == edge[by_edge][:-1])
    neighbours = np.full(len(edge), -1, dtype=np.int64)
    first, second = by_edge[same], by_edge[same + 1]
    neighbours[first], neighbours[second] = second // 3, first // 3
    return simplices, neighbours.reshape(-1, 3)


def _union(regions: list[mf.CrossSection]) -> mf.CrossSection:
    return regions[0] if len(regions) == 1 else mf.CrossSection.batch_boolean(regions, mf.OpType.Add)


def gap_lines(regions: list[mf.CrossSection], width_mm: float, min_length_mm: float) -> list[GapLine]:
    """Centrelines of thin regions, each at least ``min_length_mm`` long."""
    if not regions:
        return []
    segs, owner = _medial_edges(regions, step_mm=max(width_mm / 4.0, 0.01))
    lines: list[GapLine] = []
    for r_id, region in enumerate(regions):
        mine = segs[owner == r_id]
        if not len(mine):
            continue
        merged = shapely.line_merge(shapely.multilinestrings(mine))
        pieces = shapely.get_parts(shapely.simplify(merged, 0.01 * width_mm))
        lengths = shapely.length(pieces)
        total = float(lengths.sum())
        if total <= 0:
            continue
        width = min(width_mm, region.area() / total)
        for piece, length in zip(pieces, lengths, strict=True):
            if length >= min_length_mm:
                lines.append(GapLine(shapely.get_coordinates(piece), max(width, 0.1 * width_mm)))
    return lines
