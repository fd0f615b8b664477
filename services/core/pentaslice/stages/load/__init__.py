"""Stage ``load_model``: read STL, OBJ, PLY and 3MF bytes, repair the mesh, place it on the bed."""

from pentaslice.stages.load.model import LoadedModel, MeshRepairs, ModelSource, PlacedPart
from pentaslice.stages.load.stage import load_model

__all__ = ["LoadedModel", "MeshRepairs", "ModelSource", "PlacedPart", "load_model"]
