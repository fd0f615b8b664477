"""Read G-code back into moves: ours, PrusaSlicer's and CuraEngine's.

Understands G0/G1/G2/G3 (X Y Z E F, the table axes A and C, arcs by I J or R), G90/G91, M82/M83,
G92, G28, ``;LAYER:n`` (ours and Cura's), ``;LAYER_CHANGE`` (PrusaSlicer's), ``;TYPE:``,
``;LAYER_COUNT:`` and ``;COMPONENT:`` comments, our ``; pentaslice:kinematics {json}`` header line
and ``; key = value`` comment lines. The extrusion mode follows M82/M83 only, as shared/bench's
gcode_stats.py reads it. Arcs are flattened into line pieces whose chords stay within a tolerance.
Used by tests to check invariants of our output and by benchmarks to compare peers.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from pentaslice.geometry.types import FloatArray, IntArray
from pentaslice.kinematics import TableAC
from pentaslice_contracts.errors import InputError

_MOVES = {"G0": 0, "G1": 1, "G2": 2, "G3": 3, "G00": 0, "G01": 1, "G02": 2, "G03": 3}
_AXES = "XYZ"
_ROTARY = "AC"
_KINEMATICS = "pentaslice:kinematics "
_COLUMNS = 17  # start xyz, end xyz, e, feed, layer, role, command, arc id, rotary start A C, end A C, component


@dataclass(frozen=True)
class GcodeMoves:
    """Every move of a file in order (arcs flattened); n moves.

    start, end: (n, 3) float64 mm; e: (n,) float64 mm of filament pushed by the move (negative when it
    retracts); feedrate_mm_s: (n,) float64; layer: (n,) int64 (-1 before the first layer); role: (n,)
    int64 index into ``roles`` (-1 before the first ``;TYPE:``); command: (n,) int64, the G number;
    arc_id: (n,) int64, the arc a flattened piece came from (-1 for lines). A table machine's moves
    also carry rotary_start, rotary_end: (n, 2) float64 degrees, the A and C positions before and
    after the move (a table move is one whose XYZ stay put); component: (n,) int64, the latest
    ``;COMPONENT:`` number (-1 before any). kinematics: the header's kinematics description
    (``{"type": "xyz"}``...; empty when the file has none).
    """

    start: FloatArray
    end: FloatArray
    e: FloatArray
    feedrate_mm_s: FloatArray
    layer: IntArray
    role: IntArray
    command: IntArray
    arc_id: IntArray
    roles: tuple[str, ...]
    layer_count: int
    metadata: Mapping[str, str] = field(default_factory=dict)
    commands: tuple[tuple[int, str], ...] = ()
    """Other commands with the layer they appear in: ``(1, "M106 S255")``."""
    rotary_start: FloatArray = field(default_factory=lambda: np.zeros((0, 2)))
    rotary_end: FloatArray = field(default_factory=lambda: np.zeros((0, 2)))
    component: IntArray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    kinematics: Mapping[str, object] = field(default_factory=dict)
    frame: str = "machine"
    """``machine`` as read; ``part`` after ``in_part_coordinates``."""

    @property
    def table_moves(self) -> NDArray[np.bool_]:
        """(n,) bool: moves that turn the table (A or C changes)."""
        mask: NDArray[np.bool_] = np.any(self.rotary_end != self.rotary_start, axis=1)
        return mask

    @property
    def extruding(self) -> NDArray[np.bool_]:
        """(n,) bool: moves that push filament while moving in machine XY (what a print is made of)."""
        # In part coordinates a layer need not be horizontal: any motion counts there.
        axes = 2 if self.frame == "machine" else 3
        moved = np.any(self.end[:, :axes] != self.start[:, :axes], axis=1)
        mask: NDArray[np.bool_] = (self.e > 0.0) & moved
        return mask

    @property
    def net_e_mm(self) -> float:
        """Net filament moved by every move, retractions and primes included."""
        return float(self.e.sum())

    @property
    def extruded_mm(self) -> float:
        """Filament pushed by extruding moves (the figure slicers report as filament used)."""
        return float(self.e[self.extruding].sum())

    def segments(self) -> tuple[FloatArray, FloatArray]:
        """Start and end ((k, 3) float64 mm each) of every extruding move."""
        mask = self.extruding
        return self.start[mask], self.end[mask]

    def layer_bounds(self) -> FloatArray:
        """(layer_count, 2, 2) float64 mm: min and max XY of the extrusions of each layer, NaN where none."""
        count = max(self.layer_count, int(self.layer.max(initial=-1)) + 1)
        out = np.full((count, 2, 2), np.nan)
        mask = self.extruding & (self.layer >= 0)
        layers = self.layer[mask]
        for points in (self.start[mask, :2], self.end[mask, :2]):
            for axis in range(2):
                low = np.full(count, np.inf)
                high = np.full(count, -np.inf)
                np.minimum.at(low, layers, points[:, axis])
                np.maximum.at(high, layers, points[:, axis])
                out[:, 0, axis] = np.fmin(out[:, 0, axis], np.where(np.isfinite(low), low, np.nan))
                out[:, 1, axis] = np.fmax(out[:, 1, axis], np.where(np.isfinite(high), high, np.nan))
        return out

    def layer_extrusion_mm(self) -> FloatArray:
        """(layer_count,) float64: filament extruded on each layer."""
        count = max(self.layer_count, int(self.layer.max(initial=-1)) + 1)
        mask = self.extruding & (self.layer >= 0)
        return np.bincount(self.layer[mask], weights=self.e[mask], minlength=count).astype(np.float64)


def _arc_pieces(
    start: tuple[float, float, float],
    end: tuple[float, float, float],
    centre: tuple[float, float],
    clockwise: bool,
    tolerance_mm: float,
) -> list[tuple[float, float, float]]:
    """Points after ``start`` along the arc to ``end`` (the last is ``end``), chords within the tolerance."""
    rx, ry = start[0] - centre[0], start[1] - centre[1]
    radius = math.hypot(rx, ry)
    a0 = math.atan2(ry, rx)
    a1 = math.atan2(end[1] - centre[1], end[0] - centre[0])
    sweep = (a0 - a1) if clockwise else (a1 - a0)
    sweep %= 2.0 * math.pi
    if sweep < 1e-9:
        sweep = 2.0 * math.pi
    if radius <= tolerance_mm:
        return [end]
    step = 2.0 * math.acos(max(-1.0, 1.0 - tolerance_mm / radius))
    count = max(1, math.ceil(sweep / step))
    sign = -1.0 if clockwise else 1.0
    out = []
    for k in range(1, count):
        t = k / count
        angle = a0 + sign * sweep * t
        z = start[2] + (end[2] - start[2]) * t
        out.append((centre[0] + radius * math.cos(angle), centre[1] + radius * math.sin(angle), z))
    out.append(end)
    return out


class _Reader:
    """Line-by-line state machine; the result is built once at the end."""

    def __init__(self, arc_tolerance_mm: float) -> None:
        self.tolerance = arc_tolerance_mm
        self.pos = [0.0, 0.0, 0.0]
        self.e_pos = 0.0
        self.feed = 0.0
        self.absolute_xyz = True
        self.relative_e = False
        self.layer = -1
        self.layer_marks = False
        self.role = -1
        self.roles: dict[str, int] = {}
        self.layer_count: int | None = None
        self.metadata: dict[str, str] = {}
        self.commands: list[tuple[int, str]] = []
        self.rows: list[tuple[float, ...]] = []
        self.arcs = 0
        self.rotary = [0.0, 0.0]
        self.component = -1
        self.kinematics: dict[str, object] = {}

    def comment(self, line: str) -> None:
        body = line[1:].strip()
        if body.startswith("LAYER:"):
            self.layer = int(float(body[6:]))
            self.layer_marks = True
        elif body.startswith("LAYER_CHANGE"):
            self.layer += 1
            self.layer_marks = True
        elif body.startswith("TYPE:"):
            self.role = self.roles.setdefault(body[5:].strip(), len(self.roles))
        elif body.startswith("LAYER_COUNT:"):
            self.layer_count = int(body[12:])
        elif body.startswith("COMPONENT:"):
            self.component = int(body[10:].split()[0])
        elif body.startswith(_KINEMATICS):
            self._kinematics(body[len(_KINEMATICS) :])
        elif " = " in body:
            key, _, value = body.partition(" = ")
            self.metadata[key.strip()] = value.strip()

    def _kinematics(self, text: str) -> None:
        try:
            value = json.loads(text)
        except json.JSONDecodeError:
            return
        if isinstance(value, dict):
            self.kinematics = value

    def move(self, command: int, words: list[str]) -> None:
        target = list(self.pos)
        rotary = list(self.rotary)
        e_value: float | None = None
        arc: dict[str, float] = {}
        for word in words:
            key = word[0].upper()
            try:
                value = float(word[1:])
            except ValueError:
                continue
            if key in _AXES:
                axis = _AXES.index(key)
                target[axis] = value if self.absolute_xyz else target[axis] + value
            elif key in _ROTARY:
                axis = _ROTARY.index(key)
                rotary[axis] = value if self.absolute_xyz else rotary[axis] + value
            elif key == "E":
                e_value = value
            elif key == "F":
                self.feed = value / 60.0
            elif key in "IJR":
                arc[key] = value
        de = 0.0
        if e_value is not None:
            de = e_value if self.relative_e else e_value - self.e_pos
            self.e_pos = self.e_pos + e_value if self.relative_e else e_value
        if target == self.pos and de == 0.0 and rotary == self.rotary:
            return
        start = (self.pos[0], self.pos[1], self.pos[2])
        end = (target[0], target[1], target[2])
        if command in (2, 3) and arc:
            self._arc(command, start, end, de, arc)
        else:
            tail = (*self.rotary, *rotary, self.component)
            self.rows.append((*start, *end, de, self.feed, self.layer, self.role, command, -1, *tail))
        self.pos = target
        self.rotary = rotary

    def _arc(
        self,
        command: int,
        start: tuple[float, float, float],
        end: tuple[float, float, float],
        de: float,
        words: dict[str, float],
    ) -> None:
        if "R" in words and "I" not in words and "J" not in words:
            centre = _centre_from_radius(start, end, words["R"], clockwise=command == 2)
        else:
            centre = (start[0] + words.get("I", 0.0), start[1] + words.get("J", 0.0))
        points = _arc_pieces(start, end, centre, command == 2, self.tolerance)
        previous = start
        lengths = [math.dist(a, b) for a, b in zip([start, *points[:-1]], points, strict=True)]
        total = sum(lengths) or 1.0
        tail = (*self.rotary, *self.rotary, self.component)
        for point, length in zip(points, lengths, strict=True):
            share = de * length / total
            self.rows.append((*previous, *point, share, self.feed, self.layer, self.role, command, self.arcs, *tail))
            previous = point
        self.arcs += 1

    def code(self, line: str) -> None:
        words = line.split(";", 1)[0].split()
        if not words:
            return
        head = words[0].upper()
        command = _MOVES.get(head)
        if command is not None:
            self.move(command, words[1:])
        elif head == "G90":
            self.absolute_xyz = True
        elif head == "G91":
            self.absolute_xyz = False
        elif head == "M82":
            self.relative_e = False
        elif head == "M83":
            self.relative_e = True
        elif head in ("G92", "G28"):
            self._set_position(head, words[1:])
        else:
            self.commands.append((self.layer, " ".join(words)))

    def _set_position(self, head: str, words: list[str]) -> None:
        named = {w[0].upper(): float(w[1:]) if len(w) > 1 else 0.0 for w in words if w[0].upper() in "XYZEAC"}
        if head == "G28" and not named:
            named = dict.fromkeys(_AXES + _ROTARY, 0.0)
        for axis, letter in enumerate(_AXES):
            if letter in named:
                self.pos[axis] = 0.0 if head == "G28" else named[letter]
        for axis, letter in enumerate(_ROTARY):
            if letter in named:
                self.rotary[axis] = 0.0 if head == "G28" else named[letter]
        if "E" in named and head == "G92":
            self.e_pos = named["E"]


def _centre_from_radius(
    start: tuple[float, float, float], end: tuple[float, float, float], radius: float, clockwise: bool
) -> tuple[float, float]:
    """Centre of an R-form arc; a negative R takes the longer way round, as firmware does."""
    mx, my = (start[0] + end[0]) / 2.0, (start[1] + end[1]) / 2.0
    dx, dy = end[0] - start[0], end[1] - start[1]
    half = math.hypot(dx, dy) / 2.0
    offset = math.sqrt(max(radius * radius - half * half, 0.0))
    side = 1.0 if clockwise == (radius < 0) else -1.0
    return mx - side * offset * dy / (2.0 * half or 1.0), my + side * offset * dx / (2.0 * half or 1.0)


def read_gcode(text: str, arc_tolerance_mm: float = 0.001) -> GcodeMoves:
    """Moves of G-code ``text``; arcs become pieces whose chords deviate at most ``arc_tolerance_mm``."""
    reader = _Reader(arc_tolerance_mm)
    for line in text.splitlines():
        if not line:
            continue
        if line[0] == ";":
            reader.comment(line)
        else:
            reader.code(line)
    table = np.asarray(reader.rows, dtype=np.float64).reshape(-1, _COLUMNS)
    layer = table[:, 8].astype(np.int64)
    if not reader.layer_marks:
        layer = _layers_from_heights(table)
    seen = int(layer.max(initial=-1)) + 1
    return GcodeMoves(
        start=table[:, 0:3],
        end=table[:, 3:6],
        e=table[:, 6],
        feedrate_mm_s=table[:, 7],
        layer=layer,
        role=table[:, 9].astype(np.int64),
        command=table[:, 10].astype(np.int64),
        arc_id=table[:, 11].astype(np.int64),
        roles=tuple(reader.roles),
        layer_count=reader.layer_count if reader.layer_count is not None else seen,
        metadata=dict(reader.metadata),
        commands=tuple(reader.commands),
        rotary_start=table[:, 12:14],
        rotary_end=table[:, 14:16],
        component=table[:, 16].astype(np.int64),
        kinematics=dict(reader.kinematics),
    )


def _layers_from_heights(table: FloatArray) -> IntArray:
    """Layer of each move for files without layer comments: the rank of its Z among extruding heights."""
    z = np.round(table[:, 5], 4)
    extruding = (table[:, 6] > 0) & np.any(table[:, 0:2] != table[:, 3:5], axis=1)
    heights = np.unique(z[extruding])
    if len(heights) == 0:
        return np.full(len(table), -1, dtype=np.int64)
    layer: IntArray = np.searchsorted(heights, z, side="right").astype(np.int64) - 1
    return layer


def read_gcode_file(path: str | Path, arc_tolerance_mm: float = 0.001) -> GcodeMoves:
    """``read_gcode`` of a file; raises ``InputError`` when it cannot be read."""
    try:
        text = Path(path).read_text(errors="replace")
    except OSError as exc:
        raise InputError(f"cannot read G-code file {path}: {exc.strerror}") from None
    return read_gcode(text, arc_tolerance_mm)


def in_part_coordinates(moves: GcodeMoves) -> GcodeMoves:
    """``moves`` with start and end in part coordinates, by the kinematics its header describes.

    3-axis files (and files without our header) come back unchanged. On a table machine a move's
    start is mapped with the angles before it and its end with the angles after it. Raises
    ``InputError`` for a kinematics description this reader does not know.
    """
    kind = moves.kinematics.get("type", "xyz")
    if kind == "xyz":
        return moves
    if kind != "xyzac-trt":
        raise InputError(f"G-code for kinematics '{kind}' cannot be mapped to part coordinates; known: xyz, xyzac-trt")
    try:
        table = TableAC.from_description(moves.kinematics)
    except ValueError as exc:
        raise InputError(f"the G-code's kinematics header is malformed: {exc}") from None
    start, end = moves.start.copy(), moves.end.copy()
    for points, angles in ((start, moves.rotary_start), (end, moves.rotary_end)):
        poses, which = np.unique(angles, axis=0, return_inverse=True)
        for k, (a_deg, c_deg) in enumerate(poses):
            rows = which.reshape(-1) == k
            points[rows] = table.to_part(points[rows], float(a_deg), float(c_deg))
    return replace(moves, start=start, end=end, frame="part")
