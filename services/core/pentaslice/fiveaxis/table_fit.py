"""Where on the table a segmented part must sit so that every component prints within the machine's travel.

A tilted table carries a component's layers round the A axis: printed upright, a branch that starts
below the axis (along its own build direction) would need the nozzle below Z = 0. Moving the part on
the table by d (in the table's plane) moves each machine coordinate linearly, by (R d)_j for the pose R
of each component, so every travel limit is a half-plane in d, and keeping the part's bed contact on
the table's disc is an intersection of discs. The smallest d in all of them wins: a part that already
fits stays where the place stage put it.
"""

from __future__ import annotations

import numpy as np
import shapely

from pentaslice.fiveaxis.components import ComponentTree
from pentaslice.geometry.types import FloatArray
from pentaslice.kinematics.table_ac import TableAC

CLEARANCE_MM = 0.01
"""Kept inside each travel limit, so rounding in the G-code never steps past it."""
ON_BED_MM = 1e-3
DISC_SEGMENTS = 64


def _half_plane(normal: FloatArray, bound: float, reach: float) -> shapely.Polygon:
    """{d : normal . d >= bound} within a square of half-side ``reach`` (normal: (2,), not zero)."""
    unit = normal / np.linalg.norm(normal)
    along = np.array([-unit[1], unit[0]])
    base = unit * (bound / float(np.linalg.norm(normal)))
    far = 4.0 * reach
    corners = [base - far * along, base + far * along, base + far * along + far * unit, base - far * along + far * unit]
    return shapely.Polygon(corners)


def table_offset(tree: ComponentTree, table: TableAC, bed_z: float = 0.0) -> FloatArray:
    """(3,) float64 mm to add to the part (z stays 0) so that every component's vertices lie within the
    machine's travel at its own pose and the bed contact stays on the table; zeros when the part
    already fits or when no offset makes it fit (the G-code's own limit check then says which axis)."""
    zero = np.zeros(3)
    if table.volume is None:
        return zero
    low = np.zeros(3) + CLEARANCE_MM
    high = np.array([table.volume.bed_x_mm, table.volume.bed_y_mm, table.volume.height_mm]) - CLEARANCE_MM
    centre = np.asarray(table.c_axis_point, dtype=np.float64)
    reach = 2.0 * (table.table_radius_mm + float(np.max(high)))
    region = shapely.box(-reach, -reach, reach, reach)
    previous_c = 0.0
    for component in tree.components:
        a_deg, c_deg = table.angles_for(component.build_direction, previous_c)
        previous_c = c_deg
        machine = table.to_machine(component.mesh.vertices, a_deg, c_deg)
        rows = table.rotation(a_deg, c_deg)[:, :2]
        for j in range(3):
            if float(np.linalg.norm(rows[j])) < 1e-9:
                # no offset moves this axis (a component upright on the bed: its base is at Z = 0)
                if (
                    machine[:, j].min() < low[j] - CLEARANCE_MM - ON_BED_MM
                    or machine[:, j].max() > high[j] + CLEARANCE_MM
                ):
                    return zero
                continue
            region = region & _half_plane(rows[j], low[j] - float(machine[:, j].min()), reach)
            region = region & _half_plane(-rows[j], float(machine[:, j].max()) - high[j], reach)
    vertices = np.vstack([c.mesh.vertices for c in tree.components])
    footprint = vertices[vertices[:, 2] <= bed_z + ON_BED_MM, :2]
    if len(footprint):
        for corner in shapely.get_coordinates(shapely.convex_hull(shapely.multipoints(footprint))):
            disc = shapely.Point(*(centre[:2] - corner)).buffer(table.table_radius_mm, quad_segs=DISC_SEGMENTS // 4)
            region = region & disc
    if region.is_empty:
        return zero
    origin = shapely.Point(0.0, 0.0)
    if region.covers(origin):
        return zero
    nearest = shapely.get_coordinates(shapely.shortest_line(region, origin))[0]
    return np.array([nearest[0], nearest[1], 0.0])
