"""``plan_supports``: vertical rays through the placed part find every overhang that needs support.

Rays run straight up (+Z, the build direction after orientation) through the centres of a square
grid. Below each face a ray enters the part through, down to the previous exit (the part's top
surface) or to the bed, lies air; when that face is tilted past the overhang angle, the stretch
needs support. Flat spans held on two sides and no longer than ``bridge_max_mm`` are bridged instead.
"""

from __future__ import annotations

import numpy as np

from pentaslice.geometry.raycast import SortedHits, cast_grid
from pentaslice.geometry.types import FloatArray, IntArray, Mesh
from pentaslice.stages.supports.bridges import bridged_entries
from pentaslice.stages.supports.hits import Entries, overhang_entries
from pentaslice.stages.supports.tips import tree_tips
from pentaslice.stages.supports.tree import grow_tree
from pentaslice.supports import SupportColumns, SupportPlan, TreeBranches
from pentaslice_contracts.errors import MeshError
from pentaslice_contracts.settings import SupportSettings

_UP = np.array([0.0, 0.0, 1.0])


def plan_supports(mesh: Mesh, settings: SupportSettings, layer_height_mm: float = 0.2) -> SupportPlan:
    """The support a placed part (resting on z = 0, built along +Z) needs, in the style asked for.

    Returns an empty plan for ``mode='none'`` and for parts with no overhang past the angle. The
    plan's volume and contact area are those of the support the columns describe before the Z gap.
    """
    if settings.mode == "none":
        return SupportPlan("none")
    if len(mesh.faces) == 0:
        raise MeshError("the model has no triangles, so it needs no support and cannot be printed")
    if not 0.0 < layer_height_mm <= 10.0:
        raise MeshError(f"layer height must be in (0, 10] mm, got {layer_height_mm}")
    hits = cast_grid(mesh.vertices, mesh.faces, _UP, settings.resolution_mm, basis=np.eye(3)).sorted()
    entries = overhang_entries(hits, _face_normal_z(mesh), settings.overhang_angle_deg)
    if settings.mode == "buildplate":
        entries = entries.select(entries.on_bed)
    # No room for a support layer between the part below and the overhang: the gap prints as a bridge.
    entries = entries.select(entries.top - entries.bottom > settings.z_gap_mm + layer_height_mm)
    bridged = bridged_entries(entries, hits, settings, layer_height_mm)
    bridged_mm2 = float(bridged.sum()) * settings.resolution_mm**2
    entries = entries.select(~bridged)
    warnings: list[str] = []
    volume = float((entries.top - entries.bottom).sum()) * settings.resolution_mm**2
    contact = len(entries.top) * settings.resolution_mm**2
    columns = _columns(entries, hits, settings.z_gap_mm)
    tree = TreeBranches.empty()
    roof_mm = settings.interface_layers * layer_height_mm if settings.style == "tree" else 0.0
    if settings.style == "tree" and len(columns):
        tree, columns, dropped = _tree(columns, hits, settings, layer_height_mm, roof_mm)
        if dropped:
            warnings.append(
                f"{dropped} tree support tips found no way down to the bed clear of the part and were left out;"
                " use support.mode=everywhere or another support.style for those overhangs"
            )
    return SupportPlan(settings.style, columns, tree, volume, contact, bridged_mm2, tuple(warnings), roof_mm)


def _face_normal_z(mesh: Mesh) -> FloatArray:
    corners = mesh.triangles
    cross = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    length = np.linalg.norm(cross, axis=1)
    return np.asarray(cross[:, 2] / np.where(length > 0, length, 1.0), dtype=np.float64)


def _columns(entries: Entries, hits: SortedHits, z_gap_mm: float) -> SupportColumns:
    grid = hits.grid
    return SupportColumns(
        origin_xy=np.array(grid.origin_uv),
        cell_mm=grid.cell_mm,
        ix=entries.ray % grid.columns,
        iy=entries.ray // grid.columns,
        bottom_mm=entries.bottom,
        top_mm=entries.top - z_gap_mm,
        on_bed=entries.on_bed,
    )


def _tree(
    columns: SupportColumns, hits: SortedHits, settings: SupportSettings, layer_height_mm: float, roof: float
) -> tuple[TreeBranches, SupportColumns, int]:
    """Branches up to tips ``roof`` mm under the columns' tops, and the columns cut down to that roof."""
    tip_index = tree_tips(columns, settings.tree_tip_spacing_mm)
    tips = np.column_stack(
        [
            columns.origin_xy[0] + columns.ix[tip_index] * columns.cell_mm,
            columns.origin_xy[1] + columns.iy[tip_index] * columns.cell_mm,
            columns.top_mm[tip_index] - roof,
        ]
    )
    tips = tips[tips[:, 2] > columns.bottom_mm[tip_index]]
    tree, dropped = grow_tree(tips, hits, settings, layer_height_mm)
    keep: IntArray = np.flatnonzero(columns.top_mm - columns.bottom_mm > 0) if roof > 0 else np.zeros(0, np.int64)
    roof_columns = SupportColumns(
        columns.origin_xy,
        columns.cell_mm,
        columns.ix[keep],
        columns.iy[keep],
        np.maximum(columns.bottom_mm[keep], columns.top_mm[keep] - roof),
        columns.top_mm[keep],
        columns.on_bed[keep],
    )
    return tree, roof_columns, dropped
