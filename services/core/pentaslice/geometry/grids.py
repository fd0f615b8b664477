"""Operations on 2D boolean grids with 8-connected neighbourhoods, in whole-array numpy steps.

They stand in for the few scipy.ndimage calls the support stage needs (label, binary and grey
dilation, distance transform), whose import costs about 0.4 s of a cold CLI start; labels are
numbered as ndimage numbers them, and distances are the same exact Euclidean ones.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from pentaslice.geometry.components import connected_components
from pentaslice.geometry.types import IntArray

BoolGrid = NDArray[np.bool_]

_FORWARD = ((0, 1), (1, -1), (1, 0), (1, 1))
"""Half of the eight neighbour offsets (row, column): each pair of neighbours is met once."""
_ROW_BLOCK_CELLS = 1 << 20
"""Cells per block of the (rows, columns, window) temporaries of :func:`within_distance`."""


def label_8(grid: BoolGrid) -> tuple[IntArray, int]:
    """((h, w) int64 labels, count): 8-connected components of the True cells, numbered from 1
    in the order their first cell comes in row-major order (0 where the grid is False), like
    ``scipy.ndimage.label(grid, structure=np.ones((3, 3)))``."""
    index = np.full(grid.shape, -1, dtype=np.int64)
    cells = int(np.count_nonzero(grid))
    index[grid] = np.arange(cells)  # row-major, so a lower index is an earlier cell
    first, second = [], []
    for dr, dc in _FORWARD:
        here, there = index[_shifted(-dr, -dc, grid.shape)], index[_shifted(dr, dc, grid.shape)]
        both = (here >= 0) & (there >= 0)
        first.append(here[both])
        second.append(there[both])
    count, component = connected_components(cells, np.concatenate(first), np.concatenate(second))
    labels = np.zeros(grid.shape, dtype=np.int64)
    labels[grid] = component + 1
    return labels, count


def dilate_8(grid: BoolGrid) -> BoolGrid:
    """(h, w) bool: the cells that are True or have a True neighbour among their eight (outside
    the grid counts as False), like ``scipy.ndimage.binary_dilation`` with a 3 x 3 structure."""
    out = grid.copy()
    for dr, dc in _FORWARD:
        for sr, sc in ((dr, dc), (-dr, -dc)):
            out[_shifted(sr, sc, grid.shape)] |= grid[_shifted(-sr, -sc, grid.shape)]
    return out


def max_8(values: IntArray) -> IntArray:
    """(h, w): the largest of each cell and its eight neighbours within the grid, like
    ``scipy.ndimage.grey_dilation`` with a 3 x 3 footprint (its mirrored border adds nothing new)."""
    out = values.copy()
    for dr, dc in _FORWARD:
        for sr, sc in ((dr, dc), (-dr, -dc)):
            target = out[_shifted(sr, sc, values.shape)]
            np.maximum(target, values[_shifted(-sr, -sc, values.shape)], out=target)
    return out


def within_distance(sources: BoolGrid, limit_cells: float) -> BoolGrid:
    """(h, w) bool: the cells whose Euclidean distance (in cells, centre to centre) to the nearest
    True cell of ``sources`` is at most ``limit_cells``: ``distance_transform_edt(~sources) <=
    limit_cells``, compared on the same float square roots of exact integer squared distances.

    Separable and bounded by the limit: the distance along each column to the nearest source,
    capped just past the limit, then per cell the least squared distance over the columns within
    the limit on either side. Cells farther than the limit get a distance above it, never the
    exact one, which is all the comparison needs.
    """
    rows, columns = sources.shape
    if limit_cells < 0.0 or not sources.any():
        return np.zeros(sources.shape, dtype=bool)
    if limit_cells >= math.hypot(rows, columns):
        return np.ones(sources.shape, dtype=bool)  # no two cells are that far apart
    cap = math.floor(limit_cells) + 1  # a capped distance is above the limit, so it decides nothing
    reach = min(cap - 1, columns - 1)  # sources farther across are not in the grid
    vertical = _column_distance(sources, cap)
    squared = vertical * vertical
    offsets = np.arange(-reach, reach + 1)
    # Columns beyond the grid are padded with the cap: they are never nearer than a real source.
    padded = np.full((rows, columns + 2 * reach), cap * cap, dtype=np.int64)
    padded[:, reach : reach + columns] = squared
    window = np.arange(columns)[:, None] + offsets[None, :] + reach
    across = offsets * offsets
    best = np.empty(sources.shape, dtype=np.int64)
    block = max(1, _ROW_BLOCK_CELLS // max(1, columns * len(offsets)))
    for start in range(0, rows, block):
        stop = min(rows, start + block)
        best[start:stop] = (padded[start:stop][:, window] + across).min(axis=2)
    within: BoolGrid = np.sqrt(best) <= limit_cells
    return within


def _column_distance(sources: BoolGrid, cap: int) -> IntArray:
    """(h, w) int64: rows from each cell to the nearest source in its column, at most ``cap``."""
    rows = sources.shape[0]
    row = np.arange(rows, dtype=np.int64)[:, None]
    far = rows + cap
    above = np.maximum.accumulate(np.where(sources, row, -far), axis=0)
    below = np.minimum.accumulate(np.where(sources, row, rows + far)[::-1], axis=0)[::-1]
    distance: IntArray = np.minimum(np.minimum(row - above, below - row), cap)
    return distance


def _shifted(dr: int, dc: int, shape: tuple[int, ...]) -> tuple[slice, slice]:
    """The part of a grid of ``shape`` that a shift by (dr, dc) cells moves the grid onto."""
    rows, columns = shape
    return slice(max(0, dr), rows + min(0, dr)), slice(max(0, dc), columns + min(0, dc))
