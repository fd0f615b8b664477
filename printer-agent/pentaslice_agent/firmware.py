"""``M115``'s answer, parsed: the firmware line's KEY:value fields and the ``Cap:NAME:0|1`` lines.

Marlin prints one line of fields whose values may hold spaces and colons::

    FIRMWARE_NAME:Marlin 2.1.2.1 (Jul 12 2023 10:00:00) SOURCE_CODE_URL:github.com/MarlinFirmware/Marlin
    PROTOCOL_VERSION:1.0 MACHINE_TYPE:3D Printer KINEMATICS:Cartesian EXTRUDER_COUNT:1 AXIS_COUNT:5 UUID:...

then one ``Cap:`` line per capability (``Cap:AUTOREPORT_TEMP:1``), then ``ok``. A key is an
upper-case word at the start of the line or after a space, followed by a colon; a value runs to the
next key.
"""

from __future__ import annotations

import re
from collections.abc import Iterable

from pentaslice_contracts.farm import FirmwareInfo

_KEY = re.compile(r"(?:^|(?<=\s))([A-Z][A-Z0-9_]*[A-Z0-9]):")
_CAPABILITY = re.compile(r"^Cap:([A-Za-z0-9_]+):\s*([01])\s*$")
_NAME_MAX = 200


def parse_m115(lines: Iterable[str]) -> FirmwareInfo:
    """The lines M115 printed (before its ``ok``; echo and temperature lines may be among them)."""
    fields: dict[str, str] = {}
    capabilities: dict[str, bool] = {}
    for line in lines:
        text = line.strip()
        if text.startswith("echo:"):
            text = text[len("echo:") :].strip()
        capability = _CAPABILITY.match(text)
        if capability:
            capabilities[capability.group(1)] = capability.group(2) == "1"
        elif "FIRMWARE_NAME:" in text:
            fields.update(_fields(text[text.index("FIRMWARE_NAME:") :]))
    return FirmwareInfo(
        name=fields.get("FIRMWARE_NAME", "")[:_NAME_MAX],
        axis_count=_axis_count(fields.get("AXIS_COUNT")),
        fields=fields,
        capabilities=capabilities,
    )


def _fields(line: str) -> dict[str, str]:
    keys = list(_KEY.finditer(line))
    fields: dict[str, str] = {}
    for key, following in zip(keys, [*keys[1:], None], strict=True):
        end = following.start() if following is not None else len(line)
        fields[key.group(1)] = line[key.end() : end].strip()
    return fields


def _axis_count(value: str | None) -> int | None:
    """AXIS_COUNT when it is a number FirmwareInfo accepts (3..9), else unknown."""
    if value is None or not value.isdigit():
        return None
    count = int(value)
    return count if 3 <= count <= 9 else None
