"""One tolerance object instead of epsilons scattered through the code."""

from dataclasses import dataclass


@dataclass(frozen=True)
class Tolerance:
    """Distances in mm below which two things are taken to be the same."""

    merge_mm: float = 1e-5
    """Vertices closer than this are merged when a mesh is loaded."""
    degenerate_area_mm2: float = 1e-12
    """Faces with less area than this are dropped."""
    plane_offset_mm: float = 1e-6
    """Slicing planes that hit a vertex exactly are nudged by this much."""
    join_mm: float = 0.01
    """Open section polylines whose ends are this close are joined."""
    simplify_mm: float = 0.005
    """Contour points that deviate less than this from a straight line are removed."""
    min_area_mm2: float = 1e-4
    """Islands and holes smaller than this are noise."""


DEFAULT_TOLERANCE = Tolerance()
