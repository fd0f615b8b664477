"""Nozzle-body collision check of five-axis toolpaths: against material printed before and the table.

The nozzle body (``NozzleBody``) is a cone of the profile's half-angle around the tool axis with its
tip at the nozzle tip, then the carriage, a cylinder, up to the carriage height; the check grows it
by a clearance. For every layer, each extrusion point (sampled along the paths) is a tip position,
and so is each point along the travels between them: a travel at layer height can pass over an
earlier component that rises above the layer where no extrusion comes near it. The obstacles are
every extrusion of earlier layers (sampled the same way, each grown by half its bead width; earlier
components thinned to one centroid per voxel, so a point may be off by half a voxel diagonal, 0.43
mm at the default 0.5 mm) and the table's disc (part z = 0, below the part). Material less than half
a layer above a layer's plane does not count: the nozzle tip itself rides at that height.

Each run of one component's layers is checked in its own frame, build direction up: obstacles come
sorted by height, so a layer's candidates (above its plane, below the carriage top) are one slice;
a 2D cKDTree of the layer's tips then gives each candidate its nearest tip, and a candidate collides
when that distance is under the body's radius at the candidate's height above the layer.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from pentaslice.geometry.types import FloatArray, IntArray
from pentaslice.kinematics.table_ac import TableAC
from pentaslice.toolpaths import Extrusion, Toolpaths
from pentaslice_contracts.profiles import NozzleBody, PrinterProfile

SAMPLE_MM = 0.5
"""Spacing of the points taken along every extrusion (tips and obstacles)."""
MAX_OBSTACLES = 300_000
"""Printed material is thinned on a coarser voxel grid until at most this many points stand for it."""
MAX_TABLE_POINTS = 40_000
"""The table's disc is sampled on a grid no finer than this many points allows (and no finer than SAMPLE_MM)."""
GRID_MM = 1.0
"""Cell of the coarse grid whose distance transform decides most candidates without a cKDTree query."""
MAX_REPORTED = 8
CollisionKind = Literal["printed", "table"]


@dataclass(frozen=True)
class Collision:
    """Layer ``layer_index`` (the plan's index) of ``component`` would bring the nozzle body onto ``kind``.

    point: (3,) float64 mm, part coordinates, the obstacle point inside the (grown) body;
    distance_mm: its distance from the nozzle tip position that reaches it.
    """

    component: int
    layer_index: int
    kind: CollisionKind
    point: FloatArray
    distance_mm: float

    def message(self) -> str:
        what = "material printed before" if self.kind == "printed" else "the table"
        x, y, z = (float(v) for v in self.point)
        return (
            f"component {self.component}, layer {self.layer_index}: the nozzle would hit {what} at"
            f" ({x:.2f}, {y:.2f}, {z:.2f}) mm, {self.distance_mm:.2f} mm from the nozzle tip"
        )


@dataclass(frozen=True)
class CollisionReport:
    """count: layers whose nozzle body hits something (a layer hitting both kinds counts twice);
    checked_layers: layers with extrusions that were checked; collisions: the first few, in program order."""

    count: int
    checked_layers: int
    collisions: tuple[Collision, ...]

    @property
    def ok(self) -> bool:
        return self.count == 0


@dataclass(frozen=True)
class _Samples:
    """k points along the extrusions of a program: points (k, 3) float64 mm, layer (k,) int64 program
    position, half_width (k,) float64 mm (half the bead width; 0 for the table)."""

    points: FloatArray
    layer: IntArray
    half_width: FloatArray


def _sample_paths(toolpaths: Toolpaths, spacing_mm: float) -> _Samples:
    """Points along every extrusion, at most ``spacing_mm`` apart, in program order."""
    chunks: list[FloatArray] = []
    layers: list[IntArray] = []
    widths: list[FloatArray] = []
    paths: list[IntArray] = []
    for position, plan in enumerate(toolpaths.layers):
        for move in plan.moves:
            if isinstance(move, Extrusion):
                chunks.append(move.points)
                layers.append(np.full(len(move.points), position, dtype=np.int64))
                widths.append(np.full(len(move.points), move.width_mm / 2.0))
                paths.append(np.full(len(move.points), len(paths), dtype=np.int64))
    if not chunks:
        return _Samples(np.zeros((0, 3)), np.zeros(0, dtype=np.int64), np.zeros(0))
    points, layer, half, path = (np.concatenate(c) for c in (chunks, layers, widths, paths))
    inside = path[1:] == path[:-1]
    starts = np.flatnonzero(inside)
    delta = points[starts + 1] - points[starts]
    pieces = np.maximum(np.ceil(np.linalg.norm(delta, axis=1) / spacing_mm), 1).astype(np.int64)
    seg = np.repeat(np.arange(len(starts)), pieces)
    step = np.arange(len(seg)) - np.repeat(np.cumsum(pieces) - pieces, pieces)
    t = step / pieces[seg]
    along = points[starts[seg]] + t[:, None] * delta[seg]
    ends = np.flatnonzero(np.append(~inside, True))
    source = np.concatenate([starts[seg], ends])
    order = np.argsort(layer[source], kind="stable")
    source = source[order]
    return _Samples(np.concatenate([along, points[ends]])[order], layer[source], half[source])


def _sample_travels(toolpaths: Toolpaths, spacing_mm: float) -> tuple[FloatArray, IntArray]:
    """Points ((k, 3) mm) along every travel inside a run of one component, at most ``spacing_mm`` apart,
    with their layers' program positions ((k,), ascending). A run's first travel comes after the table
    move, whose lift ``turn_height`` clears, so it is left out."""
    chunks: list[FloatArray] = [np.zeros((0, 3))]
    layers: list[IntArray] = [np.zeros(0, dtype=np.int64)]
    here: FloatArray | None = None
    for position, plan in enumerate(toolpaths.layers):
        if position and plan.component != toolpaths.layers[position - 1].component:
            here = None
        for move in plan.moves:
            if isinstance(move, Extrusion):
                here = move.points[-1]
                continue
            to = np.asarray(move.to, dtype=np.float64)
            if here is not None:
                pieces = max(math.ceil(float(np.linalg.norm(to - here)) / spacing_mm), 1)
                t = np.linspace(0.0, 1.0, pieces + 1)[:, None]
                chunks.append(here + t * (to - here))
                layers.append(np.full(pieces + 1, position, dtype=np.int64))
            here = to
    return np.concatenate(chunks), np.concatenate(layers)


def _thin(samples: _Samples, voxel_mm: float, runs: list[tuple[int, int]]) -> _Samples:
    """One point per voxel and run of layers: the centroid of the run's samples in it, marked as printed
    with the run's last layer (later runs see a run whole; a run's own layers use the samples themselves).
    The voxel grows until at most ``MAX_OBSTACLES`` points remain."""
    if len(samples.points) == 0:
        return samples
    starts = np.array([a for a, _ in runs])
    run = np.searchsorted(starts, samples.layer, side="right") - 1
    origin = samples.points.min(axis=0)
    voxel = voxel_mm
    while True:
        cells = np.floor((samples.points - origin) / voxel).astype(np.int64)
        dims = (len(runs), *(int(d) + 1 for d in cells.max(axis=0)))
        key = np.ravel_multi_index((run, *cells.T), dims)
        unique, inverse = np.unique(key, return_inverse=True)
        if len(unique) <= MAX_OBSTACLES:
            break
        voxel *= 1.5
    inverse = inverse.reshape(-1)
    counts = np.bincount(inverse).astype(np.float64)
    centroid = np.column_stack([np.bincount(inverse, weights=samples.points[:, k]) for k in range(3)]) / counts[:, None]
    half = np.zeros(len(unique))
    np.maximum.at(half, inverse, samples.half_width)
    last = np.array([b - 1 for _, b in runs])[unique // math.prod(dims[1:])]
    return _Samples(centroid, last, half)


def _table_points(profile: PrinterProfile, spacing_mm: float) -> FloatArray:
    """(k, 3) float64 mm: the table's disc at part z = 0 on a square grid, and its rim."""
    if profile.table is None:
        return np.zeros((0, 3))
    radius = profile.table.table_radius_mm
    step = max(spacing_mm, radius * math.sqrt(math.pi / MAX_TABLE_POINTS))
    return TableAC.from_profile(profile).table_top_points(step)


def _frame(axis: FloatArray) -> FloatArray:
    """(3, 3) float64: rows u, v, n, an orthonormal frame whose third axis is ``axis``."""
    n = np.asarray(axis, dtype=np.float64).reshape(3)
    n = n / np.linalg.norm(n)
    helper = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(helper, n)
    u /= np.linalg.norm(u)
    return np.array([u, np.cross(n, u), n])


def body_radius_mm(body: NozzleBody, height_mm: FloatArray) -> FloatArray:
    """Radius ((k,) float64 mm) of the nozzle body at ``height_mm`` ((k,) mm) above the tip; 0 outside it."""
    h = np.asarray(height_mm, dtype=np.float64)
    cone_top = body.cone_length_mm * math.tan(math.radians(body.tip_cone_half_angle_deg))
    cone = h * math.tan(math.radians(body.tip_cone_half_angle_deg))
    radius: FloatArray = np.where(h <= body.cone_length_mm, cone, max(body.carriage_radius_mm, cone_top))
    return np.where((h > 0.0) & (h <= body.carriage_height_mm), radius, 0.0)


@dataclass(frozen=True)
class _Obstacles:
    """m obstacle points in a run's frame, sorted by height: xy (m, 2) float64 mm, height (m,) float64 mm,
    grow (m,) float64 mm added to the body's radius for them, source (m,) int64 row in the run's ``part``
    array ((k, 3) float64 mm, part coordinates), table (m,) bool."""

    xy: FloatArray
    height: FloatArray
    grow: FloatArray
    source: IntArray
    table: NDArray[np.bool_]

    def pick(self, rows: NDArray[np.bool_] | IntArray | slice) -> _Obstacles:
        return _Obstacles(self.xy[rows], self.height[rows], self.grow[rows], self.source[rows], self.table[rows])


def _obstacles(
    local: FloatArray, grow: FloatArray, table: NDArray[np.bool_], keep: NDArray[np.bool_], by_height: bool
) -> _Obstacles:
    """The ``keep`` rows of frame coordinates ``local`` ((k, 3) mm), sorted by height when ``by_height``."""
    rows = np.flatnonzero(keep)
    if by_height:
        rows = rows[np.argsort(local[rows, 2], kind="stable")]
    return _Obstacles(local[rows, :2], local[rows, 2], grow[rows], rows, table[rows])


class _Checker:
    """The state of one ``check_collisions`` call: samples, thinned material, table and what was found."""

    def __init__(self, toolpaths: Toolpaths, profile: PrinterProfile, clearance_mm: float, sample_mm: float) -> None:
        self.toolpaths = toolpaths
        self.body = profile.nozzle_body
        self.clearance = clearance_mm
        self.runs = _runs(toolpaths)
        self.tips = _sample_paths(toolpaths, sample_mm)
        self.travels, self.travel_layer = _sample_travels(toolpaths, sample_mm)
        self.printed = _thin(self.tips, sample_mm, self.runs)
        self.table = _table_points(profile, sample_mm)
        body = self.body
        cone_top = body.cone_length_mm * math.tan(math.radians(body.tip_cone_half_angle_deg))
        widest = float(self.printed.half_width.max(initial=0.0))
        self.reach = max(body.carriage_radius_mm, cone_top) + clearance_mm + widest
        self.found: list[Collision] = []
        self.count = 0
        self.checked = 0

    def run(self, start: int, stop: int) -> None:
        """Check layers [start, stop) of the program, one component printed along one tool axis: the body
        at every extrusion point and along every travel between them."""
        layers = self.toolpaths.layers
        frame = _frame(layers[start].tool_axis)
        bounds = np.searchsorted(self.tips.layer, np.arange(start, stop + 1))
        tips = self.tips.points[bounds[0] : bounds[-1]] @ frame.T
        if len(tips) == 0:
            return
        moving = np.searchsorted(self.travel_layer, np.arange(start, stop + 1))
        travels = self.travels[moving[0] : moving[-1]] @ frame.T
        reach = np.concatenate([tips, travels])
        part, fixed, own, own_layer = self._obstacles(start, slice(int(bounds[0]), int(bounds[-1])), frame, tips, reach)
        own_highest = np.maximum.accumulate(own.height) if len(own.height) else own.height
        for position in range(start, stop):
            lo, hi = int(bounds[position - start] - bounds[0]), int(bounds[position - start + 1] - bounds[0])
            if hi == lo:
                continue
            self.checked += 1
            base = float(tips[lo:hi, 2].min())
            # Material within half a layer above the plane is what the nozzle tip smooths while printing.
            floor = base + layers[position].height_mm / 2.0
            top = base + self.body.carriage_height_mm
            slab = slice(np.searchsorted(fixed.height, floor, "right"), np.searchsorted(fixed.height, top, "right"))
            candidates = [fixed.pick(slab)]
            earlier = int(np.searchsorted(own_layer, position))
            if earlier and own_highest[earlier - 1] > floor:
                # Earlier layers of the run itself rise above this one's plane (the run's layers do not rise).
                h = own.height[:earlier]
                candidates.append(own.pick(np.flatnonzero((h > floor) & (h <= top))))
            a, b = int(moving[position - start] - moving[0]), int(moving[position - start + 1] - moving[0])
            layer_tips = tips[lo:hi] if a == b else np.concatenate([tips[lo:hi], travels[a:b]])
            hits = self._layer(layer_tips, base, candidates)
            if hits is not None:
                self._record(position, hits, part, frame, layer_tips)

    def _obstacles(
        self, start: int, own_rows: slice, frame: FloatArray, tips: FloatArray, reach: FloatArray
    ) -> tuple[FloatArray, _Obstacles, _Obstacles, IntArray]:
        """What the run starting at ``start`` can hit, in its ``frame``: ``part`` ((k, 3) mm, part coordinates,
        the rows ``source`` points into), earlier runs (thinned) with the table sorted by height, the run's own
        samples (``own_rows`` of the tips, ``tips`` in the frame) in print order, and their layers. Only what
        the body can reach from some point of ``reach`` ((r, 3) mm, frame: tips and travels) is kept."""
        before = self.printed.layer < start
        part = np.concatenate([self.printed.points[before], self.table, self.tips.points[own_rows]])
        earlier = len(part) - len(tips)
        local = np.concatenate([part[:earlier] @ frame.T, tips])
        zeros = np.zeros(len(self.table))
        grow = np.concatenate([self.printed.half_width[before], zeros, self.tips.half_width[own_rows]]) + self.clearance
        kind = np.repeat([0, 1, 2], [int(before.sum()), len(self.table), len(tips)])
        # Only what some layer of the run can reach: within the run's footprint and below its carriage.
        low, high = reach[:, :2].min(axis=0) - self.reach, reach[:, :2].max(axis=0) + self.reach
        keep = np.all((local[:, :2] >= low) & (local[:, :2] <= high), axis=1)
        keep &= (local[:, 2] > reach[:, 2].min()) & (local[:, 2] <= reach[:, 2].max() + self.body.carriage_height_mm)
        fixed = _obstacles(local, grow, kind == 1, keep & (kind < 2), by_height=True)
        own = _obstacles(local, grow, kind == 1, keep & (kind == 2), by_height=False)
        return part, fixed, own, self.tips.layer[own_rows][own.source - earlier]

    def _layer(self, tips: FloatArray, base: float, candidates: list[_Obstacles]) -> _Hits | None:
        """The candidates inside the body around any of the layer's ``tips`` ((k, 3) mm, frame); None if none is.

        A coarse grid's distance transform of the tips decides most candidates at once; only those whose
        distance to the tips is within the grid's error of the body's radius go to a cKDTree query.
        """
        low = tips[:, :2].min(axis=0) - self.reach
        shape = np.ceil((tips[:, :2].max(axis=0) + self.reach - low) / GRID_MM).astype(np.int64) + 1
        obstacles = candidates[0] if len(candidates) == 1 else _concat(candidates)
        cells = np.floor((obstacles.xy - low) / GRID_MM).astype(np.int64)
        inside = np.all((cells >= 0) & (cells < shape), axis=1)
        if not inside.all():
            obstacles, cells = obstacles.pick(inside), cells[inside]
        if len(obstacles.height) == 0:
            return None
        from scipy.ndimage import distance_transform_edt  # only five-axis jobs: planar slices skip its import

        empty = np.ones(shape, dtype=bool)
        tip_cells = np.floor((tips[:, :2] - low) / GRID_MM).astype(np.int64)
        empty[tip_cells[:, 0], tip_cells[:, 1]] = False
        coarse = distance_transform_edt(empty, sampling=GRID_MM)[cells[:, 0], cells[:, 1]]
        radius = body_radius_mm(self.body, obstacles.height - base) + obstacles.grow
        # A point and a tip are each within half a cell diagonal of their cells' centres.
        slack = GRID_MM * math.sqrt(2.0)
        depth = np.where(coarse + slack < radius, radius - coarse, -1.0)
        unsure = np.flatnonzero((depth < 0.0) & (coarse - slack < radius))
        if len(unsure):
            dist, _ = cKDTree(tips[:, :2]).query(obstacles.xy[unsure], k=1, distance_upper_bound=float(radius.max()))
            depth[unsure] = radius[unsure] - dist
        hits = np.flatnonzero(depth > 0.0)
        if len(hits) == 0:
            return None
        return _Hits(obstacles.pick(hits), radius[hits])

    def _record(self, position: int, hits: _Hits, part: FloatArray, frame: FloatArray, tips: FloatArray) -> None:
        """Count the layer once per kind it hits and keep the deepest hit of each while few are kept."""
        plan = self.toolpaths.layers[position]
        for table in (False, True):
            rows = np.flatnonzero(hits.obstacles.table == table)
            if len(rows) == 0:
                continue
            self.count += 1
            if len(self.found) < MAX_REPORTED:
                dist, nearest = cKDTree(tips[:, :2]).query(hits.obstacles.xy[rows], k=1)
                worst = int(np.argmax(hits.radius[rows] - dist))
                point = part[hits.obstacles.source[rows[worst]]].copy()
                tip = tips[nearest[worst]] @ frame  # back to part coordinates: the frame is orthonormal
                kind: CollisionKind = "table" if table else "printed"
                self.found.append(
                    Collision(plan.component, plan.index, kind, point, float(np.linalg.norm(point - tip)))
                )


@dataclass(frozen=True)
class _Hits:
    """Obstacles inside the body and the body's radius at each ((h,) float64 mm, grown)."""

    obstacles: _Obstacles
    radius: FloatArray


def _concat(parts: list[_Obstacles]) -> _Obstacles:
    return _Obstacles(
        np.concatenate([c.xy for c in parts]),
        np.concatenate([c.height for c in parts]),
        np.concatenate([c.grow for c in parts]),
        np.concatenate([c.source for c in parts]),
        np.concatenate([c.table for c in parts]),
    )


def _runs(toolpaths: Toolpaths) -> list[tuple[int, int]]:
    """(start, stop) program positions of the runs of consecutive layers of one component and tool axis."""
    layers = toolpaths.layers
    cuts = [0]
    for i in range(1, len(layers)):
        same_axis = np.allclose(layers[i].tool_axis, layers[i - 1].tool_axis, atol=1e-9)
        if layers[i].component != layers[i - 1].component or not same_axis:
            cuts.append(i)
    cuts.append(len(layers))
    return [(a, b) for a, b in itertools.pairwise(cuts) if b > a]


def check_collisions(
    toolpaths: Toolpaths, profile: PrinterProfile, clearance_mm: float, sample_mm: float = SAMPLE_MM
) -> CollisionReport:
    """Whether the profile's nozzle body, grown by ``clearance_mm``, stays clear of everything printed
    before and of the table on every layer of ``toolpaths`` (part coordinates, each layer with the
    tool axis its component is printed along). ``sample_mm``: spacing of the points along the paths.
    """
    checker = _Checker(toolpaths, profile, clearance_mm, sample_mm)
    for start, stop in checker.runs:
        checker.run(start, stop)
    return CollisionReport(checker.count, checker.checked, tuple(checker.found))
