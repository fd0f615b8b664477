"""Klipper: Marlin words plus print-statistics lines so the web front-ends show the layer."""

from __future__ import annotations

from pentaslice.dialects.base import Dialect


class Klipper(Dialect):
    name = "klipper"
    firmware = "Klipper"

    def preamble(self, relative_e: bool, layer_count: int) -> list[str]:
        return [*super().preamble(relative_e, layer_count), f"SET_PRINT_STATS_INFO TOTAL_LAYER={layer_count}"]

    def layer_change(self, index: int, z_mm: float) -> list[str]:
        # Klipper counts layers from 1, as Mainsail and Fluidd display them.
        return [f"SET_PRINT_STATS_INFO CURRENT_LAYER={index + 1}"]

    def arc_note(self) -> list[str]:
        return ["; arcs: G2/G3 need [gcode_arcs] in printer.cfg"]
