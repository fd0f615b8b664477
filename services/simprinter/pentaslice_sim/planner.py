"""The move planner's block buffer in simulated time.

Blocks run one after another: a block added to an idle planner starts at once, otherwise when the
block before it ends. A block leaves the buffer when it ends. Like Marlin's BLOCK_BUFFER_SIZE, a
full buffer makes the next move wait (the firmware holds that move's ``ok`` until a block ends).
Acceleration is not modelled: a block takes its distance over its feedrate.
"""

from __future__ import annotations

from collections import deque


class Planner:
    def __init__(self, capacity: int) -> None:
        if capacity < 1:
            raise ValueError("the planner needs room for at least one block")
        self.capacity = capacity
        self._ends: deque[float] = deque()
        self._tail_s = 0.0

    def _settle(self, now: float) -> None:
        ends = self._ends
        while ends and ends[0] <= now:
            ends.popleft()

    def queued(self, now: float) -> int:
        self._settle(now)
        return len(self._ends)

    def free(self, now: float) -> int:
        self._settle(now)
        return self.capacity - len(self._ends)

    def add(self, duration_s: float, now: float) -> None:
        """Queue a block; the caller has checked that there is room."""
        self._settle(now)
        end = max(now, self._tail_s) + duration_s
        self._ends.append(end)
        self._tail_s = end

    def next_end(self) -> float:
        """When the oldest queued block ends (only meaningful while blocks are queued)."""
        return self._ends[0] if self._ends else self._tail_s

    def idle_at(self, now: float) -> float:
        """When every queued block has ended (``now`` if none is queued)."""
        return max(now, self._tail_s)

    def clear(self, now: float) -> None:
        """Quick stop: every queued block is dropped."""
        self._ends.clear()
        self._tail_s = now
