"""What a firmware line means: the response parser, table-tested."""

import pytest

from pentaslice_agent.responses import Kind, parse, parse_temperatures

CLASSIFIED = [
    ("ok", Kind.OK, None, None),
    ("ok N42 P15 B3", Kind.OK, 42, 3),
    ("ok N7 P0 B0", Kind.OK, 7, 0),
    ("ok T:20.0 /0.0 B:20.0 /0.0 @:0 B@:0", Kind.OK, None, None),
    ("okay then", Kind.OTHER, None, None),
    ("Resend: 42", Kind.RESEND, 42, None),
    ("Resend:42", Kind.RESEND, 42, None),
    ("rs 42", Kind.RESEND, 42, None),
    ("rs N42 Expected checksum 67", Kind.RESEND, 42, None),
    ("Resend: N:42", Kind.RESEND, 42, None),
    ("Error:checksum mismatch, Last Line: 41", Kind.LINE_ERROR, 41, None),
    ("Error:Line Number is not Last Line Number+1, Last Line: 41", Kind.LINE_ERROR, 41, None),
    ("Error:No Checksum with line number, Last Line: 41", Kind.LINE_ERROR, 41, None),
    ("Error:No Line Number with checksum, Last Line: 41", Kind.LINE_ERROR, 41, None),
    ("Error:Printer halted. kill() called!", Kind.ERROR, None, None),
    ("Error:Thermal Runaway, system stopped! Heater_ID: 0", Kind.ERROR, None, None),
    ("Error:MINTEMP triggered, system stopped! Heater_ID: bed", Kind.ERROR, None, None),
    ("!! Printer stopped", Kind.ERROR, None, None),
    ("Error: cold extrusion prevented", Kind.ECHO, None, None),
    ("echo:busy: processing", Kind.BUSY, None, None),
    ("busy: processing", Kind.BUSY, None, None),
    ("echo:busy: paused for user", Kind.BUSY, None, None),
    (" T:20.00 /0.00 B:20.00 /0.00 @:0 B@:0", Kind.TEMPERATURE, None, None),
    ("T:210.00 /210.00 B:60.00 /60.00 @:64 B@:30", Kind.TEMPERATURE, None, None),
    (" T:25.00 /200.00 B:20.00 /60.00 @:127 B@:0 W:?", Kind.TEMPERATURE, None, None),
    ("B:60.00 /60.00", Kind.TEMPERATURE, None, None),
    ("echo:Unknown command: \"G999\"", Kind.ECHO, None, None),
    ("echo:  M104 S0", Kind.ECHO, None, None),
    ("start", Kind.START, None, None),
    ("//action:pause", Kind.ACTION, None, None),
    ("X:10.00 Y:20.00 Z:0.30 A:0.00 C:90.00 E:5.00 Count X:800 Y:1600 Z:120", Kind.OTHER, None, None),
    ("FIRMWARE_NAME:Marlin 2.1.2.1 (Jul 12 2023 10:00:00) AXIS_COUNT:5", Kind.OTHER, None, None),
    ("Cap:AUTOREPORT_TEMP:1", Kind.OTHER, None, None),
    ("", Kind.OTHER, None, None),
]


@pytest.mark.parametrize(("line", "kind", "number", "free"), CLASSIFIED)
def test_each_line_is_classified(line: str, kind: Kind, number: int | None, free: int | None) -> None:
    response = parse(line)
    assert (response.kind, response.number, response.buffer_free) == (kind, number, free)


def test_a_host_action_carries_its_word() -> None:
    assert parse("//action:cancel").text == "cancel"


TEMPERATURES = [
    (" T:20.00 /0.00 B:21.50 /60.00 @:0 B@:0", {"T0": (20.0, 0.0), "B": (21.5, 60.0)}),
    ("ok T:205.3 /210.0 B:59.8 /60.0 @:64 B@:30", {"T0": (205.3, 210.0), "B": (59.8, 60.0)}),
    (
        "T:200.00 /200.00 B:60.00 /60.00 T0:200.00 /200.00 T1:25.00 /0.00 @:0 B@:0 @0:0 @1:0",
        {"T0": (200.0, 200.0), "T1": (25.0, 0.0), "B": (60.0, 60.0)},
    ),
    (" T:25.00 /200.00 B:20.00 /60.00 @:127 B@:0 W:?", {"T0": (25.0, 200.0), "B": (20.0, 60.0)}),
    ("T:25.0 E:0 W:?", {"T0": (25.0, 0.0)}),
    ("T:210 /210 B:60 /60 C:35.2 /40 P:28.1", {"T0": (210.0, 210.0), "B": (60.0, 60.0), "C": (35.2, 40.0),
                                             "P": (28.1, 0.0)}),
    ("T:-15.00 /0.00", {"T0": (-15.0, 0.0)}),
]


@pytest.mark.parametrize(("line", "expected"), TEMPERATURES)
def test_temperature_reports_are_read(line: str, expected: dict[str, tuple[float, float]]) -> None:
    readings = parse_temperatures(line)
    assert {name: (t.actual, t.target) for name, t in readings.items()} == expected
