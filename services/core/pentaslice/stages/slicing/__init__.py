"""``slice_layers``: a mesh becomes a stack of layers, each an ``Area`` of islands with holes."""

from __future__ import annotations

from collections.abc import Callable

import manifold3d as mf
import numpy as np

from pentaslice.geometry.polygons import from_cross_section, rings_to_cross_section
from pentaslice.geometry.tolerance import DEFAULT_TOLERANCE, Tolerance
from pentaslice.geometry.types import Area, FloatArray, Mesh
from pentaslice.layers import Layer, LayerStack, SectionRepairs
from pentaslice.stages.slicing.heights import layer_tops
from pentaslice.stages.slicing.repair import close_chains
from pentaslice.stages.slicing.sections import Chains, clear_planes, link_sections
from pentaslice.stages.slicing.supports import support_areas
from pentaslice.supports import SupportPlan
from pentaslice_contracts import MeshError, SliceSettings, SupportSettings

__all__ = ["sections_at", "slice_layers"]

Progress = Callable[[float], None]


def _cut_planes(mesh: Mesh, tops: FloatArray, mode: str, tol: Tolerance) -> tuple[FloatArray, list[tuple[int, int]]]:
    """The planes to cut at, and for each layer the (low, high) plane indices it combines."""
    bottoms = np.r_[0.0, tops[:-1]]
    zmin, zmax = float(mesh.bounds[0, 2]), float(mesh.bounds[1, 2])
    if mode == "mid":
        # The last layer may reach above the model: cut in the middle of the part it does hold.
        wanted = (bottoms + np.minimum(tops, zmax)) / 2.0
        pairs = [(i, i) for i in range(len(tops))]
    else:
        wanted = np.r_[bottoms[:1], tops]
        pairs = [(i, i + 1) for i in range(len(tops))]
    # A layer that pokes out above the model still prints the model's top section.
    margin = min(10 * tol.plane_offset_mm, (zmax - zmin) / 4)
    wanted = np.clip(wanted, zmin + margin, zmax - margin)
    return clear_planes(mesh.vertices[:, 2], wanted, tol.plane_offset_mm), pairs


def _plane_sections(
    chains: Chains, n_planes: int, settings: SliceSettings, tol: Tolerance, progress: Progress | None
) -> tuple[list[mf.CrossSection], SectionRepairs, int]:
    order = np.argsort(chains.plane, kind="stable")
    bounds = np.searchsorted(chains.plane[order], np.arange(n_planes + 1))
    pieces = np.split(chains.points, chains.starts[1:-1])
    sections: list[mf.CrossSection] = []
    joined = bridged = wide = repaired_planes = 0
    widest = 0.0
    for j in range(n_planes):
        ids = order[bounds[j] : bounds[j + 1]]
        rings = [pieces[c] for c in ids[chains.closed[ids]]]
        open_chains = [pieces[c] for c in ids[~chains.closed[ids]]]
        if open_chains:
            closure = close_chains(open_chains, tol.join_mm, settings.gap_close_mm)
            rings.extend(closure.rings)
            joined, bridged = joined + closure.joined, bridged + closure.bridged
            wide += closure.wide
            widest = max(widest, closure.widest_mm)
            repaired_planes += 1
        # Overlapping shells and inverted pieces are resolved by the non-zero rule: any point
        # wrapped by material counts as inside, as in PrusaSlicer and Cura.
        section = rings_to_cross_section(rings, "nonzero")
        sections.append(section.simplify(tol.simplify_mm))
        if progress is not None and j % 16 == 0:
            progress(j / n_planes)
    repairs = SectionRepairs(joined, bridged, wide, widest, repaired_planes)
    return sections, repairs, repaired_planes


def _combine(low: mf.CrossSection, high: mf.CrossSection, mode: str) -> mf.CrossSection:
    if mode == "inside":
        return low ^ high  # undersize: only what both the layer's bottom and top sections cover
    if mode == "outside":
        return low + high  # oversize: everything either section covers
    return low


def slice_layers(
    mesh: Mesh,
    settings: SliceSettings,
    tol: Tolerance = DEFAULT_TOLERANCE,
    progress: Progress | None = None,
    supports: SupportPlan | None = None,
    support_settings: SupportSettings | None = None,
) -> LayerStack:
    """Slice ``mesh`` (mm, resting on z = 0) into layers, with the support of ``supports`` if given.

    The contour of each layer is the section at mid-layer (``contour_mode='mid'``), or the
    intersection (``inside``) or union (``outside``) of the sections at its bottom and top.
    Open and non-manifold meshes are repaired section by section; the stack reports how.
    Support is cut at the same layers, kept ``support_settings.xy_gap_mm`` away from the part.
    """
    if len(mesh.faces) == 0:
        raise MeshError("the model has no triangles to slice")
    height = float(mesh.bounds[1, 2] - mesh.bounds[0, 2])
    if height <= 0:
        raise MeshError("the model is flat (zero height): nothing to slice")
    tops = layer_tops(mesh, settings)
    planes, pairs = _cut_planes(mesh, tops, settings.contour_mode, tol)
    unique, inverse = np.unique(planes, return_inverse=True)
    chains = link_sections(mesh, unique)
    sections, repairs, _ = _plane_sections(chains, len(unique), settings, tol, progress)
    layer_sections = [_combine(sections[inverse[lo]], sections[inverse[hi]], settings.contour_mode) for lo, hi in pairs]
    heights = np.diff(np.r_[0.0, tops])
    if supports is not None and not supports.empty:
        support = support_areas(supports, tops, heights, layer_sections, support_settings or SupportSettings(), tol)
    else:
        support = [(Area(), Area()) for _ in tops]
    layers = [
        Layer(i, float(tops[i]), float(heights[i]), from_cross_section(section, tol.min_area_mm2), *support[i])
        for i, section in enumerate(layer_sections)
    ]
    warnings = []
    if repairs.wide_gaps:
        warnings.append(
            f"the mesh has holes: {repairs.wide_gaps} section gaps wider than slice.gap_close_mm ="
            f" {settings.gap_close_mm} mm (widest {repairs.widest_gap_mm:.1f} mm) were closed with straight"
            " lines; check those layers or repair the mesh"
        )
    return LayerStack(tuple(layers), repairs, tuple(warnings))


def sections_at(
    mesh: Mesh, z_mm: FloatArray, settings: SliceSettings, tol: Tolerance = DEFAULT_TOLERANCE
) -> list[Area]:
    """The sections of ``mesh`` at the planes z = ``z_mm`` ((k,) float64 mm, anywhere: empty off the mesh).

    Planes that graze a vertex are moved off it by the tolerance's plane offset, as in slicing.
    """
    if len(z_mm) == 0:
        return []
    planes = clear_planes(mesh.vertices[:, 2], np.asarray(z_mm, dtype=np.float64), tol.plane_offset_mm)
    unique, inverse = np.unique(planes, return_inverse=True)
    chains = link_sections(mesh, unique)
    sections, _, _ = _plane_sections(chains, len(unique), settings, tol, None)
    return [from_cross_section(sections[inverse[k]], tol.min_area_mm2) for k in range(len(planes))]
