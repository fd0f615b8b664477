"""Walls drawn straight across the air: a wall loop's stretch over a span runs anchor to anchor.

A strand laid over air is pulled taut between where it is held, so the bends a wall makes there are
not printed: they only split the bridge into short moves that each start from nothing. A scanned
part's outline ripples by a few tenths of a millimetre along its edges, and across a span its walls
would follow those ripples. So on a layer partly over air, each wall loop's run of vertices between
two vertices held from below (``hold.Hold.held``) is replaced by the straight line between the two held
vertices when that line crosses a span (some point of it lies more than ``SPAN_CLEARANCE_WIDTHS`` line
widths from anything under the layer) and no vertex of the run lies farther from it than
``SPAN_TOLERANCE_WIDTHS`` line widths. Where the run bends in towards the material by more than
``SPAN_OUTWARD_WIDTHS`` (a notch), the line bends round the vertices that stick in (a taut string), so
no wall leaves the outline. A shelf's edge stays as it is: the line joining its two ends
runs along the layer below, not across air, and the shelf's shape is printed. So do real shapes over
a span (a corner, a curved edge), which lie farther from the line.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import shapely

from pentaslice.geometry.types import FloatArray
from pentaslice.stages.paths.hold import Hold
from pentaslice.stages.paths.island import IslandPlan, with_walls
from pentaslice.stages.paths.ordering import Piece

SPAN_TOLERANCE_WIDTHS = 2.5
"""How far (in line widths) a dropped vertex may lie from the straight line that replaces it: a scan's
ripples (a few tenths of a mm) and the notch its surface leaves where a span meets a leg (0.7 mm on the
scanned pi_3mm, 0.3 mm lines) are within it."""

SPAN_OUTWARD_WIDTHS = 1.0
"""How far (in line widths) the straight line may pass outside the loop's own vertices where they bend
in: the loop lies half a width inside the outline, so over a span a wall's centre line may come half a
width past the outline, no more (a scan's ripples); deeper notches are walked round."""

SPAN_CLEARANCE_WIDTHS = 1.0
"""A line crosses a span when some point of it is this many line widths from what is under the layer."""


def straight_spans(islands: list[IslandPlan], hold: Hold) -> list[IslandPlan]:
    """``islands`` of a layer partly over air, with their wall loops straight across the air."""
    return with_walls(islands, lambda piece: _straightened(piece, hold))


def _straightened(piece: Piece, hold: Hold) -> Piece:
    if not piece.closed or len(piece.points) < 4:
        return piece
    pts = piece.points
    air = hold.over_air(pts)
    if not air.any():
        return piece
    held = hold.held(pts)
    if not held.any():
        return piece
    loop = _straight_loop(pts, held, air, hold, piece.width_mm)
    return piece if loop is None or len(loop) < 3 else replace(piece, points=loop)


def _straight_loop(
    pts: FloatArray, held: np.ndarray, air: np.ndarray, hold: Hold, width_mm: float
) -> FloatArray | None:
    """The loop with each run of vertices between held ones that crosses a span, and lies near the line
    joining the run's two held ends, replaced by that line; None when no run is. Where the run bends in
    towards the material (a notch), the line bends round it: the run becomes the taut path from end to
    end that keeps every one of its vertices on the outer side, so the wall stays inside the outline."""
    tolerance_mm, clearance_mm = SPAN_TOLERANCE_WIDTHS * width_mm, SPAN_CLEARANCE_WIDTHS * width_mm
    n = len(pts)
    shift = int(np.argmax(held))  # start the loop at a held vertex, so no run wraps round
    order = np.roll(np.arange(n), -shift)
    loose = np.flatnonzero(~held[order])
    if len(loose) == 0:
        return None
    starts = loose[np.concatenate([[True], np.diff(loose) > 1])]
    ends = loose[np.concatenate([np.diff(loose) > 1, [True]])] + 1
    pieces: list[FloatArray] = []
    done = 0
    for start, end in zip(starts.tolist(), ends.tolist(), strict=True):
        run = order[start:end]
        if not air[run].any():
            continue
        a, b = pts[order[start - 1]], pts[order[end % n]]
        if _farthest(pts[run], a, b) > tolerance_mm or hold.clearance(_along(a, b, width_mm)) <= clearance_mm:
            continue
        pieces += [pts[order[done:start]], _taut(pts[run], a, b, SPAN_OUTWARD_WIDTHS * width_mm)]
        done = end
    if not pieces:
        return None
    pieces.append(pts[order[done:]])
    return np.concatenate(pieces)


def _taut(points: FloatArray, a: FloatArray, b: FloatArray, slack_mm: float) -> FloatArray:
    """The vertices ((k, 2) mm, ends excluded) of the taut path from ``a`` to ``b`` with every one of
    ``points`` on or right of it (on the loop's outer side: loops keep their material on their left):
    the upper convex hull of the points seen from the line ``a`` -> ``b``; none (the straight line) when
    no point lies more than ``slack_mm`` left of that line."""
    d = (b - a) / max(float(np.linalg.norm(b - a)), 1e-12)
    rel = points - a
    s = rel @ np.array([-d[1], d[0]])
    if s.max() <= slack_mm:
        return np.zeros((0, 2))
    length = float((b - a) @ d)
    # in the chord's frame (along, left), points past the ends counted at the ends
    frame = np.column_stack([np.clip(rel @ d, 0.0, length), s])
    hull = shapely.convex_hull(shapely.multipoints(np.vstack([[0.0, 0.0], [length, 0.0], frame])))
    if not isinstance(hull, shapely.Polygon):
        return np.zeros((0, 2))
    corners = shapely.get_coordinates(hull.exterior)[:-1]
    upper = corners[corners[:, 1] > 0.0]
    # the hull's corners are the input coordinates themselves: look the points up by them
    index = {(float(t), float(v)): i for i, (t, v) in enumerate(frame)}
    taut: FloatArray = points[[index[(float(t), float(v))] for t, v in upper[np.argsort(upper[:, 0])]]]
    return taut


def _along(a: FloatArray, b: FloatArray, step_mm: float) -> FloatArray:
    """Points ((k, 2) mm) along the segment ``a``-``b``, at most ``step_mm`` apart, ends included."""
    count = max(2, int(np.ceil(float(np.linalg.norm(b - a)) / step_mm)) + 1)
    t = np.linspace(0.0, 1.0, count)[:, None]
    out: FloatArray = a + t * (b - a)
    return out


def _farthest(points: FloatArray, a: FloatArray, b: FloatArray) -> float:
    """The largest distance from ``points`` ((k, 2) mm) to the segment ``a``-``b``."""
    return float(shapely.distance(shapely.linestrings([a, b]), shapely.points(points)).max())
