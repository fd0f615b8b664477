"""Simulated heaters: a first-order approach to the set point, with the rate limited like a real heater.

The temperature moves toward its set point (the target, or the room when the target is below it)
at ``(set point - T) / time constant`` per second, never faster than ``rate_c_s`` (heating) or
``cooling_rate_c_s``. So a cold hotend ramps linearly at the rate, then settles exponentially over
the last ``rate * time constant`` degrees. Everything is closed form in simulated seconds, so the
firmware can ask both "how hot at t" and "when will it reach v" without stepping.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

ROOM_C = 25.0
FULL_POWER = 127
"""Marlin reports heater power as 0..127 (``@:`` and ``B@:``)."""


@dataclass(frozen=True, slots=True)
class HeaterSpec:
    rate_c_s: float
    cooling_rate_c_s: float
    time_constant_s: float
    window_c: float
    """Marlin's TEMP_WINDOW: how close counts as at temperature when M109/M190 wait."""
    residency_s: float
    """Marlin's TEMP_RESIDENCY_TIME: how long it must stay in the window before the wait ends."""
    cooling_floor_c: float
    """A wait for cooling below the room ends here (Marlin's guard against M109 R0 waiting forever)."""


def hotend_spec(heat_rate_c_s: float) -> HeaterSpec:
    return HeaterSpec(heat_rate_c_s, heat_rate_c_s / 4.0, 3.0, 1.0, 10.0, 85.0)


def bed_spec(heat_rate_c_s: float) -> HeaterSpec:
    """Beds are slower than hotends: a fifth of the rate, a longer time constant."""
    return HeaterSpec(heat_rate_c_s / 5.0, heat_rate_c_s / 20.0, 5.0, 1.0, 10.0, 30.0)


class Heater:
    def __init__(self, spec: HeaterSpec, now: float = 0.0, temperature_c: float = ROOM_C) -> None:
        self.spec = spec
        self.target_c = 0.0
        self._start_c = temperature_c
        self._start_s = now

    @property
    def set_point_c(self) -> float:
        return max(self.target_c, ROOM_C)

    def set_target(self, target_c: float, now: float) -> None:
        self._start_c = self.temperature(now)
        self._start_s = now
        self.target_c = max(0.0, target_c)

    def settle(self, now: float) -> None:
        """Jump to the set point at once (no simulated time passes for heating)."""
        self._start_c = self.set_point_c
        self._start_s = now

    def _phase(self) -> tuple[float, float, float, float]:
        """(direction, rate, linear-phase seconds, gap when the exponential phase starts)."""
        gap = self.set_point_c - self._start_c
        direction = 1.0 if gap >= 0 else -1.0
        rate = self.spec.rate_c_s if gap >= 0 else self.spec.cooling_rate_c_s
        knee = rate * self.spec.time_constant_s
        linear_s = max(0.0, (abs(gap) - knee) / rate)
        return direction, rate, linear_s, min(abs(gap), knee)

    def temperature(self, now: float) -> float:
        direction, rate, linear_s, knee_gap = self._phase()
        elapsed = max(0.0, now - self._start_s)
        if elapsed < linear_s:
            return self._start_c + direction * rate * elapsed
        return self.set_point_c - direction * knee_gap * math.exp(-(elapsed - linear_s) / self.spec.time_constant_s)

    def time_to_reach(self, value_c: float, now: float) -> float:
        """Simulated seconds from ``now`` until the temperature reaches ``value_c``; inf if it never will."""
        direction, rate, linear_s, knee_gap = self._phase()
        remaining = (self.set_point_c - value_c) * direction  # gap left when value is reached
        if remaining <= 0.0:
            return math.inf
        start_gap = abs(self.set_point_c - self._start_c)
        if remaining >= start_gap:
            return 0.0
        if remaining >= knee_gap:
            at = (start_gap - remaining) / rate
        else:
            at = linear_s + self.spec.time_constant_s * math.log(knee_gap / remaining)
        return max(0.0, self._start_s + at - now)

    def power(self, now: float) -> int:
        if self.target_c <= 0.0:
            return 0
        gap = self.target_c - self.temperature(now)
        knee = self.spec.rate_c_s * self.spec.time_constant_s
        return round(FULL_POWER * min(1.0, max(0.0, gap / knee)))
