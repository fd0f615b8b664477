"""Table-table five-axis kinematics (``xyzac-trt``): a table that tilts about X (A) and turns about Z (C).

Part coordinates are fixed to the C table and equal machine coordinates at A = C = 0. With ``a`` a
point on the A axis, ``c`` a point on the C axis at A = 0 and sA, sC the rotation senses (+1 =
right-handed about +X / +Z), the nozzle tip for part point p is

    q = a + Rx(sA*A) ((c - a) + Rz(sC*C) (p - c))

and the tool axis in part coordinates is t = Rz(-sC*C) Rx(-sA*A) (0, 0, 1). So a build direction n
is reached with A = acos(n_z), C = atan2(n_x, n_y) (in the senses' units), or on the other branch
with A = -acos(n_z), C + 180 degrees.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from pentaslice.geometry.types import FloatArray
from pentaslice.kinematics.cartesian import Cartesian
from pentaslice_contracts.errors import MeshError
from pentaslice_contracts.profiles import PrinterProfile

VERTICAL_SIN = 1e-7
"""A direction whose horizontal part is below this is straight up (or down): any C reaches it."""
ANGLE_SLACK_DEG = 1e-6
"""Rounding may step this far past an A limit without it being a real overrun."""

Vector3 = tuple[float, float, float]


def rotation_x(angle_deg: float) -> FloatArray:
    """(3, 3) float64: right-handed rotation about +X by ``angle_deg``."""
    c, s = math.cos(math.radians(angle_deg)), math.sin(math.radians(angle_deg))
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rotation_z(angle_deg: float) -> FloatArray:
    """(3, 3) float64: right-handed rotation about +Z by ``angle_deg``."""
    c, s = math.cos(math.radians(angle_deg)), math.sin(math.radians(angle_deg))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def nearest_turn_deg(angle_deg: float, reference_deg: float) -> float:
    """``angle_deg`` plus whole turns, as close as possible to ``reference_deg`` (never 180 or more away)."""
    return reference_deg + ((angle_deg - reference_deg + 180.0) % 360.0 - 180.0)


def _vector(values: Sequence[float] | object, what: str) -> Vector3:
    if not isinstance(values, Sequence) or len(values) != 3:
        raise ValueError(f"{what} must be three numbers, got {values!r}")
    x, y, z = (float(v) for v in values)
    return (x, y, z)


@dataclass(frozen=True)
class TableAC:
    """A machine whose part sits on an A (tilt about X) and C (turn about Z) table; see the module text.

    ``volume`` is the machine's XYZ work volume (None when unknown, as for a file read back: then only
    the A limits are checked). Angles are degrees; C is unlimited.
    """

    a_axis_point: Vector3
    c_axis_point: Vector3
    a_sign: int = 1
    c_sign: int = 1
    a_min_deg: float = -90.0
    a_max_deg: float = 90.0
    volume: Cartesian | None = None
    table_radius_mm: float = 60.0
    max_speed_a_deg_s: float = 60.0
    max_speed_c_deg_s: float = 120.0
    type_name: str = "xyzac-trt"
    axis_letters: tuple[str, ...] = ("X", "Y", "Z", "A", "C")

    @classmethod
    def from_profile(cls, profile: PrinterProfile) -> TableAC:
        """The table machine of an ``xyzac-trt`` profile."""
        table = profile.table
        if table is None:
            raise ValueError(f"printer profile '{profile.name}' has no table")
        return cls(
            a_axis_point=table.a_axis_point_mm,
            c_axis_point=table.c_axis_point_mm,
            a_sign=table.a_sign,
            c_sign=table.c_sign,
            a_min_deg=table.a_min_deg,
            a_max_deg=table.a_max_deg,
            volume=Cartesian(profile.bed_x_mm, profile.bed_y_mm, profile.height_mm),
            table_radius_mm=table.table_radius_mm,
            max_speed_a_deg_s=table.max_speed_a_deg_s,
            max_speed_c_deg_s=table.max_speed_c_deg_s,
        )

    @classmethod
    def from_description(cls, description: Mapping[str, object]) -> TableAC:
        """The kinematics a G-code header describes (``describe()``'s dictionary); A limits are not recorded."""
        if description.get("type") != "xyzac-trt":
            raise ValueError(f"not an xyzac-trt description: {dict(description)!r}")
        a_sign, c_sign = description.get("a_sign", 1), description.get("c_sign", 1)
        if a_sign not in (1, -1) or c_sign not in (1, -1):
            raise ValueError(f"a_sign and c_sign must be +1 or -1, got {a_sign!r}, {c_sign!r}")
        return cls(
            a_axis_point=_vector(description.get("a_axis_point"), "a_axis_point"),
            c_axis_point=_vector(description.get("c_axis_point"), "c_axis_point"),
            a_sign=1 if a_sign == 1 else -1,
            c_sign=1 if c_sign == 1 else -1,
            a_min_deg=-180.0,
            a_max_deg=180.0,
        )

    def describe(self) -> dict[str, object]:
        """What the G-code header records about the machine's axes (written as JSON)."""
        return {
            "type": self.type_name,
            "a_axis_point": list(self.a_axis_point),
            "c_axis_point": list(self.c_axis_point),
            "a_sign": self.a_sign,
            "c_sign": self.c_sign,
        }

    # -- angles --------------------------------------------------------------------------------
    def angles_for(self, direction: FloatArray, previous_c_deg: float = 0.0) -> tuple[float, float]:
        """Machine (A, C) in degrees that turn build ``direction`` ((3,) float64, part coordinates) to +Z.

        Of the two branches (A, C) and (-A, C + 180) the one within the A limits that moves C least
        from ``previous_c_deg`` wins; C is unwrapped to within half a turn of it, and a direction
        straight up keeps it. Raises ``MeshError`` when no branch is within the A limits.
        """
        n = np.asarray(direction, dtype=np.float64).reshape(3)
        norm = float(np.linalg.norm(n))
        if not math.isfinite(norm) or norm == 0.0:
            raise MeshError(f"a build direction must be a non-zero vector, got {n.tolist()}")
        nx, ny, nz = (float(v) for v in n / norm)
        horizontal = math.hypot(nx, ny)
        tilt_deg = math.degrees(math.atan2(horizontal, nz))
        if horizontal < VERTICAL_SIN:
            tilt_deg = 0.0 if nz > 0.0 else 180.0
            turn_deg = previous_c_deg
        else:
            turn_deg = nearest_turn_deg(self.c_sign * math.degrees(math.atan2(nx, ny)), previous_c_deg)
        branches = [
            (self.a_sign * tilt_deg, turn_deg),
            (-self.a_sign * tilt_deg, nearest_turn_deg(turn_deg + 180.0, previous_c_deg)),
        ]
        reachable = [b for b in branches if self._a_reachable(b[0])]
        if not reachable:
            raise MeshError(
                f"build direction ({nx:.3f}, {ny:.3f}, {nz:.3f}) needs the table tilted {tilt_deg:.1f} degrees,"
                f" beyond its A limits {self.a_min_deg:g}..{self.a_max_deg:g} degrees; lower the tilt limit"
                " (fiveaxis.tilt_limit_deg) or use a printer that tilts further"
            )
        a_deg, c_deg = min(reachable, key=lambda b: abs(b[1] - previous_c_deg))
        return a_deg + 0.0, c_deg + 0.0  # + 0.0 turns -0.0 into 0.0 for the written words

    def _a_reachable(self, a_deg: float) -> bool:
        return self.a_min_deg - ANGLE_SLACK_DEG <= a_deg <= self.a_max_deg + ANGLE_SLACK_DEG

    def check_angles(self, a_deg: float) -> None:
        """Raise ``MeshError`` when ``a_deg`` is beyond the A limits."""
        if not self._a_reachable(a_deg):
            raise MeshError(
                f"the table would tilt to A = {a_deg:.3f} degrees, beyond its limits"
                f" {self.a_min_deg:g}..{self.a_max_deg:g} degrees"
            )

    # -- coordinates ---------------------------------------------------------------------------
    def rotation(self, a_deg: float, c_deg: float) -> FloatArray:
        """(3, 3) float64: turns part directions into machine directions, Rx(sA*A) Rz(sC*C)."""
        return rotation_x(self.a_sign * a_deg) @ rotation_z(self.c_sign * c_deg)

    def _offset(self, a_deg: float) -> FloatArray:
        """(3,) float64 mm: where the C axis point ends up, a + Rx(sA*A) (c - a)."""
        a = np.asarray(self.a_axis_point, dtype=np.float64)
        out: FloatArray = a + rotation_x(self.a_sign * a_deg) @ (np.asarray(self.c_axis_point) - a)
        return out

    def to_machine(self, points: FloatArray, a_deg: float, c_deg: float) -> FloatArray:
        """Machine XYZ ((n, 3) float64 mm) of the nozzle tip at part ``points`` ((n, 3) float64 mm)."""
        p = np.asarray(points, dtype=np.float64)
        out: FloatArray = (p - np.asarray(self.c_axis_point)) @ self.rotation(a_deg, c_deg).T + self._offset(a_deg)
        return out

    def to_part(self, machine: FloatArray, a_deg: float, c_deg: float) -> FloatArray:
        """Part coordinates ((n, 3) float64 mm) of machine XYZ ``machine`` ((n, 3) mm): ``to_machine``'s inverse."""
        q = np.asarray(machine, dtype=np.float64)
        out: FloatArray = (q - self._offset(a_deg)) @ self.rotation(a_deg, c_deg) + np.asarray(self.c_axis_point)
        return out

    def tool_axis(self, a_deg: float, c_deg: float) -> FloatArray:
        """(3,) float64 unit vector: the tool axis in part coordinates, Rz(-sC*C) Rx(-sA*A) (0, 0, 1)."""
        axis: FloatArray = self.rotation(a_deg, c_deg).T @ np.array([0.0, 0.0, 1.0])
        return axis

    def check_limits(self, machine: FloatArray) -> None:
        """Raise ``MeshError`` naming the axis and the overrun when ``machine`` ((n, 3) mm) leaves the work volume."""
        if self.volume is not None:
            self.volume.check_limits(machine)

    @property
    def rotary_feed_deg_s(self) -> float:
        """The feedrate written on table moves (degrees/s along the A-C move): the faster axis's top speed."""
        return max(self.max_speed_a_deg_s, self.max_speed_c_deg_s)

    def table_top_points(self, step_mm: float) -> FloatArray:
        """(k, 3) float64 mm, part coordinates: the table's top (part z = 0) on a square grid ``step_mm``
        apart, and its rim at that spacing: what of the table a nozzle body can run into."""
        radius = self.table_radius_mm
        ticks = np.arange(-radius, radius + step_mm / 2, step_mm)
        gx, gy = np.meshgrid(ticks, ticks)
        disc = np.column_stack([gx.ravel(), gy.ravel()])
        disc = disc[np.hypot(disc[:, 0], disc[:, 1]) <= radius]
        angles = np.linspace(0.0, 2.0 * np.pi, max(int(2.0 * np.pi * radius / step_mm), 8), endpoint=False)
        rim = radius * np.column_stack([np.cos(angles), np.sin(angles)])
        flat = np.concatenate([disc, rim]) + np.asarray(self.c_axis_point[:2], dtype=np.float64)
        out: FloatArray = np.column_stack([flat, np.zeros(len(flat))])
        return out

    def rotation_time_s(self, a_from_deg: float, c_from_deg: float, a_to_deg: float, c_to_deg: float) -> float:
        """Seconds a table move takes at ``rotary_feed_deg_s``, each axis capped at its top speed.

        The rotary axes' acceleration is not modelled: a table move is short next to the lift around it.
        """
        da, dc = abs(a_to_deg - a_from_deg), abs(c_to_deg - c_from_deg)
        along = math.hypot(da, dc) / self.rotary_feed_deg_s
        return max(da / self.max_speed_a_deg_s, dc / self.max_speed_c_deg_s, along)

    # -- the Kinematics protocol -----------------------------------------------------------------
    def pose_for(self, tool_axis: FloatArray, previous: tuple[float, ...] = ()) -> tuple[float, ...]:
        """(A, C) degrees for ``tool_axis`` ((3,) float64, part coordinates), near the ``previous`` pose."""
        return self.angles_for(tool_axis, previous[1] if len(previous) == 2 else 0.0)

    def place(self, points: FloatArray, pose: tuple[float, ...]) -> FloatArray:
        """Machine XYZ ((n, 3) float64 mm) of part ``points`` ((n, 3) mm) at ``pose`` (A, C degrees)."""
        a_deg, c_deg = pose
        return self.to_machine(points, a_deg, c_deg)
