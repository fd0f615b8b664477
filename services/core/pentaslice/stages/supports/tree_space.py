"""The space tree supports grow in: the part read from vertical rays slab by slab, and where a branch of each
radius can stand with a way down (Cura's "avoidance"). :mod:`pentaslice.stages.supports.tree` grows the branches."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from pentaslice.geometry.raycast import SortedHits
from pentaslice.geometry.types import FloatArray, IntArray
from pentaslice_contracts.settings import SupportSettings

Int8Array = NDArray[np.int8]
Uint8Array = NDArray[np.uint8]
BoolArray = NDArray[np.bool_]

STEP_MM = 1.0
"""Target height between two levels; the step is a whole number of layers."""
TREE_CELL_MM = 0.4
"""Coarsest cell the tree needs: finer ray grids are pooled to about this size."""
TIP_ZONE_MM = 3.0
"""How far below its tip a branch may look for its first node, and may come closer to the part than
``xy_gap_mm`` on the way there (the overhang it holds slopes down beside it: the Z gap rules there)."""
GROWTH = 0.01
"""mm of radius a branch gains per mm it goes down below its highest tip, for stability."""
MERGE_EXPONENT = 4.0
"""Merged tips share a radius ``tip_radius * n ** (1 / MERGE_EXPONENT)`` (2 would keep the area)."""
ATTRACT_SPACINGS = 6.0
"""Branches lean towards a neighbour at most this many tip spacings away."""
MERGE_ROUNDS = 3
"""Rounds of pairing per level: up to 2 ** rounds branches can meet at one node."""
MAX_CLASSES = 16
CLASS_RATIO = 1.25
"""Clearance classes are radii this far apart: a branch keeps the clearance of the next class up."""
UNITS_MAX = 8
"""Distances are stored in 1/units of a cell, rounded down, in one byte."""
BYTE_MAX = 255
EPS = 1e-9


@dataclass(frozen=True)
class Rules:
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
        grown = self.tip_mm * count ** (1.0 / MERGE_EXPONENT) + GROWTH * np.maximum(below_top_mm, 0.0)
        return np.asarray(np.minimum(grown, self.max_mm), dtype=np.float64)

    def class_of(self, radius_mm: FloatArray) -> IntArray:
        index = np.searchsorted(self.radii_mm, radius_mm - EPS, side="left")
        return np.asarray(np.minimum(index, len(self.radii_mm) - 1), dtype=np.int64)


@dataclass(frozen=True)
class Part:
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
        index = np.searchsorted(self._keys, cell * self.span + (z - self.floor_mm) + EPS, side="right") - 1
        safe = np.maximum(index, 0)
        found = (index >= 0) & (self.cell[safe] == cell) & (self.leave[safe] <= z + EPS)
        return np.where(found, self.leave[safe], -np.inf)

    def overlaps(self, cell: IntArray, low: FloatArray, high: FloatArray) -> BoolArray:
        """(q,) bool: does the part fill any of ``[low, high]`` mm in each cell?"""
        if len(self.cell) == 0:
            return np.zeros(len(cell), dtype=np.bool_)
        index = np.searchsorted(self._keys, cell * self.span + (low - self.floor_mm), side="right")
        safe = np.minimum(index, len(self.cell) - 1)
        same = (index < len(self.cell)) & (self.cell[safe] == cell)
        return np.asarray(same & (self.enter[safe] < high), dtype=np.bool_)


def rules_for(settings: SupportSettings, layer_height_mm: float, ray_cell_mm: float) -> Rules:
    dz = layer_height_mm * max(1, round(STEP_MM / layer_height_mm))
    tan = math.tan(math.radians(settings.tree_branch_angle_deg))
    tip_mm = settings.tree_tip_diameter_mm / 2
    max_mm = max(settings.tree_max_diameter_mm / 2, tip_mm)
    ratio = max_mm / tip_mm
    count = 1 if ratio <= 1 + 1e-6 else min(MAX_CLASSES, 1 + math.ceil(math.log(ratio) / math.log(CLASS_RATIO)))
    radii = tip_mm * (max_mm / tip_mm) ** (np.arange(count) / max(count - 1, 1))
    # The pooled cell: about TREE_CELL_MM, and coarse enough that the widest clearance fits a byte.
    widest_mm = max_mm + settings.xy_gap_mm + dz * tan
    factor = max(1, round(TREE_CELL_MM / ray_cell_mm), math.ceil(widest_mm / (60 * ray_cell_mm)))
    cell = factor * ray_cell_mm
    move = dz * tan / cell
    reach = math.floor(move)
    grid = np.arange(-reach, reach + 1)
    dx, dy = (a.ravel() for a in np.meshgrid(grid, grid))
    keep = dx * dx + dy * dy <= move * move + EPS
    order = np.argsort(dx[keep] ** 2 + dy[keep] ** 2, kind="stable")
    steps = np.column_stack([dx[keep][order], dy[keep][order]]).astype(np.int64)
    # The part's boundary lies somewhere between a free and an occupied ray: count half a cell.
    clear = (radii + settings.xy_gap_mm + cell / 2) / cell
    half_step = np.hypot(steps[:, 0], steps[:, 1]) / 2
    units = max(1, min(UNITS_MAX, (BYTE_MAX - 1) // math.ceil(float(clear[-1] + half_step.max()) + 1)))
    return Rules(
        cell_mm=cell,
        dz_mm=dz,
        tan=tan,
        move=move,
        steps=steps,
        radii_mm=radii,
        clear=clear,
        need=cells_needed(clear[:, None] + half_step[None, :], units),
        tip_clear=math.ceil((tip_mm + cell / 2) / cell * units),
        units=units,
        tip_mm=tip_mm,
        max_mm=max_mm,
        attract=ATTRACT_SPACINGS * settings.tree_tip_spacing_mm / cell,
        everywhere=settings.mode == "everywhere",
    )


def cells_needed(cells: FloatArray, units: int) -> IntArray:
    """Distances in cells as the stored units, rounded up (the stored distances are rounded down)."""
    return np.asarray(np.ceil(cells * units - EPS), dtype=np.int64)


def inside_intervals(solid: SortedHits) -> tuple[IntArray, FloatArray, FloatArray]:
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


def part_model(solid: SortedHits, tips: FloatArray, rules: Rules, settings: SupportSettings) -> Part:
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

    ray, enter, leave = inside_intervals(solid)
    col = ray % grid.columns // factor - low[0]
    row = ray // grid.columns // factor - low[1]
    inside = (col >= 0) & (col < cols) & (row >= 0) & (row < rows)
    cells = (row * cols + col)[inside]
    enter, leave = enter[inside], leave[inside]
    floor_mm = min(0.0, float(enter.min())) if len(enter) else 0.0
    span = max(float(leave.max()) if len(leave) else 0.0, float(tips[:, 2].max())) + 1.0 - floor_mm
    cells, enter, leave = union(cells, enter - floor_mm, leave - floor_mm, span)
    enter, leave = enter + floor_mm, leave + floor_mm

    levels = max(1, math.ceil(float(tips[:, 2].max()) / rules.dz_mm))
    dist = slab_distances(cells, enter, leave, rows, cols, levels, rules)
    inner = np.zeros((rows, cols), dtype=bool)
    inner[2:-2, 2:-2] = True
    return Part(origin, rows, cols, dist, cells, enter, leave, span, floor_mm, inner.ravel())


def union(cell: IntArray, enter: FloatArray, leave: FloatArray, span: float) -> tuple[IntArray, FloatArray, FloatArray]:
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


def slab_distances(
    cell: IntArray, enter: FloatArray, leave: FloatArray, rows: int, cols: int, levels: int, rules: Rules
) -> Uint8Array:
    """(levels, cells) uint8: distance to the part per slab, in 1/units cells (see :class:`Part`)."""
    from scipy import ndimage  # here, not at the top: scipy.ndimage costs 0.1 s of start-up, tree supports only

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
            dist[k] = BYTE_MAX
            continue
        far = ndimage.distance_transform_edt(~occupied.reshape(rows, cols))
        dist[k] = np.minimum(far * rules.units, BYTE_MAX).astype(np.uint8).ravel()
    return dist


def class_table(needs: IntArray) -> Int8Array:
    """(256,) int8: how many clearance classes (ascending ``needs``) each stored distance satisfies."""
    return np.searchsorted(needs, np.arange(BYTE_MAX + 1), side="right").astype(np.int8)


def reach(part: Part, rules: Rules) -> tuple[Int8Array, Int8Array | None]:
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
    tables = [class_table(rules.need[:, np.flatnonzero(group == g)[0]]) for g in range(len(lengths))]
    moves = [[(int(dx), int(dy)) for dx, dy in rules.steps[group == g]] for g in range(len(lengths))]
    for k in range(1, part.levels + 1):
        dist = part.dist[k - 1]
        fits = [table[dist] for table in tables]
        bed[k] = step_down(bed[k - 1], fits, moves, part) * part.inner
        if anywhere is not None:
            landing = np.where((dist == 0) & part.inner, classes, 0).astype(np.int8)
            anywhere[k] = np.maximum(step_down(anywhere[k - 1], fits, moves, part) * part.inner, landing)
    return bed, anywhere


def step_down(below: Int8Array, fits: list[Int8Array], moves: list[list[tuple[int, int]]], part: Part) -> Int8Array:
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
