"""The rectangle in mm that a raster or vector export covers, shared by the SVG and PNG exports."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pentaslice.layers import LayerStack
from pentaslice_contracts import SettingsError

DEFAULT_MARGIN_MM = 1.0


@dataclass(frozen=True)
class Frame:
    """An axis-aligned rectangle: ``origin_mm`` is its lower-left corner (min x, min y)."""

    origin_mm: tuple[float, float]
    size_mm: tuple[float, float]

    @property
    def top_mm(self) -> float:
        """The largest y, which image and SVG rows count down from (their y axis points down)."""
        return self.origin_mm[1] + self.size_mm[1]


def stack_bounds(stack: LayerStack) -> tuple[float, float, float, float] | None:
    """(min x, min y, max x, max y) mm over every loop of every layer; None when all are empty."""
    lows: list[np.ndarray] = []
    highs: list[np.ndarray] = []
    for layer in stack.layers:
        for island in layer.area.islands:
            lows.append(island.outer.points.min(axis=0))
            highs.append(island.outer.points.max(axis=0))
    if not lows:
        return None
    low = np.min(lows, axis=0)
    high = np.max(highs, axis=0)
    return float(low[0]), float(low[1]), float(high[0]), float(high[1])


def export_frame(stack: LayerStack, bed_mm: tuple[float, float] | None, margin_mm: float = DEFAULT_MARGIN_MM) -> Frame:
    """The bed (origin at 0, 0) when given, else the stack's bounding box grown by ``margin_mm``."""
    if bed_mm is not None:
        width, depth = bed_mm
        if not (width > 0 and depth > 0):
            raise SettingsError(f"bed size must be positive, got {bed_mm}")
        return Frame((0.0, 0.0), (float(width), float(depth)))
    bounds = stack_bounds(stack)
    if bounds is None:
        return Frame((0.0, 0.0), (2 * margin_mm, 2 * margin_mm))
    x0, y0, x1, y1 = bounds
    return Frame((x0 - margin_mm, y0 - margin_mm), (x1 - x0 + 2 * margin_mm, y1 - y0 + 2 * margin_mm))
