"""Warnings gathered over all layers and reported once, not once per layer."""

from __future__ import annotations

LISTED_LAYERS = 5
"""Up to this many layers are named one by one; more are given as a range and a count."""


class ThinTally:
    """Counts regions too thin for a wall, per layer, for one summary warning.

    Local to one ``plan_paths`` call (never shared), so the stage stays pure.
    """

    def __init__(self) -> None:
        self._layers: list[int] = []
        self._count = 0
        self._widths: set[float] = set()

    def add(self, layer_index: int, regions: int, width_mm: float) -> None:
        if regions:
            self._layers.append(layer_index)
            self._count += regions
            self._widths.add(width_mm)

    def warnings(self, gap_fill: bool) -> list[str]:
        if not self._count:
            return []
        width = " / ".join(f"{w:g}" for w in sorted(self._widths))
        what = "region" if self._count == 1 else "regions"
        fate = "printed as gap fill" if gap_fill else "not printed (gap fill is off)"
        thin = f"{self._count} {what} thinner than one line width ({width} mm) {fate}"
        layers = self._layers
        if len(layers) == 1:
            return [f"layer {layers[0]}: {thin}"]
        if len(layers) <= LISTED_LAYERS:
            return [f"layers {', '.join(map(str, layers))}: {thin}"]
        return [f"layers {layers[0]}-{layers[-1]} ({len(layers)} layers): {thin}"]
