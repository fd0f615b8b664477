"""A G-code file as the lines to send, with where each layer starts.

Comments and blank lines are dropped (the firmware never sees them); the markers our slicer writes
(``;LAYER_COUNT:n``, ``;LAYER:i``, ``;Z:z``; PrusaSlicer's ``;LAYER_CHANGE`` too) and a print time
estimate (``; print_time_s = s``, Cura's ``;TIME:s``) are kept aside. One pass over the bytes, no
per-line objects: a 200,000-line file loads in a fraction of a second.

Everything that could stop a print halfway is checked here, before the first line goes out: text
that is not ASCII, a ``*`` (the checksum's separator), a line longer than Marlin's 96-byte buffer.
"""

from __future__ import annotations

import bisect
import re
from dataclasses import dataclass
from pathlib import Path

MAX_PAYLOAD = 80
"""Bytes of one line without ``N<n> `` and ``*<cs>``: Marlin's MAX_CMD_SIZE is 96 with them."""

_NUMBERED = re.compile(rb"^N\d+\s+(.*?)\s*(?:\*\d*)?$")
_FEEDRATE = re.compile(rb"^G[0-3](?!\d).*?F(\d+\.?\d*)")
_POSITIONING = re.compile(rb"^G9([01])(?!\d)")
_EXTRUSION = re.compile(rb"^M8([23])(?!\d)")
_ESTIMATE = (re.compile(rb"^;\s*print_time_s\s*=\s*(\d+\.?\d*)"), re.compile(rb"^;TIME:(\d+\.?\d*)"))


class GcodeError(ValueError):
    """The file cannot be printed as it is; the message names the line and what to change."""


@dataclass(frozen=True)
class ModalState:
    """The modes in force before a line: what a resume must restore after parking."""

    relative_xyz: bool = False
    """G91 (else G90)."""
    relative_e: bool | None = None
    """M83 True, M82 False, None when the file never says (G90/G91 decide E alone then)."""
    extrusion_after_positioning: bool = True
    """The M82/M83 came after the last G90/G91 (G90/G91 also set E's mode in Marlin, so order matters)."""
    feedrate_mm_min: float | None = None


@dataclass(frozen=True)
class GcodeProgram:
    lines: list[bytes]
    """The sendable lines: ASCII, no comment, no line number, no checksum."""
    layer_starts: list[int]
    """Index of the first sendable line of each layer, in file order."""
    layer_z_mm: list[float | None]
    layers_declared: int | None
    """``;LAYER_COUNT:n`` when the file says."""
    estimated_time_s: float | None

    @property
    def layers_total(self) -> int:
        return self.layers_declared if self.layers_declared is not None else len(self.layer_starts)

    def layer_at(self, done: int) -> int:
        """The layer (1 = the first) the ``done``-th line belongs to; 0 before the first layer."""
        return bisect.bisect_right(self.layer_starts, done - 1) if done > 0 else 0

    def z_at(self, done: int) -> float | None:
        layer = self.layer_at(done)
        return self.layer_z_mm[layer - 1] if layer > 0 else None

    def modal_state_before(self, index: int) -> ModalState:
        """The modes in force when line ``index`` (0-based) is next: scans back from it."""
        feedrate: float | None = None
        positioning: tuple[int, bool] | None = None  # (index, relative)
        extrusion: tuple[int, bool] | None = None
        for i in range(min(index, len(self.lines)) - 1, -1, -1):
            line = self.lines[i]
            if feedrate is None and (found := _FEEDRATE.match(line)):
                feedrate = float(found.group(1))
            elif positioning is None and (found := _POSITIONING.match(line)):
                positioning = (i, found.group(1) == b"1")
            elif extrusion is None and (found := _EXTRUSION.match(line)):
                extrusion = (i, found.group(1) == b"3")
            if feedrate is not None and positioning is not None and extrusion is not None:
                break
        return ModalState(
            relative_xyz=positioning[1] if positioning else False,
            relative_e=extrusion[1] if extrusion else None,
            extrusion_after_positioning=extrusion is None or positioning is None or extrusion[0] > positioning[0],
            feedrate_mm_min=feedrate,
        )


def load_gcode(path: Path) -> GcodeProgram:
    try:
        data = path.read_bytes()
    except OSError as error:
        raise GcodeError(f"cannot read the G-code file {path}: {error.strerror or error}") from error
    return parse_gcode(data, str(path))


def parse_gcode(data: bytes, name: str = "<gcode>") -> GcodeProgram:
    lines: list[bytes] = []
    append = lines.append
    layer_starts: list[int] = []
    layer_z: list[float | None] = []
    declared: int | None = None
    estimate: float | None = None
    ascii_file = data.isascii()
    for number, raw in enumerate(data.splitlines(), start=1):
        if raw.startswith(b";"):
            if raw.startswith((b";LAYER:", b";LAYER_CHANGE")):
                layer_starts.append(len(lines))
                layer_z.append(None)
            elif raw.startswith(b";Z:") and layer_z:
                layer_z[-1] = _number(raw[3:])
            elif raw.startswith(b";LAYER_COUNT:"):
                count = _number(raw[13:])
                declared = int(count) if count is not None and count >= 0 else None
            elif raw.startswith((b"; print_time_s", b";TIME:")):
                estimate = _estimate(raw, estimate)
            continue
        line = raw.split(b";", 1)[0].strip() if b";" in raw else raw.strip()
        if not line:
            continue
        if line[:1] == b"N" and (numbered := _NUMBERED.match(line)):
            line = numbered.group(1)
        if b"*" in line:
            raise GcodeError(f"{name} line {number}: '*' is reserved for the checksum; remove it from {_show(line)}")
        if len(line) > MAX_PAYLOAD:
            raise GcodeError(
                f"{name} line {number} is {len(line)} characters; Marlin reads at most {MAX_PAYLOAD} per line"
                " besides its number and checksum: split it or shorten it"
            )
        if not ascii_file and not line.isascii():
            raise GcodeError(f"{name} line {number}: only ASCII goes to the printer, found {_show(line)}")
        append(line)
    return GcodeProgram(lines, layer_starts, layer_z, declared, estimate)


def _number(text: bytes) -> float | None:
    try:
        return float(text.strip())
    except ValueError:
        return None


def _estimate(raw: bytes, current: float | None) -> float | None:
    for pattern in _ESTIMATE:
        if found := pattern.match(raw):
            return float(found.group(1))
    return current


def _show(line: bytes) -> str:
    return repr(line.decode("ascii", "replace")[:60])
