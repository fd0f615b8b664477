"""The output of ``plan_paths``: ordered extrusions and travels per layer, each point with z.

Every extrusion carries a tool axis (unit vector, part coordinates); for 3-axis printing it is +Z.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np

from pentaslice.geometry.types import FloatArray

Z_AXIS = np.array([0.0, 0.0, 1.0])
Z_AXIS.flags.writeable = False


class Role(StrEnum):
    """What an extrusion is; the value is the word written after ``;TYPE:``."""

    OUTER_WALL = "WALL-OUTER"
    INNER_WALL = "WALL-INNER"
    GAP_FILL = "GAP-FILL"
    SKIN = "SKIN"
    INFILL = "FILL"
    SUPPORT = "SUPPORT"
    SUPPORT_INTERFACE = "SUPPORT-INTERFACE"
    SKIRT = "SKIRT"


@dataclass(frozen=True)
class Extrusion:
    """A run of extruding moves through ``points`` ((n, 3) float64 mm, n >= 2).

    A closed loop repeats its first point at the end, so the run is exactly what the nozzle traces.
    """

    role: Role
    points: FloatArray
    width_mm: float
    height_mm: float
    tool_axis: FloatArray = field(default_factory=lambda: Z_AXIS)

    def __post_init__(self) -> None:
        pts = np.ascontiguousarray(self.points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 2:
            raise ValueError(f"an extrusion needs (n >= 2, 3) points, got shape {pts.shape}")
        pts.flags.writeable = False
        object.__setattr__(self, "points", pts)

    @property
    def length_mm(self) -> float:
        return float(np.linalg.norm(np.diff(self.points, axis=0), axis=1).sum())

    @property
    def volume_mm3(self) -> float:
        """Volume of a rectangle-with-round-ends bead, as PrusaSlicer models a line."""
        return self.length_mm * bead_area_mm2(self.width_mm, self.height_mm)


def bead_area_mm2(width_mm: float, height_mm: float) -> float:
    """Cross-section of an extruded line: a rectangle with semicircular sides (Slic3r's model)."""
    h = min(height_mm, width_mm)
    return (width_mm - h) * h + np.pi * (h / 2.0) ** 2


@dataclass(frozen=True)
class Travel:
    """A non-extruding move to ``to`` ((3,) float64 mm); ``retract`` pulls filament back first."""

    to: FloatArray
    retract: bool = False
    z_hop_mm: float = 0.0


Move = Extrusion | Travel


@dataclass(frozen=True)
class LayerPlan:
    """One layer's moves, in part coordinates.

    z_mm: the layer's top measured along ``tool_axis`` (for 3-axis printing, the nozzle height).
    component: which five-axis component the layer belongs to (0 for planar printing); every
    extrusion of the layer has the layer's ``tool_axis`` ((3,) float64 unit vector, +Z planar).
    """

    index: int
    z_mm: float
    height_mm: float
    moves: tuple[Move, ...]
    component: int = 0
    tool_axis: FloatArray = field(default_factory=lambda: Z_AXIS)


@dataclass(frozen=True)
class Toolpaths:
    layers: tuple[LayerPlan, ...]
    warnings: tuple[str, ...] = ()
