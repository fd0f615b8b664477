"""Support areas per layer, cut from a ``SupportPlan`` with the same layers as the part.

Columns become, per layer, the union of their grid cells that span the layer; branches become the
discs where the layer's mid-plane cuts them. The part's own section, grown by the XY gap, is taken
out of both, so support never touches the part's sides.
"""

from __future__ import annotations

from collections.abc import Sequence

import manifold3d as mf
import numpy as np

from pentaslice.geometry.polygons import from_cross_section, offset_section, rings_to_cross_section
from pentaslice.geometry.tolerance import Tolerance
from pentaslice.geometry.types import Area, FloatArray, IntArray
from pentaslice.supports import SupportColumns, SupportPlan, TreeBranches
from pentaslice_contracts.settings import SupportSettings

_Z_EPS_MM = 1e-6
_DISC_CHORD_MM = 0.03
"""Largest gap between a branch disc and the polygon that stands for it."""
_MIN_DISC_SIDES = 8
_STAIRCASE_SMOOTHING = 0.75
"""Simplify cell outlines by this share of a cell: a diagonal staircase's corners lie 0.71 cells
off the slope, so they go, while real corners (a cell or more across) stay."""


def support_areas(
    plan: SupportPlan,
    tops: FloatArray,
    heights: FloatArray,
    sections: Sequence[mf.CrossSection],
    settings: SupportSettings,
    tol: Tolerance,
) -> list[tuple[Area, Area]]:
    """(body, interface) per layer; ``tops``/``heights`` (n,) mm and ``sections`` are the part's layers."""
    n = len(tops)
    empty = [(Area(), Area()) for _ in range(n)]
    if plan.empty or n == 0:
        return empty
    mids = tops - heights / 2.0
    last_layer = _LastLayer(tops, heights, settings.z_gap_mm)
    body_masks, roof_masks = _column_ranges(plan.columns, mids, last_layer, settings.interface_layers)
    # A tip stands its roof below its column's top: its last layer is the column's, less the roof's layers.
    tree_last = (
        last_layer(plan.tree.upper[:, 2] + plan.tree_roof_mm) - settings.interface_layers if len(plan.tree) else None
    )
    lattice = _lattice(plan.columns, settings) if plan.style == "columns" else None
    out: list[tuple[Area, Area]] = []
    cached: tuple[mf.CrossSection, mf.CrossSection] = (mf.CrossSection(), mf.CrossSection())
    grow = settings.horizontal_expansion_mm
    for k in range(n):
        body_changed, roof_changed = body_masks.advance(k), roof_masks.advance(k)
        if body_changed or roof_changed:
            body = _cells_section(plan.columns, body_masks.mask(), grow) if body_changed else cached[0]
            if body_changed and lattice is not None and not body.is_empty():
                body = body ^ lattice
            roof = _cells_section(plan.columns, roof_masks.mask(), grow) if roof_changed else cached[1]
            cached = (body, roof)
        body, roof = cached
        if tree_last is not None:
            body = body + _discs(plan.tree, tree_last, k, float(mids[k]))
        if body.is_empty() and roof.is_empty():
            out.append((Area(), Area()))
            continue
        keep_out = offset_section(sections[k], settings.xy_gap_mm, "round") if not sections[k].is_empty() else None
        if keep_out is not None:
            body, roof = body - keep_out, roof - keep_out
        body = body - roof
        out.append((from_cross_section(body, tol.min_area_mm2), from_cross_section(roof, tol.min_area_mm2)))
    return out


class _Sweep:
    """The grid cells a set of [first, last] layer ranges covers at each layer, swept upwards.

    Calls must come with layer indices in increasing order.
    """

    def __init__(self, flat: np.ndarray, first: np.ndarray, last: np.ndarray, shape: tuple[int, int]) -> None:
        keep = last >= first
        self.flat, self.first, self.last = flat[keep], first[keep], last[keep]
        self.count = np.zeros(shape[0] * shape[1], dtype=np.int32)
        self.shape = shape
        self.add_order = np.argsort(self.first, kind="stable")
        self.drop_order = np.argsort(self.last, kind="stable")
        self.first_sorted, self.last_sorted = self.first[self.add_order], self.last[self.drop_order]
        self.added = self.dropped = 0

    def advance(self, k: int) -> bool:
        """Move to layer ``k``; True when the set of covered cells may have changed."""
        changed = False
        add_to = int(np.searchsorted(self.first_sorted, k, side="right"))
        if add_to > self.added:
            np.add.at(self.count, self.flat[self.add_order[self.added : add_to]], 1)
            self.added, changed = add_to, True
        drop_to = int(np.searchsorted(self.last_sorted, k, side="left"))
        if drop_to > self.dropped:
            np.add.at(self.count, self.flat[self.drop_order[self.dropped : drop_to]], -1)
            self.dropped, changed = drop_to, True
        return changed

    def mask(self) -> np.ndarray:
        """(rows, columns) bool: the cells covered at the current layer."""
        return (self.count > 0).reshape(self.shape)


class _LastLayer:
    """The last layer support may fill under an overhang, given the overhang's height less the Z gap.

    The part is sectioned at mid-layer, so an overhang at height z first prints in the layer whose
    mid-plane is above z; that layer's bottom, less the Z gap, is where the support must stop, so
    the gap is the Z gap whatever z is within its layer.
    """

    def __init__(self, tops: FloatArray, heights: FloatArray, z_gap_mm: float) -> None:
        self.tops, self.bottoms, self.mids = tops, tops - heights, tops - heights / 2.0
        self.gap = z_gap_mm

    def __call__(self, limit_mm: FloatArray) -> IntArray:
        overhang = np.asarray(limit_mm) + self.gap
        above = np.searchsorted(self.mids, overhang, side="right")
        inside = above < len(self.tops)
        bottom = np.where(inside, self.bottoms[np.minimum(above, len(self.tops) - 1)], self.tops[-1])
        return np.asarray(np.searchsorted(self.tops, bottom - self.gap + _Z_EPS_MM, side="right") - 1, dtype=np.int64)


def _column_ranges(
    columns: SupportColumns, mids: FloatArray, last_layer: _LastLayer, interface_layers: int
) -> tuple[_Sweep, _Sweep]:
    """Sweeps of the body and the interface: the layers each column fills.

    A column fills a layer when the part below it ends under the layer's mid-plane (where the part
    is sectioned), up to the last layer under its overhang that keeps the Z gap. Its top
    ``interface_layers`` layers are interface.
    """
    first = np.searchsorted(mids, columns.bottom_mm, side="left")
    last = last_layer(columns.top_mm)
    roof_first = np.maximum(first, last - interface_layers + 1)
    shape = (int(columns.iy.max()) + 1, int(columns.ix.max()) + 1) if len(columns) else (1, 1)
    flat = columns.iy * shape[1] + columns.ix
    return _Sweep(flat, first, roof_first - 1, shape), _Sweep(flat, roof_first, last, shape)


def _cells_section(columns: SupportColumns, mask: np.ndarray, grow_mm: float = 0.0) -> mf.CrossSection:
    """The union of the grid cells set in ``mask`` (rows along Y), as one region, grown by ``grow_mm``.

    Runs of set cells in a row become rectangles, runs repeated on the rows above are merged into
    taller ones, and Clipper unites them in a single pass. The staircase a slanted edge leaves is
    then smoothed by up to most of a cell: the XY gap to the part is cut afterwards, exactly, so
    growing here never brings support nearer the part than that gap.
    """
    if not mask.any():
        return mf.CrossSection()
    padded = np.zeros((mask.shape[0], mask.shape[1] + 2), dtype=np.int8)
    padded[:, 1:-1] = mask
    change = np.diff(padded, axis=1)
    # One scan of the grid: along each row, run starts (+1) and ends (-1) alternate.
    rows, cols = np.nonzero(change)
    starting = change[rows, cols] == 1
    row, start, end = rows[starting], cols[starting], cols[~starting]
    # Same (start, end) on consecutive rows: one rectangle.
    order = np.lexsort((row, end, start))
    row, start, end = row[order], start[order], end[order]
    new = np.ones(len(row), dtype=bool)
    new[1:] = (start[1:] != start[:-1]) | (end[1:] != end[:-1]) | (row[1:] != row[:-1] + 1)
    group = np.cumsum(new) - 1
    first_row = row[new]
    last_row = np.zeros(int(group[-1]) + 1, dtype=np.int64)
    last_row[group] = row  # rows ascend within a group, so the last write is the top row
    cell, half = columns.cell_mm, columns.cell_mm / 2.0
    x0 = columns.origin_xy[0] + start[new] * cell - half
    x1 = columns.origin_xy[0] + end[new] * cell - half
    y0 = columns.origin_xy[1] + first_row * cell - half
    y1 = columns.origin_xy[1] + last_row * cell + half
    rects = np.stack([np.column_stack([x0, y0]), np.column_stack([x1, y0]), np.column_stack([x1, y1]),
                      np.column_stack([x0, y1])], axis=1)  # fmt: skip
    region = mf.CrossSection(list(rects), mf.FillRule.NonZero).simplify(_STAIRCASE_SMOOTHING * cell)
    return offset_section(region, grow_mm, "miter") if grow_mm > 0.0 else region


def _lattice(columns: SupportColumns, settings: SupportSettings) -> mf.CrossSection:
    """Square pillars of ``column_size_mm`` every ``column_pitch_mm`` over the columns' extent."""
    if len(columns) == 0:
        return mf.CrossSection()
    low = columns.origin_xy + np.array([columns.ix.min(), columns.iy.min()]) * columns.cell_mm
    high = columns.origin_xy + np.array([columns.ix.max(), columns.iy.max()]) * columns.cell_mm
    pitch, half = settings.column_pitch_mm, settings.column_size_mm / 2.0
    xs = np.arange(np.floor(low[0] / pitch), np.ceil(high[0] / pitch) + 1) * pitch
    ys = np.arange(np.floor(low[1] / pitch), np.ceil(high[1] / pitch) + 1) * pitch
    cx, cy = (c.ravel() for c in np.meshgrid(xs, ys))
    square = np.array([[-half, -half], [half, -half], [half, half], [-half, half]])
    rects = square[None, :, :] + np.column_stack([cx, cy])[:, None, :]
    return rings_to_cross_section(list(rects), "nonzero")


def _discs(tree: TreeBranches, last: IntArray, k: int, mid_mm: float) -> mf.CrossSection:
    """Where layer ``k`` cuts the branches: one disc per segment spanning it, at the layer's mid-plane.

    A segment fills the layers from the one whose mid-plane is above its lower end up to ``last``
    (per segment): for a tip, the last layer under the part (or under its interface) that keeps
    the Z gap.
    """
    upper_z, lower_z = tree.upper[:, 2], tree.lower[:, 2]
    live = np.flatnonzero((lower_z <= mid_mm) & (k <= last))
    if len(live) == 0:
        return mf.CrossSection()
    rise = np.maximum(upper_z[live] - lower_z[live], 1e-9)
    t = np.clip((mid_mm - lower_z[live]) / rise, 0.0, 1.0)
    centre = tree.lower[live, :2] + t[:, None] * (tree.upper[live, :2] - tree.lower[live, :2])
    radius = tree.lower_radius_mm[live] + t * (tree.upper_radius_mm[live] - tree.lower_radius_mm[live])
    # As few sides as keep each polygon within the chord tolerance of its circle: thousands of
    # discs per layer, so every vertex saved is saved again in every offset the path stage makes.
    ratio = np.clip(1.0 - _DISC_CHORD_MM / np.maximum(radius, _DISC_CHORD_MM), -1.0, 1.0)
    sides = np.maximum(_MIN_DISC_SIDES, np.ceil(np.pi / np.maximum(np.arccos(ratio), 1e-3))).astype(np.int64)
    rings: list[FloatArray] = []
    for count in np.unique(sides):
        group = sides == count
        angle = np.linspace(0.0, 2 * np.pi, int(count), endpoint=False)
        unit = np.column_stack([np.cos(angle), np.sin(angle)])
        rings.extend(centre[group][:, None, :] + radius[group][:, None, None] * unit[None, :, :])
    return rings_to_cross_section(rings, "nonzero")
