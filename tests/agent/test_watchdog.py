"""Host-side temperature watchdogs, table-tested against a timeline of reports."""

import pytest

from pentaslice_agent.watchdog import TemperatureWatchdog, WatchdogConfig
from pentaslice_contracts.farm import Temperature

CONFIG = WatchdogConfig(report_silence_s=10.0, band_c=10.0, off_target_s=30.0, reach_s=120.0)

# (time s, hotend actual, hotend target, M109/M190 waiting) ... the reason kind expected at the last step
TIMELINES: dict[str, tuple[list[tuple[float, float, float, bool]], str | None]] = {
    "steady at target": ([(t, 210.0, 210.0, False) for t in range(0, 300, 5)], None),
    "cold and off": ([(t, 20.0, 0.0, False) for t in range(0, 300, 5)], None),
    "heating up within the time allowed": ([(t, 20.0 + t, 210.0, False) for t in range(0, 115, 5)], None),
    "never reaching a target set without waiting": (
        [(t, 20.0 + t * 0.1, 210.0, False) for t in range(0, 130, 5)], "heater_not_reaching_target"),
    "a slow heat-up inside M109 is the firmware's business": (
        [(t, 20.0 + t * 0.1, 210.0, True) for t in range(0, 300, 5)], None),
    "falling away from the target after reaching it": (
        [(0, 210.0, 210.0, False), *((t, 180.0, 210.0, False) for t in range(5, 45, 5))], "heater_off_target"),
    "a dip shorter than allowed": (
        [(0, 210.0, 210.0, False), *((t, 180.0, 210.0, False) for t in range(5, 30, 5)),
         (30, 209.0, 210.0, False), (60, 209.0, 210.0, False)], None),
    "a new target restarts the clock": (
        [(0, 210.0, 210.0, False), (100, 210.0, 240.0, False), (200, 235.0, 240.0, False)], None),
    "cooling down after a print": ([(0, 210.0, 210.0, False), *((t, 150.0, 0.0, False) for t in range(5, 300, 5))],
                                   None),
}


@pytest.mark.parametrize("name", list(TIMELINES))
def test_timeline(name: str) -> None:
    steps, expected = TIMELINES[name]
    watchdog = TemperatureWatchdog(CONFIG, last_report=0.0)
    reasons = []
    for now, actual, target, waiting in steps:
        watchdog.report({"T0": Temperature(actual=actual, target=target), "B": Temperature(actual=60, target=60)},
                        now, waiting)
        reasons.append(watchdog.check(now, waiting))
    found = next((r.kind for r in reasons if r is not None), None)
    assert found == expected
    if expected is not None:
        assert reasons[-1] is not None and reasons[:-1] == [None] * (len(reasons) - 1), "fires at the last step"
        assert "T0" in reasons[-1].detail


def test_reports_stopping() -> None:
    watchdog = TemperatureWatchdog(CONFIG, last_report=0.0)
    watchdog.report({"T0": Temperature(actual=210, target=210)}, 5.0, False)
    assert watchdog.check(15.0, False) is None
    reason = watchdog.check(15.5, False)
    assert reason is not None and reason.kind == "temperature_reports_stopped"


def test_a_keep_alive_stands_in_for_a_report() -> None:
    watchdog = TemperatureWatchdog(CONFIG, last_report=0.0)
    watchdog.alive(8.0)
    assert watchdog.check(15.0, False) is None
