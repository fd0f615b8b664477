"""Printer profiles: the machine a job is sliced for (bed, dialect, nozzle, limits, templates).

Built-in profiles are JSON files in ``profiles/``; a user profile is a JSON file of the same shape
(missing fields take the defaults below).

Kinematics ``xyz``: machine X Y Z are the part coordinates. Kinematics ``xyzac-trt`` (a table that
tilts about X, axis A, and turns about Z, axis C, carrying the part): part coordinates are fixed to
the C table and equal machine coordinates at A = C = 0. With ``a`` a point on the A axis, ``c`` a
point on the C axis at A = 0 (``TableAxes.a_axis_point_mm``, ``c_axis_point_mm``) and sA, sC the
rotation senses (``a_sign``, ``c_sign``: +1 = right-handed about +X / +Z), the nozzle tip for part
point p is ``q = a + Rx(sA*A) ((c - a) + Rz(sC*C) (p - c))`` and the tool axis in part coordinates
is ``t = Rz(-sC*C) Rx(-sA*A) (0, 0, 1)``. The machine's XYZ work volume is [0, bed_x_mm] x
[0, bed_y_mm] x [0, height_mm] in either case; the table's top is the plane part z = 0.
"""

from __future__ import annotations

import difflib
import json
from importlib import resources
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from pentaslice_contracts.errors import SettingsError

DEFAULT_START_GCODE = (
    "M140 S{first_layer_bed_temp_c}\n"
    "M104 S{first_layer_nozzle_temp_c}\n"
    "G28 ; home all axes\n"
    "M190 S{first_layer_bed_temp_c}\n"
    "M109 S{first_layer_nozzle_temp_c}\n"
    "G1 Z5 F3000\n"
)
DEFAULT_END_GCODE = "M104 S0\nM140 S0\nM107\nG91\nG1 Z5 F600\nG90\nM84\n"


class MachineLimits(BaseModel):
    """Motion limits used by the print-time estimate (and written for firmware that takes them)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    max_accel_xy_mm_s2: float = Field(1000.0, gt=0.0, le=100000.0)
    max_accel_z_mm_s2: float = Field(200.0, gt=0.0, le=100000.0)
    max_accel_e_mm_s2: float = Field(5000.0, gt=0.0, le=100000.0)
    max_speed_xy_mm_s: float = Field(500.0, gt=0.0, le=5000.0)
    max_speed_z_mm_s: float = Field(12.0, gt=0.0, le=5000.0)
    max_speed_e_mm_s: float = Field(120.0, gt=0.0, le=5000.0)
    junction_deviation_mm: float = Field(0.013, gt=0.0, le=1.0)


class TableAxes(BaseModel):
    """The rotary table of an ``xyzac-trt`` machine: where its axes are, their limits and speeds."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    a_axis_point_mm: tuple[float, float, float] = Field(description="A point on the A (tilt, about X) axis.")
    c_axis_point_mm: tuple[float, float, float] = Field(
        description="A point on the C (turn, about Z) axis when A = 0; the table's centre is above it at z = 0."
    )
    a_sign: Literal[1, -1] = Field(1, description="+1 when a positive A turns the table right-handed about +X.")
    c_sign: Literal[1, -1] = Field(1, description="+1 when a positive C turns the table right-handed about +Z.")
    a_min_deg: float = Field(-90.0, ge=-180.0, le=0.0, description="Lowest A the table reaches.")
    a_max_deg: float = Field(90.0, ge=0.0, le=180.0, description="Highest A the table reaches (C is unlimited).")
    table_radius_mm: float = Field(60.0, gt=0.0, le=2500.0, description="Radius of the table's disc.")
    max_speed_a_deg_s: float = Field(60.0, gt=0.0, le=100000.0, description="Fastest A rotation.")
    max_speed_c_deg_s: float = Field(120.0, gt=0.0, le=100000.0, description="Fastest C rotation.")


class NozzleBody(BaseModel):
    """The shape the collision check keeps away from printed material and the table, around the tool axis.

    A cone with its tip at the nozzle tip, then a cylinder (the carriage) up to ``carriage_height_mm``
    above the tip; nothing is modelled above that.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    tip_cone_half_angle_deg: float = Field(40.0, gt=0.0, lt=90.0, description="Half-angle of the nozzle's tip cone.")
    cone_length_mm: float = Field(8.0, gt=0.0, le=500.0, description="Height of the tip cone above the tip.")
    carriage_radius_mm: float = Field(25.0, gt=0.0, le=1000.0, description="Radius of the carriage cylinder.")
    carriage_height_mm: float = Field(40.0, gt=0.0, le=2000.0, description="Top of the carriage above the tip.")

    @model_validator(mode="after")
    def _carriage_above_cone(self) -> NozzleBody:
        if self.carriage_height_mm < self.cone_length_mm:
            raise ValueError(
                f"carriage_height_mm ({self.carriage_height_mm:g}) must not be below cone_length_mm"
                f" ({self.cone_length_mm:g}): the carriage sits on top of the tip cone"
            )
        return self


class PrinterProfile(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    name: str = Field(min_length=1, max_length=64)
    description: str = ""
    bed_x_mm: float = Field(250.0, gt=0.0, le=5000.0)
    bed_y_mm: float = Field(250.0, gt=0.0, le=5000.0)
    height_mm: float = Field(250.0, gt=0.0, le=5000.0)
    dialect: Literal["marlin", "reprapfirmware", "klipper"] = "marlin"
    kinematics: Literal["xyz", "xyzac-trt"] = "xyz"
    nozzle_diameter_mm: float = Field(0.4, gt=0.05, le=3.0)
    filament_diameter_mm: float = Field(1.75, gt=0.5, le=4.0)
    limits: MachineLimits = MachineLimits()
    start_gcode: str = DEFAULT_START_GCODE
    end_gcode: str = DEFAULT_END_GCODE
    table: TableAxes | None = None
    nozzle_body: NozzleBody = NozzleBody()

    @model_validator(mode="after")
    def _table_for_rotary_kinematics(self) -> PrinterProfile:
        if self.kinematics == "xyzac-trt" and self.table is None:
            raise ValueError(
                "kinematics 'xyzac-trt' needs a 'table' (a_axis_point_mm, c_axis_point_mm, limits, radius, speeds)"
            )
        return self


def _builtin_dir() -> Path:
    return Path(str(resources.files("pentaslice_contracts").joinpath("profiles")))


def builtin_profiles() -> dict[str, PrinterProfile]:
    profiles = {}
    for path in sorted(_builtin_dir().glob("*.json")):
        profile = PrinterProfile.model_validate_json(path.read_text())
        profiles[profile.name] = profile
    return profiles


def _profile_from_file(path: Path) -> PrinterProfile:
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError) as exc:
        raise SettingsError(f"cannot read printer profile {path}: {exc}") from None
    except json.JSONDecodeError as exc:
        raise SettingsError(f"printer profile {path} is not valid JSON: {exc.msg} at line {exc.lineno}") from None
    if not isinstance(data, dict):
        raise SettingsError(f"printer profile {path} must be a JSON object")
    data.setdefault("name", path.stem)
    try:
        return PrinterProfile.model_validate(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        loc = ".".join(str(p) for p in err["loc"])
        raise SettingsError(f"printer profile {path}: '{loc}': {err['msg']}") from None


def load_profile(name_or_path: str) -> PrinterProfile:
    """A built-in profile by name, or a profile JSON file by path."""
    profiles = builtin_profiles()
    if name_or_path in profiles:
        return profiles[name_or_path]
    path = Path(name_or_path)
    if path.suffix == ".json" or path.exists():
        if not path.is_file():
            raise SettingsError(f"printer profile file {path} does not exist")
        return _profile_from_file(path)
    close = difflib.get_close_matches(name_or_path, list(profiles), n=3)
    hint = f"did you mean {', '.join(close)}?" if close else f"built-in: {', '.join(profiles)}"
    raise SettingsError(f"unknown printer '{name_or_path}'; {hint} (or give a profile .json file)")
