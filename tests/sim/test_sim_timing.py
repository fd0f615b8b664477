"""Simulated time: move durations, the planner's block buffer holding back oks, waits, heating."""

from __future__ import annotations

import math

import pytest

from pentaslice_sim import Firmware, FirmwareConfig
from pentaslice_sim.firmware import Output
from pentaslice_sim.heaters import Heater, hotend_spec
from pentaslice_sim.planner import Planner


def make(**config: object) -> Firmware:
    return Firmware(FirmwareConfig(**config))  # type: ignore[arg-type]


def say(firmware: Firmware, line: str, now: float = 0.0) -> list[Output]:
    firmware.receive(line.encode() + b"\n", now)
    firmware.run(now)
    return firmware.take_output()


def drive(firmware: Firmware, limit_s: float = 1000.0) -> list[tuple[float, Output]]:
    """Run a waiting firmware at each time it asks for, until it stops waiting: (time, line) pairs."""
    timeline: list[tuple[float, Output]] = []
    while firmware.busy:
        now = firmware.wake_time
        assert now is not None and now < limit_s, "the wait never ends"
        firmware.run(now)
        timeline.extend((now, line) for line in firmware.take_output())
    return timeline


@pytest.mark.parametrize(
    ("move", "seconds"),
    [
        ("G1 X100 F6000", 1.0),  # 100 mm at 100 mm/s
        ("G1 X30 Y40 F3000", 1.0),  # 50 mm along the diagonal at 50 mm/s
        ("G1 Z24 F6000", 2.0),  # Z tops out at 12 mm/s
        ("G1 A90 F60000", 1.5),  # rotation alone: A tops out at 60 deg/s
        ("G1 X10 C180 F6000", 1.5),  # the table turn takes longer than the 10 mm
        ("G1 E10 F600", 1.0),  # extrusion alone runs at the feedrate
    ],
)
def test_move_takes_its_distance_over_the_feedrate_within_axis_limits(move: str, seconds: float) -> None:
    fw = make(heat_rate_c_s=1000.0)
    fw.hotend.set_target(210.0, -100.0)  # hot long ago: extrusion allowed
    assert say(fw, move) == ["ok"]
    assert fw.planner.idle_at(0.0) == pytest.approx(seconds)


def test_feedrate_percentage_scales_move_time() -> None:
    fw = make()
    say(fw, "M220 S200")
    say(fw, "G1 X100 F6000")
    assert fw.planner.idle_at(0.0) == pytest.approx(0.5)


def test_arc_takes_its_length() -> None:
    fw = make()
    say(fw, "G1 X10 Y0 F600")
    start = fw.planner.idle_at(0.0)
    say(fw, "G3 X0 Y10 I-10 J0")
    assert fw.planner.idle_at(0.0) - start == pytest.approx(math.pi * 10 / 2 / 10.0)


def test_a_full_buffer_holds_the_ok_until_a_block_ends() -> None:
    fw = make(buffer_blocks=4)
    for x in range(1, 5):
        assert say(fw, f"G1 X{10 * x} F600") == ["ok"]  # 1 s each
    assert say(fw, "G1 X50") == []
    assert fw.busy
    assert fw.wake_time == pytest.approx(1.0)
    assert say(fw, "G1 X60", now=0.5) == []  # read only once the waiting move is in
    fw.run(1.0)
    assert fw.take_output() == ["ok"]
    assert fw.wake_time == pytest.approx(2.0)  # G1 X60 now waits for the second block
    fw.run(2.0)
    assert fw.take_output() == ["ok"]
    assert fw.planner.idle_at(2.0) == pytest.approx(6.0)


@pytest.mark.parametrize(("command", "done_at"), [("M400", 3.0), ("G4 P500", 3.5), ("G4 S2", 5.0)])
def test_waits_start_after_the_planned_moves(command: str, done_at: float) -> None:
    fw = make()
    for x in (10, 20, 30):
        say(fw, f"G1 X{x} F600")
    assert say(fw, command) == []
    ((at, line),) = drive(fw)
    assert line == "ok"
    assert at == pytest.approx(done_at)


def test_g28_waits_for_moves_then_homes() -> None:
    fw = make()
    say(fw, "G1 X100 F6000")  # ends at 1 s
    say(fw, "G1 Y10 F600")  # ends at 2 s
    say(fw, "G28 X Y")
    ((at, line),) = drive(fw)
    assert line == "ok"
    assert at == pytest.approx(2.0 + 100 / 50.0 + 1.0)  # the longer of X and Y at 50 mm/s, plus the bump
    assert fw.motion.position["X"] == 0.0


def test_planner_block_times() -> None:
    planner = Planner(2)
    planner.add(1.0, 0.0)
    planner.add(2.0, 0.5)
    assert planner.free(0.5) == 0
    assert planner.next_end() == 1.0
    assert planner.free(1.0) == 1
    assert planner.idle_at(1.0) == 3.0
    planner.add(1.0, 5.0)  # an idle planner starts a new block at once
    assert planner.idle_at(5.0) == 6.0
    planner.clear(5.5)
    assert planner.queued(5.5) == 0


@pytest.mark.parametrize("value", [30.0, 100.0, 180.0, 195.0, 205.0, 209.0, 209.9])
def test_heater_reaches_what_it_says_it_will(value: float) -> None:
    heater = Heater(hotend_spec(10.0), now=2.0)
    heater.set_target(210.0, 2.0)
    at = 2.0 + heater.time_to_reach(value, 2.0)
    assert heater.temperature(at) == pytest.approx(value, abs=1e-6)


def test_heater_ramps_at_its_rate_then_settles() -> None:
    heater = Heater(hotend_spec(10.0))
    heater.set_target(210.0, 0.0)
    assert heater.temperature(5.0) == pytest.approx(75.0)  # 25 °C + 10 °C/s
    assert heater.temperature(15.5) == pytest.approx(180.0)  # the last rate x time constant degrees...
    assert heater.temperature(15.5 + 3.0) == pytest.approx(210.0 - 30.0 / math.e)  # ...settle exponentially
    assert heater.time_to_reach(211.0, 0.0) == math.inf
    heater.set_target(0.0, 100.0)
    assert heater.temperature(101.0) == pytest.approx(210.0 - 2.5)  # cooling at a quarter of the rate
    assert heater.temperature(10000.0) == pytest.approx(25.0)  # off: back to the room


def test_m109_reports_every_second_then_counts_down_the_residency() -> None:
    fw = make(heat_rate_c_s=10.0)
    assert say(fw, "M109 S210") == [" T:25.0 /210.0 B:25.0 /0.0 @:127 B@:0 W:?"]
    timeline = drive(fw)
    reports = [(at, line) for at, line in timeline if line != "ok"]
    assert [at for at, _ in reports] == pytest.approx([float(second) for second in range(1, len(reports) + 1)])
    in_window = Heater(hotend_spec(10.0))
    in_window.set_target(210.0, 0.0)
    settled_at = in_window.time_to_reach(209.0, 0.0)
    waits = [str(line).rsplit("W:", 1)[1] for _, line in reports]
    first_countdown = math.ceil(settled_at)
    assert set(waits[: first_countdown - 1]) == {"?"}
    assert waits[first_countdown - 1 :] == [str(s) for s in range(9, 9 - len(waits) + first_countdown - 1, -1)]
    assert timeline[-1][1] == "ok"
    assert timeline[-1][0] == pytest.approx(settled_at + 10.0)
    assert "@:127" in str(reports[0][1])


def test_m109_s_does_not_wait_for_cooling_but_r_does() -> None:
    fw = make(heat_rate_c_s=100.0)
    say(fw, "M109 S210")
    drive(fw)
    start = 100.0
    assert say(fw, "M109 S180", now=start) == [" T:210.0 /180.0 B:25.0 /0.0 @:0 B@:0 W:?", "ok"]
    say(fw, "M109 R150", now=start)
    timeline = drive(fw)
    assert timeline[-1][1] == "ok"
    assert fw.hotend.temperature(timeline[-1][0]) == pytest.approx(150.0, abs=1.0)  # in the window...
    assert timeline[-1][0] - start > 10.0  # ...after cooling down to it and staying there


def test_m190_waits_for_the_bed() -> None:
    fw = make(heat_rate_c_s=10.0)  # the bed heats at a fifth
    say(fw, "M190 S60")
    timeline = drive(fw)
    assert timeline[-1][1] == "ok"
    assert fw.bed.temperature(timeline[-1][0]) > 59.0
    assert timeline[-1][0] > 10.0


def test_m108_ends_a_heating_wait_at_once() -> None:
    fw = make(heat_rate_c_s=1.0)
    say(fw, "M109 S210")
    fw.run(3.0)
    fw.take_output()
    fw.receive(b"M108\n", 3.2)
    fw.run(3.2)
    assert fw.take_output() == ["ok", "ok"]  # M109 ends, then M108 itself answers
    assert not fw.busy


def test_m410_drops_the_planned_moves() -> None:
    fw = make(buffer_blocks=2)
    say(fw, "G1 X100 F60")
    say(fw, "G1 X200")
    assert say(fw, "G1 X300") == []
    fw.receive(b"M410\n", 1.0)
    fw.run(1.0)
    assert fw.take_output() == ["ok", "ok"]
    assert fw.planner.idle_at(1.0) == pytest.approx(101.0)  # only the move that was waiting is left


def test_instant_firmware_never_waits() -> None:
    fw = make(instant=True, buffer_blocks=1)
    assert say(fw, "M109 S210") == [" T:210.0 /210.0 B:25.0 /0.0 @:0 B@:0 W:?", "ok"]
    for x in range(50):
        assert say(fw, f"G1 X{x} F60") == ["ok"]
    assert say(fw, "G4 S100") == ["ok"]
    assert not fw.busy
