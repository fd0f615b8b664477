"""The firmware's answers, table-tested without a pty: formats, modes, resends, unknown commands, e-stop."""

from __future__ import annotations

import pytest

from pentaslice_sim import Firmware, FirmwareConfig, with_checksum
from pentaslice_sim.firmware import Output

UUID = "0d1b2c3a-4e5f-4a6b-8c7d-9e0f1a2b3c4d"


def make(**config: object) -> Firmware:
    return Firmware(FirmwareConfig(uuid=UUID, **config))  # type: ignore[arg-type]


def say(firmware: Firmware, line: str, now: float = 0.0) -> list[Output]:
    firmware.receive(line.encode() + b"\n", now)
    firmware.run(now)
    return firmware.take_output()


def test_m105_answers_temperatures_in_its_ok() -> None:
    fw = make(instant=True)
    assert say(fw, "M105") == ["ok T:25.0 /0.0 B:25.0 /0.0 @:0 B@:0"]
    say(fw, "M104 S210")
    say(fw, "M140 S60")
    assert say(fw, "M105") == ["ok T:210.0 /210.0 B:60.0 /60.0 @:0 B@:0"]


def test_m114_reports_five_axes_and_step_counts() -> None:
    fw = make(instant=True)
    say(fw, "M104 S210")
    assert say(fw, "G1 X10 Y20.5 Z0.3 A15 C-90 E2 F3000") == ["ok"]
    assert say(fw, "M114") == [
        "X:10.00 Y:20.50 Z:0.30 A:15.00 C:-90.00 E:2.00 Count X:800 Y:1640 Z:120 A:150 C:-900",
        "ok",
    ]


def test_m114_with_three_axes_ignores_a_and_c() -> None:
    fw = make(instant=True, axes=3)
    say(fw, "G1 X1 A15 C30")
    assert say(fw, "M114") == ["X:1.00 Y:0.00 Z:0.00 E:0.00 Count X:80 Y:0 Z:0", "ok"]


def test_m115_names_the_firmware_axes_and_capabilities() -> None:
    lines = say(make(), "M115")
    assert lines[0] == (
        "FIRMWARE_NAME:Marlin 2.1.2.1 (Pentaslice virtual printer) SOURCE_CODE_URL:github.com/MarlinFirmware/Marlin "
        f"PROTOCOL_VERSION:1.0 MACHINE_TYPE:Pentaslice sim EXTRUDER_COUNT:1 AXIS_COUNT:5 UUID:{UUID}"
    )
    caps = dict(str(line).removeprefix("Cap:").rsplit(":", 1) for line in lines[1:-1])
    assert all(str(line).startswith("Cap:") for line in lines[1:-1])
    assert caps["AUTOREPORT_TEMP"] == "1"
    assert caps["ADVANCED_OK"] == "0"
    assert caps["EMERGENCY_PARSER"] == "1"
    assert caps["ARCS"] == "1"
    assert lines[-1] == "ok"


def test_m115_follows_the_configuration() -> None:
    lines = say(make(axes=3, advanced_ok=True, autoreport=False), "M115")
    assert "AXIS_COUNT:3" in str(lines[0])
    assert "Cap:AUTOREPORT_TEMP:0" in lines
    assert "Cap:ADVANCED_OK:1" in lines


def test_without_autoreport_m155_is_unknown() -> None:
    assert say(make(autoreport=False), "M155 S2") == ['echo:Unknown command: "M155 S2"', "ok"]
    fw = make()
    assert say(fw, "M155 S2") == ["ok"]
    assert fw.autoreport_interval_s == 2.0


@pytest.mark.parametrize(
    ("line", "answers"),
    [
        ("M9999", ['echo:Unknown command: "M9999"', "ok"]),
        ("G12345 X1", ['echo:Unknown command: "G12345 X1"', "ok"]),
        ("HELLO", ['echo:Unknown command: "HELLO"', "ok"]),
        (with_checksum(1, "M73 P50"), ['echo:Unknown command: "M73 P50"', "ok"]),
        ("T1", ["echo:T1 Invalid extruder", "ok"]),
        ("M118 printing now", ["printing now", "ok"]),
        ("G21", ["ok"]),
        ("M84", ["ok"]),
        ("G2 X10 Y0", ["Error:G2/G3 bad parameters", "ok"]),
    ],
)
def test_answers(line: str, answers: list[str]) -> None:
    assert say(make(instant=True), line) == answers


def test_resend_answers_are_marlins() -> None:
    fw = make(instant=True)
    assert say(fw, with_checksum(0, "M110 N0")) == ["ok"]
    assert say(fw, with_checksum(1, "G28")) == ["ok"]
    assert say(fw, with_checksum(3, "G1 X1")) == [
        "Error:Line Number is not Last Line Number+1, Last Line: 1", "Resend: 2", "ok"]
    assert say(fw, "N2 G1 X1*7") == ["Error:checksum mismatch, Last Line: 1", "Resend: 2", "ok"]
    assert say(fw, "N2 G1 X1") == ["Error:No Checksum with line number, Last Line: 1", "Resend: 2", "ok"]
    assert say(fw, with_checksum(2, "G1 X1")) == ["ok"]
    assert [number for number, _ in fw.take_trace()] == [0, 1, 2]


def test_m110_without_a_line_number_sets_the_next_one() -> None:
    fw = make(instant=True)
    assert say(fw, "M110 N50") == ["ok"]
    assert say(fw, with_checksum(51, "G1 X1")) == ["ok"]


def test_lines_in_the_receive_buffer_are_dropped_after_an_error() -> None:
    fw = make(instant=True)
    burst = "\n".join(["N1 G1 X1*0", with_checksum(2, "G1 X2"), with_checksum(3, "G1 X3")]) + "\n"
    fw.receive(burst.encode(), 0.0)
    fw.run(0.0)
    assert fw.take_output() == ["Error:checksum mismatch, Last Line: 0", "Resend: 1", "ok"]
    assert fw.take_trace() == []


def test_advanced_ok_reports_line_planner_and_queue_room() -> None:
    fw = make(advanced_ok=True, buffer_blocks=16)
    assert say(fw, with_checksum(1, "G1 X10 F600")) == ["ok N1 P15 B3"]
    assert say(fw, with_checksum(2, "G1 X20")) == ["ok N2 P14 B3"]
    assert say(fw, "M105") == ["ok T:25.0 /0.0 B:25.0 /0.0 @:0 B@:0"]
    assert say(fw, "G90") == ["ok P14 B3"]
    assert say(fw, "G90", now=1.0) == ["ok P15 B3"]  # the first move (1 s) has ended


def test_positioning_modes_follow_marlin() -> None:
    fw = make(instant=True)
    say(fw, "M104 S210")
    for line in ("G91", "G1 X1 E1", "G1 X1 E1", "G90", "G1 Y5", "M83", "G1 E2", "G1 E2", "G92 E0 X100"):
        assert say(fw, line) == ["ok"]
    assert fw.motion.position == {"X": 100.0, "Y": 5.0, "Z": 0.0, "A": 0.0, "C": 0.0, "E": 0.0}
    say(fw, "G1 E3")  # M83 still holds
    say(fw, "G90")  # G90 sets E absolute again, forgetting M83, as Marlin 2.1 does
    say(fw, "G1 E1")
    assert fw.motion.position["E"] == 1.0


def test_cold_extrusion_is_refused_like_marlin() -> None:
    fw = make(instant=True)
    assert say(fw, "G1 X5 E1") == ["echo: cold extrusion prevented", "ok"]
    assert fw.motion.position["X"] == 5.0
    say(fw, "M109 S200")
    assert say(fw, "G1 X6 E2") == ["ok"]


def test_g28_homes_the_named_axes_or_all() -> None:
    fw = make(instant=True)
    say(fw, "G1 X10 Y10 Z10 A10 C10")
    say(fw, "G28 Z")
    assert fw.motion.position["Z"] == 0.0
    assert fw.motion.position["X"] == 10.0
    say(fw, "G28")
    assert all(fw.motion.position[axis] == 0.0 for axis in "XYZAC")


def test_g2_arc_ends_where_it_was_told() -> None:
    fw = make(instant=True)
    say(fw, "G1 X10 Y0")
    assert say(fw, "G3 X0 Y10 I-10 J0") == ["ok"]
    assert (fw.motion.position["X"], fw.motion.position["Y"]) == (0.0, 10.0)
    assert say(fw, "G2 X10 Y0 R10") == ["ok"]
    assert (fw.motion.position["X"], fw.motion.position["Y"]) == (10.0, 0.0)


def test_fan_and_message() -> None:
    fw = make(instant=True)
    say(fw, "M106 S128")
    assert fw.fan_speed == 128
    say(fw, "M106")
    assert fw.fan_speed == 255
    say(fw, "M107")
    assert fw.fan_speed == 0
    say(fw, "M117 Layer 3 of 40")
    assert fw.message == "Layer 3 of 40"


def test_m112_halts_and_nothing_answers_afterwards() -> None:
    fw = make(instant=True)
    say(fw, "M104 S200")
    fw.take_trace()
    assert say(fw, with_checksum(1, "M112")) == ["echo:M112 Shutdown", "Error:Printer halted. kill() called!"]
    assert fw.halted
    assert fw.hotend.target_c == 0.0
    assert say(fw, "M105") == []
    assert say(fw, with_checksum(2, "G28")) == []
    assert fw.take_trace() == []


def test_m112_through_the_queue_also_halts() -> None:
    # lower case slips past the emergency parser (it is case-sensitive) but not past the queue
    fw = make(instant=True)
    assert say(fw, "m112") == ["echo:M112 Shutdown", "Error:Printer halted. kill() called!"]
    assert fw.halted


def test_trace_holds_commands_without_numbers_and_comments() -> None:
    fw = make(instant=True)
    say(fw, with_checksum(0, "M110 N0"))
    say(fw, "G28 ; home")
    say(fw, with_checksum(1, "G1 X1 Y2"))
    assert fw.take_trace() == [(0, "M110 N0"), (None, "G28"), (1, "G1 X1 Y2")]
