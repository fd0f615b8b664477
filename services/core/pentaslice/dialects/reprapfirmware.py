"""RepRapFirmware 3: tools are addressed explicitly and the fan takes a fan number and a 0..1 ratio."""

from __future__ import annotations

from pentaslice.dialects.base import Dialect, plain_number


class RepRapFirmware(Dialect):
    name = "reprapfirmware"
    firmware = "RepRapFirmware"

    def preamble(self, relative_e: bool, layer_count: int) -> list[str]:
        # RRF ignores M104/M109 for a tool that is not selected; select tool 0 before anything heats.
        return ["T0 ; select the tool", *super().preamble(relative_e, layer_count)]

    def set_temperature(self, tool: int, celsius: float, wait: bool) -> str:
        return f"{'M109' if wait else 'M104'} T{tool} S{plain_number(celsius)}"

    def fan(self, ratio: float) -> str:
        # RRF reads S <= 1 as a ratio, so S1 would be full speed: always write the ratio with decimals.
        return f"M106 P0 S{max(0.0, min(ratio, 1.0)):.2f}"

    def arc_note(self) -> list[str]:
        return ["; arcs: G2/G3 (native in RepRapFirmware)"]
