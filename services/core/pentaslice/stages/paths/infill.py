"""Solid skin lines and sparse infill patterns inside a fill region.

Line positions are fixed in the plane (phase + k * spacing across the normal of the line
direction), not per island, so lines stack up the same way from layer to layer.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TypeAlias

import manifold3d as mf
import numpy as np

from pentaslice.geometry.types import FloatArray
from pentaslice.stages.paths.hatch import boundary, hatch
from pentaslice.stages.paths.linking import link_zigzag
from pentaslice.stages.paths.sections import inset, rings
from pentaslice.stages.paths.strips import split_strips

LINK_SPACINGS = 2.0
"""Zigzag connectors longer than this many line spacings (along the boundary) become travels."""


@dataclass(frozen=True)
class LineFamily:
    """Parallel lines: direction, spacing between lines and the offset of line 0 from the origin."""

    angle_deg: float
    spacing_mm: float
    phase_mm: float = 0.0


Owned: TypeAlias = tuple[int, FloatArray]
"""A path ((n, 2) float64 mm; loops do not repeat their first point) and the index of its region."""


def pattern_families(
    pattern: str, density_ratio: float, layer_index: int, solid_spacing_mm: float, angle_deg: float
) -> list[LineFamily]:
    """The line families of a sparse pattern on one layer (empty for concentric or zero density).

    Spacing keeps the material per area equal to the density: one family at the solid spacing /
    density, grid's two at twice that, triangles' three at three times. Density 1 is solid
    rectilinear.
    """
    if density_ratio <= 0.0 or pattern == "concentric":
        return []
    turn = 90.0 * (layer_index % 2)
    if density_ratio >= 1.0:
        return [LineFamily(angle_deg + turn, solid_spacing_mm)]
    spacing = solid_spacing_mm / density_ratio
    if pattern == "rectilinear":
        return [LineFamily(angle_deg + turn, spacing)]
    if pattern == "staggered":
        # same-direction layers (every second layer) alternate by half a spacing
        shift = 0.5 * spacing if (layer_index // 2) % 2 else 0.0
        return [LineFamily(angle_deg + turn, spacing, shift)]
    if pattern == "grid":
        return [LineFamily(angle_deg, 2 * spacing), LineFamily(angle_deg + 90.0, 2 * spacing)]
    if pattern == "triangles":
        # with zero phase the three families meet in common points: true triangles
        return [LineFamily(angle_deg + a, 3 * spacing) for a in (0.0, 60.0, 120.0)]
    raise ValueError(f"unknown infill pattern {pattern!r}")


def fill_lines(regions: list[mf.CrossSection], families: list[LineFamily], min_length_mm: float) -> list[Owned]:
    """Clip each family to the regions and link neighbouring lines into zigzags.

    All regions of a layer are hatched in one pass; each line comes back with its region's index.
    """
    region_rings = [rings(region) for region in regions]
    flat = [r for rs in region_rings for r in rs]
    if not flat or not families:
        return []
    owner = np.repeat(np.arange(len(regions)), [len(rs) for rs in region_rings]).tolist()
    bnd = boundary(flat)
    out: list[Owned] = []
    for fam in families:
        h = hatch(bnd, fam.angle_deg, fam.spacing_mm, fam.phase_mm, min_length_mm)
        out.extend((owner[ring], path) for ring, path in link_zigzag(h, LINK_SPACINGS * fam.spacing_mm))
    return out


def skin_lines(
    regions: list[mf.CrossSection], layer_index: int, spacing_mm: float, angle_deg: float, min_length_mm: float
) -> list[Owned]:
    """Solid lines at the solid line spacing, turning 90 degrees every layer; narrow strips of skin are
    hatched along their length instead (``strips``)."""
    family = LineFamily(angle_deg + 90.0 * (layer_index % 2), spacing_mm)
    rest, strips = split_strips(regions, spacing_mm)
    out = fill_lines(rest, [family], min_length_mm)
    for strip in strips:
        out.extend(
            (strip.owner, path)
            for _, path in fill_lines(
                [strip.region], [LineFamily(strip.angle_deg, spacing_mm, strip.phase_mm)], min_length_mm
            )
        )
    return out


def concentric_loops(
    region: mf.CrossSection, width_mm: float, spacing_mm: float, min_length_mm: float
) -> list[FloatArray]:
    """Contour-parallel loops: the first half a width inside the region, then every spacing."""
    loops: list[FloatArray] = []
    current = inset(region, -0.5 * width_mm)
    while not current.is_empty():
        loops.extend(r for r in rings(current) if _perimeter(r) >= min_length_mm)
        current = inset(current, -spacing_mm)
    return loops


def _perimeter(ring: FloatArray) -> float:
    closed = np.vstack([ring, ring[:1]])
    return float(np.linalg.norm(np.diff(closed, axis=0), axis=1).sum())


def infill_lines(
    regions: list[mf.CrossSection],
    pattern: str,
    density_ratio: float,
    layer_index: int,
    width_mm: float,
    solid_spacing_mm: float,
    angle_deg: float,
    min_length_mm: float,
) -> tuple[list[Owned], list[Owned]]:
    """Sparse infill of every region of a layer: (open lines, closed loops), each with its region."""
    if density_ratio <= 0.0 or not regions:
        return [], []
    if pattern == "concentric":
        spacing = solid_spacing_mm / density_ratio
        loops = [
            (n, loop) for n, r in enumerate(regions) for loop in concentric_loops(r, width_mm, spacing, min_length_mm)
        ]
        return [], loops
    families = pattern_families(pattern, density_ratio, layer_index, solid_spacing_mm, angle_deg)
    return fill_lines(regions, families, min_length_mm), []
