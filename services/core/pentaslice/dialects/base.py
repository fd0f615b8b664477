"""What every firmware dialect formats: the words the G-code writer asks for instead of branching on a flavor.

A dialect only formats text; it holds no state. Moves (G0/G1/G2/G3) are the same in every dialect we
support and are formatted by the writer in bulk; a dialect formats the commands around them.
"""

from __future__ import annotations


def plain_number(value: float) -> str:
    """A temperature or ratio without a useless ``.0`` (``210``, ``212.5``)."""
    return f"{value:.1f}".rstrip("0").rstrip(".")


class Dialect:
    """Marlin-compatible wording; subclasses override what their firmware says differently."""

    name = "marlin"
    firmware = "Marlin"
    comment_prefix = ";"
    supports_arcs = True
    nozzle_temperature_words: tuple[str, ...] = ("M104", "M109")
    bed_temperature_words: tuple[str, ...] = ("M140", "M190")

    def comment(self, text: str) -> str:
        return f"{self.comment_prefix}{text}"

    def header(self) -> list[str]:
        """Lines that say which firmware the file is written for."""
        return [f"; firmware: {self.firmware} (dialect '{self.name}')", f"; gcode_flavor = {self.name}"]

    def preamble(self, relative_e: bool, layer_count: int) -> list[str]:
        """Units, positioning and extrusion mode, written after the start template."""
        mode = self.relative_extrusion() if relative_e else self.absolute_extrusion()
        return ["G21 ; millimetres", "G90 ; absolute positioning", mode, self.reset_extruder()]

    def relative_extrusion(self) -> str:
        return "M83 ; relative extrusion"

    def absolute_extrusion(self) -> str:
        return "M82 ; absolute extrusion"

    def reset_extruder(self, e_mm: float = 0.0) -> str:
        return f"G92 E{plain_number(e_mm)}"

    def set_temperature(self, tool: int, celsius: float, wait: bool) -> str:
        """Nozzle temperature of ``tool``; ``wait`` blocks until it is reached."""
        word = "M109" if wait else "M104"
        tool_word = f" T{tool}" if tool else ""
        return f"{word}{tool_word} S{plain_number(celsius)}"

    def set_bed_temperature(self, celsius: float, wait: bool) -> str:
        return f"{'M190' if wait else 'M140'} S{plain_number(celsius)}"

    def fan(self, ratio: float) -> str:
        """Part-cooling fan at ``ratio`` (0..1) of full speed; 0 switches it off."""
        if ratio <= 0.0:
            return "M107"
        return f"M106 S{round(255.0 * min(ratio, 1.0))}"

    def layer_change(self, index: int, z_mm: float) -> list[str]:
        """Firmware-specific lines at the start of layer ``index`` (0-based), after the comments."""
        return []

    def arc_note(self) -> list[str]:
        """Header lines written when the file holds G2/G3 arcs."""
        return ["; arcs: G2/G3 need ARC_SUPPORT (on by default in Marlin 2)"]
