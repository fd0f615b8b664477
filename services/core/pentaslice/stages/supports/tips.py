"""Where tree branches touch the part: a lattice of points over every overhang, missing none."""

from __future__ import annotations

import numpy as np

from pentaslice.geometry.types import IntArray
from pentaslice.supports import SupportColumns

_LEVEL_GAP_SPACINGS = 2.0
"""Overhangs over the same lattice cell whose heights differ by more than this many tip spacings are
separate levels, each with its own tip; closer ones are one slope, held by one tip."""


def tree_tips(columns: SupportColumns, spacing_mm: float) -> IntArray:
    """Indices of the columns that get a branch tip.

    Columns are grouped by lattice cell of side ``spacing_mm`` and, within a cell, by overhang level
    (heights more than two spacings apart); each group gets one tip, at the column nearest its
    lattice point. Inside a wide overhang the tips form the lattice; a narrow rib or a small
    overhang still gets at least one; a slope does not get a crowd of tips at many heights.
    """
    if len(columns) == 0:
        return np.zeros(0, dtype=np.int64)
    step = max(1, round(spacing_mm / columns.cell_mm))
    coarse_x, coarse_y = columns.ix // step, columns.iy // step
    by_height = np.lexsort((columns.top_mm, coarse_y, coarse_x))
    cx, cy, top = coarse_x[by_height], coarse_y[by_height], columns.top_mm[by_height]
    new_cell = np.ones(len(by_height), dtype=bool)
    new_cell[1:] = (cx[1:] != cx[:-1]) | (cy[1:] != cy[:-1])
    new_level = new_cell.copy()
    new_level[1:] |= np.diff(top) > _LEVEL_GAP_SPACINGS * spacing_mm
    group = np.empty(len(by_height), dtype=np.int64)
    group[by_height] = np.cumsum(new_level) - 1
    # Distance (in cells) of each column from the lattice point of its cell.
    off_x = columns.ix - (coarse_x * step + step // 2)
    off_y = columns.iy - (coarse_y * step + step // 2)
    order = np.lexsort((off_x * off_x + off_y * off_y, group))
    first = np.ones(len(order), dtype=bool)
    first[1:] = group[order][1:] != group[order][:-1]
    return np.asarray(order[first], dtype=np.int64)
