"""Arc fitting: runs of >= 4 consecutive path points lying on a circle become one G2/G3 move.

Candidates are found for a whole layer at once: the circle through each three consecutive points must
pass within the tolerance of the next point and of the next chord. Each candidate run is then checked
as a whole: every point and every chord within the tolerance of the circle through its first, middle
and last point, angles advancing one way, at most half a turn. Runs that fail are halved and checked
again, all runs of a round together. Because the points advance monotonically around the centre and
stay within the tolerance of the circle, every point of the arc is within the tolerance of the original
polyline and every original point within the tolerance of the arc.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from pentaslice.geometry.types import FloatArray, IntArray

BoolArray = NDArray[np.bool_]

MIN_ARC_POINTS = 4
MIN_RADIUS_MM = 0.1
MAX_RADIUS_MM = 1000.0
MAX_SWEEP_RAD = np.pi * (1.0 + 1e-9)
"""Half a turn at most: an arc whose end nears its start would be ambiguous once rounded."""


@dataclass(frozen=True)
class ArcFit:
    """The moves a path becomes: ``kept`` ((m + 1,) int64) indices of the points that stay move ends;
    move j goes from point kept[j] to kept[j + 1] and is a line (``direction`` 0), a counter-clockwise
    arc (+1, G3) or a clockwise arc (-1, G2) about ``centre[j]`` ((m, 2) float64 mm, NaN for lines)."""

    kept: IntArray
    direction: IntArray
    centre: FloatArray


def _circumcircles(a: FloatArray, b: FloatArray, c: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Centres ((k, 2) mm), radii ((k,) mm, inf when collinear) and turn sign ((k,)) of triangles a, b, c."""
    u = b - a
    v = c - a
    cross = u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]
    uu = np.einsum("ij,ij->i", u, u)
    vv = np.einsum("ij,ij->i", v, v)
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = np.stack([v[:, 1] * uu - u[:, 1] * vv, u[:, 0] * vv - v[:, 0] * uu], axis=1) / (2.0 * cross)[:, None]
    radius = np.hypot(rel[:, 0], rel[:, 1])
    radius[~np.isfinite(radius)] = np.inf
    return a + rel, radius, np.sign(cross)


def _segment_distance(centre: FloatArray, a: FloatArray, b: FloatArray) -> FloatArray:
    """Distance ((k,) mm) from each centre to the nearest point of segment a-b.

    A chord bulges inwards most where it passes closest to the centre, so ``radius - distance`` is
    exactly how far the segment strays inside the circle (its ends are checked separately).
    """
    ab = b - a
    t = np.einsum("ij,ij->i", centre - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300)
    nearest = a + np.clip(t, 0.0, 1.0)[:, None] * ab
    distance: FloatArray = np.hypot(*(nearest - centre).T)
    return distance


def _candidate_runs(xy: FloatArray, breaks: BoolArray, tolerance_mm: float) -> tuple[IntArray, IntArray]:
    """First and last point index ((r,) int64 each) of runs that may lie on one circle, not sharing segments."""
    centre, radius, turn = _circumcircles(xy[:-3], xy[1:-2], xy[2:-1])
    ok = (radius >= MIN_RADIUS_MM) & (radius <= MAX_RADIUS_MM)
    with np.errstate(invalid="ignore"):  # collinear triples have no centre; their NaNs compare False
        ok &= np.abs(np.hypot(*(xy[3:] - centre).T) - radius) <= tolerance_mm
        ok &= radius - _segment_distance(centre, xy[2:-1], xy[3:]) <= tolerance_mm
    _, _, next_turn = _circumcircles(xy[1:-2], xy[2:-1], xy[3:])
    ok &= turn == next_turn
    ok &= ~(breaks[:-2] | breaks[1:-1] | breaks[2:])
    edges = np.diff(np.concatenate([[0], ok.astype(np.int8), [0]]))
    first = np.flatnonzero(edges == 1)
    last = np.flatnonzero(edges == -1) + 2
    if len(first) > 1:
        first[1:] = np.maximum(first[1:], last[:-1])
    keep = last - first + 1 >= MIN_ARC_POINTS
    return first[keep], last[keep]


def _check_ranges(
    xy: FloatArray, first: IntArray, last: IntArray, tolerance_mm: float
) -> tuple[BoolArray, FloatArray, FloatArray]:
    """For each range: whether it is one arc ((r,) bool), its centre ((r, 2) mm) and turn sign ((r,))."""
    middle = (first + last) // 2
    centre, radius, turn = _circumcircles(xy[first], xy[middle], xy[last])
    counts = last - first + 1
    offsets = np.concatenate([[0], np.cumsum(counts)[:-1]])
    owner = np.repeat(np.arange(len(first)), counts)
    index = np.arange(int(counts.sum())) - np.repeat(offsets, counts) + np.repeat(first, counts)
    rel = xy[index] - centre[owner]
    deviation = np.abs(np.hypot(rel[:, 0], rel[:, 1]) - radius[owner])
    seg_end = xy[np.minimum(index[:-1] + 1, len(xy) - 1)]
    chord_dev = radius[owner[:-1]] - _segment_distance(centre[owner[:-1]], xy[index[:-1]], seg_end)
    step = np.diff(np.arctan2(rel[:, 1], rel[:, 0]))
    step = (step + np.pi) % (2.0 * np.pi) - np.pi
    inside = owner[:-1] == owner[1:]
    # The last point of each range has no chord and no step inside it; make those neutral.
    chord_dev = np.where(inside, chord_dev, 0.0)
    backwards = np.where(inside, step * turn[owner[:-1]] <= 0.0, False)
    swept = np.where(inside, np.abs(step), 0.0)
    worst = np.maximum(np.maximum.reduceat(deviation, offsets), np.maximum.reduceat(np.append(chord_dev, 0.0), offsets))
    good = np.isfinite(radius) & (radius >= MIN_RADIUS_MM) & (radius <= MAX_RADIUS_MM) & (worst <= tolerance_mm)
    good &= np.add.reduceat(np.append(backwards, False).astype(np.int64), offsets) == 0
    good &= np.add.reduceat(np.append(swept, 0.0), offsets) <= MAX_SWEEP_RAD
    return good, centre, turn


def fit_arcs(xy: FloatArray, tolerance_mm: float, breaks: BoolArray | None = None) -> ArcFit:
    """Arcs along the points ``xy`` ((n, 2) float64 mm, no repeated consecutive points).

    ``breaks`` ((n - 1,) bool) marks segments that must stay lines, such as the jump from one path to
    the next when the paths of a whole layer are fitted in one call.
    """
    n = len(xy)
    lines = ArcFit(np.arange(n), np.zeros(max(n - 1, 0), dtype=np.int64), np.full((max(n - 1, 0), 2), np.nan))
    if n < MIN_ARC_POINTS:
        return lines
    if breaks is None:
        breaks = np.zeros(n - 1, dtype=bool)
    first, last = _candidate_runs(xy, breaks, tolerance_mm)
    accepted: list[tuple[IntArray, IntArray, FloatArray, FloatArray]] = []
    while len(first):
        with np.errstate(invalid="ignore"):  # a collinear first-middle-last triple has no centre: not an arc
            good, centre, turn = _check_ranges(xy, first, last, tolerance_mm)
        accepted.append((first[good], last[good], centre[good], turn[good]))
        split = ~good & (last - first + 1 >= 2 * MIN_ARC_POINTS - 1)
        middle = (first[split] + last[split]) // 2
        first = np.concatenate([first[split], middle])
        last = np.concatenate([middle, last[split]])
    if not accepted:
        return lines
    arc_first = np.concatenate([a[0] for a in accepted])
    arc_last = np.concatenate([a[1] for a in accepted])
    if len(arc_first) == 0:
        return lines
    interior = np.zeros(n + 1, dtype=np.int64)
    np.add.at(interior, arc_first + 1, 1)
    np.add.at(interior, arc_last, -1)
    kept = np.flatnonzero(np.cumsum(interior[:n]) == 0)
    arc_at = np.full(n, -1, dtype=np.int64)
    arc_at[arc_first] = np.arange(len(arc_first))
    which = arc_at[kept[:-1]]
    is_arc = which >= 0
    centres = np.concatenate([a[2] for a in accepted])
    turns = np.concatenate([a[3] for a in accepted])
    direction = np.where(is_arc, turns[which].astype(np.int64), 0)
    centre = np.where(is_arc[:, None], centres[which], np.nan)
    return ArcFit(kept, direction, centre)
