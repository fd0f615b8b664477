"""How far the table may tilt before the carriage dips into it.

With the tool tilted by t from the table's normal, the nozzle tip at height z over the table puts
the lowest point of the carriage's bottom rim (radius R, a cone length L above the tip) at
z + L cos t - R sin t. A joint near the table (a π's bar ends, 10 mm up) cannot turn as far as one
high up. The table is taken as the whole plane z = 0 (the part sits at its centre, and its 60 mm
radius reaches under any carriage position that matters); the collision check, which models the
table's disc, remains the judge.
"""

from __future__ import annotations

import numpy as np

from pentaslice.fiveaxis.components import Component
from pentaslice.fiveaxis.types import CutPlane
from pentaslice_contracts.profiles import NozzleBody

FOLD_DEPTH_MM = 0.5
"""A joint's lowest point may lie this far below its plane's point (a scan's fold is a noisy band)."""


def allowed_tilt(height_mm: float, body: NozzleBody, clearance_mm: float) -> float:
    """The largest tilt (radians) at which the carriage keeps ``clearance_mm`` from the table, the tip
    ``height_mm`` above it: z + L cos t - R sin t >= clearance, as rho cos(t + phi) with rho = |(L, R)|,
    phi = atan2(R, L). Pi when any tilt clears it."""
    length, radius = body.cone_length_mm, body.carriage_radius_mm
    low = (clearance_mm - height_mm) / float(np.hypot(length, radius))
    if low <= -1.0:
        return float(np.pi)
    return float(np.arccos(min(low, 1.0))) - float(np.arctan2(radius, length))


def clear_of_table(plane: CutPlane, body: NozzleBody, clearance_mm: float) -> CutPlane:
    """``plane`` tilted back about its point until the carriage clears the table at the joint's height."""
    allowed = allowed_tilt(float(plane.point[2]) - FOLD_DEPTH_MM, body, clearance_mm)
    if plane.tilt_rad <= allowed or allowed <= 0.0:
        return plane
    return plane.tilted_to(allowed)


def below_table(component: Component, body: NozzleBody, clearance_mm: float) -> bool:
    """Whether the carriage would dip into the table while ``component``'s lowest point prints."""
    tilt = float(np.arccos(np.clip(component.build_direction[2], -1.0, 1.0)))
    return tilt > allowed_tilt(float(component.mesh.vertices[:, 2].min()), body, clearance_mm) + 1e-6
