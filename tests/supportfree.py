"""Support-free criteria of issue 5, checked on five-axis (or 3-axis) G-code read back to part coordinates.

Test helper (imported by tests as ``supportfree``, like ``printability``). It has its own small G-code
reader on purpose: it is the independent check of what the core's reader and writer do with A and C.

Machine point q and part point p, with ``a`` a point on the A axis, ``c`` one on the C axis (at A = 0)
and sA, sC the senses from the ``; pentaslice:kinematics {...}`` header line:
``q = a + Rx(sA A) ((c - a) + Rz(sC C) (p - c))``, tool axis ``t = Rz(-sC C) Rx(-sA A) (0, 0, 1)``.
A file without that line, or with type ``xyz``, has A = C = 0 (part = machine coordinates).

A layer is the extrusion of one ``;LAYER:`` number at one tool axis and one machine height: a plane in part
coordinates, normal t. Each layer is measured in its own frame (in-plane u, v and the level w = p.t)
against the material printed before it (extrusion samples of every role and component, taken into the same
frame) lying 0.3 to ~2 layer heights under it along t:

- ``outer_wall_overhang_mm``: outer-wall length farther than tan(overhang) x layer height, in the plane,
  from that material: the wall steps out more than the overhang angle allows;
- ``hanging_mm``: extrusion of any role farther than 1.5 line widths from it, except straight bridges
  anchored on both ends up to ``bridge_max_mm`` (as ``printability``) and the first layer on the bed;
- ``support_mm``: extrusion path of the support roles.

Distances go to samples of the material every ``sample_mm`` (0.1 mm: a step measured to within 5 µm of
the threshold), found with one cKDTree per layer over the slab of material under it.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

OUTER_WALL_ROLES = ("WALL-OUTER", "External perimeter", "Overhang perimeter")
_WORD = re.compile(r"([A-Za-z])\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)")
_COLLINEAR_SIN = math.sin(math.radians(3.0))
_JOIN_MM = 1e-4
"""Segment ends closer than this (after the transform to part coordinates) are the same point."""


def is_support_role(name: str) -> bool:
    return "SUPPORT" in name.upper()


# --- kinematics ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TableKinematics:
    """The table-tilting A/C machine of the header line; ``xyz`` machines are the same with A = C = 0."""

    type: str = "xyz"
    a_axis_point: tuple[float, float, float] = (0.0, 0.0, 0.0)
    c_axis_point: tuple[float, float, float] = (0.0, 0.0, 0.0)
    a_sign: float = 1.0
    c_sign: float = 1.0

    @staticmethod
    def from_header(line: str) -> TableKinematics:
        data = json.loads(line.split("pentaslice:kinematics", 1)[1])
        kind = str(data.get("type", "xyz"))
        if kind == "xyz":
            return TableKinematics()
        if kind != "xyzac-trt":
            raise ValueError(f"supportfree: unknown kinematics type {kind!r}")
        a, c = data["a_axis_point"], data["c_axis_point"]
        return TableKinematics(kind, (float(a[0]), float(a[1]), float(a[2])), (float(c[0]), float(c[1]), float(c[2])),
                               float(data.get("a_sign", 1)), float(data.get("c_sign", 1)))  # fmt: skip

    def to_part(self, q: FloatArray, a_deg: FloatArray, c_deg: FloatArray) -> FloatArray:
        """(n, 3) part points of machine points ``q`` ((n, 3) mm) at table angles ``a_deg``, ``c_deg`` ((n,))."""
        a, c = np.asarray(self.a_axis_point), np.asarray(self.c_axis_point)
        ta, tc = np.radians(self.a_sign * a_deg), np.radians(self.c_sign * c_deg)
        v = q - a
        ca, sa = np.cos(ta), np.sin(ta)
        # Rx(-ta) v, less (c - a)
        x, y, z = (
            v[:, 0] - (c - a)[0],
            ca * v[:, 1] + sa * v[:, 2] - (c - a)[1],
            -sa * v[:, 1] + ca * v[:, 2] - (c - a)[2],
        )
        cc, sc = np.cos(tc), np.sin(tc)
        part: FloatArray = np.stack([cc * x + sc * y, -sc * x + cc * y, z], axis=1) + c
        return part

    def to_machine(self, p: FloatArray, a_deg: FloatArray, c_deg: FloatArray) -> FloatArray:
        """(n, 3) machine points of part points ``p`` ((n, 3) mm): the inverse of ``to_part``."""
        a, c = np.asarray(self.a_axis_point), np.asarray(self.c_axis_point)
        ta, tc = np.radians(self.a_sign * a_deg), np.radians(self.c_sign * c_deg)
        v = p - c
        cc, sc = np.cos(tc), np.sin(tc)
        x, y, z = (
            cc * v[:, 0] - sc * v[:, 1] + (c - a)[0],
            sc * v[:, 0] + cc * v[:, 1] + (c - a)[1],
            v[:, 2] + (c - a)[2],
        )
        ca, sa = np.cos(ta), np.sin(ta)
        q: FloatArray = np.stack([x, ca * y - sa * z, sa * y + ca * z], axis=1) + a
        return q

    def tool_axis(self, a_deg: FloatArray, c_deg: FloatArray) -> FloatArray:
        """(n, 3) unit tool axes in part coordinates at table angles ``a_deg``, ``c_deg`` ((n,))."""
        ta, tc = np.radians(self.a_sign * a_deg), np.radians(self.c_sign * c_deg)
        return np.stack([np.sin(tc) * np.sin(ta), np.cos(tc) * np.sin(ta), np.cos(ta)], axis=1)


# --- reading ------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class AxisMoves:
    """Every move of a file, n moves: machine start/end (n, 5) X Y Z A C (mm, deg), e (n,) mm filament,
    layer, role (index into roles, -1 none), component (index into components, -1 none), height_mm (n,)
    (the ``;HEIGHT:`` in force, NaN none)."""

    start: FloatArray
    end: FloatArray
    e: FloatArray
    layer: IntArray
    role: IntArray
    component: IntArray
    height_mm: FloatArray
    roles: tuple[str, ...]
    components: tuple[str, ...]
    kinematics: TableKinematics
    layer_marks: bool


class _Reader:
    def __init__(self) -> None:
        self.pos = [0.0] * 5  # X Y Z A C
        self.e_pos, self.absolute, self.relative_e = 0.0, True, False
        self.layer, self.role, self.component, self.height = -1, -1, -1, math.nan
        self.roles: dict[str, int] = {}
        self.components: dict[str, int] = {}
        self.kinematics = TableKinematics()
        self.layer_marks = False
        self.rows: list[tuple[float, ...]] = []

    def comment(self, body: str) -> None:
        body = body.strip()
        if body.startswith("LAYER:"):
            self.layer, self.layer_marks = int(float(body[6:])), True
        elif body.startswith("TYPE:"):
            self.role = self.roles.setdefault(body[5:].strip(), len(self.roles))
        elif body.startswith("HEIGHT:"):
            self.height = float(body[7:])
        elif body.upper().startswith("COMPONENT:"):
            label = (body[10:].split() or [""])[0]  # ours: ";COMPONENT:2 A=30.000 C=90.000"
            self.component = self.components.setdefault(label, len(self.components))
        elif body.startswith("pentaslice:kinematics"):
            self.kinematics = TableKinematics.from_header(body)

    def code(self, code: str) -> None:
        head, _, rest = code.strip().partition(" ")
        head = head.upper()
        if head in ("G0", "G1", "G00", "G01", "G2", "G3", "G02", "G03"):
            self.move(int(head[1:]), {k.upper(): float(v) for k, v in _WORD.findall(rest)})
        elif head in ("G90", "G91"):
            self.absolute = head == "G90"
        elif head in ("M82", "M83"):
            self.relative_e = head == "M83"
        elif head in ("G92", "G28"):
            words = {k.upper(): float(v) for k, v in _WORD.findall(rest)}
            named = [k for k in "XYZAC" if k in words or k in rest.upper()]
            for axis, letter in enumerate("XYZAC"):
                if letter in named or (head == "G28" and not named):
                    self.pos[axis] = 0.0 if head == "G28" else words.get(letter, 0.0)
            if head == "G92" and "E" in words:
                self.e_pos = words["E"]

    def move(self, command: int, words: dict[str, float]) -> None:
        target = list(self.pos)
        for axis, letter in enumerate("XYZAC"):
            if letter in words:
                target[axis] = words[letter] if self.absolute else target[axis] + words[letter]
        de = 0.0
        if "E" in words:
            de = words["E"] if self.relative_e else words["E"] - self.e_pos
            self.e_pos = self.e_pos + words["E"] if self.relative_e else words["E"]
        if target == self.pos and de == 0.0:
            return
        points = (
            [target] if command < 2 or not ({"I", "J", "R"} & set(words)) else _arc(self.pos, target, words, command)
        )
        total = sum(math.dist(p[:3], q[:3]) for p, q in zip([self.pos, *points[:-1]], points, strict=True)) or 1.0
        previous = self.pos
        for point in points:
            share = de * math.dist(previous[:3], point[:3]) / total if len(points) > 1 else de
            self.rows.append((*previous, *point, share, self.layer, self.role, self.component, self.height))
            previous = point
        self.pos = target


def _arc(start: list[float], end: list[float], words: dict[str, float], command: int) -> list[list[float]]:
    """Points after ``start`` along a G2 (clockwise) / G3 arc in machine XY to ``end``, chords <= 0.01 mm off."""
    if "R" in words and "I" not in words and "J" not in words:
        half = math.dist(start[:2], end[:2]) / 2.0
        r = words["R"]
        h = math.sqrt(max(r * r - half * half, 0.0)) * (1.0 if (command == 3) == (r > 0) else -1.0)
        mx, my = (start[0] + end[0]) / 2.0, (start[1] + end[1]) / 2.0
        dx, dy = (end[0] - start[0]) / (2.0 * half or 1.0), (end[1] - start[1]) / (2.0 * half or 1.0)
        centre = (mx - h * dy, my + h * dx)
    else:
        centre = (start[0] + words.get("I", 0.0), start[1] + words.get("J", 0.0))
    radius = math.dist(start[:2], centre)
    a0 = math.atan2(start[1] - centre[1], start[0] - centre[0])
    a1 = math.atan2(end[1] - centre[1], end[0] - centre[0])
    sweep = ((a0 - a1) if command == 2 else (a1 - a0)) % (2.0 * math.pi) or 2.0 * math.pi
    step = 2.0 * math.acos(max(-1.0, 1.0 - 0.01 / radius)) if radius > 0.01 else sweep
    count = max(1, math.ceil(sweep / step))
    sign = -1.0 if command == 2 else 1.0
    out = []
    for k in range(1, count):
        t, angle = k / count, a0 + sign * sweep * k / count
        rest = [s + (e - s) * t for s, e in zip(start[2:], end[2:], strict=True)]
        out.append([centre[0] + radius * math.cos(angle), centre[1] + radius * math.sin(angle), *rest])
    return [*out, end]


def read_axis_gcode(text: str) -> AxisMoves:
    """Moves of G-code ``text`` with their A and C words and the header's kinematics."""
    reader = _Reader()
    for line in text.splitlines():
        code, _, comment = line.partition(";")
        if code.strip():
            reader.code(code)
        elif comment:
            reader.comment(comment)
    table = np.asarray(reader.rows, dtype=np.float64).reshape(-1, 15)
    return AxisMoves(
        start=table[:, 0:5], end=table[:, 5:10], e=table[:, 10], layer=table[:, 11].astype(np.int64),
        role=table[:, 12].astype(np.int64), component=table[:, 13].astype(np.int64), height_mm=table[:, 14],
        roles=tuple(reader.roles), components=tuple(reader.components), kinematics=reader.kinematics,
        layer_marks=reader.layer_marks,
    )  # fmt: skip


# --- segments, samples and layers ---------------------------------------------------------------------


@dataclass(frozen=True)
class _Segments:
    """The k extruding moves in part coordinates, file order."""

    start: FloatArray  # (k, 3) mm
    end: FloatArray  # (k, 3) mm
    move: IntArray  # (k,) index of the move in the file
    axis: IntArray  # (k,) index into axes
    axes: FloatArray  # (f, 3) distinct tool axes
    angles: FloatArray  # (f, 2) A, C deg of each axis (the first seen)
    unit: IntArray  # (k,) layer (unit) index, units numbered in order of their first move
    run: IntArray  # (k,) component run: a new run where the tool axis or the COMPONENT label changes
    rotating: BoolArray  # (k,) A or C changes during the move
    role: IntArray
    layer: IntArray
    e: FloatArray
    height_mm: FloatArray


def _segments(moves: AxisMoves) -> _Segments:
    moved = np.any(moves.end != moves.start, axis=1)  # a turn of the table on the spot moves the nozzle too
    pick = (moves.e > 0.0) & moved
    if moves.layer_marks:
        pick &= moves.layer >= 0  # prime lines before the first layer belong to no layer
    move = np.flatnonzero(pick).astype(np.int64)
    s, e = moves.start[move], moves.end[move]
    kin = moves.kinematics
    start = kin.to_part(s[:, :3], s[:, 3], s[:, 4])
    end = kin.to_part(e[:, :3], e[:, 3], e[:, 4])
    tool = kin.tool_axis(s[:, 3], s[:, 4])
    axes, first, axis = np.unique(np.round(tool, 5), axis=0, return_index=True, return_inverse=True)
    axis = axis.reshape(-1).astype(np.int64)
    axes = axes / np.linalg.norm(axes, axis=1)[:, None]
    keys = np.stack([moves.layer[move].astype(np.float64), axis.astype(np.float64), np.round(s[:, 2], 3)], axis=1)
    _, unit_first, unit = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    rank = np.empty(len(unit_first), dtype=np.int64)
    rank[np.argsort(unit_first)] = np.arange(len(unit_first))
    component = moves.component[move]
    change = np.concatenate([[True], (np.diff(axis) != 0) | (np.diff(component) != 0)]) if len(move) else np.zeros(0)
    return _Segments(
        start=start, end=end, move=move, axis=axis, axes=axes, angles=s[first, 3:5], unit=rank[unit.reshape(-1)],
        run=(np.cumsum(change) - 1).astype(np.int64), rotating=np.any(s[:, 3:] != e[:, 3:], axis=1),
        role=moves.role[move], layer=moves.layer[move], e=moves.e[move], height_mm=moves.height_mm[move],
    )  # fmt: skip


@dataclass(frozen=True)
class _Samples:
    """m points along the segments, segment by segment in file order."""

    xyz: FloatArray  # (m, 3) part mm
    segment: IntArray  # (m,)
    weight: FloatArray  # (m,) path length each stands for


def _sample(seg: _Segments, sample_mm: float) -> _Samples:
    """Both ends of every segment and points at most ``sample_mm`` apart; end points weigh half a step."""
    delta = seg.end - seg.start
    length = np.linalg.norm(delta, axis=1)
    pieces = np.maximum(1, np.ceil(length / sample_mm).astype(np.int64))
    count = pieces + 1
    segment = np.repeat(np.arange(len(length), dtype=np.int64), count)
    offsets = np.concatenate([[0], np.cumsum(count)[:-1]]).astype(np.int64)
    step = np.arange(len(segment), dtype=np.int64) - offsets[segment]
    t = step / pieces[segment]
    xyz = seg.start[segment] + t[:, None] * delta[segment]
    end_point = (step == 0) | (step == pieces[segment])
    weight = (length / pieces)[segment] * np.where(end_point, 0.5, 1.0)
    return _Samples(xyz, segment, weight)


def _frame(axis: FloatArray) -> FloatArray:
    """(3, 3) rows u, v, t: an orthonormal frame whose third row is ``axis``."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(helper, axis)
    u /= np.linalg.norm(u)
    return np.stack([u, np.cross(axis, u), axis])


def _levels(seg: _Segments, samples: _Samples, units: int) -> FloatArray:
    """(units,) the level w = p.t of each layer in its own frame (the median over its samples)."""
    levels = np.zeros(units)
    w = np.einsum("ij,ij->i", samples.xyz, seg.axes[seg.axis[samples.segment]])
    unit = seg.unit[samples.segment]
    order = np.argsort(unit, kind="stable")
    bounds = np.searchsorted(unit[order], np.arange(units + 1))
    for k in range(units):
        levels[k] = float(np.median(w[order[bounds[k] : bounds[k + 1]]]))
    return levels


def _heights(
    seg: _Segments, levels: FloatArray, unit_axis: IntArray, nominal: float | None
) -> tuple[FloatArray, float]:
    """(units,) layer height of each layer and the nominal height: the level step to the highest lower layer
    of the same tool axis printed before, when that is within 3 nominal heights; else the ``;HEIGHT:`` of the
    layer, else the nominal (``nominal``, or the most common step)."""
    count = len(levels)
    step = np.full(count, np.nan)
    for f in np.unique(unit_axis):
        members = np.flatnonzero(unit_axis == f)
        for i, k in enumerate(members):
            lower = levels[members[:i]][levels[members[:i]] < levels[k] - 1e-3]
            if len(lower):
                step[k] = levels[k] - lower.max()
    if nominal is None:
        known = np.round(step[np.isfinite(step)], 2)
        values, counts = np.unique(known[known > 0], return_counts=True)
        nominal = float(values[np.argmax(counts)]) if len(values) else 0.2
    said = np.full(count, np.nan)
    said[seg.unit] = seg.height_mm
    heights = np.where(np.isfinite(step) & (step <= 3.0 * nominal), step, np.where(np.isfinite(said), said, nominal))
    return heights, nominal


def _line_width(seg: _Segments, heights: FloatArray, filament_diameter_mm: float, outer: BoolArray) -> float:
    """Median line width of the walls (or all lines) from filament per mm, as the rounded-rectangle section
    slicers assume: w = A / h + h (1 - pi / 4)."""
    length = np.linalg.norm(seg.end - seg.start, axis=1)
    h = heights[seg.unit]
    long = length >= 1.0
    pick = long & outer if (long & outer).any() else long
    if not pick.any():
        return 0.4
    area = seg.e[pick] * math.pi * filament_diameter_mm**2 / 4.0 / length[pick]
    width = float(np.median(area / h[pick] + h[pick] * (1.0 - math.pi / 4.0)))
    return min(max(width, 0.1), 2.0)


def _distances(seg: _Segments, s: _Samples, levels: FloatArray, heights: FloatArray, window: tuple[float, float, float],
               cap_mm: float) -> FloatArray:  # fmt: skip
    """(m,) in-plane distance of each sample to the nearest material sample under it, in its layer's frame:
    printed before the layer, its level in [w - (below x h + slack), w - gap x h]; inf beyond ``cap_mm``."""
    below, slack, gap = window
    units = len(levels)
    d = np.full(len(s.xyz), np.inf)
    unit = seg.unit[s.segment]
    by_unit = np.argsort(unit, kind="stable")
    bounds = np.searchsorted(unit[by_unit], np.arange(units + 1))
    first = np.full(units, len(seg.unit), dtype=np.int64)
    np.minimum.at(first, seg.unit, np.arange(len(seg.unit), dtype=np.int64))
    unit_axis = np.zeros(units, dtype=np.int64)
    unit_axis[seg.unit] = seg.axis
    for f, axis in enumerate(seg.axes):
        uvw = s.xyz @ _frame(axis).T
        by_w = np.argsort(uvw[:, 2], kind="stable")
        w_sorted = uvw[by_w, 2]
        for k in np.flatnonzero(unit_axis == f):
            i0 = np.searchsorted(w_sorted, levels[k] - (below * heights[k] + slack), side="left")
            i1 = np.searchsorted(w_sorted, levels[k] - gap * heights[k], side="right")
            material = by_w[i0:i1]
            material = material[s.segment[material] < first[k]]
            if len(material) == 0:
                continue
            mine = by_unit[bounds[k] : bounds[k + 1]]
            d[mine] = cKDTree(uvw[material, :2]).query(uvw[mine, :2], distance_upper_bound=cap_mm)[0]
    return d


def _runs(seg: _Segments) -> IntArray:
    """(k,) run id of each segment: consecutive moves of one layer continuing in a straight line share a run."""
    if len(seg.move) == 0:
        return np.zeros(0, dtype=np.int64)
    d = seg.end - seg.start
    norm = np.linalg.norm(d, axis=1)
    prev, cur = d[:-1], d[1:]
    cross = np.linalg.norm(np.cross(prev, cur), axis=1)
    dot = np.einsum("ij,ij->i", prev, cur)
    joined = (np.linalg.norm(seg.start[1:] - seg.end[:-1], axis=1) < _JOIN_MM) & (np.diff(seg.move) == 1)
    joined &= np.diff(seg.unit) == 0
    straight = (cross <= _COLLINEAR_SIN * norm[:-1] * norm[1:]) & (dot > 0.0)
    runs: IntArray = np.concatenate([[0], np.cumsum(~(joined & straight))]).astype(np.int64)
    return runs


def _bridged(run: IntArray, xyz: FloatArray, on: BoolArray, bridge_max_mm: float) -> BoolArray:
    """(m,) bool: samples in a stretch off the material, inside one straight run, whose neighbours on both
    sides lie on material at most ``bridge_max_mm`` apart (a bridge, anchor to anchor)."""
    forgiven = np.zeros(len(on), dtype=bool)
    if bridge_max_mm <= 0.0 or len(on) == 0:
        return forgiven
    new = np.ones(len(on), dtype=bool)
    new[1:] = (on[1:] != on[:-1]) | (run[1:] != run[:-1])
    stretch = np.cumsum(new) - 1
    starts = np.flatnonzero(new)
    ends = np.append(starts[1:], len(on)) - 1
    before, after = starts - 1, ends + 1
    inside = ~on[starts] & (before >= 0) & (after < len(on))
    b, a, first = before[inside], after[inside], starts[inside]
    anchored = (run[b] == run[first]) & (run[a] == run[first]) & on[b] & on[a]
    span = np.linalg.norm(xyz[a] - xyz[b], axis=1)
    ok = np.zeros(len(starts), dtype=bool)
    ok[np.flatnonzero(inside)] = anchored & (span <= bridge_max_mm + 1e-9)
    forgiven[:] = ok[stretch]
    return forgiven


# --- the report ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class LayerCheck:
    """One layer (a ;LAYER: number at one tool axis and machine height), measured in its own frame."""

    order: int
    """the layer's rank in file order"""
    index: int
    """its ;LAYER: number (-1 without)"""
    component: int
    """its component run (a new one wherever the tool axis or the COMPONENT label changes)"""
    a_deg: float
    c_deg: float
    tool_axis: tuple[float, float, float]
    level_mm: float
    """w = p.t of its points, part mm along the tool axis"""
    height_mm: float
    path_mm: float
    outer_wall_mm: float
    outer_wall_overhang_mm: float
    hanging_mm: float
    bridged_mm: float
    on_bed: bool
    point: tuple[float, float, float] | None
    """one hanging (else overhanging) sample, part mm"""


@dataclass(frozen=True)
class SupportFreeReport:
    """What ``check_support_free`` found; all lengths are extrusion path mm (not filament) unless named so."""

    support_mm: float
    support_filament_mm: float
    path_mm: float
    outer_wall_mm: float
    outer_wall_overhang_mm: float
    hanging_mm: float
    bridged_mm: float
    hanging_roles: dict[str, float]
    components: int
    tool_axes: int
    rotations_only_between_components: bool
    rotating_extrusions: int
    """extruding moves during which A or C changes"""
    rotation_moves: int
    """moves that change A or C"""
    kinematics: str
    layer_height_mm: float
    width_mm: float
    layers: tuple[LayerCheck, ...]
    settings: dict[str, float] = field(default_factory=dict)

    @property
    def overhang_ratio(self) -> float:
        return self.outer_wall_overhang_mm / self.outer_wall_mm if self.outer_wall_mm > 0 else 0.0

    def ok(self, max_overhang_ratio: float = 0.01, max_hanging_mm: float = 0.0) -> bool:
        """The issue's criteria: no support, overhang within the ratio, nothing hanging, 3+2 rotations."""
        return (self.support_mm == 0.0 and self.overhang_ratio <= max_overhang_ratio
                and self.hanging_mm <= max_hanging_mm and self.rotations_only_between_components)  # fmt: skip

    def worst(self, count: int = 5) -> list[LayerCheck]:
        bad = [layer for layer in self.layers if layer.hanging_mm > 0 or layer.outer_wall_overhang_mm > 0]
        return sorted(bad, key=lambda layer: -(layer.hanging_mm + layer.outer_wall_overhang_mm))[:count]

    def summary(self) -> str:
        """One paragraph for a failing assertion: the totals and the worst layers."""
        head = (
            f"{self.kinematics}: {self.components} component(s), {self.tool_axes} tool axis/axes, "
            f"{len(self.layers)} layers; support {self.support_mm:.1f} mm; outer wall overhang "
            f"{self.outer_wall_overhang_mm:.1f} of {self.outer_wall_mm:.0f} mm ({100 * self.overhang_ratio:.2f} %); "
            f"hanging {self.hanging_mm:.1f} mm of {self.path_mm:.0f} mm (bridged {self.bridged_mm:.1f}); "
            f"rotating extrusions {self.rotating_extrusions}"
        )
        worst = "; ".join(
            f"layer {w.index} (#{w.order}, component {w.component}, A{w.a_deg:g} C{w.c_deg:g}): hanging "
            f"{w.hanging_mm:.1f}, overhang {w.outer_wall_overhang_mm:.1f} mm near "
            f"{tuple(round(v, 1) for v in w.point) if w.point else '?'}"
            for w in self.worst()
        )
        return f"{head}; worst: {worst}" if worst else head

    def as_dict(self) -> dict[str, object]:
        skip = {"layers"}
        out: dict[str, object] = {k: v for k, v in self.__dict__.items() if k not in skip}
        out["overhang_ratio"] = self.overhang_ratio
        out["worst"] = [w.__dict__ for w in self.worst()]
        return out


def check_support_free(
    gcode: str | Path,
    overhang_deg: float = 55.0,
    *,
    sample_mm: float = 0.1,
    width_mm: float | None = None,
    filament_diameter_mm: float = 1.75,
    layer_height_mm: float | None = None,
    hanging_width_ratio: float = 1.5,
    hanging_reach_mm: float | None = None,
    bridge_max_mm: float = 10.0,
    below_layers: float = 2.0,
    gap_ratio: float = 0.3,
    slack_mm: float = 0.05,
    bed_mm: float | None = None,
    outer_wall_roles: tuple[str, ...] = OUTER_WALL_ROLES,
) -> SupportFreeReport:
    """Check G-code (its text, or a Path to read) against the support-free criteria; see the module docstring.

    ``width_mm`` (the line width; default: estimated from the walls' filament per mm and layer height) sets the
    hanging distance, ``hanging_width_ratio`` x width, unless ``hanging_reach_mm`` gives it (1.7 mm reads a 3-axis
    file's sparse support lines the way ``printability`` does). Material "under" a layer of height h lies between
    ``gap_ratio`` x h and ``below_layers`` x h + ``slack_mm`` below it along its tool axis. Samples at most
    ``bed_mm`` high (default: the lowest extrusion plus half a layer) rest on the bed.
    """
    text = gcode.read_text(errors="replace") if isinstance(gcode, Path) else gcode
    moves = read_axis_gcode(text)
    seg = _segments(moves)
    rotation_moves = int(np.any(moves.end[:, 3:] != moves.start[:, 3:], axis=1).sum())
    settings = {"overhang_deg": overhang_deg, "sample_mm": sample_mm, "hanging_width_ratio": hanging_width_ratio,
                "hanging_reach_mm": hanging_reach_mm or math.nan,
                "bridge_max_mm": bridge_max_mm, "below_layers": below_layers, "gap_ratio": gap_ratio,
                "slack_mm": slack_mm}  # fmt: skip
    if len(seg.move) == 0:
        zero = dict.fromkeys(("support_mm", "support_filament_mm", "path_mm", "outer_wall_mm",
                              "outer_wall_overhang_mm", "hanging_mm", "bridged_mm"), 0.0)  # fmt: skip
        return SupportFreeReport(**zero, hanging_roles={}, components=0, tool_axes=0,
                                 rotations_only_between_components=True, rotating_extrusions=0,
                                 rotation_moves=rotation_moves, kinematics=moves.kinematics.type,
                                 layer_height_mm=layer_height_mm or 0.0, width_mm=width_mm or 0.0, layers=(),
                                 settings=settings)  # fmt: skip
    s = _sample(seg, sample_mm)
    units = int(seg.unit.max()) + 1
    unit_axis = np.zeros(units, dtype=np.int64)
    unit_axis[seg.unit] = seg.axis
    levels = _levels(seg, s, units)
    heights, nominal = _heights(seg, levels, unit_axis, layer_height_mm)
    outer = np.isin(seg.role, [k for k, name in enumerate(moves.roles) if name in outer_wall_roles])
    support = np.isin(seg.role, [k for k, name in enumerate(moves.roles) if is_support_role(name)])
    width = width_mm if width_mm is not None else _line_width(seg, heights, filament_diameter_mm, outer)
    reach = hanging_reach_mm if hanging_reach_mm is not None else hanging_width_ratio * width
    step_limit = math.tan(math.radians(overhang_deg)) * heights
    d = _distances(
        seg, s, levels, heights, (below_layers, slack_mm, gap_ratio), max(reach, float(step_limit.max())) + 1
    )
    bed_top = bed_mm if bed_mm is not None else float(s.xyz[:, 2].min()) + 0.5 * nominal
    on_bed = s.xyz[:, 2] <= bed_top
    air = ~on_bed & (d > reach)
    forgiven = air & _bridged(_runs(seg)[s.segment], s.xyz, on_bed | (d <= 0.5 * width + sample_mm), bridge_max_mm)
    hanging = air & ~forgiven
    unit = seg.unit[s.segment]
    overhang = outer[s.segment] & ~on_bed & (d > step_limit[unit])
    w = s.weight
    hanging_roles = _by_role(seg.role[s.segment[hanging]], w[hanging], moves.roles)
    layers = _layer_checks(seg, s, levels, heights, unit_axis, (outer, on_bed, hanging, forgiven, overhang))
    return SupportFreeReport(
        support_mm=float(w[support[s.segment]].sum()), support_filament_mm=float(seg.e[support].sum()),
        path_mm=float(w.sum()), outer_wall_mm=float(w[outer[s.segment]].sum()),
        outer_wall_overhang_mm=float(w[overhang].sum()), hanging_mm=float(w[hanging].sum()),
        bridged_mm=float(w[forgiven].sum()), hanging_roles=hanging_roles, components=int(seg.run.max()) + 1,
        tool_axes=len(seg.axes), rotations_only_between_components=not bool(seg.rotating.any()),
        rotating_extrusions=int(seg.rotating.sum()), rotation_moves=rotation_moves, kinematics=moves.kinematics.type,
        layer_height_mm=nominal, width_mm=width, layers=layers, settings=settings,
    )  # fmt: skip


def _by_role(role: IntArray, weight: FloatArray, names: tuple[str, ...]) -> dict[str, float]:
    sums = np.bincount(role + 1, weights=weight, minlength=len(names) + 1)
    found = {("" if k == 0 else names[k - 1]): float(v) for k, v in enumerate(sums) if v > 0.0}
    return dict(sorted(found.items(), key=lambda kv: -kv[1]))


def _layer_checks(seg: _Segments, s: _Samples, levels: FloatArray, heights: FloatArray, unit_axis: IntArray,
                  flags: tuple[BoolArray, ...]) -> tuple[LayerCheck, ...]:  # fmt: skip
    outer, on_bed, hanging, forgiven, overhang = flags
    unit = seg.unit[s.segment]
    units = len(levels)

    def total(mask: BoolArray) -> FloatArray:
        return np.bincount(unit[mask], weights=s.weight[mask], minlength=units).astype(np.float64)

    path, wall, over, hang, bridged = (total(m) for m in (np.ones(len(unit), dtype=bool), outer[s.segment],
                                                             overhang, hanging, forgiven))  # fmt: skip
    bed_all = np.bincount(unit, weights=(~on_bed).astype(np.float64), minlength=units) == 0
    point: dict[int, tuple[float, float, float]] = {}
    for mask in (overhang, hanging):  # a hanging sample wins over an overhanging one
        where = np.flatnonzero(mask)
        for k, i in zip(unit[where], where, strict=True):
            point[int(k)] = (float(s.xyz[i, 0]), float(s.xyz[i, 1]), float(s.xyz[i, 2]))
    first = np.full(units, len(seg.unit), dtype=np.int64)
    np.minimum.at(first, seg.unit, np.arange(len(seg.unit), dtype=np.int64))
    return tuple(
        LayerCheck(
            order=k, index=int(seg.layer[first[k]]), component=int(seg.run[first[k]]),
            a_deg=float(seg.angles[unit_axis[k], 0]), c_deg=float(seg.angles[unit_axis[k], 1]),
            tool_axis=(float(seg.axes[unit_axis[k], 0]), float(seg.axes[unit_axis[k], 1]),
                       float(seg.axes[unit_axis[k], 2])),
            level_mm=float(levels[k]), height_mm=float(heights[k]), path_mm=float(path[k]),
            outer_wall_mm=float(wall[k]), outer_wall_overhang_mm=float(over[k]), hanging_mm=float(hang[k]),
            bridged_mm=float(bridged[k]), on_bed=bool(bed_all[k]), point=point.get(k),
        )
        for k in range(units)
    )  # fmt: skip
