"""What goes to the printer next during a print: a pure state machine, the clock passed in.

The file's lines in order, ``M105`` polls slipped in between when the firmware does not auto-report,
and short scripts of our own:

- pause: stop feeding and let the lines on the wire be acknowledged (the moves already in the
  firmware's planner finish on their own, before anything queued after them: no M400 needed), then
  ``M114`` for where the head is, then park: retract, lift Z, move to the park XY. Temperatures stay.
- resume: back over the part, down, unretract, then the file's modes as they were (G90/G91 and
  M82/M83 in the file's order, since Marlin's G90/G91 also set E's mode, and the feedrate).
- cancel: stop feeding, let the wire drain, heaters off, fan off, lift.
- the end of the file: ``M400``, whose ok means the last move is done.

Commands change the wanted state; the phases move toward it at safe points (a pause that comes
while resuming takes effect once the resume is done; a resume while the head is still parking, once
it is parked). Tags tell lines apart: a file line's tag is its index, ours are negative.
"""

from __future__ import annotations

import re
from collections import deque
from dataclasses import dataclass
from enum import StrEnum

from pentaslice_agent.gcode import GcodeProgram, ModalState
from pentaslice_contracts.farm import AgentCommand

TAG_POLL = -2
TAG_POSITION = -3
TAG_SCRIPT = -4

_POSITION = re.compile(r"\b([XYZ]):\s*(-?\d+(?:\.\d+)?)")


@dataclass(frozen=True)
class JobConfig:
    poll_interval_s: float = 2.0
    """M105 every this often when the firmware does not auto-report temperatures."""
    park_lift_mm: float = 5.0
    park_xy_mm: tuple[float, float] | None = (0.0, 0.0)
    """Where the head waits while paused; None: lift only."""
    max_z_mm: float | None = None
    """The lift stops here (the build volume's height)."""
    retract_mm: float = 1.0
    xy_feedrate_mm_min: float = 6000.0
    z_feedrate_mm_min: float = 600.0
    e_feedrate_mm_min: float = 1800.0


class Phase(StrEnum):
    PRINTING = "printing"
    PAUSING = "pausing"  # no new lines; waiting for the wire to drain
    LOCATING = "locating"  # M114 on the wire
    PARKING = "parking"
    PAUSED = "paused"
    RESUMING = "resuming"
    CANCELING = "canceling"  # waiting for the wire to drain
    SHUTTING_DOWN = "shutting_down"  # heaters off, lift
    FINISHING = "finishing"  # M400 after the last line
    DONE = "done"
    CANCELED = "canceled"


_PAUSED_PHASES = frozenset({Phase.PAUSING, Phase.LOCATING, Phase.PARKING, Phase.PAUSED})
_CANCEL_PROOF = frozenset({Phase.CANCELING, Phase.SHUTTING_DOWN, Phase.CANCELED, Phase.DONE})


@dataclass(frozen=True)
class Position:
    x: float
    y: float
    z: float


def parse_position(line: str) -> Position | None:
    """``X:10.00 Y:20.00 Z:0.30 A:0.00 C:0.00 E:5.00 Count X:800 ...`` -> (10, 20, 0.3)."""
    axes = dict(_POSITION.findall(line.split("Count", 1)[0]))
    if not {"X", "Y", "Z"} <= axes.keys():
        return None
    return Position(float(axes["X"]), float(axes["Y"]), float(axes["Z"]))


def _mm(value: float) -> str:
    return f"{value:.3f}".rstrip("0").rstrip(".")


class PrintJob:
    def __init__(self, program: GcodeProgram, config: JobConfig, polling: bool, now: float) -> None:
        self.program = program
        self.config = config
        self.polling = polling
        """Slip M105 in between lines (set when the firmware does not auto-report, or stopped)."""
        self.phase = Phase.PRINTING
        self.acked = 0
        """File lines the firmware has acknowledged (they are its first ``acked`` lines)."""
        self.heaters: set[str] = set()
        """Heater names seen in reports (T0, T1, B, C): the cancel script turns each off."""
        self._lines = program.lines
        self._next = 0
        self._wanted = Phase.PRINTING
        self._script: deque[tuple[bytes, int]] = deque()
        self._next_poll = now + config.poll_interval_s
        self._position: Position | None = None
        self._parked_at: Position | None = None
        self._modes: ModalState | None = None
        self._lifted = False

    # --- outside -----------------------------------------------------------------------------------

    @property
    def finished(self) -> bool:
        return self.phase in (Phase.DONE, Phase.CANCELED)

    @property
    def reported_state(self) -> str:
        """``printing`` or ``paused``, the word a progress report carries (paused from the request on)."""
        if self.phase in _PAUSED_PHASES or (self.phase is Phase.PRINTING and self._wanted is Phase.PAUSED):
            return "paused"
        return "printing"

    def request(self, command: AgentCommand) -> None:
        """Pause, resume or cancel (an emergency stop never reaches the job: it bypasses the queue)."""
        if command is AgentCommand.PAUSE:
            if self._wanted is Phase.PRINTING:
                self._wanted = Phase.PAUSED
        elif command is AgentCommand.RESUME:
            if self._wanted is Phase.PAUSED:
                self._wanted = Phase.PRINTING
        elif command is AgentCommand.CANCEL:
            self._wanted = Phase.CANCELED
        else:
            raise ValueError(f"the job does not take {command.value!r}")

    def on_acked(self, tag: int) -> None:
        if tag >= 0:
            self.acked = tag + 1
        elif tag == TAG_POSITION and self.phase is Phase.LOCATING:
            self._park()

    def on_output(self, text: str) -> None:
        """A line of command output (not ok/echo/temperatures): M114's answer while locating."""
        if self.phase is Phase.LOCATING:
            self._position = parse_position(text) or self._position

    # --- what to send ------------------------------------------------------------------------------

    def next_line(self, now: float, wire_idle: bool) -> tuple[bytes, int] | None:
        """The next line and its tag, or None for now; ``wire_idle``: nothing unacknowledged."""
        self._advance(wire_idle)
        if self._script:
            return self._script.popleft()
        phase = self.phase
        if phase is Phase.PRINTING:
            if self.polling and now >= self._next_poll:
                self._next_poll = now + self.config.poll_interval_s
                return b"M105", TAG_POLL
            i = self._next
            if i < len(self._lines):
                self._next = i + 1
                return self._lines[i], i
            self.phase = Phase.FINISHING
            return b"M400", TAG_SCRIPT
        if phase is Phase.PAUSED and self.polling and now >= self._next_poll:
            self._next_poll = now + self.config.poll_interval_s
            return b"M105", TAG_POLL
        return None

    def _advance(self, wire_idle: bool) -> None:
        """Move the phase toward the wanted state where it is safe to, as far as it goes now."""
        while self._step(wire_idle):
            pass

    def _step(self, wire_idle: bool) -> bool:
        """One transition; False when none is due."""
        phase, wanted = self.phase, self._wanted
        drained = wire_idle and not self._script
        if wanted is Phase.CANCELED and phase not in _CANCEL_PROOF:
            self._script.clear()  # what is not on the wire yet never goes
            self.phase = Phase.CANCELING
        elif phase is Phase.PRINTING and wanted is Phase.PAUSED:
            self.phase = Phase.PAUSING
        elif phase is Phase.PAUSING and wanted is Phase.PRINTING:
            self.phase = Phase.PRINTING
        elif phase is Phase.PAUSING and drained:
            self._position = None
            self._script.append((b"M114", TAG_POSITION))
            self.phase = Phase.LOCATING
        elif phase is Phase.PARKING and drained:
            self.phase = Phase.PAUSED
        elif phase is Phase.PAUSED and wanted is Phase.PRINTING:
            self._script.extend(self._return_script())
            self.phase = Phase.RESUMING
        elif phase is Phase.RESUMING and drained:
            self.phase = Phase.PRINTING
        elif phase is Phase.CANCELING and drained:
            self._script.extend(self._cancel_script())
            self.phase = Phase.SHUTTING_DOWN
        elif phase is Phase.SHUTTING_DOWN and drained:
            self.phase = Phase.CANCELED
        elif phase is Phase.FINISHING and drained:
            self.phase = Phase.DONE
        else:
            return False
        return True

    # --- scripts -----------------------------------------------------------------------------------

    def _park(self) -> None:
        """M114 answered: retract, lift and park from where the head is (stay put when it did not say)."""
        self.phase = Phase.PARKING
        self._modes = self.program.modal_state_before(self._next)
        here = self._position
        self._parked_at = here
        if here is None:
            return
        c = self.config
        lift_to = here.z + c.park_lift_mm
        if c.max_z_mm is not None:
            lift_to = max(here.z, min(lift_to, c.max_z_mm))
        lines = ["G90", "M83"]  # G90 first: in Marlin it also makes E absolute
        if c.retract_mm > 0:
            lines.append(f"G1 E-{_mm(c.retract_mm)} F{_mm(c.e_feedrate_mm_min)}")
        lines.append(f"G1 Z{_mm(lift_to)} F{_mm(c.z_feedrate_mm_min)}")
        if c.park_xy_mm is not None:
            x, y = c.park_xy_mm
            lines.append(f"G1 X{_mm(x)} Y{_mm(y)} F{_mm(c.xy_feedrate_mm_min)}")
        self._script.extend((line.encode(), TAG_SCRIPT) for line in lines)
        self._lifted = True

    def _return_script(self) -> list[tuple[bytes, int]]:
        here, modes, c = self._parked_at, self._modes, self.config
        if here is None or modes is None:
            return []
        self._lifted = False
        lines = [
            "G90",
            "M83",
            f"G1 X{_mm(here.x)} Y{_mm(here.y)} F{_mm(c.xy_feedrate_mm_min)}",
            f"G1 Z{_mm(here.z)} F{_mm(c.z_feedrate_mm_min)}",
        ]
        if c.retract_mm > 0:
            lines.append(f"G1 E{_mm(c.retract_mm)} F{_mm(c.e_feedrate_mm_min)}")
        positioning = "G91" if modes.relative_xyz else "G90"
        extrusion = None if modes.relative_e is None else ("M83" if modes.relative_e else "M82")
        if extrusion is None:
            lines.append(positioning)  # the file leaves E's mode to G90/G91
        elif modes.extrusion_after_positioning:
            lines += [positioning, extrusion]
        else:
            lines += [extrusion, positioning]
        if modes.feedrate_mm_min is not None:
            lines.append(f"G1 F{_mm(modes.feedrate_mm_min)}")
        return [(line.encode(), TAG_SCRIPT) for line in lines]

    def _cancel_script(self) -> list[tuple[bytes, int]]:
        c = self.config
        hotends = sorted(h for h in self.heaters if h.startswith("T")) or ["T0"]
        lines = [f"M104 T{h[1:] or 0} S0" for h in hotends] + ["M140 S0"]
        if "C" in self.heaters:
            lines.append("M141 S0")
        lines.append("M107")
        if not self._lifted:
            lines += ["G91", f"G1 Z{_mm(c.park_lift_mm)} F{_mm(c.z_feedrate_mm_min)}", "G90"]
        return [(line.encode(), TAG_SCRIPT) for line in lines]
