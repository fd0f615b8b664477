"""Parallel hatch lines filling an island, by even-odd scanline crossing of its loop edges.

Every edge is crossed by the scanlines in its half-open y range [y_low, y_high), so a vertex
shared by two edges is counted exactly once and every scanline crosses a closed ring an even
number of times: sorted crossings pair up into inside segments with no point-in-polygon test.
"""

from __future__ import annotations

import math

import numpy as np

from pentaslice.geometry.types import FloatArray, Island
from pentaslice_contracts import SettingsError

_MIN_SEGMENT_MM = 1e-9


def hatch_island(island: Island, spacing_mm: float, angle_deg: float) -> FloatArray:
    """(n, 2, 2) float64 mm: start and end of each hatch line inside ``island``.

    Lines run at ``angle_deg`` (counter-clockwise from +x) on a global grid of ``spacing_mm``
    (offset by half a spacing, so axis-aligned edges at round coordinates are not grazed), and
    alternate direction from one line to the next so they can be scanned back and forth.
    """
    if spacing_mm <= 0:
        raise SettingsError(f"hatch spacing must be positive, got {spacing_mm} mm")
    theta = math.radians(angle_deg)
    cos, sin = math.cos(theta), math.sin(theta)
    # to_frame rotates by -theta, so the hatch direction becomes +x and scanlines are horizontal
    to_frame = np.array([[cos, -sin], [sin, cos]])
    starts, ends = _edges(island)
    segments = _scan(starts @ to_frame, ends @ to_frame, spacing_mm)
    rotated_back: FloatArray = segments @ to_frame.T
    return rotated_back


def _edges(island: Island) -> tuple[FloatArray, FloatArray]:
    rings = [loop.points for loop in island.loops]
    starts = np.concatenate(rings)
    ends = np.concatenate([np.roll(ring, -1, axis=0) for ring in rings])
    return starts, ends


def _scan(starts: FloatArray, ends: FloatArray, spacing_mm: float) -> FloatArray:
    """Horizontal hatch segments at y = (k + 0.5) * spacing inside the rings made of these edges."""
    y_low = np.minimum(starts[:, 1], ends[:, 1])
    y_high = np.maximum(starts[:, 1], ends[:, 1])
    first = np.ceil(y_low / spacing_mm - 0.5).astype(np.int64)
    past = np.ceil(y_high / spacing_mm - 0.5).astype(np.int64)
    counts = np.maximum(past - first, 0)
    total = int(counts.sum())
    if total == 0:
        return np.zeros((0, 2, 2))
    edge = np.repeat(np.arange(len(starts)), counts)
    within = np.arange(total) - np.repeat(np.cumsum(counts) - counts, counts)
    line = first[edge] + within
    y = (line + 0.5) * spacing_mm
    a, b = starts[edge], ends[edge]
    x = a[:, 0] + (y - a[:, 1]) * (b[:, 0] - a[:, 0]) / (b[:, 1] - a[:, 1])
    order = np.lexsort((x, line))
    x, y, line = x[order], y[order], line[order]
    x_in, x_out = x[0::2], x[1::2]
    y_row, line_row = y[0::2], line[0::2]
    keep = x_out - x_in > _MIN_SEGMENT_MM
    x_in, x_out, y_row, line_row = x_in[keep], x_out[keep], y_row[keep], line_row[keep]
    backwards = line_row % 2 == 1
    x_start = np.where(backwards, x_out, x_in)
    x_end = np.where(backwards, x_in, x_out)
    return np.stack([np.column_stack([x_start, y_row]), np.column_stack([x_end, y_row])], axis=1)
