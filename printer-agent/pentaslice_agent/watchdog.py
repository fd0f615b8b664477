"""Host-side temperature watchdogs, pure: reports in, a Reason out when the print must stop.

The firmware has its own thermal protection; these catch what the host can see from outside:

- temperature reports stopped (``report_silence_s`` without one; in M105-polling mode a ``busy:``
  keep-alive counts too, since no poll can go out while a blocking command holds the line);
- a heater far from its target for too long: more than ``band_c`` away for ``off_target_s`` after it
  had reached the target, or never reaching a target set without waiting (M104/M140) within
  ``reach_s``. While an M109/M190 waits, the firmware watches the heat-up and this one does not.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

from pentaslice_contracts.farm import Reason, Temperature


@dataclass(frozen=True)
class WatchdogConfig:
    report_silence_s: float = 20.0
    band_c: float = 15.0
    off_target_s: float = 90.0
    reach_s: float = 900.0


@dataclass
class _Heater:
    target: float
    since: float
    reached: bool = False
    off_since: float | None = None
    last_actual: float = 0.0


@dataclass
class TemperatureWatchdog:
    config: WatchdogConfig
    last_report: float
    heaters: dict[str, _Heater] = field(default_factory=dict)

    def report(self, readings: Mapping[str, Temperature], now: float, heating_wait: bool) -> None:
        """A temperature report arrived; ``heating_wait`` while an M109/M190/M191 is on the wire."""
        self.last_report = now
        band = self.config.band_c
        for name, reading in readings.items():
            heater = self.heaters.get(name)
            if heater is None or heater.target != reading.target:
                heater = self.heaters[name] = _Heater(reading.target, now)
            heater.last_actual = reading.actual
            if heating_wait:
                heater.since, heater.off_since = now, None  # the firmware is in charge of the heat-up
            if abs(reading.actual - reading.target) <= band:
                heater.reached, heater.off_since = True, None
            elif heater.reached and heater.off_since is None:
                heater.off_since = now

    def alive(self, now: float) -> None:
        """A sign of life that stands in for a report (busy: in polling mode)."""
        self.last_report = now

    def check(self, now: float, heating_wait: bool) -> Reason | None:
        silent = now - self.last_report
        if silent > self.config.report_silence_s:
            return Reason(kind="temperature_reports_stopped", detail=f"no temperature report for {silent:.0f} s")
        if heating_wait:
            return None
        for name, heater in self.heaters.items():
            if heater.target <= 0:
                continue  # off or cooling down
            if heater.reached:
                if heater.off_since is not None and now - heater.off_since > self.config.off_target_s:
                    return Reason(
                        kind="heater_off_target",
                        detail=f"{name} at {heater.last_actual:.1f} °C for {now - heater.off_since:.0f} s,"
                        f" target {heater.target:.1f} °C",
                    )
            elif now - heater.since > self.config.reach_s:
                return Reason(
                    kind="heater_not_reaching_target",
                    detail=f"{name} at {heater.last_actual:.1f} °C, target {heater.target:.1f} °C"
                    f" not reached in {now - heater.since:.0f} s",
                )
        return None
