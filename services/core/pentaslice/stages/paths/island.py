"""Everything one island prints, before ordering: walls, gap fill, and its solid and sparse regions."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import manifold3d as mf
import numpy as np

from pentaslice.geometry.types import FloatArray
from pentaslice.stages.paths.bridges import Bridge
from pentaslice.stages.paths.gapfill import clean_gaps, gap_lines
from pentaslice.stages.paths.ordering import Piece
from pentaslice.stages.paths.sections import inset, rings
from pentaslice.stages.paths.skins import SparseMask
from pentaslice.stages.paths.walls import plan_walls
from pentaslice.toolpaths import Role
from pentaslice_contracts.settings import PathSettings

SOLID_NOISE_MM2 = 1e-4
"""Less uncovered area than this is boolean rounding, not skin."""


@dataclass(frozen=True)
class IslandPlan:
    """One island's walls by level (outer = 0), gap fill, and the regions skin and infill go in
    (``bridges``: skin over air, printed at its own angle; ``solid`` is the rest of the skin)."""

    wall_levels: tuple[tuple[Piece, ...], ...]
    gap_fill: tuple[Piece, ...]
    solid: mf.CrossSection
    sparse: mf.CrossSection
    outline: FloatArray
    """(n, 2) float64 mm: the island's boundary points, to pick the nearest island."""
    thin_regions: int
    """Parts thinner than one line width (no wall fits), for the warning."""
    bridges: tuple[Bridge, ...] = ()


def with_walls(islands: list[IslandPlan], change: Callable[[Piece], Piece]) -> list[IslandPlan]:
    """``islands`` with ``change`` applied to each of their wall pieces."""
    return [
        replace(island, wall_levels=tuple(tuple(change(piece) for piece in level) for level in island.wall_levels))
        for island in islands
    ]


def split_solid(fill: mf.CrossSection, mask: SparseMask, expand_mm: float) -> tuple[mf.CrossSection, mf.CrossSection]:
    """(solid, sparse) parts of the fill region; ``mask`` is where infill may stay sparse.

    Solid regions grow ``expand_mm`` into the sparse ones (staying inside the fill region), so a
    skin is anchored on infill rather than ending exactly above the infill's last line.
    """
    if mask is None or fill.is_empty():
        return mf.CrossSection(), fill
    if mask.is_empty():
        return fill, mf.CrossSection()
    sparse = fill ^ mask
    if fill.area() - sparse.area() <= SOLID_NOISE_MM2:
        # the usual case inside a part: nothing is solid, one boolean instead of two
        return mf.CrossSection(), fill
    solid = fill - mask
    if expand_mm > 0:
        solid = inset(solid, expand_mm) ^ fill
        sparse = fill - solid
    return solid, sparse


def _gap_pieces(
    gaps: tuple[tuple[int, mf.CrossSection], ...], width: float, s: PathSettings
) -> tuple[list[Piece], int]:
    """Gap-fill lines and the number of level-0 regions (thinner than a line) worth reporting."""
    pieces: list[Piece] = []
    thin = 0
    for level, gap in gaps:
        regions = clean_gaps(gap, s.min_feature_mm, 0.25 * width * width)
        if level == 0:
            thin += sum(1 for r in regions if r.area() >= 0.5 * width * width)
        if s.gap_fill and regions:
            for line in gap_lines(regions, width, max(0.5 * width, s.min_feature_mm)):
                pieces.append(Piece(Role.GAP_FILL, line.points, False, line.width_mm))
    return pieces, thin


def plan_island(island: mf.CrossSection, mask: SparseMask, width: float, spacing: float, s: PathSettings) -> IslandPlan:
    """Walls ``spacing`` apart, gap fill, and the solid and sparse regions left inside them."""
    min_gap_area = 0.5 * width * max(s.min_feature_mm, 0.01)
    walls = plan_walls(island, width, spacing, s.wall_count, s.infill_wall_overlap_ratio, min_gap_area)
    levels: list[list[Piece]] = [[] for _ in range(s.wall_count)]
    for level, ring in walls.walls:
        role = Role.OUTER_WALL if level == 0 else Role.INNER_WALL
        levels[level].append(Piece(role, ring, True, width))
    gap_fill, thin = _gap_pieces(walls.gaps, width, s)
    solid, sparse = split_solid(walls.fill, mask, s.skin_anchor_mm)
    return IslandPlan(
        wall_levels=tuple(tuple(lv) for lv in levels if lv),
        gap_fill=tuple(gap_fill),
        solid=solid,
        sparse=sparse,
        outline=np.concatenate(rings(island)),
        thin_regions=thin,
    )
