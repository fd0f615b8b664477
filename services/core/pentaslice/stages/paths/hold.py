"""What holds up a layer that reaches over air: the layer below it, and the support under it.

Asked once per layer; only layers with some of their area past the layer below (by more than a
scan's ripples or a gentle slope) get an answer, so layers wholly over material cost one boolean.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import manifold3d as mf
import numpy as np
import shapely

from pentaslice.geometry.types import FloatArray
from pentaslice.stages.paths.bridges import opening
from pentaslice.stages.paths.sections import inset, to_shapely

HELD_WIDTHS = 0.25
"""A point is held when it lies this many line widths inside what is under it: an outer wall over a
wall below (half a width in) is held, a point at the edge of a span is not."""


@dataclass(frozen=True)
class Hold:
    """The region under a layer (``holder``: the layer below and the support) and the part of it a
    quarter width in from its edge (``firm``), both prepared for point tests."""

    holder: shapely.Geometry
    firm: shapely.Geometry

    def held(self, points: FloatArray) -> np.ndarray:
        """(n,) bool: the points ((n, 2) mm) lie firmly on what is under the layer."""
        inside: np.ndarray = shapely.contains_xy(self.firm, points[:, 0], points[:, 1])
        return inside

    def over_air(self, points: FloatArray) -> np.ndarray:
        """(n,) bool: nothing at all is under the points."""
        inside: np.ndarray = shapely.contains_xy(self.holder, points[:, 0], points[:, 1])
        return ~inside

    def clearance(self, points: FloatArray) -> float:
        """The largest distance (mm) from any of ``points`` ((n, 2) mm, n > 0) to what is under the layer."""
        return float(shapely.distance(self.holder, shapely.points(points)).max())


def layer_hold(
    section: mf.CrossSection,
    below: mf.CrossSection,
    support: Callable[[], mf.CrossSection | None],
    width_mm: float,
) -> Hold | None:
    """What holds up a layer whose region is ``section``: ``below`` (the layer under it) and the
    ``support()`` under it, asked for only when the layer reaches past ``below``; None when nothing
    of the layer is over air."""
    least = width_mm * width_mm
    # slivers thinner than two widths along the edge are a scan's ripples or a gentle slope, not air
    over = section - below
    if over.area() < least or (over := opening(over, width_mm)).area() < least:
        return None
    held = support()
    if held is not None and (over - held).area() < least:
        return None
    holder = below if held is None else below + held
    firm = inset(holder, -HELD_WIDTHS * width_mm)
    if firm.is_empty():
        return None
    regions = to_shapely(holder), to_shapely(firm)
    for region in regions:
        shapely.prepare(region)
    return Hold(*regions)
