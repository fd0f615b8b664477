"""Common Layer Interface (CLI 2.0, ASCII): contours and hatches per layer for powder-bed and
other layer-wise machines.

Geometry is written as integers in ``units_mm`` (the ``$$UNITS`` header: mm per unit), heights
as integer-or-decimal multiples of it. Each contour is a closed ``$$POLYLINE`` whose first point
is repeated at its end, with the direction the spec defines: 1 = counter-clockwise (outer),
0 = clockwise (inner). Each island gets one ``$$HATCHES`` record whose lines fill it; the hatch
direction turns 90 degrees from one layer to the next.
"""

from __future__ import annotations

import datetime

import numpy as np

from pentaslice.exports.frame import stack_bounds
from pentaslice.exports.hatching import hatch_island
from pentaslice.geometry.types import FloatArray, Loop
from pentaslice.layers import Layer, LayerStack
from pentaslice_contracts import SettingsError

PART_ID = 1
DIR_CLOCKWISE = 0
DIR_COUNTER_CLOCKWISE = 1
DIR_OPEN = 2
_FIXED_DATE = datetime.date(1970, 1, 1)


def layers_to_cli(
    stack: LayerStack,
    hatch_spacing_mm: float = 0.1,
    hatch_angle_deg: float = 0.0,
    units_mm: float = 0.005,
    *,
    label: str = "part",
    date: datetime.date = _FIXED_DATE,
) -> bytes:
    """The whole stack as one ASCII CLI file.

    ``date`` goes into ``$$DATE`` (ddmmyy); it defaults to a fixed day so that the same stack
    always gives the same bytes; the command line passes today's date.
    """
    if units_mm <= 0:
        raise SettingsError(f"CLI units must be positive, got {units_mm} mm")
    if hatch_spacing_mm <= 0:
        raise SettingsError(f"hatch spacing must be positive, got {hatch_spacing_mm} mm")
    if "," in label or "\n" in label:
        raise SettingsError(f"the CLI label may not hold a comma or a newline: {label!r}")
    lines = _header(stack, units_mm, label, date)
    lines.append("$$GEOMETRYSTART")
    for layer in stack.layers:
        angle_deg = hatch_angle_deg + 90.0 * (layer.index % 2)
        lines.extend(_layer_records(layer, units_mm, hatch_spacing_mm, angle_deg))
    lines.append("$$GEOMETRYEND")
    lines.append("")
    return "\n".join(lines).encode("ascii")


def _header(stack: LayerStack, units_mm: float, label: str, date: datetime.date) -> list[str]:
    bounds = stack_bounds(stack) or (0.0, 0.0, 0.0, 0.0)
    z_low = stack.layers[0].bottom_mm if stack.layers else 0.0
    dimension = (bounds[0], bounds[1], z_low, bounds[2], bounds[3], stack.height_mm)
    return [
        "$$HEADERSTART",
        "$$ASCII",
        f"$$UNITS/{units_mm:012.6f}",
        "$$VERSION/200",
        f"$$LABEL/{PART_ID},{label}",
        f"$$DATE/{date:%d%m%y}",
        "$$DIMENSION/" + ",".join(f"{v:.6f}" for v in dimension),
        f"$$LAYERS/{len(stack.layers):06d}",
        "$$HEADEREND",
    ]


def _layer_records(layer: Layer, units_mm: float, spacing_mm: float, angle_deg: float) -> list[str]:
    records = [f"$$LAYER/{_height(layer.z_mm, units_mm)}"]
    for island in layer.area.islands:
        records.extend(_polyline(loop, units_mm) for loop in island.loops)
    for island in layer.area.islands:
        hatches = hatch_island(island, spacing_mm, angle_deg)
        if len(hatches):
            records.append(_hatches(hatches, units_mm))
    return records


def _polyline(loop: Loop, units_mm: float) -> str:
    direction = DIR_COUNTER_CLOCKWISE if loop.area > 0 else DIR_CLOCKWISE
    closed = np.vstack([loop.points, loop.points[:1]])
    return f"$$POLYLINE/{PART_ID},{direction},{len(closed)},{_coords(closed, units_mm)}"


def _hatches(segments: FloatArray, units_mm: float) -> str:
    """segments: (n, 2, 2) float64 mm, start and end point of each line."""
    return f"$$HATCHES/{PART_ID},{len(segments)},{_coords(segments.reshape(-1, 2), units_mm)}"


def _coords(points: FloatArray, units_mm: float) -> str:
    """x1,y1,x2,y2,... as whole units; rounding to the unit is the precision the header states."""
    return ",".join(map(str, np.rint(points / units_mm).astype(np.int64).ravel().tolist()))


def _height(z_mm: float, units_mm: float) -> str:
    """z in units: an integer when it is one (to 1e-6 unit), else a decimal to 1e-4 unit."""
    value = z_mm / units_mm
    whole = round(value)
    if abs(value - whole) < 1e-6:
        return str(whole)
    return f"{value:.4f}".rstrip("0")
