"""Walls drawn straight across the air: a wall loop's stretch over a span runs anchor to anchor.

A strand laid over air is pulled taut between where it is held, so the bends a wall makes there are
not printed: they only split the bridge into short moves that each start from nothing. A scanned
part's outline ripples by a few tenths of a millimetre along its edges, and across a span its walls
would follow those ripples. So on a layer partly over air, each wall loop's run of vertices between
two vertices held from below (``hold.Hold.held``) is replaced by the straight line between the two held
vertices when that line crosses a span (some point of it lies more than ``SPAN_CLEARANCE_WIDTHS`` line
widths from anything under the layer) and no vertex of the run lies farther from it than
``SPAN_TOLERANCE_WIDTHS`` line widths. A shelf's edge stays as it is: the line joining its two ends
runs along the layer below, not across air, and the shelf's shape is printed. So do real shapes over
a span (a corner, a curved edge), which lie farther from the line.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from pentaslice.geometry.types import FloatArray
from pentaslice.stages.paths.hold import Hold
from pentaslice.stages.paths.island import IslandPlan
from pentaslice.stages.paths.ordering import Piece

SPAN_TOLERANCE_WIDTHS = 2.5
"""How far (in line widths) a dropped vertex may lie from the straight line that replaces it: a scan's
ripples (a few tenths of a mm) and the notch its surface leaves where a span meets a leg (0.7 mm on the
scanned pi_3mm, 0.3 mm lines) are within it."""

SPAN_CLEARANCE_WIDTHS = 1.0
"""A line crosses a span when some point of it is this many line widths from what is under the layer."""


def straight_spans(islands: list[IslandPlan], hold: Hold) -> list[IslandPlan]:
    """``islands`` of a layer partly over air, with their wall loops straight across the air."""
    out = []
    for island in islands:
        levels = tuple(tuple(_straightened(piece, hold) for piece in level) for level in island.wall_levels)
        out.append(replace(island, wall_levels=levels))
    return out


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
    keep = ~_dropped(pts, held, air, hold, piece.width_mm)
    if keep.all() or keep.sum() < 3:
        return piece
    return replace(piece, points=pts[keep])


def _dropped(pts: FloatArray, held: np.ndarray, air: np.ndarray, hold: Hold, width_mm: float) -> np.ndarray:
    """(n,) bool: the vertices of runs between held vertices that cross a span and lie near the line
    joining the run's two held ends (the loop is cyclic)."""
    tolerance_mm, clearance_mm = SPAN_TOLERANCE_WIDTHS * width_mm, SPAN_CLEARANCE_WIDTHS * width_mm
    n = len(pts)
    shift = int(np.argmax(held))  # start the loop at a held vertex, so no run wraps round
    order = np.roll(np.arange(n), -shift)
    h = held[order]
    loose = np.flatnonzero(~h)
    dropped = np.zeros(n, dtype=bool)
    if len(loose) == 0:
        return dropped
    starts = loose[np.concatenate([[True], np.diff(loose) > 1])]
    ends = loose[np.concatenate([np.diff(loose) > 1, [True]])] + 1
    for start, end in zip(starts.tolist(), ends.tolist(), strict=True):
        run = order[start:end]
        if not air[run].any():
            continue
        a, b = pts[order[start - 1]], pts[order[end % n]]
        if _farthest(pts[run], a, b) <= tolerance_mm and hold.clearance(_along(a, b, width_mm)) > clearance_mm:
            dropped[run] = True
    return dropped


def _along(a: FloatArray, b: FloatArray, step_mm: float) -> FloatArray:
    """Points ((k, 2) mm) along the segment ``a``-``b``, at most ``step_mm`` apart, ends included."""
    count = max(2, int(np.ceil(float(np.linalg.norm(b - a)) / step_mm)) + 1)
    t = np.linspace(0.0, 1.0, count)[:, None]
    out: FloatArray = a + t * (b - a)
    return out


def _farthest(points: FloatArray, a: FloatArray, b: FloatArray) -> float:
    """The largest distance from ``points`` ((k, 2) mm) to the segment ``a``-``b``."""
    ab = b - a
    length2 = float(ab @ ab)
    t = np.zeros(len(points)) if length2 == 0.0 else np.clip((points - a) @ ab / length2, 0.0, 1.0)
    gap = points - (a + t[:, None] * ab)
    return float(np.sqrt(np.einsum("ij,ij->i", gap, gap).max()))
