"""Cartesian (xyz) kinematics: machine axes are the part coordinates; only the limits need checking."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pentaslice.geometry.types import FloatArray
from pentaslice_contracts.errors import MeshError

LIMIT_SLACK_MM = 1e-3
"""Rounding of written coordinates may step this far past a limit without it being a real overrun."""


@dataclass(frozen=True)
class Cartesian:
    """A 3-axis machine whose work volume is [0, bed_x] x [0, bed_y] x [0, height] mm."""

    bed_x_mm: float
    bed_y_mm: float
    height_mm: float
    type_name: str = "xyz"
    axis_letters: tuple[str, ...] = ("X", "Y", "Z")

    def describe(self) -> dict[str, object]:
        """What the G-code header records about the machine's axes (written as JSON)."""
        return {"type": self.type_name}

    def to_machine(self, points: FloatArray, tool_axis: FloatArray) -> FloatArray:
        """Machine axes ((n, 3) float64 mm) for tool tip ``points`` ((n, 3) float64 mm, part coordinates).

        A 3-axis machine cannot tilt the tool, so ``tool_axis`` ((3,) or (n, 3) unit vectors) must be +Z.
        """
        axis = np.asarray(tool_axis, dtype=np.float64).reshape(-1, 3)
        if np.any(np.abs(axis[:, 2] - 1.0) > 1e-6):
            raise MeshError(
                "a toolpath tilts the tool, which a 3-axis (xyz) printer cannot do; use a five-axis profile"
            )
        return np.asarray(points, dtype=np.float64)

    def pose_for(self, tool_axis: FloatArray, previous: tuple[float, ...] = ()) -> tuple[float, ...]:
        """No rotary axes: the empty pose, after checking that ``tool_axis`` ((3,) unit vector) is +Z."""
        self.to_machine(np.zeros((1, 3)), tool_axis)
        return ()

    def place(self, points: FloatArray, pose: tuple[float, ...]) -> FloatArray:
        """Machine XYZ ((n, 3) float64 mm) of part ``points``: the same numbers."""
        return np.asarray(points, dtype=np.float64)

    def check_limits(self, machine: FloatArray) -> None:
        """Raise ``MeshError`` naming the axis and the overrun when ``machine`` ((n, 3) mm) leaves the volume."""
        if len(machine) == 0:
            return
        low = machine.min(axis=0)
        high = machine.max(axis=0)
        sizes = (self.bed_x_mm, self.bed_y_mm, self.height_mm)
        for letter, lo, hi, size in zip(self.axis_letters, low, high, sizes, strict=True):
            if lo < -LIMIT_SLACK_MM or hi > size + LIMIT_SLACK_MM:
                reach = lo if lo < -LIMIT_SLACK_MM else hi
                raise MeshError(
                    f"the toolpath leaves the build volume: {letter} reaches {reach:.2f} mm, the machine allows"
                    f" 0..{size:g} mm; move or scale the model"
                )
