"""What one line from a Marlin-like firmware means: pure parsing, no state.

Marlin answers every line it reads with exactly one ``ok`` (possibly carrying ``N<n> P<p> B<b>``
with ADVANCED_OK, or temperatures after ``M105``); a line it rejects gets ``Error:<why>, Last Line:
<n>``, ``Resend: <n+1>`` and then a plain ``ok``. Between those it talks freely: ``echo:`` messages,
``echo:busy: processing`` every couple of seconds while a command blocks, temperature reports
(``M155`` auto-report, and once a second while ``M109``/``M190`` wait), ``start`` after a reset,
``//action:`` host actions, and the output of commands like ``M114``/``M115``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from enum import Enum

from pentaslice_contracts.farm import Temperature


class Kind(Enum):
    OK = "ok"
    RESEND = "resend"
    ERROR = "error"  # an Error: that ends the print (the firmware halted or refuses)
    LINE_ERROR = "line_error"  # an Error: about a garbled line; its Resend follows
    BUSY = "busy"
    TEMPERATURE = "temperature"
    ECHO = "echo"
    START = "start"
    ACTION = "action"
    OTHER = "other"  # command output (M114, M115, ...) and anything unknown


@dataclass(frozen=True, slots=True)
class Response:
    kind: Kind
    text: str
    number: int | None = None
    """OK: the N of an ADVANCED_OK ``ok N..``; RESEND: the line asked for; LINE_ERROR: its Last Line."""
    buffer_free: int | None = None
    """OK with ADVANCED_OK: ``B``, the free slots of the firmware's command queue."""


PLAIN_OK = Response(Kind.OK, "ok")

# Error texts that are about one garbled line (Marlin, Prusa, RepRapFirmware and Teacup words):
# the firmware goes on and asks for the line again.
_LINE_ERROR_WORDS = (
    "checksum mismatch",
    "wrong checksum",
    "line number is not last line number",
    "no checksum with line number",
    "no line number with checksum",
    "missing checksum",
    "expected line",
    "format error",
)
# Error texts that are warnings, not a stop.
_HARMLESS_ERROR_WORDS = ("cold extrusion prevented",)

_ADVANCED_OK = re.compile(r"\bN(\d+)(?:\s+P(\d+))?(?:\s+B(\d+))?")
_FIRST_INT = re.compile(r"(-?\d+)")
_LAST_LINE = re.compile(r"last line:?\s*(-?\d+)", re.IGNORECASE)
_TEMPERATURE_LINE = re.compile(r"^(?:ok\s+)?\s*(?:T\d*|B|C):\s*-?\d")
# KEY:actual [/target]; the negative lookbehind keeps heater powers (@:, B@:) and W: out.
_READING = re.compile(r"(?<![\w@])(T\d*|B|C|P|A|R):\s*(-?\d+(?:\.\d+)?)(?:\s*/\s*(-?\d+(?:\.\d+)?))?")


def parse(line: str) -> Response:
    """Classify one line (without its line end). ``ok`` is checked first: it is nearly every line."""
    if line.startswith("ok"):
        return _parse_ok(line)
    lowered = line.lower()
    if lowered.startswith(("resend", "rs ", "rs:")):
        return _parse_resend(line)
    if lowered.startswith(("error:", "!!")):
        return _parse_error(line)
    if lowered.startswith(("echo:busy", "busy:")):
        return Response(Kind.BUSY, line)
    if _TEMPERATURE_LINE.match(line):
        return Response(Kind.TEMPERATURE, line)
    if lowered.startswith("echo:"):
        return Response(Kind.ECHO, line)
    if lowered == "start":
        return Response(Kind.START, line)
    if line.startswith("//action:"):
        return Response(Kind.ACTION, line[len("//action:") :].strip())
    return Response(Kind.OTHER, line)


def _parse_ok(line: str) -> Response:
    if len(line) == 2:
        return PLAIN_OK
    if len(line) > 2 and not line[2].isspace():
        return Response(Kind.OTHER, line)  # "okay ..." is not an ok
    match = _ADVANCED_OK.search(line)
    if match is None:
        return Response(Kind.OK, line)
    free = match.group(3)
    return Response(Kind.OK, line, int(match.group(1)), int(free) if free is not None else None)


def _parse_resend(line: str) -> Response:
    # "Resend: 42", "Resend:42", "rs 42", "rs N42" (Teacup), "Resend: N:42"
    match = _FIRST_INT.search(line.replace("N:", " ").replace("N", " "))
    if match is None:
        return Response(Kind.OTHER, line)
    return Response(Kind.RESEND, line, int(match.group(1)))


def _parse_error(line: str) -> Response:
    lowered = line.lower()
    if any(word in lowered for word in _LINE_ERROR_WORDS):
        match = _LAST_LINE.search(line)
        return Response(Kind.LINE_ERROR, line, int(match.group(1)) if match else None)
    if any(word in lowered for word in _HARMLESS_ERROR_WORDS):
        return Response(Kind.ECHO, line)
    return Response(Kind.ERROR, line)


def has_temperatures(line: str) -> bool:
    """True for a report line or an ``ok T:..`` answer to M105."""
    return _TEMPERATURE_LINE.match(line) is not None


def parse_temperatures(line: str) -> dict[str, Temperature]:
    """Readings of a report line: ``T:21.3 /210.0 B:20.1 /60.0 @:0 B@:0`` -> {T0, B}.

    A single hotend's ``T`` is named ``T0``; with several hotends Marlin reports ``T`` (the active
    one) and ``T0``, ``T1``..: then ``T`` is a duplicate and dropped. Readings without a target
    (``P:`` probe, ``A:`` ambient) get target 0. Heater powers (``@:``, ``B@:``) are not temperatures.
    """
    readings: dict[str, Temperature] = {}
    for name, actual, target in _READING.findall(line):
        readings[name] = Temperature(actual=float(actual), target=float(target) if target else 0.0)
    if "T" in readings:
        active = readings.pop("T")
        if not any(name.startswith("T") for name in readings):
            readings["T0"] = active
    return readings
