"""Tree supports: branches grow down from tips under the overhangs, merge, and stand on the bed.

The part is read from the vertical rays cast through it: for every horizontal slab between two
*levels* (``z = k * dz``, ``dz`` about ``_STEP_MM``, a whole number of layers) the cells of the ray
grid it occupies, and each cell's distance to them (a 2D distance transform). A branch is a chain of
nodes on cell centres, one per level, joined by straight segments; a horizontal cut through a
segment is a disc whose radius is interpolated between its ends.

Before growing, one pass from the bed upwards marks, per level and per radius class, the cells a
node can stand on with some way down (Cura's "avoidance"): every segment of the way leans at most
``tree_branch_angle_deg`` and keeps its disc ``xy_gap_mm`` clear of the part, plus half its step
(the middle of a leaning segment may pass that much closer than its ends) and half a cell (where
between two rays the part's side lies is unknown). With ``mode='everywhere'`` a way may also end
on the part's top surface.

Growing then goes down level by level, all branches at once. Branches whose nodes are at most two
steps apart merge at a node each of them reaches (mutual nearest pairs, a few rounds per level, so
a cluster can join at once); the others lean towards their nearest neighbour, taking the allowed
step closest to that wish. A branch of ``n`` merged tips has the radius
``tip_radius * n ** (1 / _MERGE_EXPONENT) + _GROWTH * (mm below its highest tip)``, capped at
``tree_max_diameter_mm / 2``: a trunk is thicker than one twig but far thinner than the ``n`` twigs
it replaces, which is where the tree saves material. A branch keeps a way to the bed once it has
one; only branches without one (``everywhere``) end on the part.

The first stretch below a tip (up to ``_TIP_ZONE_MM``) only keeps its own radius clear of the part,
not the XY gap: the overhang it holds often slopes down right beside it, and there the Z gap
rules. Straight runs (the same step and radius change level after level) come out as one segment.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage
from scipy.spatial import cKDTree

from pentaslice.geometry.raycast import SortedHits
from pentaslice.geometry.types import FloatArray, IntArray
from pentaslice.supports import TreeBranches
from pentaslice_contracts.settings import SupportSettings

Int8Array = NDArray[np.int8]
Uint8Array = NDArray[np.uint8]
BoolArray = NDArray[np.bool_]

_STEP_MM = 1.0
"""Target height between two levels; the step is a whole number of layers."""
_TREE_CELL_MM = 0.4
"""Coarsest cell the tree needs: finer ray grids are pooled to about this size."""
_TIP_ZONE_MM = 3.0
"""How far below its tip a branch may look for its first node, and may come closer to the part than
``xy_gap_mm`` on the way there (the overhang it holds slopes down beside it: the Z gap rules there)."""
_GROWTH = 0.01
"""mm of radius a branch gains per mm it goes down below its highest tip, for stability."""
_MERGE_EXPONENT = 4.0
"""Merged tips share a radius ``tip_radius * n ** (1 / _MERGE_EXPONENT)`` (2 would keep the area)."""
_ATTRACT_SPACINGS = 6.0
"""Branches lean towards a neighbour at most this many tip spacings away."""
_MERGE_ROUNDS = 3
"""Rounds of pairing per level: up to 2 ** rounds branches can meet at one node."""
_MAX_CLASSES = 16
_CLASS_RATIO = 1.25
"""Clearance classes are radii this far apart: a branch keeps the clearance of the next class up."""
_UNITS_MAX = 8
"""Distances are stored in 1/units of a cell, rounded down, in one byte."""
_BYTE_MAX = 255
_EPS = 1e-9


@dataclass(frozen=True)
class _Rules:
    """Settings turned into grid units. Distances in cells unless the name says mm."""

    cell_mm: float
    dz_mm: float
    tan: float
    move: float
    """Longest horizontal step between two levels, in cells."""
    steps: IntArray
    """(o, 2) int64 (dx, dy) steps allowed between levels, (0, 0) first."""
    radii_mm: FloatArray
    """(c,) radius of each clearance class, ascending; class 0 is the tip radius."""
    clear: FloatArray
    """(c,) cells a node of each class needs between its centre and the part."""
    need: IntArray
    """(c, steps) int64 the distance (units) both ends of a segment of each class and step need: the
    clearance plus half the step, as the middle of a leaning segment may pass that much closer."""
    tip_clear: int
    """Distance (units) a tip's first stretch needs: its own radius, no XY gap."""
    units: int
    tip_mm: float
    max_mm: float
    attract: float
    everywhere: bool

    def radius(self, count: FloatArray, below_top_mm: FloatArray) -> FloatArray:
        grown = self.tip_mm * count ** (1.0 / _MERGE_EXPONENT) + _GROWTH * np.maximum(below_top_mm, 0.0)
        return np.asarray(np.minimum(grown, self.max_mm), dtype=np.float64)

    def class_of(self, radius_mm: FloatArray) -> IntArray:
        index = np.searchsorted(self.radii_mm, radius_mm - _EPS, side="left")
        return np.asarray(np.minimum(index, len(self.radii_mm) - 1), dtype=np.int64)


@dataclass(frozen=True)
class _Part:
    """The part on the tree's grid: ``rows x cols`` cells, flat index ``row * cols + col``.

    origin: (2,) mm centre of cell (0, 0); dist: (levels, cells) uint8, per slab k (z from k*dz to
    (k+1)*dz) each cell's distance to the nearest cell the part occupies in it, in 1/units cells
    rounded down (0 inside the part, 255 far away); cell/enter/leave: the part's inside intervals per
    cell, disjoint, sorted by (cell, z), searched by ``key = cell * span + leave - floor_mm``; inner:
    (cells,) bool, False on the outer ring where no node may stand.
    """

    origin: FloatArray
    rows: int
    cols: int
    dist: Uint8Array
    cell: IntArray
    enter: FloatArray
    leave: FloatArray
    span: float
    floor_mm: float
    inner: BoolArray
    _keys: FloatArray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_keys", self.cell * self.span + (self.leave - self.floor_mm))

    @property
    def levels(self) -> int:
        return len(self.dist)

    def top_below(self, cell: IntArray, z: FloatArray) -> FloatArray:
        """(q,) mm the highest top of the part at or below ``z`` in each cell, -inf where there is none."""
        if len(self.cell) == 0:
            return np.full(len(cell), -np.inf)
        index = np.searchsorted(self._keys, cell * self.span + (z - self.floor_mm) + _EPS, side="right") - 1
        safe = np.maximum(index, 0)
        found = (index >= 0) & (self.cell[safe] == cell) & (self.leave[safe] <= z + _EPS)
        return np.where(found, self.leave[safe], -np.inf)

    def overlaps(self, cell: IntArray, low: FloatArray, high: FloatArray) -> BoolArray:
        """(q,) bool: does the part fill any of ``[low, high]`` mm in each cell?"""
        if len(self.cell) == 0:
            return np.zeros(len(cell), dtype=np.bool_)
        index = np.searchsorted(self._keys, cell * self.span + (low - self.floor_mm), side="right")
        safe = np.minimum(index, len(self.cell) - 1)
        same = (index < len(self.cell)) & (self.cell[safe] == cell)
        return np.asarray(same & (self.enter[safe] < high), dtype=np.bool_)


def grow_tree(
    tips: FloatArray, solid: SortedHits, settings: SupportSettings, layer_height_mm: float
) -> tuple[TreeBranches, int]:
    """Branches from every tip down to the bed (or, with ``mode='everywhere'``, onto the part).

    tips: (t, 3) float64 mm, the top of each branch (under an overhang, already below the Z gap and
    the interface roof). solid: the part's vertical rays, ``cast_grid(..., (0, 0, 1), cell,
    basis=np.eye(3)).sorted()``, bed at z = 0. Returns the branches and how many tips were left out
    because no way down clear of the part exists from them (within ``_TIP_ZONE_MM`` of the tip).
    """
    tips = np.asarray(tips, dtype=np.float64).reshape(-1, 3)
    if len(tips) == 0:
        return TreeBranches.empty(), 0
    alive = np.isfinite(tips).all(axis=1) & (tips[:, 2] > 0)
    tips = tips[alive]
    if len(tips) == 0:
        return TreeBranches.empty(), int((~alive).sum())
    rules = _rules(settings, layer_height_mm, solid.grid.cell_mm)
    part = _part(solid, tips, rules, settings)
    bed, anywhere = _reach(part, rules)
    branches, dropped = _Grower(part, rules, bed, anywhere).run(tips)
    return branches, dropped + int((~alive).sum())


def _rules(settings: SupportSettings, layer_height_mm: float, ray_cell_mm: float) -> _Rules:
    dz = layer_height_mm * max(1, round(_STEP_MM / layer_height_mm))
    tan = math.tan(math.radians(settings.tree_branch_angle_deg))
    tip_mm = settings.tree_tip_diameter_mm / 2
    max_mm = max(settings.tree_max_diameter_mm / 2, tip_mm)
    ratio = max_mm / tip_mm
    count = 1 if ratio <= 1 + 1e-6 else min(_MAX_CLASSES, 1 + math.ceil(math.log(ratio) / math.log(_CLASS_RATIO)))
    radii = tip_mm * (max_mm / tip_mm) ** (np.arange(count) / max(count - 1, 1))
    # The pooled cell: about _TREE_CELL_MM, and coarse enough that the widest clearance fits a byte.
    widest_mm = max_mm + settings.xy_gap_mm + dz * tan
    factor = max(1, round(_TREE_CELL_MM / ray_cell_mm), math.ceil(widest_mm / (60 * ray_cell_mm)))
    cell = factor * ray_cell_mm
    move = dz * tan / cell
    reach = math.floor(move)
    grid = np.arange(-reach, reach + 1)
    dx, dy = (a.ravel() for a in np.meshgrid(grid, grid))
    keep = dx * dx + dy * dy <= move * move + _EPS
    order = np.argsort(dx[keep] ** 2 + dy[keep] ** 2, kind="stable")
    steps = np.column_stack([dx[keep][order], dy[keep][order]]).astype(np.int64)
    # The part's boundary lies somewhere between a free and an occupied ray: count half a cell.
    clear = (radii + settings.xy_gap_mm + cell / 2) / cell
    half_step = np.hypot(steps[:, 0], steps[:, 1]) / 2
    units = max(1, min(_UNITS_MAX, (_BYTE_MAX - 1) // math.ceil(float(clear[-1] + half_step.max()) + 1)))
    return _Rules(
        cell_mm=cell,
        dz_mm=dz,
        tan=tan,
        move=move,
        steps=steps,
        radii_mm=radii,
        clear=clear,
        need=_need(clear[:, None] + half_step[None, :], units),
        tip_clear=math.ceil((tip_mm + cell / 2) / cell * units),
        units=units,
        tip_mm=tip_mm,
        max_mm=max_mm,
        attract=_ATTRACT_SPACINGS * settings.tree_tip_spacing_mm / cell,
        everywhere=settings.mode == "everywhere",
    )


def _need(cells: FloatArray, units: int) -> IntArray:
    """Distances in cells as the stored units, rounded up (the stored distances are rounded down)."""
    return np.asarray(np.ceil(cells * units - _EPS), dtype=np.int64)


def _inside_intervals(solid: SortedHits) -> tuple[IntArray, FloatArray, FloatArray]:
    """(ray, enter, leave) of every stretch of each ray inside the part (entries minus exits > 0)."""
    depth, leaving = solid.depth, solid.leaving
    if len(depth) == 0:
        empty = np.zeros(0)
        return empty.astype(np.int64), empty, empty
    counts = np.diff(solid.starts)
    ray = np.repeat(solid.rays, counts)
    step = np.where(leaving, -1, 1)
    total = np.cumsum(step)
    first = solid.starts[:-1]
    after = total - np.repeat(total[first] - step[first], counts)
    before = after - step
    opens = np.flatnonzero((before <= 0) & (after > 0))
    closes = np.flatnonzero((before > 0) & (after <= 0))
    match = np.searchsorted(closes, opens)
    ok = match < len(closes)
    opens, match = opens[ok], match[ok]
    ok = ray[closes[match]] == ray[opens]
    opens, shut = opens[ok], closes[match[ok]]
    return np.asarray(ray[opens], dtype=np.int64), depth[opens], depth[shut]


def _part(solid: SortedHits, tips: FloatArray, rules: _Rules, settings: SupportSettings) -> _Part:
    """Pool the rays to the tree's cells, over the area the branches can reach, and measure each slab."""
    grid = solid.grid
    cell = rules.cell_mm
    factor = round(cell / grid.cell_mm)
    ray_origin = np.array(grid.origin_uv, dtype=np.float64)
    pooled_origin = ray_origin + (factor - 1) / 2 * grid.cell_mm
    pooled_size = np.array([-(-grid.columns // factor), -(-grid.rows // factor)])
    # Room beyond the part for the widest clearance plus the ring no node may stand on.
    pad = math.ceil((rules.max_mm + settings.xy_gap_mm) / cell + rules.move) + 3
    travel = float(tips[:, 2].max()) * rules.tan / cell
    tip_cells = (tips[:, :2] - pooled_origin) / cell
    low = np.clip(np.floor(tip_cells.min(axis=0) - travel), 0, pooled_size - 1) - pad
    high = np.clip(np.ceil(tip_cells.max(axis=0) + travel), 0, pooled_size - 1) + pad
    low, high = low.astype(np.int64), high.astype(np.int64)
    cols, rows = (int(v) for v in high - low + 1)
    origin = pooled_origin + low * cell

    ray, enter, leave = _inside_intervals(solid)
    col = ray % grid.columns // factor - low[0]
    row = ray // grid.columns // factor - low[1]
    inside = (col >= 0) & (col < cols) & (row >= 0) & (row < rows)
    cells = (row * cols + col)[inside]
    enter, leave = enter[inside], leave[inside]
    floor_mm = min(0.0, float(enter.min())) if len(enter) else 0.0
    span = max(float(leave.max()) if len(leave) else 0.0, float(tips[:, 2].max())) + 1.0 - floor_mm
    cells, enter, leave = _union(cells, enter - floor_mm, leave - floor_mm, span)
    enter, leave = enter + floor_mm, leave + floor_mm

    levels = max(1, math.ceil(float(tips[:, 2].max()) / rules.dz_mm))
    dist = _slab_distances(cells, enter, leave, rows, cols, levels, rules)
    inner = np.zeros((rows, cols), dtype=bool)
    inner[2:-2, 2:-2] = True
    return _Part(origin, rows, cols, dist, cells, enter, leave, span, floor_mm, inner.ravel())


def _union(
    cell: IntArray, enter: FloatArray, leave: FloatArray, span: float
) -> tuple[IntArray, FloatArray, FloatArray]:
    """Overlapping intervals of one cell (pooled rays) joined; sorted by (cell, z). z >= 0 here."""
    if len(cell) == 0:
        return cell, enter, leave
    order = np.lexsort((enter, cell))
    cell, enter, leave = cell[order], enter[order], leave[order]
    # cell * span keeps every cell's keys above the previous cell's, so one running maximum serves all.
    reach = np.maximum.accumulate(cell * span + leave)
    fresh = np.ones(len(cell), dtype=bool)
    fresh[1:] = cell[1:] * span + enter[1:] > reach[:-1]
    group = np.cumsum(fresh) - 1
    ends = np.zeros(int(group[-1]) + 1)
    np.maximum.at(ends, group, reach - cell * span)
    return cell[fresh], enter[fresh], ends


def _slab_distances(
    cell: IntArray, enter: FloatArray, leave: FloatArray, rows: int, cols: int, levels: int, rules: _Rules
) -> Uint8Array:
    """(levels, cells) uint8: distance to the part per slab, in 1/units cells (see :class:`_Part`)."""
    dz = rules.dz_mm
    first = np.clip(np.floor(enter / dz), 0, None).astype(np.int64)
    last = np.minimum(np.ceil(leave / dz).astype(np.int64) - 1, levels - 1)
    real = (first <= last) & (last >= 0)
    cell, first, last = cell[real], first[real], last[real]
    by_first, by_last = np.argsort(first, kind="stable"), np.argsort(last, kind="stable")
    opening = np.searchsorted(first[by_first], np.arange(levels + 1))
    closing = np.searchsorted(last[by_last], np.arange(-1, levels + 1))
    count = np.zeros(rows * cols, dtype=np.int32)
    dist = np.empty((levels, rows * cols), dtype=np.uint8)
    for k in range(levels):
        starting = cell[by_first[opening[k] : opening[k + 1]]]
        ended = cell[by_last[closing[k] : closing[k + 1]]]
        np.add.at(count, starting, 1)
        np.subtract.at(count, ended, 1)
        if k > 0 and len(starting) == 0 and len(ended) == 0:
            dist[k] = dist[k - 1]
            continue
        occupied = count > 0
        if not occupied.any():
            dist[k] = _BYTE_MAX
            continue
        far = ndimage.distance_transform_edt(~occupied.reshape(rows, cols))
        dist[k] = np.minimum(far * rules.units, _BYTE_MAX).astype(np.uint8).ravel()
    return dist


def _class_table(needs: IntArray) -> Int8Array:
    """(256,) int8: how many clearance classes (ascending ``needs``) each stored distance satisfies."""
    return np.searchsorted(needs, np.arange(_BYTE_MAX + 1), side="right").astype(np.int8)


def _reach(part: _Part, rules: _Rules) -> tuple[Int8Array, Int8Array | None]:
    """Where a node of each class can stand with a way down: (levels + 1, cells) int8 class counts.

    Entry k counts the classes c for which a node at level k has a way to the bed (first array) or,
    with ``mode='everywhere'``, to the bed or onto the part (second array, else None). A node's way
    starts with the segment below it, in slab k - 1, and continues from a node that has one.
    """
    classes = len(rules.radii_mm)
    top = np.where(part.inner, classes, 0).astype(np.int8)
    bed = np.empty((part.levels + 1, part.rows * part.cols), dtype=np.int8)
    bed[0] = top
    anywhere = bed.copy() if rules.everywhere else None
    # Steps of one length need the same clearance: one class count per length.
    squared = rules.steps[:, 0] ** 2 + rules.steps[:, 1] ** 2
    lengths, group = np.unique(squared, return_inverse=True)
    tables = [_class_table(rules.need[:, np.flatnonzero(group == g)[0]]) for g in range(len(lengths))]
    moves = [[(int(dx), int(dy)) for dx, dy in rules.steps[group == g]] for g in range(len(lengths))]
    for k in range(1, part.levels + 1):
        dist = part.dist[k - 1]
        fits = [table[dist] for table in tables]
        bed[k] = _step_down(bed[k - 1], fits, moves, part) * part.inner
        if anywhere is not None:
            landing = np.where((dist == 0) & part.inner, classes, 0).astype(np.int8)
            anywhere[k] = np.maximum(_step_down(anywhere[k - 1], fits, moves, part) * part.inner, landing)
    return bed, anywhere


def _step_down(below: Int8Array, fits: list[Int8Array], moves: list[list[tuple[int, int]]], part: _Part) -> Int8Array:
    """Classes with a way down from each cell: a step (straight down first) to a cell with one.

    fits[g]: the classes whose clearance both ends of a step of the g-th length keep; moves[g]:
    those steps (dx, dy).
    """
    rows, cols = part.rows, part.cols
    out = np.minimum(fits[0], below)
    for fit, group in zip(fits[1:], moves[1:], strict=True):
        source = np.minimum(fit, below).reshape(rows, cols)
        best = np.zeros_like(source)
        for dx, dy in group:
            # best[y, x] = max over the steps of source[y + dy, x + dx]
            ys, xs = slice(max(0, -dy), rows - max(0, dy)), slice(max(0, -dx), cols - max(0, dx))
            yt, xt = slice(max(0, dy), rows - max(0, -dy)), slice(max(0, dx), cols - max(0, -dx))
            np.maximum(best[ys, xs], source[yt, xt], out=best[ys, xs])
        np.maximum(out, np.minimum(fit, best.ravel()), out=out)
    return np.asarray(out, dtype=np.int8)


@dataclass(frozen=True)
class _Join:
    """Branches merging at the next level: label (n,) int64 the group of each branch or -1; per
    group the node x, y (cells), radius (mm) and class."""

    label: IntArray
    x: IntArray
    y: IntArray
    r: FloatArray
    cls: IntArray


@dataclass
class _Segments:
    """Segments as they are made, joined into straight runs at the end."""

    upper: list[FloatArray]
    lower: list[FloatArray]
    upper_r: list[FloatArray]
    lower_r: list[FloatArray]
    branch: list[IntArray]
    shape: list[FloatArray]
    """(s, 3): the step (dx, dy) and radius change of a level step; NaN for the one-off segments."""

    def add(
        self,
        upper: FloatArray,
        lower: FloatArray,
        upper_r: FloatArray,
        lower_r: FloatArray,
        branch: IntArray,
        shape: FloatArray | None = None,
    ) -> None:
        if len(upper) == 0:
            return
        self.upper.append(upper)
        self.lower.append(lower)
        self.upper_r.append(upper_r)
        self.lower_r.append(lower_r)
        self.branch.append(branch)
        self.shape.append(np.full((len(upper), 3), np.nan) if shape is None else shape)

    def joined(self) -> TreeBranches:
        if not self.upper:
            return TreeBranches.empty()
        upper, lower = np.concatenate(self.upper), np.concatenate(self.lower)
        upper_r, lower_r = np.concatenate(self.upper_r), np.concatenate(self.lower_r)
        branch, shape = np.concatenate(self.branch), np.concatenate(self.shape)
        order = np.lexsort((-upper[:, 2], branch))
        branch, shape = branch[order], shape[order]
        start = np.ones(len(order), dtype=bool)
        same_shape = np.all(np.abs(shape[1:] - shape[:-1]) < 1e-7, axis=1)
        start[1:] = (branch[1:] != branch[:-1]) | ~same_shape
        first = order[start]
        last = order[np.append(np.flatnonzero(start)[1:], len(order)) - 1]
        return TreeBranches(upper[first], lower[last], upper_r[first], lower_r[last])


class _Grower:
    """Grows all branches down level by level (see the module docstring)."""

    def __init__(self, part: _Part, rules: _Rules, bed: Int8Array, anywhere: Int8Array | None) -> None:
        self.part, self.rules, self.bed, self.anywhere = part, rules, bed, anywhere
        self.out = _Segments([], [], [], [], [], [])
        self.next_id = 0
        # Active branches, all at the current level.
        self.x = np.zeros(0, dtype=np.int64)
        self.y = np.zeros(0, dtype=np.int64)
        self.r = np.zeros(0)
        self.cls = np.zeros(0, dtype=np.int64)
        self.count = np.zeros(0)
        self.top = np.zeros(0)
        self.id = np.zeros(0, dtype=np.int64)

    def run(self, tips: FloatArray) -> tuple[TreeBranches, int]:
        level, x, y, dropped = self._place(tips)
        for k in range(self.part.levels, 0, -1):
            self._enter(tips, level, x, y, k)
            if len(self.x):
                self._land(k)
            if len(self.x):
                self._descend(k)
        self._enter(tips, level, x, y, 0)
        return self.out.joined(), dropped

    # --- tips -------------------------------------------------------------------------------------

    def _place(self, tips: FloatArray) -> tuple[IntArray, IntArray, IntArray, int]:
        """First node of each tip: (level, x, y) per tip, level -1 for the dropped ones (counted).

        The node is the cell nearest the tip, at the highest level within ``_TIP_ZONE_MM`` below it,
        that has a way down, is within the lean limit of the tip, and whose column is clear of the
        part between the tip and the node. Tips right above the part's top (``everywhere``) land on it.
        """
        part, rules = self.part, self.rules
        n = len(tips)
        dz = rules.dz_mm
        level = np.full(n, -1, dtype=np.int64)
        x = np.zeros(n, dtype=np.int64)
        y = np.zeros(n, dtype=np.int64)
        at = (tips[:, :2] - part.origin) / rules.cell_mm
        own_slab = np.maximum(np.ceil(tips[:, 2] / dz - _EPS).astype(np.int64) - 1, 0)
        if rules.everywhere:
            self._land_tips(tips, at, own_slab, level)
        zone = max(1, math.ceil(_TIP_ZONE_MM / dz)) + 1
        for depth in range(zone):
            todo = np.flatnonzero((level == -1) & (own_slab - depth >= 0))
            if len(todo) == 0:
                continue
            k0 = own_slab[todo] - depth
            reach = (tips[todo, 2] - k0 * dz) * rules.tan / rules.cell_mm
            span = math.ceil(float(reach.max()) + 1)
            grid = np.arange(-span, span + 1)
            ox, oy = (a.ravel() for a in np.meshgrid(grid, grid))
            cx = np.rint(at[todo, 0])[:, None].astype(np.int64) + ox
            cy = np.rint(at[todo, 1])[:, None].astype(np.int64) + oy
            far2 = (cx - at[todo, 0][:, None]) ** 2 + (cy - at[todo, 1][:, None]) ** 2
            ok = (far2 <= (reach**2)[:, None] + _EPS) & (cx >= 0) & (cx < part.cols) & (cy >= 0) & (cy < part.rows)
            flat = np.clip(cy, 0, part.rows - 1) * part.cols + np.clip(cx, 0, part.cols - 1)
            for s in range(depth):
                ok &= part.dist[(own_slab[todo] - 1 - s)[:, None], flat] >= rules.tip_clear
            on_bed = ok & (self.bed[k0[:, None], flat] > 0)
            if self.anywhere is not None:
                ok &= self.anywhere[k0[:, None], flat] > 0
            else:
                ok = on_bed
            # Only candidates that pass so far need the exact column check.
            rows_ok, cols_ok = np.nonzero(ok)
            clear = ~part.overlaps(flat[rows_ok, cols_ok], k0[rows_ok] * dz, tips[todo[rows_ok], 2])
            ok[rows_ok[~clear], cols_ok[~clear]] = False
            on_bed &= ok
            score = np.where(on_bed, far2, np.where(ok, far2 + 1e6, np.inf))
            best = np.argmin(score, axis=1)
            found = np.isfinite(score[np.arange(len(todo)), best])
            pick = todo[found]
            level[pick] = k0[found]
            x[pick] = cx[found, best[found]]
            y[pick] = cy[found, best[found]]
        dropped = int((level == -1).sum())
        return level, x, y, dropped

    def _land_tips(self, tips: FloatArray, at: FloatArray, own_slab: IntArray, level: IntArray) -> None:
        """Tips whose own slab holds the part's top right below them end on it at once (level -2)."""
        part, rules = self.part, self.rules
        cx = np.clip(np.rint(at[:, 0]).astype(np.int64), 0, part.cols - 1)
        cy = np.clip(np.rint(at[:, 1]).astype(np.int64), 0, part.rows - 1)
        surface = self._surface(cx, cy, tips[:, 2], np.full(len(tips), rules.tip_mm))
        low = own_slab * rules.dz_mm
        land = np.flatnonzero(surface >= low - _EPS)
        if len(land) == 0:
            return
        level[land] = -2
        ids = self._ids(len(land))
        lower = tips[land].copy()
        lower[:, 2] = surface[land]
        r = np.full(len(land), rules.tip_mm)
        self.out.add(tips[land], lower, r, r, ids)

    def _enter(self, tips: FloatArray, level: IntArray, x: IntArray, y: IntArray, k: int) -> None:
        new = np.flatnonzero(level == k)
        if len(new) == 0:
            return
        rules = self.rules
        z = k * rules.dz_mm
        ids = self._ids(len(new))
        r = np.full(len(new), rules.tip_mm)
        self.out.add(tips[new], self._points(x[new], y[new], z), r, r, ids)
        if k == 0:
            return
        self.x, self.y = np.append(self.x, x[new]), np.append(self.y, y[new])
        self.r = np.append(self.r, r)
        self.cls = np.append(self.cls, np.zeros(len(new), dtype=np.int64))
        self.count = np.append(self.count, np.ones(len(new)))
        self.top = np.append(self.top, tips[new, 2])
        self.id = np.append(self.id, ids)

    # --- one level down ---------------------------------------------------------------------------

    def _land(self, k: int) -> None:
        """Branches with no way to the bed whose node stands right above the part end on its top."""
        if self.anywhere is None:
            return
        part = self.part
        flat = self.y * part.cols + self.x
        over = (self.bed[k, flat] <= self.cls) & (part.dist[k - 1, flat] == 0)
        if not over.any():
            return
        idx = np.flatnonzero(over)
        z = k * self.rules.dz_mm
        surface = self._surface(self.x[idx], self.y[idx], np.full(len(idx), z), self.r[idx])
        upper = self._points(self.x[idx], self.y[idx], z)
        lower = upper.copy()
        # The part fills the slab below the node, so its top is there; -inf only if the rays disagree.
        lower[:, 2] = np.where(np.isfinite(surface), surface, (k - 1) * self.rules.dz_mm)
        # A node right on the part's top already stands on it.
        drop = lower[:, 2] < z - _EPS
        self.out.add(upper[drop], lower[drop], self.r[idx[drop]], self.r[idx[drop]], self.id[idx[drop]])
        self._keep(~over)

    def _descend(self, k: int) -> None:
        """Move every branch from level k to level k - 1: merge the ones close enough, lean the others."""
        rules = self.rules
        z, z_low = k * rules.dz_mm, (k - 1) * rules.dz_mm
        join = self._merge(k)
        alone = join.label < 0
        end_x, end_y = self.x.copy(), self.y.copy()
        radius = self.r.copy()
        cls = self.cls.copy()
        step_x, step_y, step_r, step_cls = self._lean(k, np.flatnonzero(alone))
        end_x[alone], end_y[alone], radius[alone], cls[alone] = step_x, step_y, step_r, step_cls
        members = ~alone
        end_x[members], end_y[members] = join.x[join.label[members]], join.y[join.label[members]]
        shape = np.column_stack([end_x - self.x, end_y - self.y, radius - self.r]).astype(np.float64)
        shape[members] = np.nan
        upper, lower = self._points(self.x, self.y, z), self._points(end_x, end_y, z_low)
        self.out.add(upper, lower, self.r, radius, self.id, shape)
        groups = len(join.x)
        count = np.zeros(groups)
        np.add.at(count, join.label[members], self.count[members])
        top = np.full(groups, -np.inf)
        np.maximum.at(top, join.label[members], self.top[members])
        self.x = np.append(end_x[alone], join.x)
        self.y = np.append(end_y[alone], join.y)
        self.r = np.append(radius[alone], join.r)
        self.cls = np.append(cls[alone], join.cls)
        self.count = np.append(self.count[alone], count)
        self.top = np.append(self.top[alone], top)
        self.id = np.append(self.id[alone], self._ids(groups))

    def _lean(self, k: int, which: IntArray) -> tuple[IntArray, IntArray, FloatArray, IntArray]:
        """Step of each branch in ``which`` to level k - 1: the allowed step closest to its wish.

        Returns the new node (x, y), radius and class. The class goes up when the radius needs it
        and the new node has room for it; otherwise the radius stops at its class.
        """
        part, rules = self.part, self.rules
        z_low = (k - 1) * rules.dz_mm
        steps = rules.steps
        n = len(which)
        x, y, cls = self.x[which], self.y[which], self.cls[which]
        here = y * part.cols + x
        wish = self._wish(k)[which]
        cx, cy = x[:, None] + steps[:, 0], y[:, None] + steps[:, 1]
        flat = np.clip(cy, 0, part.rows - 1) * part.cols + np.clip(cx, 0, part.cols - 1)
        dist_here = part.dist[k - 1, here].astype(np.int64)
        dist_there = part.dist[k - 1, flat].astype(np.int64)
        way = self._ways(k, here, cls, flat)
        desired = rules.radius(self.count[which], self.top[which] - z_low)
        need = np.maximum(cls, rules.class_of(desired))
        score = ((steps[None, :, :] - wish[:, None, :]) ** 2).sum(axis=2).astype(np.float64)
        choice = np.zeros(n, dtype=np.int64)
        chosen = cls.copy()
        done = np.zeros(n, dtype=bool)
        for trial in (need, cls):
            valid = self._valid(trial, dist_here, dist_there, way)
            pick = np.argmin(np.where(valid, score, np.inf), axis=1)
            ok = valid[np.arange(n), pick] & ~done
            choice[ok], chosen[ok] = pick[ok], trial[ok]
            done |= ok
        radius = np.minimum(desired, rules.radii_mm[chosen])
        return x + steps[choice, 0], y + steps[choice, 1], radius, chosen

    def _ways(self, k: int, here: IntArray, cls: IntArray, flat: IntArray) -> Int8Array:
        """(n, m) int8: classes with a way down from each candidate node, for each branch's kind.

        A branch that has a way to the bed keeps one; the others may end on the part.
        """
        way: Int8Array = self.bed[k - 1, flat]
        if self.anywhere is None:
            return way
        to_bed = self.bed[k, here] > cls
        shaped = to_bed.reshape(to_bed.shape + (1,) * (flat.ndim - 1))
        return np.asarray(np.where(shaped, way, self.anywhere[k - 1, flat]), dtype=np.int8)

    def _valid(self, cls: IntArray, dist_here: IntArray, dist_there: IntArray, way: Int8Array) -> BoolArray:
        """(n, steps) bool: the segment from each node to each candidate keeps class ``cls`` clear."""
        need = self.rules.need[cls]
        clear = (dist_here[:, None] >= need) & (dist_there >= need)
        return np.asarray(clear & (way > cls[:, None]), dtype=np.bool_)

    def _wish(self, k: int) -> FloatArray:
        """(n, 2) cells: the step each branch would like, towards its nearest neighbour."""
        rules = self.rules
        n = len(self.x)
        wish = np.zeros((n, 2))
        if n < 2 or rules.move <= 0:
            return wish
        at = np.column_stack([self.x, self.y]).astype(np.float64)
        # Two branches k levels up can still meet if each leans k steps towards the other.
        reach = min(rules.attract, 2 * k * rules.move)
        other, gap = _nearest_other(at, reach)
        has = (other >= 0) & (gap > 0)
        if not has.any():
            return wish
        idx = np.flatnonzero(has)
        j = other[idx]
        mutual = other[j] == idx
        # Of a mutual pair the lighter branch moves more: they meet at their weighted centre.
        share = np.where(mutual, self.count[j] / (self.count[idx] + self.count[j]), 1.0)
        length = np.minimum(gap[idx] * share, rules.move)
        wish[idx] = (at[j] - at[idx]) / gap[idx][:, None] * length[:, None]
        return wish

    def _merge(self, k: int) -> _Join:
        """Group branches whose nodes are close into one node each at level k - 1.

        Rounds of mutual nearest clusters: two clusters join at a node every member reaches within
        the lean limit with its own clearance, and that has a way down for the joined radius class.
        """
        part, rules = self.part, self.rules
        n = len(self.x)
        old = np.column_stack([self.x, self.y]).astype(np.float64)
        label = np.arange(n)
        pos = old.copy()
        weight = self.count.copy()
        weighted = old * weight[:, None]
        top = self.top.copy()
        cls = self.cls.copy()
        radius = self.r.copy()
        alive = np.ones(n, dtype=bool)
        grown = np.zeros(n, dtype=bool)
        here = self.y * part.cols + self.x
        dist_here = part.dist[k - 1, here].astype(np.int64)
        to_bed = np.ones(n, dtype=bool) if self.anywhere is None else self.bed[k, here] > self.cls
        z_low = (k - 1) * rules.dz_mm
        for _ in range(_MERGE_ROUNDS if rules.move > 0 else 0):
            reps = np.flatnonzero(alive)
            if len(reps) < 2:
                break
            other, _gap = _nearest_other(pos[reps], 2 * rules.move + _EPS)
            a_local = np.flatnonzero(other >= 0)
            b_local = other[a_local]
            keep = (other[b_local] == a_local) & (a_local < b_local)
            a, b = reps[a_local[keep]], reps[b_local[keep]]
            if len(a) == 0:
                break
            pairs = len(a)
            total = weight[a] + weight[b]
            share = (weight[b] / total)[:, None]
            candidates = np.stack(
                [
                    np.rint((weighted[a] + weighted[b]) / total[:, None]),
                    np.rint(pos[a] + (pos[b] - pos[a]) * share),
                    pos[a],
                    pos[b],
                ]
            ).astype(np.int64)
            desired = rules.radius(total, np.maximum(top[a], top[b]) - z_low)
            base = np.maximum(cls[a], cls[b])
            wanted = np.maximum(base, rules.class_of(desired))
            pair_of = np.full(n, -1, dtype=np.int64)
            pair_of[a] = pair_of[b] = np.arange(pairs)
            member_pair = pair_of[label]
            member = np.flatnonzero(member_pair >= 0)
            mp = member_pair[member]
            bed_pair = np.zeros(pairs, dtype=bool)
            np.logical_or.at(bed_pair, mp, to_bed[member])
            chosen = np.full(pairs, -1, dtype=np.int64)
            chosen_cls = base.copy()
            for number, q in enumerate(candidates):
                qx, qy = q[:, 0], q[:, 1]
                flat = np.clip(qy, 0, part.rows - 1) * part.cols + np.clip(qx, 0, part.cols - 1)
                ok = (qx >= 0) & (qx < part.cols) & (qy >= 0) & (qy < part.rows) & (chosen < 0)
                dx, dy = qx[mp] - self.x[member], qy[mp] - self.y[member]
                need = _need(rules.clear[self.cls[member]] + np.hypot(dx, dy) / 2, rules.units)
                d_there = part.dist[k - 1, flat[mp]].astype(np.int64)
                fits = dx * dx + dy * dy <= rules.move**2 + _EPS
                fits &= (dist_here[member] >= need) & (d_there >= need)
                np.logical_and.at(ok, mp, fits)
                way = np.where(bed_pair, self.bed[k - 1, flat], self._anywhere(k - 1, flat))
                for trial in (wanted, base):
                    good = ok & (way > trial) & (chosen < 0)
                    chosen[good] = number
                    chosen_cls[good] = trial[good]
            done = chosen >= 0
            if not done.any():
                break
            a, b, pick = a[done], b[done], chosen[done]
            q = candidates[pick, np.flatnonzero(done)]
            remap = np.arange(n)
            remap[b] = a
            label = remap[label]
            pos[a] = q
            weight[a] += weight[b]
            weighted[a] += weighted[b]
            top[a] = np.maximum(top[a], top[b])
            cls[a] = chosen_cls[done]
            radius[a] = np.minimum(desired[done], rules.radii_mm[cls[a]])
            alive[b] = False
            grown[a] = True
        groups = np.flatnonzero(grown & alive)
        index = np.full(n, -1, dtype=np.int64)
        index[groups] = np.arange(len(groups))
        xy = pos[groups].astype(np.int64)
        return _Join(index[label], xy[:, 0], xy[:, 1], radius[groups], cls[groups])

    # --- helpers ----------------------------------------------------------------------------------

    def _anywhere(self, k: int, flat: IntArray) -> Int8Array:
        source = self.bed if self.anywhere is None else self.anywhere
        return np.asarray(source[k, flat], dtype=np.int8)

    def _keep(self, keep: BoolArray) -> None:
        self.x, self.y, self.r = self.x[keep], self.y[keep], self.r[keep]
        self.cls, self.count, self.top, self.id = self.cls[keep], self.count[keep], self.top[keep], self.id[keep]

    def _ids(self, n: int) -> IntArray:
        ids = np.arange(self.next_id, self.next_id + n, dtype=np.int64)
        self.next_id += n
        return ids

    def _points(self, x: IntArray, y: IntArray, z: float | FloatArray) -> FloatArray:
        part, cell = self.part, self.rules.cell_mm
        zs = np.broadcast_to(np.asarray(z, dtype=np.float64), x.shape)
        return np.column_stack([part.origin[0] + x * cell, part.origin[1] + y * cell, zs])

    def _surface(self, x: IntArray, y: IntArray, z: FloatArray, radius: FloatArray) -> FloatArray:
        """(q,) mm the highest top of the part at or below ``z`` under a disc of ``radius`` at each cell."""
        part, cell = self.part, self.rules.cell_mm
        span = math.ceil(float(radius.max()) / cell + 0.5)
        grid = np.arange(-span, span + 1)
        ox, oy = (a.ravel() for a in np.meshgrid(grid, grid))
        # Cells inside the disc only: the part's highest point under it is then under the disc, so the
        # disc's lowest layer rests on it.
        within = (ox * ox + oy * oy) * cell * cell <= radius[:, None] ** 2
        cx = np.clip(x[:, None] + ox, 0, part.cols - 1)
        cy = np.clip(y[:, None] + oy, 0, part.rows - 1)
        flat = cy * part.cols + cx
        top = part.top_below(flat.ravel(), np.repeat(z, len(ox))).reshape(flat.shape)
        return np.asarray(np.where(within, top, -np.inf).max(axis=1), dtype=np.float64)


def _nearest_other(at: FloatArray, bound: float) -> tuple[IntArray, FloatArray]:
    """Each point's nearest other point within ``bound``: (index or -1, distance or inf).

    A point's own entry is not always the first of its two nearest when points coincide.
    """
    dist, near = cKDTree(at).query(at, k=2, distance_upper_bound=bound)
    own = near[:, 0] == np.arange(len(at))
    other = np.where(own, near[:, 1], near[:, 0])
    gap = np.where(own, dist[:, 1], dist[:, 0])
    found = np.isfinite(gap) & (other != np.arange(len(at)))
    return np.where(found, other, -1).astype(np.int64), np.where(found, gap, np.inf)
