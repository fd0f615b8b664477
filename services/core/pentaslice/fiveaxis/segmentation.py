"""The output of ``segment_branches``: the component tree and what found it."""

from __future__ import annotations

from dataclasses import dataclass

from pentaslice.fiveaxis.components import ComponentTree
from pentaslice.fiveaxis.types import CutPlane


@dataclass(frozen=True)
class Segmentation:
    """The component tree and what found it.

    planes: every plane used, in the order they were cut; surface_points: points of the cloud
    segmented; supervoxels: how many; concave_edge_points: edge points of concave adjacencies;
    residual_overhang_mm2: per component, the surface still overhanging beyond
    ``fiveaxis.overhang_angle_deg`` relative to its own build direction.
    """

    tree: ComponentTree
    planes: tuple[CutPlane, ...]
    surface_points: int
    supervoxels: int
    concave_edge_points: int
    residual_overhang_mm2: tuple[float, ...]
    warnings: tuple[str, ...]
