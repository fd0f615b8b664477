"""Kinematics: tool pose in part coordinates -> machine axes, and the machine's limits.

The G-code writer asks a kinematics object for the axes it writes; a five-axis table kinematics
plugs in here with the same methods.
"""

from __future__ import annotations

from typing import Protocol

from pentaslice.geometry.types import FloatArray
from pentaslice.kinematics.cartesian import Cartesian
from pentaslice_contracts.errors import SettingsError
from pentaslice_contracts.profiles import PrinterProfile


class Kinematics(Protocol):
    @property
    def type_name(self) -> str: ...

    @property
    def axis_letters(self) -> tuple[str, ...]: ...

    def describe(self) -> dict[str, object]: ...

    def to_machine(self, points: FloatArray, tool_axis: FloatArray) -> FloatArray: ...

    def check_limits(self, machine: FloatArray) -> None: ...


def kinematics_for(profile: PrinterProfile) -> Kinematics:
    """The kinematics named by the profile (only ``xyz`` so far)."""
    if profile.kinematics == "xyz":
        return Cartesian(profile.bed_x_mm, profile.bed_y_mm, profile.height_mm)
    raise SettingsError(f"printer profile '{profile.name}': unknown kinematics '{profile.kinematics}'; known: xyz")


__all__ = ["Cartesian", "Kinematics", "kinematics_for"]
