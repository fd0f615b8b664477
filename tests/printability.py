"""Printability and support contact measured from G-code, the same way for ours, PrusaSlicer's and Cura's.

Test helper (imported by tests as ``printability``: pytest puts ``tests/`` on sys.path for
``tests/conftest.py``; benchmarks add it themselves). Everything is read back through
``pentaslice.gcode_reader``, so the figures depend only on what the nozzle does, not on who wrote it.

- ``check_printability``: no extrusion hangs in the air. Each extruding segment of a layer is sampled
  every ``sample_mm``; a sample is supported when it lies within ``max_distance_mm`` of the footprint
  (segments buffered by half the line width) of the layers just below it, or of the bed for the layers
  it lies under within a layer and the support Z gap (the first two, at 0.2 mm). Straight bridges
  anchored on both ends, up to ``bridge_max_mm`` long, are allowed.
- ``contact_area``: area where the top of the support touches the part above it (removability).
- ``role_filament_mm``: filament per ``;TYPE:`` role (support filament straight from the G-code).

Speed: a coarse cell test (pure numpy, conservative) settles most samples; only the rest go to an
exact shapely STRtree distance query, so a 600-layer, 25 MB G-code checks in a few seconds after reading.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np
import shapely
from numpy.typing import NDArray

from pentaslice.gcode_reader import GcodeMoves, read_gcode_file

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

_SAME_Z_MM = 1e-3
"""Printed layers closer than this in Z count as one height (never below each other)."""
_COLLINEAR_SIN = math.sin(math.radians(3.0))
"""Consecutive segments bending less than this continue one straight run (a bridge line split in pieces)."""
_EDGE_STEPS = 8
"""Halvings that find where a bridge run leaves the footprint below, between a sample on it and the next
off it: 0.5 mm samples are placed to 2 microns, so the span is measured, not rounded up to two samples."""
_EDGE_TOLERANCE_MM = 0.01
"""A span this much over the bridge length is still that length (float noise on the footprint's edge)."""


def is_support_role(name: str) -> bool:
    """True for support roles of every slicer: SUPPORT, SUPPORT-INTERFACE (ours, Cura), "Support material"..."""
    return "SUPPORT" in name.upper()


@dataclass(frozen=True)
class PrintedLayer:
    """The extruding segments printed at one height; k segments in file order.

    index: the G-code's layer number; z_mm: the nozzle height; start, end: (k, 2) float64 mm XY;
    role: (k,) int64 index into the moves' roles (-1: none); move: (k,) int64 index of the move in the file;
    e: (k,) float64 mm of filament.
    """

    index: int
    z_mm: float
    start: FloatArray
    end: FloatArray
    role: IntArray
    move: IntArray
    e: FloatArray

    @cached_property
    def tree(self) -> shapely.STRtree:
        """STRtree over the segments' centre lines (built on first use)."""
        return shapely.STRtree(segment_lines(self.start, self.end))


def segment_lines(start: FloatArray, end: FloatArray) -> NDArray[np.object_]:
    """(k,) shapely LineStrings from (k, 2) start and end points."""
    coords = np.stack([start, end], axis=1)
    lines: NDArray[np.object_] = shapely.linestrings(coords)
    return lines


def printed_layers(moves: GcodeMoves) -> list[PrintedLayer]:
    """Extruding segments grouped by (G-code layer, Z), sorted by Z. Extrusion before the first layer mark
    (a slicer's prime line, layer -1) belongs to no layer and is left out."""
    mask = moves.extruding & (moves.layer >= 0)
    move = np.flatnonzero(mask).astype(np.int64)
    if len(move) == 0:
        return []
    z = np.round(moves.end[move, 2], 3)
    layer = moves.layer[move]
    keys = np.stack([layer.astype(np.float64), z], axis=1)
    groups, inverse = np.unique(keys, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    # moves of each group in file order: a stable sort by group, then split at the group boundaries
    by_group = np.split(move[np.argsort(inverse, kind="stable")], np.cumsum(np.bincount(inverse))[:-1])
    order = np.lexsort((groups[:, 0], groups[:, 1]))  # by z, then layer number
    out = []
    for g in order:
        pick = by_group[g]
        out.append(
            PrintedLayer(
                index=int(groups[g, 0]),
                z_mm=float(groups[g, 1]),
                start=moves.start[pick, :2].copy(),
                end=moves.end[pick, :2].copy(),
                role=moves.role[pick].copy(),
                move=pick,
                e=moves.e[pick].copy(),
            )
        )
    return out


def estimate_layer_height(layers: Sequence[PrintedLayer]) -> float:
    """The most common Z step between consecutive heights (rounded to 0.01 mm): the part's layer height even
    when a slicer prints support at heights of its own in between; the lowest Z when there is one layer."""
    zs = np.array([layer.z_mm for layer in layers])
    steps = np.round(np.diff(zs), 2)
    steps = steps[steps > 0.0]
    if len(steps) == 0:
        return float(zs[0]) if len(zs) else 0.2
    values, counts = np.unique(steps, return_counts=True)
    return float(values[np.argmax(counts)])


def _moves_of(source: GcodeMoves | Path | str) -> GcodeMoves:
    return source if isinstance(source, GcodeMoves) else read_gcode_file(source)


def _windows(zs: FloatArray, below_mm: float) -> tuple[IntArray, IntArray]:
    """For each height, the [first, last) range of the sorted heights in [z - below_mm, z - _SAME_Z_MM)."""
    first = np.searchsorted(zs, zs - below_mm, side="left").astype(np.int64)
    last = np.searchsorted(zs, zs - _SAME_Z_MM, side="right").astype(np.int64)
    return first, last


# --- printability -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class LayerProblem:
    """Where material hangs in the air: one layer's unsupported extrusion."""

    index: int
    """the G-code's layer number"""
    z_mm: float
    unsupported_mm: float
    """length of extrusion path not supported (bridges excluded)"""
    point: tuple[float, float]
    """one unsupported sample, XY mm"""
    roles: dict[str, float]
    """unsupported mm by role"""


@dataclass(frozen=True)
class Printability:
    """What ``check_printability`` found. ``ok`` when no sample hangs in the air."""

    samples: int
    unsupported_samples: int
    unsupported_mm: float
    """extrusion path length (not filament) that hangs in the air, bridges excluded"""
    bridged_mm: float
    """path length in the air but inside an allowed bridge"""
    path_mm: float
    """all extrusion path length checked"""
    layers: int
    layer_height_mm: float
    roles: dict[str, float]
    """unsupported mm by role, largest first"""
    worst: tuple[LayerProblem, ...]
    """the layers with the most unsupported length, worst first"""
    problem_layers: int = 0
    """how many layers have any unsupported sample"""
    settings: dict[str, float] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.unsupported_samples == 0

    def summary(self) -> str:
        """One paragraph a failing assertion can print: totals, roles and the worst layers."""
        head = (
            f"{self.unsupported_mm:.1f} mm of {self.path_mm:.0f} mm extrusion unsupported "
            f"({self.unsupported_samples}/{self.samples} samples, {self.problem_layers}/{self.layers} layers; "
            f"bridged {self.bridged_mm:.1f} mm)"
        )
        if not self.roles:
            return head
        roles = ", ".join(f"{name or '?'} {mm:.1f}" for name, mm in self.roles.items())
        worst = "; ".join(
            f"layer {p.index} z={p.z_mm:.2f}: {p.unsupported_mm:.1f} mm near ({p.point[0]:.1f}, {p.point[1]:.1f})"
            for p in self.worst
        )
        return f"{head}; by role: {roles}; worst: {worst}"

    def as_dict(self) -> dict[str, object]:
        return {
            "samples": self.samples,
            "unsupported_samples": self.unsupported_samples,
            "unsupported_mm": round(self.unsupported_mm, 2),
            "bridged_mm": round(self.bridged_mm, 2),
            "path_mm": round(self.path_mm, 1),
            "layers": self.layers,
            "problem_layers": self.problem_layers,
            "layer_height_mm": self.layer_height_mm,
            "roles": {k: round(v, 2) for k, v in self.roles.items()},
            "worst": [
                {
                    "index": p.index,
                    "z_mm": p.z_mm,
                    "unsupported_mm": round(p.unsupported_mm, 2),
                    "point": [round(p.point[0], 2), round(p.point[1], 2)],
                    "roles": p.roles,
                }
                for p in self.worst
            ],
            "settings": self.settings,
        }


@dataclass(frozen=True)
class _Samples:
    """Points along a layer's segments, m samples, in path order (segment by segment)."""

    xy: FloatArray  # (m, 2)
    segment: IntArray  # (m,) the segment each lies on
    weight: FloatArray  # (m,) path length each stands for (a segment's samples sum to its length)


def _sample(layer: PrintedLayer, sample_mm: float) -> _Samples:
    """Every segment sampled at both ends and at most ``sample_mm`` apart."""
    delta = layer.end - layer.start
    length = np.hypot(delta[:, 0], delta[:, 1])
    pieces = np.maximum(1, np.ceil(length / sample_mm).astype(np.int64))
    count = pieces + 1
    segment = np.repeat(np.arange(len(length), dtype=np.int64), count)
    offsets = np.concatenate([[0], np.cumsum(count)[:-1]])
    step = np.arange(len(segment), dtype=np.int64) - offsets[segment]
    t = step / pieces[segment]
    xy = layer.start[segment] + t[:, None] * delta[segment]
    end_point = (step == 0) | (step == pieces[segment])
    weight = (length / pieces)[segment] * np.where(end_point, 0.5, 1.0)
    return _Samples(xy, segment, weight)


def _runs(layer: PrintedLayer) -> IntArray:
    """(k,) run id of each segment: consecutive moves that continue in a straight line share a run."""
    if len(layer.move) == 0:
        return np.zeros(0, dtype=np.int64)
    d = layer.end - layer.start
    norm = np.hypot(d[:, 0], d[:, 1])
    prev, cur = d[:-1], d[1:]
    cross = np.abs(prev[:, 0] * cur[:, 1] - prev[:, 1] * cur[:, 0])
    dot = np.einsum("ij,ij->i", prev, cur)
    joined = np.all(np.abs(layer.start[1:] - layer.end[:-1]) < 1e-6, axis=1) & (np.diff(layer.move) == 1)
    straight = (cross <= _COLLINEAR_SIN * norm[:-1] * norm[1:]) & (dot > 0.0)
    runs: IntArray = np.concatenate([[0], np.cumsum(~(joined & straight))]).astype(np.int64)
    return runs


class _CellIndex:
    """Conservative nearness test on a grid: a point whose cell is marked lies within ``reach`` of a sample.

    Cells of side reach / (2 sqrt 2); a layer's marked cells are its samples' cells and their 8 neighbours,
    so any point in a marked cell is less than 2 sqrt 2 cells, i.e. ``reach``, from one of the samples. A point
    in an unmarked cell may still be near (between samples): those get the exact test.
    """

    def __init__(self, origin: FloatArray, reach_mm: float, span: FloatArray) -> None:
        self.origin = origin
        self.cell = reach_mm / (2.0 * math.sqrt(2.0))
        self.stride = math.ceil(float(span[1]) / self.cell) + 4
        self.offsets = np.array([dx * self.stride + dy for dx in (-1, 0, 1) for dy in (-1, 0, 1)], dtype=np.int64)

    def keys(self, xy: FloatArray) -> IntArray:
        cells = np.floor((xy - self.origin) / self.cell).astype(np.int64) + 2
        keys: IntArray = cells[:, 0] * self.stride + cells[:, 1]
        return keys

    def marked(self, xy: FloatArray) -> IntArray:
        grown: IntArray = np.unique((self.keys(xy)[:, None] + self.offsets[None, :]).reshape(-1))
        return grown

    @staticmethod
    def contains(marked: IntArray, keys: IntArray) -> BoolArray:
        where = np.searchsorted(marked, keys)
        where = np.minimum(where, len(marked) - 1)
        hit: BoolArray = marked[where] == keys if len(marked) else np.zeros(len(keys), dtype=bool)
        return hit


def _within(tree: shapely.STRtree, points: FloatArray, distance: float) -> BoolArray:
    """(p,) bool: points within ``distance`` of some line of ``tree`` (exact)."""
    out = np.zeros(len(points), dtype=bool)
    if len(points) == 0 or len(tree) == 0:
        return out
    hits = tree.query(shapely.points(points), predicate="dwithin", distance=distance)
    out[hits[0]] = True
    return out


class _Material:
    """One kind of material below (support, or part, or both) with the distance that supports a sample."""

    def __init__(
        self,
        layers: Sequence[PrintedLayer],
        samples: Sequence[_Samples],
        kind: Sequence[BoolArray],
        reach_mm: float,
        origin: FloatArray,
        span: FloatArray,
    ) -> None:
        self.layers = layers
        self.kind = kind  # per layer, (k,) bool: the segments of this kind
        self.reach = reach_mm
        self.cells = _CellIndex(origin, reach_mm, span)
        self.marked = [self.cells.marked(s.xy[k[s.segment]]) for s, k in zip(samples, kind, strict=True)]
        self._trees: dict[int, shapely.STRtree] = {}

    def tree(self, j: int) -> shapely.STRtree:
        if j not in self._trees:
            layer, pick = self.layers[j], self.kind[j]
            self._trees[j] = shapely.STRtree(segment_lines(layer.start[pick], layer.end[pick]))
        return self._trees[j]

    def forget_below(self, j: int) -> None:
        """Drop the trees of the layers under ``j``: no later window reaches them."""
        for key in [k for k in self._trees if k < j]:
            del self._trees[key]


def check_printability(
    source: GcodeMoves | Path | str,
    *,
    max_distance_mm: float = 1.5,
    part_distance_mm: float | None = None,
    bridge_max_mm: float = 10.0,
    sample_mm: float = 0.5,
    width_mm: float = 0.4,
    layer_height_mm: float | None = None,
    z_gap_mm: float = 0.2,
    z_tolerance_mm: float = 0.05,
    worst: int = 5,
) -> Printability:
    """Check that no extrusion of ``source`` (moves, or a G-code file path) hangs in the air.

    A sample of a layer at height z is supported when its distance to the material below is at most
    ``max_distance_mm`` (a line-spacing-scale figure: 1.5 mm lets a layer rest on 2.5 mm-spaced support
    lines). The material below is the footprint (segments buffered by ``width_mm`` / 2) of the layers whose
    height lies in [z - layer height - ``z_gap_mm`` - ``z_tolerance_mm``, z) - support stops ``z_gap_mm``
    under the part - and the bed for the layers whose window reaches it (the lowest two at 0.2 mm).
    ``layer_height_mm`` defaults to the most common Z step.
    ``part_distance_mm``, when given, replaces ``max_distance_mm`` for material that is part (not a support
    role): a stricter figure there tells a gentle overhang the part itself holds from one hanging off it.

    Bridges: along one straight run (a segment, or consecutive collinear segments), a stretch in the air
    between two samples lying on the footprint below is allowed when the run's path over air between
    them (from where it leaves the footprint to where it meets it again) is at most ``bridge_max_mm``
    long - the bridge's real span, anchor to anchor.
    """
    moves = _moves_of(source)
    layers = printed_layers(moves)
    height = layer_height_mm if layer_height_mm is not None else estimate_layer_height(layers) if layers else 0.2
    part_mm = max_distance_mm if part_distance_mm is None else part_distance_mm
    settings = {
        "max_distance_mm": max_distance_mm, "part_distance_mm": part_mm, "bridge_max_mm": bridge_max_mm,
        "sample_mm": sample_mm, "width_mm": width_mm, "layer_height_mm": height, "z_gap_mm": z_gap_mm,
        "z_tolerance_mm": z_tolerance_mm,
    }  # fmt: skip
    if not layers:
        return Printability(0, 0, 0.0, 0.0, 0.0, 0, height, {}, (), 0, settings)
    zs = np.array([layer.z_mm for layer in layers])
    first, last = _windows(zs, height + z_gap_mm + z_tolerance_mm)
    # The bed is material under every layer whose window reaches down to it, as support z_gap under a
    # layer holds it: the second layer's beads over bare bed have the bed 0.2 mm under them.
    bed_z = zs[0] - height
    on_bed = (zs <= zs[0] + _SAME_Z_MM) | (zs - (height + z_gap_mm + z_tolerance_mm) <= bed_z + _SAME_Z_MM)
    samples = [_sample(layer, sample_mm) for layer in layers]
    every = np.concatenate([layer.start for layer in layers] + [layer.end for layer in layers])
    far = max(max_distance_mm, part_mm) + width_mm
    low = every.min(axis=0) - far
    span = every.max(axis=0) + far - low
    half = width_mm / 2.0  # the distances are to the footprint: to a centre line, add half a width
    if part_mm == max_distance_mm:
        anything = [np.ones(len(layer.move), dtype=bool) for layer in layers]
        materials = [_Material(layers, samples, anything, max_distance_mm + half, low, span)]
    else:
        support_role = np.array([is_support_role(name) for name in moves.roles] + [False])
        support = [support_role[layer.role] for layer in layers]
        materials = [
            _Material(layers, samples, [~k for k in support], part_mm + half, low, span),
            _Material(layers, samples, support, max_distance_mm + half, low, span),
        ]
    role_names = moves.roles

    total_samples = unsupported_samples = problem_layers = 0
    unsupported_mm = bridged_mm = path_mm = 0.0
    by_role: dict[str, float] = {}
    problems: list[LayerProblem] = []
    for i, (layer, s) in enumerate(zip(layers, samples, strict=True)):
        total_samples += len(s.xy)
        path_mm += float(s.weight.sum())
        if on_bed[i]:
            continue
        below = range(int(first[i]), int(last[i]))
        for material in materials:
            material.forget_below(below.start)
        air = _in_air(materials, below, s)
        if not air.any():
            continue
        forgiven = _bridged(layers, below, layer, s, air, half, bridge_max_mm)
        bridged_mm += float(s.weight[air & forgiven].sum())
        air &= ~forgiven
        if not air.any():
            continue
        count = int(air.sum())
        length = float(s.weight[air].sum())
        unsupported_samples += count
        unsupported_mm += length
        problem_layers += 1
        roles = _by_role(layer.role[s.segment[air]], s.weight[air], role_names)
        for name, mm in roles.items():
            by_role[name] = by_role.get(name, 0.0) + mm
        pick = np.flatnonzero(air)[count // 2]
        problems.append(
            LayerProblem(layer.index, layer.z_mm, length, (float(s.xy[pick, 0]), float(s.xy[pick, 1])), roles)
        )
    problems.sort(key=lambda p: -p.unsupported_mm)
    ordered_roles = dict(sorted(by_role.items(), key=lambda kv: -kv[1]))
    return Printability(
        samples=total_samples, unsupported_samples=unsupported_samples, unsupported_mm=unsupported_mm,
        bridged_mm=bridged_mm, path_mm=path_mm, layers=len(layers), layer_height_mm=height, roles=ordered_roles,
        worst=tuple(problems[:worst]), problem_layers=problem_layers, settings=settings,
    )  # fmt: skip


def _in_air(materials: Sequence[_Material], below: range, s: _Samples) -> BoolArray:
    """(m,) bool: samples farther than each material's reach from its centre lines in every layer ``below``."""
    air = np.ones(len(s.xy), dtype=bool)
    if len(below) == 0:
        return air
    # the cell test first, nearest layer first: it settles most samples, so the exact test sees few
    for material in materials:
        keys = material.cells.keys(s.xy)
        for j in reversed(below):
            if len(material.marked[j]):
                air[air] = ~material.cells.contains(material.marked[j], keys[air])
    for material in materials:
        for j in reversed(below):
            if not air.any():
                return air
            if material.kind[j].any():
                air[air] = ~_within(material.tree(j), s.xy[air], material.reach)
    return air


def _bridged(
    layers: Sequence[PrintedLayer],
    below: range,
    layer: PrintedLayer,
    s: _Samples,
    air: BoolArray,
    on_mm: float,
    bridge_max_mm: float,
) -> BoolArray:
    """(m,) bool: samples inside an allowed bridge. Only runs holding a sample in the air are looked at: each
    of their samples is tested for lying on the footprint below (within ``on_mm`` of a centre line)."""
    forgiven = np.zeros(len(s.xy), dtype=bool)
    if bridge_max_mm <= 0.0 or len(below) == 0:
        return forgiven
    run = _runs(layer)[s.segment]
    look = np.isin(run, np.unique(run[air]))
    idx = np.flatnonzero(look)
    on = np.zeros(len(idx), dtype=bool)
    for j in below:
        on[~on] = _within(layers[j].tree, s.xy[idx[~on]], on_mm)
    r = run[idx]
    xy = s.xy[idx]
    # maximal stretches of samples off the footprint, within one run
    new = np.ones(len(idx), dtype=bool)
    new[1:] = (on[1:] != on[:-1]) | (r[1:] != r[:-1])
    stretch = np.cumsum(new) - 1
    starts = np.flatnonzero(new)
    ends = np.append(starts[1:], len(idx)) - 1  # inclusive
    ok = np.zeros(len(starts), dtype=bool)
    off = ~on[starts]
    before, after = starts - 1, ends + 1
    inside = off & (before >= 0) & (after < len(idx))
    b, a = before[inside], after[inside]
    anchored = (r[b] == r[starts[inside]]) & (r[a] == r[starts[inside]]) & on[b] & on[a]
    trees = [layers[j].tree for j in below]
    leaves = _footprint_edge(xy[b], xy[starts[inside]], trees, on_mm)
    meets = _footprint_edge(xy[a], xy[ends[inside]], trees, on_mm)
    span = np.hypot(*(meets - leaves).T)
    ok[np.flatnonzero(inside)] = anchored & (span <= bridge_max_mm + _EDGE_TOLERANCE_MM)
    forgiven[idx] = ok[stretch]
    return forgiven


def _footprint_edge(
    on_xy: FloatArray, off_xy: FloatArray, trees: Sequence[shapely.STRtree], on_mm: float
) -> FloatArray:
    """(k, 2) where the segment from each point on the footprint (within ``on_mm`` of a centre line of
    ``trees``) to its neighbour off it crosses the footprint's edge, by bisection."""
    lo, hi = on_xy.copy(), off_xy.copy()
    for _ in range(_EDGE_STEPS):
        mid = (lo + hi) / 2.0
        on = np.zeros(len(mid), dtype=bool)
        for tree in trees:
            on[~on] = _within(tree, mid[~on], on_mm)
        lo[on], hi[~on] = mid[on], mid[~on]
    edge: FloatArray = (lo + hi) / 2.0
    return edge


def _by_role(role: IntArray, weight: FloatArray, names: Sequence[str]) -> dict[str, float]:
    sums = np.bincount(role + 1, weights=weight)
    return {("" if k == 0 else names[k - 1]): float(v) for k, v in enumerate(sums) if v > 0.0}


# --- support contact ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class ContactArea:
    """What ``contact_area`` found: where the top of the support lies under the part."""

    area_mm2: float
    """support top under part extrusions of the layers up to z_gap + one layer height above (the contact)"""
    reach_area_mm2: float
    """the same with part layers up to ``reach_mm`` above: also support that stops short of the part"""
    support_top_mm2: float
    """all support top (also where nothing rests on it: flanks of the support, tips under nothing)"""
    by_dz: dict[float, float]
    """mm² of support top by the Z step (mm, nozzle to nozzle) to the first part layer above it"""
    layers: tuple[tuple[int, float, float], ...]
    """(layer number, z mm, contact mm²) of each support layer with contact"""
    settings: dict[str, float] = field(default_factory=dict)

    def as_dict(self) -> dict[str, object]:
        return {
            "area_mm2": round(self.area_mm2, 2),
            "reach_area_mm2": round(self.reach_area_mm2, 2),
            "support_top_mm2": round(self.support_top_mm2, 2),
            "by_dz": {f"{k:.2f}": round(v, 2) for k, v in self.by_dz.items()},
            "contact_layers": len(self.layers),
            "settings": self.settings,
        }


def contact_area(
    source: GcodeMoves | Path | str,
    *,
    z_gap_mm: float = 0.2,
    layer_height_mm: float | None = None,
    width_mm: float = 0.4,
    z_tolerance_mm: float = 0.05,
    top_layers: int = 2,
    reach_mm: float = 1.05,
) -> ContactArea:
    """Area where support touches the part above it, from ``source`` (moves, or a G-code file path).

    A support layer's top is its support footprint (support-role segments buffered by ``width_mm`` / 2) not
    covered by the support footprint of the layers up to ``top_layers`` layer heights above. Each point of
    the top is charged to the first part (non-support) layer above whose footprint covers it, up to
    ``reach_mm``; the contact (``area_mm2``) counts those up to ``z_gap_mm`` + one layer height
    (+ ``z_tolerance_mm``) above, the support the part rests on. Summed over layers, mm².

    Support lines that the support above retraces (every sample within 10 % of a line width of a support
    line above) count as covered whole; only the other lines, and the lines near them, are buffered.
    """
    moves = _moves_of(source)
    layers = printed_layers(moves)
    height = layer_height_mm if layer_height_mm is not None else estimate_layer_height(layers) if layers else 0.2
    settings = {"z_gap_mm": z_gap_mm, "layer_height_mm": height, "width_mm": width_mm,
                "z_tolerance_mm": z_tolerance_mm, "top_layers": float(top_layers), "reach_mm": reach_mm}  # fmt: skip
    support_role = np.array([is_support_role(name) for name in moves.roles] + [False])  # -1 -> last: no role
    sub = _Subsets(layers, [support_role[layer.role] for layer in layers])
    zs = np.array([layer.z_mm for layer in layers])
    half = width_mm / 2.0
    contact_dz = z_gap_mm + height + z_tolerance_mm
    area = reach_area = top_area = 0.0
    by_dz: dict[float, float] = {}
    found: list[tuple[int, float, float]] = []
    for i, layer in enumerate(layers):
        support = sub.pick(i, True)
        if len(support) == 0:
            continue
        above = [j for j in _up_to(zs, i, top_layers * height + z_tolerance_mm) if len(sub.pick(j, True))]
        open_ = _not_retraced(layers, sub, i, above, 0.1 * width_mm)
        if len(open_) == 0:
            continue
        boxes = _boxes(layer.start[support[open_]], layer.end[support[open_]], width_mm)
        rest = _buffer([(layer, support[open_])], half)
        covers = _buffer([(layers[j], sub.near(j, True, boxes)) for j in above], half)
        if not covers.is_empty:
            rest = _overlay(shapely.difference, rest, covers)
        top_area += float(shapely.area(rest))
        touch = 0.0
        for j in _up_to(zs, i, reach_mm):
            if rest.is_empty:
                break
            resting = sub.near(j, False, boxes)
            if len(resting) == 0:
                continue
            part = _buffer([(layers[j], resting)], half)
            got = float(shapely.area(_overlay(shapely.intersection, rest, part)))
            if got <= 0.0:
                continue
            dz = round(float(zs[j] - zs[i]), 2)
            by_dz[dz] = by_dz.get(dz, 0.0) + got
            reach_area += got
            if zs[j] - zs[i] <= contact_dz:
                touch += got
            rest = _overlay(shapely.difference, rest, part)
        sub.forget_below(i - 1)
        if touch > 0.0:
            area += touch
            found.append((layer.index, layer.z_mm, touch))
    return ContactArea(area, reach_area, top_area, dict(sorted(by_dz.items())), tuple(found), settings)


class _Subsets:
    """Support (True) or part (False) segments of each layer: indices, lines and STRtrees, built on demand."""

    def __init__(self, layers: Sequence[PrintedLayer], support: Sequence[BoolArray]) -> None:
        self.layers = layers
        self.support = support
        self._lines: dict[tuple[int, bool], NDArray[np.object_]] = {}
        self._trees: dict[tuple[int, bool], shapely.STRtree] = {}

    def pick(self, i: int, support: bool) -> IntArray:
        chosen: IntArray = np.flatnonzero(self.support[i] if support else ~self.support[i]).astype(np.int64)
        return chosen

    def lines(self, i: int, support: bool) -> NDArray[np.object_]:
        key = (i, support)
        if key not in self._lines:
            idx = self.pick(i, support)
            self._lines[key] = segment_lines(self.layers[i].start[idx], self.layers[i].end[idx])
        return self._lines[key]

    def tree(self, i: int, support: bool) -> shapely.STRtree:
        key = (i, support)
        if key not in self._trees:
            self._trees[key] = shapely.STRtree(self.lines(i, support))
        return self._trees[key]

    def near(self, i: int, support: bool, boxes: NDArray[np.object_]) -> IntArray:
        """Indices (into the layer's segments, sorted) of this layer's lines of the kind whose bounding boxes meet
        ``boxes``: a superset of the lines whose footprint can touch those the boxes were grown around."""
        if len(self.pick(i, support)) == 0:
            return np.zeros(0, dtype=np.int64)
        hits = self.tree(i, support).query(boxes)
        chosen: IntArray = self.pick(i, support)[np.unique(hits[1])]
        return chosen

    def forget_below(self, i: int) -> None:
        for cache in (self._lines, self._trees):
            for key in [k for k in cache if k[0] <= i]:
                del cache[key]


def _segment_keys(start: FloatArray, end: FloatArray) -> IntArray:
    """(k,) int64 key of each segment, its end points rounded to 0.01 mm (16 bits each: +-327 mm)."""
    q = (np.round(np.hstack([start, end]) * 100.0).astype(np.int64) + 32768) & 0xFFFF
    keys: IntArray = (((q[:, 0] << 16 | q[:, 1]) << 16 | q[:, 2]) << 16 | q[:, 3]).astype(np.int64)
    return keys


def _not_retraced(
    layers: Sequence[PrintedLayer], sub: _Subsets, i: int, above: Sequence[int], tolerance: float
) -> IntArray:
    """Positions in layer ``i``'s support segments of those some sample of which lies farther than
    ``tolerance`` from every support line of the layers ``above``: the lines the support above does not simply
    print again. The same segment printed again (either way) is found by its key, the rest by sampling."""
    layer, pick = layers[i], sub.pick(i, True)
    if not above:
        return np.arange(len(pick), dtype=np.int64)
    seen = [_segment_keys(layers[j].start[sub.pick(j, True)], layers[j].end[sub.pick(j, True)]) for j in above]
    seen += [_segment_keys(layers[j].end[sub.pick(j, True)], layers[j].start[sub.pick(j, True)]) for j in above]
    again = np.isin(_segment_keys(layer.start[pick], layer.end[pick]), np.concatenate(seen))
    rest = pick[~again]
    part = PrintedLayer(layer.index, layer.z_mm, layer.start[rest], layer.end[rest], layer.role[rest],
                        layer.move[rest], layer.e[rest])  # fmt: skip
    s = _sample(part, 0.5)
    loose = np.ones(len(s.xy), dtype=bool)
    points = shapely.points(s.xy)
    for j in above:
        if not loose.any():
            break
        hits = sub.tree(j, True).query(points[loose], predicate="dwithin", distance=tolerance)
        where = np.flatnonzero(loose)
        loose[where[hits[0]]] = False
    open_rest = np.bincount(s.segment, weights=loose, minlength=len(rest)) > 0
    open_: IntArray = np.flatnonzero(~again)[open_rest].astype(np.int64)
    return open_


def _polylines(layer: PrintedLayer, idx: IntArray) -> NDArray[np.object_]:
    """The segments ``idx`` (sorted) of ``layer`` as LineStrings, connected consecutive segments joined: buffering
    a few long lines is ~10x faster than buffering many short ones."""
    if len(idx) == 0:
        return np.zeros(0, dtype=object)
    start, end = layer.start[idx], layer.end[idx]
    joined = (np.diff(layer.move[idx]) == 1) & np.all(np.abs(start[1:] - end[:-1]) < 1e-6, axis=1)
    head = np.concatenate([[True], ~joined])  # the segments that begin a polyline
    line = np.cumsum(head) - 1
    # each polyline's points: its first segment's start, then every segment's end, in order
    coords = np.concatenate([start[head], end])
    ids = np.concatenate([line[head], line])
    rank = np.concatenate([np.flatnonzero(head) * 2, np.arange(len(idx)) * 2 + 1])
    order = np.argsort(rank, kind="stable")
    lines: NDArray[np.object_] = shapely.linestrings(coords[order], indices=ids[order])
    return lines


def _buffer(pieces: Sequence[tuple[PrintedLayer, IntArray]], half_width: float) -> shapely.Geometry:
    """Union of the segments of every (layer, sorted segment indices) piece buffered by ``half_width``, in one
    buffer (cheaper than uniting separate buffers). Coarse round caps: areas within ~0.3 %."""
    lines = [_polylines(layer, idx) for layer, idx in pieces if len(idx)]
    if not lines:
        return shapely.Polygon()
    return shapely.buffer(shapely.multilinestrings(np.concatenate(lines)), half_width, quad_segs=2)


def _overlay(operation: Callable[..., shapely.Geometry], a: shapely.Geometry, b: shapely.Geometry) -> shapely.Geometry:
    """``operation(a, b)``; again on repaired inputs when GEOS fails: its buffer of many crossing polylines is,
    rarely, invalid (nested shells; seen on tree-support layers)."""
    try:
        return operation(a, b)
    except shapely.errors.GEOSException:
        return operation(shapely.make_valid(a), shapely.make_valid(b))


def _boxes(start: FloatArray, end: FloatArray, grow_mm: float) -> NDArray[np.object_]:
    """(k,) bounding boxes of the segments grown by ``grow_mm`` on every side."""
    low, high = np.minimum(start, end) - grow_mm, np.maximum(start, end) + grow_mm
    boxes: NDArray[np.object_] = shapely.box(low[:, 0], low[:, 1], high[:, 0], high[:, 1])
    return boxes


def _up_to(zs: FloatArray, i: int, above_mm: float) -> range:
    """Indices of the heights in (zs[i], zs[i] + above_mm]."""
    first = int(np.searchsorted(zs, zs[i] + _SAME_Z_MM, side="right"))
    last = int(np.searchsorted(zs, zs[i] + above_mm, side="right"))
    return range(first, max(first, last))


# --- filament by role ---------------------------------------------------------------------------------


def role_filament_mm(source: GcodeMoves | Path | str) -> dict[str, float]:
    """Filament (mm) pushed by extruding moves, by ``;TYPE:`` role ("" for moves before any)."""
    moves = _moves_of(source)
    mask = moves.extruding
    return _by_role(moves.role[mask], moves.e[mask], moves.roles)


def support_filament_mm(source: GcodeMoves | Path | str) -> float:
    """Filament (mm) of the support roles (support and its interface) of a G-code."""
    return sum(mm for name, mm in role_filament_mm(source).items() if is_support_role(name))
