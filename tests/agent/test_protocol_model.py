"""The protocol against Marlin's line rules under noise, with hypothesis choosing the interleaving.

``MarlinRules`` is the oracle: Marlin's queue.cpp acceptance rules written out in a few lines (a
line runs only when its N is last+1 and its checksum holds; a refusal prints Error, flushes the
receive buffer, prints Resend: last+1 and ok). Hypothesis picks which side moves next, which
lines get garbled, which oks get lost and which lines run slowly. Whatever happens: every line runs
exactly once and in order, and the host never acknowledges a line the firmware has not taken.
"""

import random
from collections import deque

from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from pentaslice_agent.protocol import HostProtocol, ProtocolConfig
from pentaslice_agent.wire import Acked, Resending, checksum

OK_TIMEOUT = 1.0


class MarlinRules:
    def __init__(
        self, rng: random.Random, garble: float, lose_ok: float, slow: float, advanced_ok: bool,
        slow_lines: frozenset[int] = frozenset(),
    ) -> None:
        self.rng, self.garble, self.lose_ok, self.slow, self.advanced_ok = rng, garble, lose_ok, slow, advanced_ok
        self.slow_lines = slow_lines
        self.received = 0
        self.refusals = 0
        self.rx: deque[bytes] = deque()
        self.tx: deque[str] = deque()
        self.last_n = 4711  # the previous session's counter
        self.executed: list[bytes] = []
        self.busy_until = 0.0
        self.pending: list[str] = []  # answers of the line being executed, sent when it is done

    def wire_in(self, data: bytes) -> None:
        for line in data.splitlines():
            self.received += 1
            if self.rng.random() < self.garble:
                head, _, cs = line.partition(b"*")
                n_part, _, payload = head.partition(b" ")
                spot = self.rng.randrange(len(payload))
                payload = payload[:spot] + bytes([payload[spot] ^ 0x20 or 0x21]) + payload[spot + 1 :]
                line = n_part + b" " + payload + b"*" + cs
            self.rx.append(line)

    def step(self, now: float) -> None:
        if now < self.busy_until:
            return
        if self.pending:
            self.tx.extend(self.pending)
            self.pending = []
        if not self.rx:
            return
        line = self.rx.popleft()
        head, _, cs = line.partition(b"*")
        n_text, _, payload = head.partition(b" ")
        n = int(n_text[1:])
        is_m110 = payload.startswith(b"M110")
        if n != self.last_n + 1 and not is_m110:
            return self._refuse(f"Line Number is not Last Line Number+1, Last Line: {self.last_n}")
        if int(cs) != checksum(head):
            return self._refuse(f"checksum mismatch, Last Line: {self.last_n}")
        self.last_n = n
        if not is_m110:
            self.executed.append(payload)
        answer = f"ok N{n} P15 B{max(0, 4 - len(self.rx))}" if self.advanced_ok else "ok"
        answers = [] if self.rng.random() < self.lose_ok else [answer]
        if self.rng.random() < self.slow or n in self.slow_lines:
            self.slow_lines = self.slow_lines - {n}
            self.busy_until = now + 2.5 * OK_TIMEOUT  # longer than the host's patience, no keep-alive
            self.pending = answers
        else:
            self.tx.extend(answers)

    def _refuse(self, why: str) -> None:
        self.refusals += 1
        self.tx.append(f"Error:{why}")
        self.rx.clear()  # Marlin empties its receive buffer
        self.tx.append(f"Resend: {self.last_n + 1}")
        self.tx.append("ok")


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 2**32 - 1),
    garble=st.sampled_from([0.0, 0.05, 0.3]),
    lose_ok=st.sampled_from([0.0, 0.05, 0.2]),
    slow=st.sampled_from([0.0, 0.05]),
    advanced_ok=st.booleans(),
    lines=st.integers(1, 40),
)
def test_every_line_runs_exactly_once_in_order(
    seed: int, garble: float, lose_ok: float, slow: float, advanced_ok: bool, lines: int
) -> None:
    rng = random.Random(seed)
    firmware = MarlinRules(rng, garble, lose_ok, slow, advanced_ok)
    program = [f"G1 X{i} Y{i * 2}".encode() for i in range(lines)]
    acked, _ = drive(firmware, program, rng)
    assert acked == list(range(lines))
    assert firmware.executed == program


def drive(
    firmware: MarlinRules, program: list[bytes], rng: random.Random, patient_clock: bool = False
) -> tuple[list[int], int]:
    """Run the host against ``firmware`` until every line is acknowledged: (the acked tags, timeouts).
    The clock jumps at random moments, or with ``patient_clock`` only while nothing is in transit."""
    host = HostProtocol(ProtocolConfig(ok_timeout_s=OK_TIMEOUT, silent_timeout_s=1e9, max_attempts=1000, window=3))
    lines = len(program)
    now = 0.0
    host.reset(now)
    sent = 0
    acked: list[int] = []
    timeouts = 0
    for _ in range(20_000):
        if len(acked) == lines and host.idle:
            break
        while host.can_send() and sent < lines:
            host.send(program[sent], sent, now)
            sent += 1
        firmware.wire_in(host.take_output())
        move = rng.random()
        if patient_clock and move >= 0.9 and (firmware.tx or (firmware.rx and now >= firmware.busy_until)):
            move = rng.random() * 0.9
        if move < 0.45:
            firmware.step(now)
        elif move < 0.9 and firmware.tx:
            for event in host.receive(firmware.tx.popleft(), now):
                if isinstance(event, Acked) and event.tag >= 0:
                    acked.append(event.tag)
                    assert len(firmware.executed) > event.tag, "acknowledged before the firmware took it"
        else:
            now += 0.3
            timeouts += sum(isinstance(event, Resending) for event in host.poll(now))
        assert host.failure is None, host.failure
        assert firmware.executed == program[: len(firmware.executed)], "a line lost, repeated or out of order"
    return acked, timeouts


@given(seed=st.integers(0, 2**32 - 1))
@settings(max_examples=50, deadline=None)
def test_one_slow_line_does_not_leave_two_lines_on_the_wire(seed: int) -> None:
    """A line slower than the ok timeout (no keep-alive) costs its probe and at most one refusal,
    not an error on every following line."""
    rng = random.Random(seed)
    firmware = MarlinRules(rng, 0.0, 0.0, 0.0, False, slow_lines=frozenset({5}))
    program = [f"G1 X{i}".encode() for i in range(60)]
    acked, timeouts = drive(firmware, program, rng, patient_clock=True)
    assert acked == list(range(60))
    assert firmware.refusals <= timeouts, "each copy sent on a timeout is refused at most once"
    assert firmware.received <= 1 + 60 + timeouts + firmware.refusals


@given(seed=st.integers(0, 2**32 - 1))
@example(seed=7376248)  # a refusal of line 11 came after line 10 had gone again: it was obeyed once
@settings(max_examples=50, deadline=None)
def test_a_garbled_line_in_a_window_goes_again_once(seed: int) -> None:
    """The lines behind a garbled one are refused in their turn; their Resends must not send it again."""
    rng = random.Random(seed)
    firmware = MarlinRules(rng, 0.0, 0.0, 0.0, True)
    program = [f"G1 X{i}".encode() for i in range(60)]
    original = firmware.wire_in

    def garble_line_10(data: bytes) -> None:
        if b"N10 " in data and firmware.garble == 0.0 and not hasattr(firmware, "done"):
            firmware.done = True  # type: ignore[attr-defined]
            original(data[: data.index(b"N10 ")])  # lines before 10 in the same write arrive intact
            firmware.garble = 1.0
            original(data[data.index(b"N10 ") : data.index(b"\n", data.index(b"N10 ")) + 1])
            firmware.garble = 0.0
            original(data[data.index(b"\n", data.index(b"N10 ")) + 1 :])
            return
        original(data)

    firmware.wire_in = garble_line_10  # type: ignore[method-assign]
    acked, timeouts = drive(firmware, program, rng, patient_clock=True)
    assert acked == list(range(60))
    # a copy sent on a timeout may be refused and take the window behind it along (the receive flush)
    assert firmware.received <= 1 + 60 + 3 + timeouts * 5, "line 10 and the window behind it went once more"
