"""The G-code commands: one handler each, on the state the :class:`~pentaslice_sim.firmware.Firmware` holds.

A handler gets the parsed command and the simulated time; it returns None when it is done (the
firmware then answers ``ok``) or a :data:`Wait`: a generator that yields the simulated time it
next needs to look again and is sent the time it is resumed at.
"""

from __future__ import annotations

import uuid
from abc import ABC, abstractmethod
from collections.abc import Callable, Generator
from dataclasses import dataclass, field

from pentaslice_sim.faults import Disconnect, Stall
from pentaslice_sim.gcode import Command
from pentaslice_sim.heaters import Heater
from pentaslice_sim.motion import Motion
from pentaslice_sim.planner import Planner
from pentaslice_sim.reports import firmware_report, heater_states, wait_report
from pentaslice_sim.wire import LineNumbers

Wait = Generator[float, float, None]
"""A blocking command: yields the simulated time to be resumed at, is sent the time it is resumed."""
Output = str | Stall | Disconnect
Handler = Callable[[Command, float], Wait | None]

COLD_EXTRUSION_LINE = "echo: cold extrusion prevented"
EXTRUDE_MINTEMP_C = 170.0
AUTOREPORT_MAX_S = 60.0


@dataclass(frozen=True)
class FirmwareConfig:
    axes: int = 5
    advanced_ok: bool = False
    autoreport: bool = True
    """M155 (and Cap:AUTOREPORT_TEMP:1); without it M155 is an unknown command."""
    buffer_blocks: int = 16
    heat_rate_c_s: float = 10.0
    instant: bool = False
    """Moves, homing, dwells and heating take no simulated time (``--time-scale 0``): nothing ever waits."""
    uuid: str = field(default_factory=lambda: str(uuid.uuid4()))


class Commands(ABC):
    """The handlers. The firmware (the subclass) owns this state and the main loop."""

    config: FirmwareConfig
    motion: Motion
    planner: Planner
    hotend: Heater
    bed: Heater
    lines: LineNumbers
    autoreport_interval_s: float
    fan_speed: int
    message: str
    _out: list[Output]
    _ok_text: str | None
    """A handler's own ``ok`` line (M105 puts its report in it)."""
    _break_wait: bool
    _extrude_ok: bool
    _timed: bool

    @abstractmethod
    def _kill(self) -> None:
        """M112: halt everything (the main loop's state is the firmware's)."""

    def _handler_table(self) -> dict[tuple[str, int], Handler]:
        def nothing(command: Command, now: float) -> None:
            return None

        table: dict[tuple[str, int], Handler] = {
            ("G", 0): self._g1, ("G", 1): self._g1, ("G", 2): self._g2, ("G", 3): self._g3,
            ("G", 4): self._g4, ("G", 28): self._g28, ("G", 90): self._g90, ("G", 91): self._g91,
            ("G", 92): self._g92, ("M", 82): self._m82, ("M", 83): self._m83,
            ("M", 104): self._m104, ("M", 105): self._m105, ("M", 106): self._m106, ("M", 107): self._m107,
            ("M", 109): self._m109, ("M", 110): self._m110, ("M", 112): self._m112, ("M", 114): self._m114,
            ("M", 115): self._m115, ("M", 117): self._m117, ("M", 118): self._m118, ("M", 140): self._m140,
            ("M", 190): self._m190, ("M", 220): self._m220, ("M", 400): self._m400, ("T", 0): nothing,
        }
        # accepted and without effect here: units in mm, motors on/off, limits, print timer, and
        # the emergency commands, which the emergency parser has already handled (as in Marlin)
        for code in (17, 18, 84, 75, 76, 77, 108, 201, 203, 204, 205, 221, 410):
            table["M", code] = nothing
        table["G", 21] = nothing
        if self.config.autoreport:
            table["M", 155] = self._m155
        for tool in range(1, 10):
            table["T", tool] = self._invalid_tool
        return table

    def _can_extrude(self, command: Command, now: float) -> bool:
        if self._extrude_ok or "E" not in command.params:
            return True
        hot = self.hotend.temperature(now) >= EXTRUDE_MINTEMP_C
        # heaters approach their target monotonically: hot now with a hot target stays hot
        self._extrude_ok = hot and self.hotend.target_c >= EXTRUDE_MINTEMP_C
        return hot

    def _set_target(self, heater: Heater, target_c: float, now: float) -> None:
        heater.set_target(target_c, now)
        if self.config.instant:
            heater.settle(now)
        if heater is self.hotend:
            self._extrude_ok = False

    def _g1(self, command: Command, now: float) -> Wait | None:
        seconds, cold = self.motion.linear_move(command.params, self._can_extrude(command, now), self._timed)
        if cold:
            self._out.append(COLD_EXTRUSION_LINE)
        return self._plan(seconds, now)

    def _arc(self, command: Command, now: float, clockwise: bool) -> Wait | None:
        planned = self.motion.arc_move(command.params, clockwise, self._can_extrude(command, now), self._timed)
        if planned is None:
            self._out.append("Error:G2/G3 bad parameters")
            return None
        if planned[1]:
            self._out.append(COLD_EXTRUSION_LINE)
        return self._plan(planned[0], now)

    def _g2(self, command: Command, now: float) -> Wait | None:
        return self._arc(command, now, clockwise=True)

    def _g3(self, command: Command, now: float) -> Wait | None:
        return self._arc(command, now, clockwise=False)

    def _plan(self, seconds: float, now: float) -> Wait | None:
        if seconds <= 0.0 or self.config.instant:
            return None
        if self.planner.free(now) > 0:
            self.planner.add(seconds, now)
            return None
        return self._wait_for_room(seconds)

    def _wait_for_room(self, seconds: float) -> Wait:
        while True:
            now = yield self.planner.next_end()
            if self.planner.free(now) > 0:
                self.planner.add(seconds, now)
                return

    def _after_moves(self, now: float, then: Callable[[], float]) -> Wait:
        """Wait until every planned move has ended, then for ``then()`` more seconds."""
        while now < self.planner.idle_at(now):
            now = yield self.planner.idle_at(now)
        seconds = then()
        end = now if self.config.instant else now + seconds
        while now < end:
            now = yield end

    def _g4(self, command: Command, now: float) -> Wait:
        milliseconds = command.params.get("P")
        seconds = milliseconds / 1000.0 if milliseconds is not None else command.value("S", 0.0)
        return self._after_moves(now, lambda: max(0.0, seconds))

    def _g28(self, command: Command, now: float) -> Wait:
        return self._after_moves(now, lambda: self.motion.home(command.params))

    def _m400(self, command: Command, now: float) -> Wait:
        return self._after_moves(now, lambda: 0.0)

    def _g90(self, command: Command, now: float) -> None:
        self.motion.set_relative(False)

    def _g91(self, command: Command, now: float) -> None:
        self.motion.set_relative(True)

    def _g92(self, command: Command, now: float) -> None:
        self.motion.set_position(command.params)

    def _m82(self, command: Command, now: float) -> None:
        self.motion.e_relative = False

    def _m83(self, command: Command, now: float) -> None:
        self.motion.e_relative = True

    def _m220(self, command: Command, now: float) -> None:
        percent = command.params.get("S")
        if percent is not None and percent > 0.0:
            self.motion.feed_ratio = percent / 100.0

    def _m104(self, command: Command, now: float) -> None:
        target = command.params.get("S")
        if target is not None:
            self._set_target(self.hotend, target, now)

    def _m140(self, command: Command, now: float) -> None:
        target = command.params.get("S")
        if target is not None:
            self._set_target(self.bed, target, now)

    def _m109(self, command: Command, now: float) -> Wait | None:
        return self._set_and_wait(self.hotend, command, now)

    def _m190(self, command: Command, now: float) -> Wait | None:
        return self._set_and_wait(self.bed, command, now)

    def _set_and_wait(self, heater: Heater, command: Command, now: float) -> Wait | None:
        """M109/M190: S waits only while heating (Marlin's no_wait_for_cooling), R also while cooling."""
        target = command.params.get("S")
        wait_cooling = target is None
        if target is None:
            target = command.params.get("R")
        if target is None:
            return None
        self._set_target(heater, target, now)
        return self._wait_heater(heater, now, wait_cooling)

    def _wait_heater(self, heater: Heater, now: float, wait_cooling: bool) -> Wait:
        spec = heater.spec
        residency_s = 0.0 if self.config.instant else spec.residency_s
        self._break_wait = False
        next_report = now
        settled_at: float | None = None
        while not self._break_wait:
            temperature, target = heater.temperature(now), heater.target_c
            if now >= next_report:
                left = None if settled_at is None else max(0.0, settled_at + residency_s - now)
                self._out.append(wait_report(self.hotend, self.bed, now, left))
                next_report = now + 1.0
            wants_to_cool = temperature > target
            if wants_to_cool and (not wait_cooling or temperature < spec.cooling_floor_c):
                return
            if settled_at is None and abs(target - temperature) <= spec.window_c + 1e-9:
                settled_at = now
            if settled_at is not None:
                if now >= settled_at + residency_s:
                    return
                wake = min(next_report, settled_at + residency_s)
            else:
                edge = target + spec.window_c if wants_to_cool else target - spec.window_c
                wake = min(next_report, now + heater.time_to_reach(edge, now))
                if wants_to_cool:
                    wake = min(wake, now + heater.time_to_reach(spec.cooling_floor_c - 1e-6, now))
            now = yield wake
        self._break_wait = False

    def _m105(self, command: Command, now: float) -> None:
        self._ok_text = "ok" + heater_states(self.hotend, self.bed, now)

    def _m155(self, command: Command, now: float) -> None:
        seconds = command.params.get("S")
        if seconds is not None:
            self.autoreport_interval_s = min(max(0.0, seconds), AUTOREPORT_MAX_S)

    def _m106(self, command: Command, now: float) -> None:
        self.fan_speed = round(min(255.0, max(0.0, command.value("S", 255.0))))

    def _m107(self, command: Command, now: float) -> None:
        self.fan_speed = 0

    def _m110(self, command: Command, now: float) -> None:
        number = command.params.get("N")
        if number is not None:
            self.lines.last = int(number)

    def _m112(self, command: Command, now: float) -> None:
        self._kill()

    def _m114(self, command: Command, now: float) -> None:
        self._out.append(self.motion.report())

    def _m115(self, command: Command, now: float) -> None:
        config = self.config
        self._out.extend(
            firmware_report(axes=config.axes, uuid=config.uuid, autoreport=config.autoreport,
                            advanced_ok=config.advanced_ok)
        )

    def _m117(self, command: Command, now: float) -> None:
        self.message = command.rest

    def _m118(self, command: Command, now: float) -> None:
        self._out.append(command.rest)

    def _invalid_tool(self, command: Command, now: float) -> None:
        self._out.append(f"echo:T{command.code} Invalid extruder")
