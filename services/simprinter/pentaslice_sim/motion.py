"""Where the machine is and how long a move takes: X Y Z (mm), A C (degrees, five-axis), E (mm).

Positioning modes follow Marlin 2.1: G90/G91 set every axis, E included (forgetting M82/M83);
M82/M83 then set E alone. A move's time is its length over the feedrate (F, scaled by M220),
never shorter than any axis allows at its top speed; a move of rotary axes only takes its
rotation over the feedrate read as degrees per minute. Acceleration is not modelled.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

LINEAR_AXES = ("X", "Y", "Z")
ROTARY_AXES = ("A", "C")


def _default_speeds() -> dict[str, float]:
    return {"X": 300.0, "Y": 300.0, "Z": 12.0, "A": 60.0, "C": 120.0, "E": 120.0}


def _default_steps() -> dict[str, float]:
    return {"X": 80.0, "Y": 80.0, "Z": 400.0, "A": 10.0, "C": 10.0, "E": 93.0}


@dataclass(frozen=True)
class MotionSpec:
    axes: int = 5
    """3 (X Y Z) or 5 (X Y Z A C); with 3, A and C words are ignored like any unknown letter."""
    max_speed: dict[str, float] = field(default_factory=_default_speeds)
    """mm/s for X Y Z E, degrees/s for A C (the five-axis profile's table speeds)."""
    steps_per_unit: dict[str, float] = field(default_factory=_default_steps)
    """Only for M114's ``Count`` part."""
    homing_speed: dict[str, float] = field(default_factory=lambda: dict(X=50.0, Y=50.0, Z=8.0, A=30.0, C=30.0))
    homing_bump_s: float = 1.0
    """Each homing group (X/Y together, Z, A/C together) adds this for the bump and re-approach."""
    initial_feedrate_mm_s: float = 25.0

    @property
    def axis_names(self) -> tuple[str, ...]:
        return LINEAR_AXES + ROTARY_AXES if self.axes == 5 else LINEAR_AXES


class Motion:
    def __init__(self, spec: MotionSpec) -> None:
        self.spec = spec
        self.axes = spec.axis_names
        self._axis_set = frozenset(self.axes)
        self.position: dict[str, float] = dict.fromkeys((*self.axes, "E"), 0.0)
        self.relative = False
        self.e_relative: bool | None = None
        """M83 (True) / M82 (False) override of the E mode; None follows G90/G91."""
        self.feedrate_mm_s = spec.initial_feedrate_mm_s
        self.feed_ratio = 1.0

    def set_relative(self, relative: bool) -> None:
        self.relative = relative
        self.e_relative = None

    def linear_move(
        self, params: dict[str, float | None], can_extrude: bool, timed: bool = True
    ) -> tuple[float, bool]:
        """Apply a G0/G1: (seconds it takes, 0 unless ``timed``; whether a cold hotend refused extrusion)."""
        feed = params.get("F")
        if feed is not None and feed > 0.0:
            self.feedrate_mm_s = feed / 60.0
        position, axes, relative = self.position, self._axis_set, self.relative
        deltas: dict[str, float] = {}
        cold = False
        for axis, value in params.items():
            if value is None:
                continue
            if axis in axes:
                target = position[axis] + value if relative else value
            elif axis == "E":
                e_relative = relative if self.e_relative is None else self.e_relative
                target = position["E"] + value if e_relative else value
                if target != position["E"] and not can_extrude:
                    cold = True  # Marlin moves E in its books only, and says so
                    position["E"] = target
                    continue
            else:
                continue
            if target != position[axis]:
                deltas[axis] = target - position[axis]
                position[axis] = target
        return (self._duration(deltas) if timed and deltas else 0.0), cold

    def arc_move(
        self, params: dict[str, float | None], clockwise: bool, can_extrude: bool, timed: bool = True
    ) -> tuple[float, bool] | None:
        """Apply a G2/G3 (I J centre offsets or R radius); None when the parameters make no arc."""
        start_x, start_y = self.position["X"], self.position["Y"]
        end_x = self._target("X", params.get("X"))
        end_y = self._target("Y", params.get("Y"))
        radius_word = params.get("R")
        if radius_word is not None:
            centre = _centre_from_radius(start_x, start_y, end_x, end_y, radius_word, clockwise)
            if centre is None:
                return None
            centre_x, centre_y = centre
        else:
            offset_i, offset_j = params.get("I") or 0.0, params.get("J") or 0.0
            if offset_i == 0.0 and offset_j == 0.0:
                return None
            centre_x, centre_y = start_x + offset_i, start_y + offset_j
        radius = math.hypot(start_x - centre_x, start_y - centre_y)
        sweep = math.atan2(end_y - centre_y, end_x - centre_x) - math.atan2(start_y - centre_y, start_x - centre_x)
        if clockwise and sweep >= 0.0:
            sweep -= 2.0 * math.pi
        elif not clockwise and sweep <= 0.0:
            sweep += 2.0 * math.pi
        arc_mm = abs(sweep) * radius
        linear = {axis: value for axis, value in params.items() if axis not in ("X", "Y", "I", "J", "R")}
        before = dict(self.position)
        seconds, cold = self.linear_move(linear, can_extrude, timed)
        self.position["X"], self.position["Y"] = end_x, end_y
        if not timed:
            return 0.0, cold
        along_mm = math.hypot(arc_mm, self.position["Z"] - before["Z"])
        return max(seconds, along_mm / (self.feedrate_mm_s * self.feed_ratio)), cold

    def _target(self, axis: str, value: float | None) -> float:
        if value is None:
            return self.position[axis]
        return self.position[axis] + value if self.relative else value

    def _duration(self, deltas: dict[str, float]) -> float:
        get = deltas.get
        linear_mm = math.sqrt(get("X", 0.0) ** 2 + get("Y", 0.0) ** 2 + get("Z", 0.0) ** 2)
        if linear_mm > 0.0:
            path = linear_mm
        else:
            rotary_deg = math.hypot(get("A", 0.0), get("C", 0.0))
            path = rotary_deg if rotary_deg > 0.0 else abs(get("E", 0.0))
        seconds = path / (self.feedrate_mm_s * self.feed_ratio)
        speed = self.spec.max_speed
        for axis, delta in deltas.items():
            seconds = max(seconds, abs(delta) / speed[axis])
        return seconds

    def set_position(self, params: dict[str, float | None]) -> None:
        """G92: the named axes take the given values; nothing moves."""
        for axis in (*self.axes, "E"):
            value = params.get(axis)
            if value is not None:
                self.position[axis] = value

    def home(self, params: dict[str, float | None]) -> float:
        """G28 [X] [Y] [Z] ...: the named axes (all when none is named) go to 0; seconds it takes."""
        named = [axis for axis in self.axes if axis in params]
        axes = named or list(self.axes)
        speed = self.spec.homing_speed
        seconds = 0.0
        for group in (("X", "Y"), ("Z",), ("A", "C")):
            travel = [abs(self.position[axis]) / speed[axis] for axis in group if axis in axes]
            if travel:
                seconds += max(travel) + self.spec.homing_bump_s
        for axis in axes:
            self.position[axis] = 0.0
        return seconds

    def report(self) -> str:
        """M114's line: ``X:.. Y:.. Z:.. [A:.. C:..] E:.. Count X:.. ...`` (steps)."""
        names = (*self.axes, "E")
        where = " ".join(f"{axis}:{self.position[axis]:.2f}" for axis in names)
        steps = self.spec.steps_per_unit
        counts = " ".join(f"{axis}:{round(self.position[axis] * steps[axis])}" for axis in self.axes)
        return f"{where} Count {counts}"


def _centre_from_radius(
    start_x: float, start_y: float, end_x: float, end_y: float, radius: float, clockwise: bool
) -> tuple[float, float] | None:
    """The centre of the arc of radius |R| from start to end (R < 0: the longer way round)."""
    chord_x, chord_y = end_x - start_x, end_y - start_y
    chord = math.hypot(chord_x, chord_y)
    if chord == 0.0 or abs(radius) < chord / 2.0:
        return None
    offset = math.sqrt(radius * radius - chord * chord / 4.0) / chord
    if clockwise != (radius < 0.0):
        offset = -offset
    return start_x + chord_x / 2.0 - offset * chord_y, start_y + chord_y / 2.0 + offset * chord_x
