"""How much filament a line takes, how fast each role prints, and the minimum-layer-time slowdown."""

from __future__ import annotations

import math

import numpy as np

from pentaslice.geometry.types import FloatArray
from pentaslice.toolpaths import Role, bead_area_mm2
from pentaslice_contracts.profiles import PrinterProfile
from pentaslice_contracts.settings import GcodeSettings


def filament_area_mm2(profile: PrinterProfile) -> float:
    """Cross-section of the filament strand, pi r^2."""
    return math.pi * (profile.filament_diameter_mm / 2.0) ** 2


def filament_per_mm(width_mm: float, height_mm: float, settings: GcodeSettings, profile: PrinterProfile) -> float:
    """Filament length (mm) pushed per mm of a line of this width and height: bead area / filament area."""
    area = bead_area_mm2(width_mm, height_mm) * settings.extrusion_multiplier_ratio
    return float(area) / filament_area_mm2(profile)


def role_speed_mm_s(role: Role, layer_index: int, settings: GcodeSettings) -> float:
    """Nominal speed of an extrusion of ``role``; every extrusion of the first layer uses the first-layer speed."""
    if layer_index == 0:
        return settings.first_layer_speed_mm_s
    speeds = {
        Role.OUTER_WALL: settings.outer_wall_speed_mm_s,
        Role.INNER_WALL: settings.inner_wall_speed_mm_s,
        Role.GAP_FILL: settings.inner_wall_speed_mm_s,
        Role.SKIN: settings.skin_speed_mm_s,
        Role.INFILL: settings.infill_speed_mm_s,
    }
    return speeds.get(role, settings.print_speed_mm_s)


def slowed_speeds(
    lengths_mm: FloatArray, speeds_mm_s: FloatArray, other_time_s: float, settings: GcodeSettings
) -> FloatArray:
    """Extrusion speeds ((k,) float64 mm/s) slowed so the layer lasts at least ``min_layer_time_s``.

    ``lengths_mm`` and ``speeds_mm_s`` ((k,) float64) describe the layer's extrusions; ``other_time_s`` is
    the time of its travels and retractions, which are not slowed. Speeds are scaled by one common factor,
    never below ``min_print_speed_mm_s`` (already slower moves keep their speed), as PrusaSlicer and Cura do.
    """
    target = settings.min_layer_time_s
    floor = settings.min_print_speed_mm_s
    if len(lengths_mm) == 0 or float(np.sum(lengths_mm / speeds_mm_s)) + other_time_s >= target:
        return speeds_mm_s
    adjustable = speeds_mm_s > floor
    fixed_time = float(np.sum(lengths_mm[~adjustable] / speeds_mm_s[~adjustable])) + other_time_s
    clamped = np.zeros_like(adjustable)
    # Each round clamps more moves to the floor; the set only grows, so this ends in at most k rounds.
    for _ in range(len(lengths_mm) + 1):
        free = adjustable & ~clamped
        budget = target - fixed_time - float(np.sum(lengths_mm[clamped])) / floor
        free_time = float(np.sum(lengths_mm[free] / speeds_mm_s[free]))
        if budget <= 0.0 or free_time == 0.0:
            return np.where(adjustable, floor, speeds_mm_s)
        factor = free_time / budget
        new_clamped = adjustable & (speeds_mm_s * factor < floor)
        if np.array_equal(new_clamped, clamped):
            break
        clamped = new_clamped
    return np.where(adjustable, np.maximum(speeds_mm_s * factor, floor), speeds_mm_s)
