"""What still overhangs after segmentation: surface facing down beyond the limit, seen from its own component."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from pentaslice.fiveaxis.components import ON_PLANE_MM, Component, ComponentTree
from pentaslice.fiveaxis.types import CutPlane
from pentaslice.geometry.types import FloatArray

BED_LAYER_MM = 0.2
"""Downward faces this close to the bed rest on it (a first layer's height)."""


def _on_plane(centres: FloatArray, normals: FloatArray, plane: CutPlane) -> NDArray[np.bool_]:
    """Faces lying in ``plane`` (a cut face: inside the finished part, not an overhang)."""
    found: NDArray[np.bool_] = (np.abs(plane.side(centres)) < 10 * ON_PLANE_MM) & (
        np.abs(normals @ plane.normal) > 1.0 - 1e-6
    )
    return found


def overhanging_faces(
    component: Component, cuts: list[CutPlane], overhang_deg: float, bed_z: float = 0.0
) -> tuple[NDArray[np.bool_], FloatArray]:
    """(mask (f,) of ``component``'s faces overhanging more than ``overhang_deg``, their doubled areas (f,) mm^2).

    A face overhangs when it is tilted more than ``overhang_deg`` from a wall parallel to the build
    direction (0: a wall, 90: a ceiling). Faces on a cut plane (the component's base, its children's
    bases) and downward faces within BED_LAYER_MM of the bed do not count.
    """
    tri = component.mesh.triangles
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    doubled = np.linalg.norm(cross, axis=1)
    normals = cross / np.maximum(doubled, 1e-300)[:, None]
    centres = tri.mean(axis=1)
    # tilted theta from vertical, a face's normal makes n . d = -sin(theta) with the build direction
    down = normals @ component.build_direction < -np.sin(np.radians(overhang_deg)) - 1e-9
    # the first layer is printed on the bed: a scan's reconstructed base is flat only to within that
    on_bed = (centres[:, 2] - bed_z < BED_LAYER_MM) & (normals[:, 2] < 0.0)
    inside = on_bed
    for plane in cuts:
        inside = inside | _on_plane(centres, normals, plane)
    return down & ~inside, doubled


def component_overhang_mm2(
    component: Component, cuts: list[CutPlane], overhang_deg: float, bed_z: float = 0.0
) -> float:
    """Area (mm^2) of ``component``'s surface facing down more than ``overhang_deg`` (see ``overhanging_faces``)."""
    mask, doubled = overhanging_faces(component, cuts, overhang_deg, bed_z)
    return float(doubled[mask].sum() / 2.0)


def residual_overhang_mm2(tree: ComponentTree, overhang_deg: float) -> list[float]:
    """Per component (in tree order), the overhanging area left (see ``component_overhang_mm2``)."""
    cuts = [c.plane for c in tree.components if c.plane is not None]
    return [component_overhang_mm2(c, cuts, overhang_deg) for c in tree.components]
