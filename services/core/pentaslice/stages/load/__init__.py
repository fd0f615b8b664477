"""Stage ``load_model``: read STL, OBJ, PLY and 3MF bytes, repair the mesh, place it on the bed."""

from pentaslice.model import LoadedModel, LoadedParts, MeshRepairs, ModelPart, ModelSource, PlacedPart
from pentaslice.stages.load.stage import load_model, load_parts

__all__ = [
    "LoadedModel",
    "LoadedParts",
    "MeshRepairs",
    "ModelPart",
    "ModelSource",
    "PlacedPart",
    "load_model",
    "load_parts",
]
