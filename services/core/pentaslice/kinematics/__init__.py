"""Kinematics: tool pose in part coordinates -> machine axes, and the machine's limits.

A pose is the tuple of rotary axis positions (degrees) that points the tool along a tool axis:
empty for a 3-axis machine, (A, C) for the ``xyzac-trt`` table. The G-code writer asks for the pose
of each run of layers (``pose_for``), maps points with it (``place``) and checks the machine
volume (``check_limits``).
"""

from __future__ import annotations

from typing import Protocol

from pentaslice.geometry.types import FloatArray
from pentaslice.kinematics.cartesian import Cartesian
from pentaslice.kinematics.table_ac import TableAC
from pentaslice_contracts.errors import SettingsError
from pentaslice_contracts.profiles import PrinterProfile


class Kinematics(Protocol):
    @property
    def type_name(self) -> str: ...

    @property
    def axis_letters(self) -> tuple[str, ...]: ...

    def describe(self) -> dict[str, object]: ...

    def pose_for(self, tool_axis: FloatArray, previous: tuple[float, ...] = ()) -> tuple[float, ...]: ...

    def place(self, points: FloatArray, pose: tuple[float, ...]) -> FloatArray: ...

    def check_limits(self, machine: FloatArray) -> None: ...


def kinematics_for(profile: PrinterProfile) -> Cartesian | TableAC:
    """The kinematics named by the profile: ``xyz`` or ``xyzac-trt``."""
    if profile.kinematics == "xyz":
        return Cartesian(profile.bed_x_mm, profile.bed_y_mm, profile.height_mm)
    if profile.kinematics == "xyzac-trt":
        return TableAC.from_profile(profile)
    raise SettingsError(
        f"printer profile '{profile.name}': unknown kinematics '{profile.kinematics}'; known: xyz, xyzac-trt"
    )


__all__ = ["Cartesian", "Kinematics", "TableAC", "kinematics_for"]
