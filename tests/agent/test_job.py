"""The print job state machine, table-tested: what goes out next for each phase and command."""

import pytest

from pentaslice_agent.gcode import parse_gcode
from pentaslice_agent.job import TAG_POLL, TAG_POSITION, TAG_SCRIPT, JobConfig, Phase, PrintJob, parse_position
from pentaslice_contracts.farm import AgentCommand

FILE = b"G28\nG90\nM83\nG1 Z0.3 F720\nG1 X10 Y20 E1 F1500\nG1 X11 Y20 E1\nG1 X12 Y20 E1\nG1 X13 Y20 E1\n"
M114 = "X:11.00 Y:20.00 Z:0.30 A:0.00 C:0.00 E:2.00 Count X:880 Y:1600 Z:120 A:0 C:0"


class Wire:
    """Plays the protocol's part: one line out at a time, acknowledged on demand."""

    def __init__(self, job: PrintJob) -> None:
        self.job = job
        self.now = 0.0
        self.on_wire: tuple[bytes, int] | None = None
        self.sent: list[str] = []

    def send(self) -> str | None:
        assert self.on_wire is None
        item = self.job.next_line(self.now, wire_idle=True)
        if item is not None:
            self.on_wire = item
            self.sent.append(item[0].decode())
        return None if item is None else item[0].decode()

    def ack(self, output: str | None = None) -> None:
        assert self.on_wire is not None
        if output is not None:
            self.job.on_output(output)
        self.job.on_acked(self.on_wire[1])
        self.on_wire = None

    def run(self, count: int, output: str | None = None) -> list[str]:
        """Send and acknowledge up to ``count`` lines; the payloads."""
        lines = []
        for _ in range(count):
            line = self.send()
            if line is None:
                break
            lines.append(line)
            self.ack(output if line == "M114" else None)
        return lines


def new_job(polling: bool = False, **config: object) -> tuple[PrintJob, Wire]:
    job = PrintJob(parse_gcode(FILE), JobConfig(**config), polling=polling, now=0.0)  # type: ignore[arg-type]
    return job, Wire(job)


def test_the_file_goes_in_order_then_m400_then_done() -> None:
    job, wire = new_job()
    assert wire.run(20) == [line.decode() for line in FILE.splitlines()] + ["M400"]
    assert job.phase is Phase.DONE and job.finished and job.acked == 8


def test_nothing_new_goes_while_lines_are_on_the_wire_when_a_phase_must_drain() -> None:
    job, wire = new_job()
    wire.run(5)
    job.request(AgentCommand.PAUSE)
    assert job.next_line(0.0, wire_idle=False) is None
    assert job.phase is Phase.PAUSING


def test_m105_is_slipped_in_when_polling() -> None:
    job, wire = new_job(polling=True, poll_interval_s=2.0)
    assert wire.run(2) == ["G28", "G90"]
    wire.now = 2.5
    assert wire.run(3) == ["M105", "M83", "G1 Z0.3 F720"]
    assert job.acked == 4


def test_no_m105_when_the_firmware_auto_reports() -> None:
    _, wire = new_job(polling=False)
    wire.now = 100.0
    assert "M105" not in wire.run(20)


PARK = ["G90", "M83", "G1 E-1 F1800", "G1 Z5.3 F600", "G1 X0 Y0 F6000"]
RETURN = ["G90", "M83", "G1 X11 Y20 F6000", "G1 Z0.3 F600", "G1 E1 F1800", "G90", "M83", "G1 F1500"]


def test_pause_drains_locates_parks_and_resume_returns_and_restores_modes() -> None:
    job, wire = new_job()
    assert wire.run(6)[-1] == "G1 X11 Y20 E1"
    job.request(AgentCommand.PAUSE)
    assert job.reported_state == "paused"
    assert wire.run(1, M114) == ["M114"]
    assert wire.on_wire is None and job.phase is Phase.PARKING
    assert wire.run(10) == PARK
    assert job.phase is Phase.PAUSED and job.next_line(99.0, True) is None
    job.request(AgentCommand.RESUME)
    assert wire.run(len(RETURN)) == RETURN
    assert wire.run(10) == ["G1 X12 Y20 E1", "G1 X13 Y20 E1", "M400"]
    assert job.phase is Phase.DONE and job.acked == 8


def test_resume_before_the_wire_drained_just_goes_on() -> None:
    job, wire = new_job()
    wire.run(4)
    job.request(AgentCommand.PAUSE)
    job.next_line(0.0, wire_idle=False)
    job.request(AgentCommand.RESUME)
    assert wire.run(1) == ["G1 X10 Y20 E1 F1500"]


def test_resume_while_parking_comes_back_once_parked() -> None:
    job, wire = new_job()
    wire.run(6)
    job.request(AgentCommand.PAUSE)
    wire.run(1, M114)
    wire.run(2)
    job.request(AgentCommand.RESUME)
    assert wire.run(len(PARK) - 2 + len(RETURN)) == PARK[2:] + RETURN


def test_a_pause_while_resuming_waits_for_the_return() -> None:
    job, wire = new_job()
    wire.run(6)
    job.request(AgentCommand.PAUSE)
    wire.run(1 + len(PARK), M114)
    job.request(AgentCommand.RESUME)
    wire.run(3)
    job.request(AgentCommand.PAUSE)
    assert wire.run(len(RETURN) - 3 + 1, M114) == [*RETURN[3:], "M114"]


def test_the_lift_stops_at_the_top_of_the_build_volume() -> None:
    job, wire = new_job(max_z_mm=2.0, park_xy_mm=None, retract_mm=0.0)
    wire.run(6)
    job.request(AgentCommand.PAUSE)
    assert wire.run(10, M114) == ["M114", "G90", "M83", "G1 Z2 F600"]


def test_when_m114_does_not_say_the_head_stays_where_it_is() -> None:
    job, wire = new_job()
    wire.run(6)
    job.request(AgentCommand.PAUSE)
    assert wire.run(10, "echo:something else") == ["M114"]
    assert job.phase is Phase.PAUSED
    job.request(AgentCommand.RESUME)
    assert wire.run(1) == ["G1 X12 Y20 E1"]


CANCEL = ["M104 T0 S0", "M140 S0", "M107", "G91", "G1 Z5 F600", "G90"]


def test_cancel_drains_then_heaters_off_fan_off_lift() -> None:
    job, wire = new_job()
    wire.run(5)
    wire.send()
    job.request(AgentCommand.CANCEL)
    assert job.next_line(0.0, wire_idle=False) is None
    wire.ack()
    assert wire.run(20) == CANCEL
    assert job.phase is Phase.CANCELED and job.finished and job.acked == 6


def test_cancel_while_paused_does_not_lift_again_and_turns_every_heater_off() -> None:
    job, wire = new_job()
    job.heaters.update({"T0", "T1", "B", "C"})
    wire.run(6)
    job.request(AgentCommand.PAUSE)
    wire.run(1 + len(PARK), M114)
    job.request(AgentCommand.CANCEL)
    assert wire.run(20) == ["M104 T0 S0", "M104 T1 S0", "M140 S0", "M141 S0", "M107"]


def test_cancel_drops_the_script_lines_not_sent_yet() -> None:
    job, wire = new_job()
    wire.run(6)
    job.request(AgentCommand.PAUSE)
    wire.run(3, M114)
    job.request(AgentCommand.CANCEL)
    assert wire.run(20) == ["M104 T0 S0", "M140 S0", "M107"]


def test_a_cancel_after_the_end_changes_nothing() -> None:
    job, wire = new_job()
    wire.run(20)
    job.request(AgentCommand.CANCEL)
    assert job.next_line(0.0, True) is None and job.phase is Phase.DONE


def test_the_emergency_stop_is_not_the_jobs_business() -> None:
    job, _ = new_job()
    with pytest.raises(ValueError, match="emergency_stop"):
        job.request(AgentCommand.EMERGENCY_STOP)


def test_tags_tell_lines_apart() -> None:
    job, _ = new_job(polling=True, poll_interval_s=0.0)
    assert job.next_line(1.0, True) == (b"M105", TAG_POLL)
    assert job.next_line(1.0, True) == (b"M105", TAG_POLL)
    job.polling = False
    assert job.next_line(1.0, True) == (b"G28", 0)
    job.request(AgentCommand.PAUSE)
    assert job.next_line(1.0, True) == (b"M114", TAG_POSITION)
    job.on_output(M114)
    job.on_acked(TAG_POSITION)
    assert job.next_line(1.0, True) == (b"G90", TAG_SCRIPT)


@pytest.mark.parametrize(
    ("line", "expected"),
    [
        (M114, (11.0, 20.0, 0.3)),
        ("X:0.00 Y:0.00 Z:0.00 E:0.00 Count X:0 Y:0 Z:0", (0.0, 0.0, 0.0)),
        ("X:-1.5 Y:2 Z:10.25 E:0", (-1.5, 2.0, 10.25)),
        ("Count X:0 Y:0 Z:0", None),
        ("echo:busy: processing", None),
    ],
)
def test_m114_answers(line: str, expected: tuple[float, float, float] | None) -> None:
    position = parse_position(line)
    assert (None if position is None else (position.x, position.y, position.z)) == expected
