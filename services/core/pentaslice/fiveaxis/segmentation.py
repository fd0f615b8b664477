"""The output of ``segment_branches``: the component tree and what found it."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from pentaslice.fiveaxis.components import ComponentTree
from pentaslice.fiveaxis.types import CutPlane
from pentaslice.geometry.types import FloatArray, Mesh


@dataclass(frozen=True)
class Segmentation:
    """The component tree and what found it.

    planes: every plane used, in the order they were cut; surface_points: points of the cloud
    segmented; supervoxels: how many; concave_edge_points: edge points of concave adjacencies;
    residual_overhang_mm2: per component, the surface still overhanging beyond
    ``fiveaxis.overhang_angle_deg`` relative to its own build direction; table_offset_mm: how far
    the components were moved on the table from where the place stage put the part (the slicing
    stage moves the whole part by as much).
    """

    tree: ComponentTree
    planes: tuple[CutPlane, ...]
    surface_points: int
    supervoxels: int
    concave_edge_points: int
    residual_overhang_mm2: tuple[float, ...]
    warnings: tuple[str, ...]
    table_offset_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def moved(self, offset_mm: FloatArray) -> Segmentation:
        """This segmentation with its components and planes moved by ``offset_mm`` ((3,) mm) more."""
        shift = np.asarray(offset_mm, dtype=np.float64).reshape(3)
        if not shift.any():
            return self

        def plane(p: CutPlane | None) -> CutPlane | None:
            return None if p is None else replace(p, point=p.point + shift)

        components = tuple(
            replace(c, plane=plane(c.plane), mesh=Mesh(c.mesh.vertices + shift, c.mesh.faces))
            for c in self.tree.components
        )
        planes = tuple(replace(p, point=p.point + shift) for p in self.planes)
        total = np.asarray(self.table_offset_mm) + shift
        return replace(
            self,
            tree=replace(self.tree, components=components),
            planes=planes,
            table_offset_mm=(float(total[0]), float(total[1]), float(total[2])),
        )
