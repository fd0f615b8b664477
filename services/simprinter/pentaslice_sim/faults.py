"""Injected faults: a noisy wire, a lost ``ok``, a stall, a disconnect. Line numbers are the host's N words.

- corrupt: that share of received numbered lines gets one byte of its command altered on the wire
  (seeded, so a run repeats), so the firmware answers with the checksum Error/Resend like a real
  noisy line. Emergency commands are never corrupted, so e-stop tests stay deterministic.
- drop ok at N: line N is executed, its ``ok`` never leaves (the first time N is executed).
- stall at N:S: after executing line N the printer says nothing for S real seconds (its ``ok`` included).
- disconnect at N: after executing line N (its ``ok`` is not sent) the printer closes the pty and exits.
"""

from __future__ import annotations

import random
from dataclasses import dataclass, field

_NOISE = b"ABCDEFGHIJKLMOPQRSTUVWXYZ0123456789.-"
"""What a corrupted byte becomes: no N, no separators, so the line keeps its shape and only its XOR breaks."""


@dataclass(frozen=True, slots=True)
class Stall:
    """Output marker: say nothing more for ``seconds`` (real time)."""

    seconds: float


@dataclass(frozen=True, slots=True)
class Disconnect:
    """Output marker: close the pty here and exit."""


@dataclass(frozen=True)
class FaultPlan:
    corrupt_ratio: float = 0.0
    seed: int = 0
    drop_ok_at: frozenset[int] = field(default_factory=frozenset)
    disconnect_at: int | None = None
    stall_at: tuple[int, float] | None = None

    def __post_init__(self) -> None:
        if not 0.0 <= self.corrupt_ratio <= 1.0:
            raise ValueError(f"the corrupted share must be between 0 and 1, got {self.corrupt_ratio}")
        if self.stall_at is not None and self.stall_at[1] < 0.0:
            raise ValueError(f"a stall lasts 0 seconds or more, got {self.stall_at[1]}")


class Faults:
    """A FaultPlan being applied: which faults have fired, and the wire's random generator."""

    def __init__(self, plan: FaultPlan) -> None:
        self.plan = plan
        self._random = random.Random(plan.seed)
        self._drops = set(plan.drop_ok_at)
        self._stall = plan.stall_at
        self.corrupted = 0

    def on_wire(self, raw: bytes) -> bytes:
        """The received line as the noisy wire delivers it (only numbered lines are ever corrupted)."""
        if self.plan.corrupt_ratio <= 0.0 or not raw.lstrip(b" ").startswith(b"N"):
            return raw
        if self._random.random() >= self.plan.corrupt_ratio:
            return raw
        self.corrupted += 1
        return corrupt(raw, self._random)

    def drop_ok(self, number: int | None) -> bool:
        if number in self._drops:
            self._drops.discard(number)
            return True
        return False

    def stall_after(self, number: int | None) -> float | None:
        if self._stall is not None and number == self._stall[0]:
            seconds = self._stall[1]
            self._stall = None
            return seconds
        return None

    def disconnect_after(self, number: int | None) -> bool:
        return number is not None and number == self.plan.disconnect_at


def corrupt(raw: bytes, rng: random.Random) -> bytes:
    """Alter one byte of the command between the N word and the checksum (a checksum digit if no command)."""
    body_start = raw.find(b"N") + 1
    while body_start < len(raw) and raw[body_start] in b"-0123456789":
        body_start += 1
    while body_start < len(raw) and raw[body_start] == 0x20:  # the separator stays: the number must not grow
        body_start += 1
    star = raw.rfind(b"*")
    body_end = star if star >= body_start else len(raw)
    noise = _NOISE
    if body_end <= body_start:
        body_start, body_end, noise = star + 1, len(raw), b"0123456789"
    if body_end <= body_start:
        body_start, body_end = 0, len(raw)
    position = rng.randrange(body_start, body_end)
    altered = bytearray(raw)
    altered[position] = rng.choice([byte for byte in noise if byte != raw[position]])
    return bytes(altered)
