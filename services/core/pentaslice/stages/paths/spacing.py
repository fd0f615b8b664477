"""How far apart neighbouring lines of one width are laid."""

from __future__ import annotations

from pentaslice.toolpaths import bead_area_mm2


def line_spacing_mm(width_mm: float, height_mm: float) -> float:
    """Centre distance at which side-by-side beads fill the layer exactly, without voids.

    The G-code writer extrudes ``bead_area_mm2`` (a rectangle with round sides, Slic3r's model)
    per mm of line, so lines ``bead_area / height`` apart lay exactly one layer height of
    material: 0.357 mm for 0.4 mm lines at 0.2 mm layers. Laying them a full width apart would
    leave about 11 % voids in walls and solid skin (and 11 % less filament than PrusaSlicer,
    which spaces lines the same way).
    """
    # the bead model caps its height at its width (a round bead); so does the spacing
    height = min(height_mm, width_mm)
    if height <= 0.0:
        return width_mm
    return min(width_mm, bead_area_mm2(width_mm, height) / height)
