"""The text of Marlin's reports: temperatures (M105, auto-report, wait lines) and M115."""

from __future__ import annotations

from pentaslice_sim.heaters import Heater

FIRMWARE_NAME = "Marlin 2.1.2.1 (Pentaslice virtual printer)"
SOURCE_CODE_URL = "github.com/MarlinFirmware/Marlin"
MACHINE_TYPE = "Pentaslice sim"


def heater_states(hotend: Heater, bed: Heater, now: float) -> str:
    """`` T:210.0 /210.0 B:60.0 /60.0 @:0 B@:0``: Marlin starts it with a space (M105 puts ``ok`` before)."""
    return (
        f" T:{hotend.temperature(now):.1f} /{hotend.target_c:.1f}"
        f" B:{bed.temperature(now):.1f} /{bed.target_c:.1f}"
        f" @:{hotend.power(now)} B@:{bed.power(now)}"
    )


def wait_report(hotend: Heater, bed: Heater, now: float, residency_left_s: float | None) -> str:
    """The line M109/M190 print every second: heater states, then ``W:`` seconds left in the window or ``?``."""
    left = "?" if residency_left_s is None else str(int(residency_left_s))
    return f"{heater_states(hotend, bed, now)} W:{left}"


def capabilities(*, autoreport: bool, advanced_ok: bool) -> dict[str, bool]:
    """``Cap:`` lines of M115, in Marlin's order (ADVANCED_OK is ours: it says how ``ok`` reads)."""
    return {
        "SERIAL_XON_XOFF": False,
        "BINARY_FILE_TRANSFER": False,
        "EEPROM": False,
        "VOLUMETRIC": False,
        "AUTOREPORT_POS": False,
        "AUTOREPORT_TEMP": autoreport,
        "PROGRESS": False,
        "PRINT_JOB": True,
        "AUTOLEVEL": False,
        "RUNOUT": False,
        "Z_PROBE": False,
        "LEVELING_DATA": False,
        "BUILD_PERCENT": False,
        "SOFTWARE_POWER": False,
        "TOGGLE_LIGHTS": False,
        "CASE_LIGHT_BRIGHTNESS": False,
        "EMERGENCY_PARSER": True,
        "HOST_ACTION_COMMANDS": False,
        "PROMPT_SUPPORT": False,
        "SDCARD": False,
        "REPEAT": False,
        "SD_WRITE": False,
        "AUTOREPORT_SD_STATUS": False,
        "LONG_FILENAME": False,
        "THERMAL_PROTECTION": True,
        "MOTION_MODES": False,
        "ARCS": True,
        "BABYSTEPPING": False,
        "CHAMBER_TEMPERATURE": False,
        "COOLER_TEMPERATURE": False,
        "MEATPACK": False,
        "ADVANCED_OK": advanced_ok,
    }


def firmware_report(*, axes: int, uuid: str, autoreport: bool, advanced_ok: bool) -> list[str]:
    """M115's lines (before its ``ok``)."""
    first = (
        f"FIRMWARE_NAME:{FIRMWARE_NAME} SOURCE_CODE_URL:{SOURCE_CODE_URL} PROTOCOL_VERSION:1.0"
        f" MACHINE_TYPE:{MACHINE_TYPE} EXTRUDER_COUNT:1 AXIS_COUNT:{axes} UUID:{uuid}"
    )
    caps = capabilities(autoreport=autoreport, advanced_ok=advanced_ok)
    return [first, *(f"Cap:{name}:{int(on)}" for name, on in caps.items())]
