"""Value types and primitive operations: meshes, loops, islands, areas and polygon booleans."""

from pentaslice.geometry.tolerance import DEFAULT_TOLERANCE, Tolerance
from pentaslice.geometry.types import Area, Island, Loop, Mesh, Polyline

__all__ = ["DEFAULT_TOLERANCE", "Area", "Island", "Loop", "Mesh", "Polyline", "Tolerance"]
