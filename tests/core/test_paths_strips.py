"""Skin strips: narrow bands of skin are hatched along their length, wide regions at the layer's angle."""

from __future__ import annotations

import manifold3d as mf
import numpy as np
import pytest

from pentaslice.stages.paths.infill import skin_lines
from pentaslice.stages.paths.spacing import line_spacing_mm

S = line_spacing_mm(0.4, 0.2)


def band(width: float, length: float, angle_deg: float, at: tuple[float, float] = (0.0, 0.0)) -> mf.CrossSection:
    """A ``width`` x ``length`` rectangle along ``angle_deg``, its corner at ``at``."""
    return mf.CrossSection.square((length, width)).rotate(angle_deg).translate(at)


def angles(paths: list[np.ndarray]) -> set[float]:
    """The directions (degrees mod 180, to 0.1) of every segment longer than a spacing."""
    out = set()
    for path in paths:
        d = np.diff(path, axis=0)
        long = np.linalg.norm(d, axis=1) > 1.5 * S
        out |= set(np.round(np.degrees(np.arctan2(d[long, 1], d[long, 0])) % 180.0, 1).tolist())
    return out


def test_a_narrow_band_is_hatched_along_its_length_with_equal_gaps_at_its_edges() -> None:
    paths = [p for _, p in skin_lines([band(1.6, 12.0, 30.0)], 0, S, 45.0, 0.4)]
    assert angles(paths) == {30.0}
    # lines across the band's width: their normal coordinate, the band's edges at 0 and 1.6
    normal = np.array([-np.sin(np.radians(30.0)), np.cos(np.radians(30.0))])
    across = np.unique(np.round(np.concatenate(paths) @ normal, 6))
    assert len(across) == int(1.6 // S) + 1
    assert np.diff(across) == pytest.approx(S, abs=1e-5)
    assert across[0] == pytest.approx(1.6 - across[-1], abs=1e-5)
    # a few long lines and their connectors, not a zigzag of 1.8 mm ones
    assert sum(len(p) - 1 for p in paths) <= 2 * len(across)


def test_wide_regions_and_rings_keep_the_layers_skin_angle() -> None:
    square = mf.CrossSection.square((10.0, 10.0))
    ring = mf.CrossSection.circle(6.0, 128) - mf.CrossSection.circle(5.0, 128)
    for layer, angle in ((0, 45.0), (1, 135.0)):
        for region in (square, ring):
            assert angles([p for _, p in skin_lines([region], layer, S, 45.0, 0.4)]) == {angle}


def test_each_piece_of_a_region_is_judged_on_its_own() -> None:
    # a square and, apart from it, a band along the x axis: each line keeps its region's index
    region = mf.CrossSection.compose([mf.CrossSection.square((8.0, 8.0)), band(1.2, 10.0, 0.0, (0.0, 12.0))])
    other = band(1.2, 10.0, 90.0, (30.0, 0.0))
    found = skin_lines([region, other], 0, S, 45.0, 0.4)
    first = [p for n, p in found if n == 0]
    assert angles([p for p in first if p[:, 1].min() > 11.0]) == {0.0}
    assert angles([p for p in first if p[:, 1].max() < 9.0]) == {45.0}
    assert angles([p for n, p in found if n == 1]) == {90.0}
