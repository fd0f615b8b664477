"""M115's answer into FirmwareInfo."""

from pentaslice_agent.firmware import parse_m115

MARLIN = [
    "FIRMWARE_NAME:Marlin 2.1.2.1 (Jul 12 2023 10:00:00) SOURCE_CODE_URL:https://github.com/MarlinFirmware/Marlin"
    " PROTOCOL_VERSION:1.0 MACHINE_TYPE:3D Printer KINEMATICS:Cartesian EXTRUDER_COUNT:1 AXIS_COUNT:5"
    " UUID:cede2a2f-41a2-4748-9b12-c55c62f367ff",
    "Cap:SERIAL_XON_XOFF:0",
    "Cap:AUTOREPORT_TEMP:1",
    "Cap:EMERGENCY_PARSER:1",
    " T:20.00 /0.00 B:20.00 /0.00 @:0 B@:0",
]


def test_fields_keep_their_spaces_and_colons() -> None:
    info = parse_m115(MARLIN)
    assert info.name == "Marlin 2.1.2.1 (Jul 12 2023 10:00:00)"
    assert info.fields["SOURCE_CODE_URL"] == "https://github.com/MarlinFirmware/Marlin"
    assert info.fields["MACHINE_TYPE"] == "3D Printer"
    assert info.fields["UUID"] == "cede2a2f-41a2-4748-9b12-c55c62f367ff"
    assert info.axis_count == 5


def test_capability_lines() -> None:
    assert parse_m115(MARLIN).capabilities == {
        "SERIAL_XON_XOFF": False, "AUTOREPORT_TEMP": True, "EMERGENCY_PARSER": True,
    }  # fmt: skip


def test_an_old_firmware_without_axis_count_or_capabilities() -> None:
    info = parse_m115(["echo:FIRMWARE_NAME:Marlin 1.1.9 SOURCE_CODE_URL:github.com PROTOCOL_VERSION:1.0"])
    assert (info.name, info.axis_count, info.capabilities) == ("Marlin 1.1.9", None, {})


def test_an_axis_count_out_of_range_is_unknown() -> None:
    assert parse_m115(["FIRMWARE_NAME:X AXIS_COUNT:12"]).axis_count is None
    assert parse_m115(["FIRMWARE_NAME:X AXIS_COUNT:three"]).axis_count is None


def test_no_answer_at_all() -> None:
    info = parse_m115([])
    assert (info.name, info.fields) == ("", {})
