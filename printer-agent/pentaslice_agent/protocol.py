"""The host side of Marlin's line protocol: a pure state machine, no I/O, the clock passed in.

Numbering: every line goes out as ``N<n> <payload>*<xor>`` (see ``wire``), starting with
``N0 M110 N0`` at every (re)connect. Marlin runs line N only when its last line was N-1, so N
always carrying the same payload is what makes "every line exactly once, in order".

Flow control: one line on the wire until its ``ok``; with ADVANCED_OK (``ok N<n> P<p> B<b>``) up
to ``min(window, B)`` lines, each ok naming the line it answers.

Resends: a garbled line R gets ``Error:...``, ``Resend: R`` and a plain ``ok``. Everything before R
has arrived (acknowledged now); R and what follows go again. That ``ok`` belongs to the refused
line, so one ok is swallowed per Resend. With a window, the lines behind R are refused in turn
(``Resend: R`` again) or silently dropped by the receive flush that comes with every refusal:
their duplicate Resends are counted and not obeyed, and R goes again only once they had time to
reach the firmware (two round trips after the newest was sent, ``settle_s`` at most), or the
flush of a late one would take R with it. One that comes later still is told by its error: a
line-number refusal asking for R again can only be of a line sent before the rewind (after it,
only R is on the wire), so it is not obeyed either; a garbled copy of R says "checksum". More
than ``max_attempts`` asks for one line fail.

A missing ``ok`` (``ok_timeout_s``; ``busy:`` keep-alives restart the clock, and so do temperature
reports while M109/M190/M191 wait; other reports do not) is recovered by sending the newest line
on the wire again, same N, same bytes. Marlin's line-number check makes that safe:

- it never arrived: Marlin runs it now and answers ``ok``; nothing lost;
- it ran and only its ``ok`` was lost: Marlin refuses the copy with ``Error:Line Number is not
  Last Line Number+1, Last Line: N``, ``Resend: N+1``, ``ok``: the Resend proves N arrived, so it
  acknowledges N; nothing repeated;
- it was still running (no keep-alive): its own ``ok`` comes first, then the refusal of each copy.
  Those late ``Resend: N+1`` must not be taken for a garbled N+1 (N+1 would go twice and two lines
  stay on the wire for the rest of the print, every one answered by an error): right after a
  probed line is acknowledged, line-number refusals asking for N+1 are the copies' and ignored. If
  the refusal's flush ate N+1, no ok comes for it and the timeout brings it the same way.

The handshake is the exception: M110 skips the line-number check, so every copy of it is answered
``ok``; those extra oks are swallowed once it is acknowledged.

Failures: no bytes at all for ``silent_timeout_s`` while a line waits (temperature reports count as
alive); an ``Error:`` that is not about a garbled line (``Printer halted``, thermal runaway, ...);
``start`` after the handshake (the board reset); a Resend for a line the firmware had acknowledged
or that was never sent.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from functools import reduce
from operator import xor

from pentaslice_agent.responses import Kind, Response, parse
from pentaslice_agent.wire import Acked, Event, Failed, Message, Resending, numbered
from pentaslice_contracts.farm import Reason

__all__ = ["SYNC_TAG", "Acked", "Event", "Failed", "HostProtocol", "Message", "ProtocolConfig", "Resending"]

SYNC_TAG = -1
"""Tag of the protocol's own ``M110 N0`` handshake line."""

_HEAT_WAITS = (b"M109", b"M190", b"M191")


def _about_line_number(error: str | None) -> bool:
    """A refusal for a repeated N names the line number; a garbled line mostly its checksum."""
    return error is None or "line number" in error.lower()


@dataclass(frozen=True)
class ProtocolConfig:
    ok_timeout_s: float = 10.0
    """No ok for this long (busy: restarts it): send the in-flight line again (see the module doc)."""
    silent_timeout_s: float = 30.0
    """No bytes at all for this long while a line waits: the printer is gone."""
    max_attempts: int = 10
    """The same line asked for again (Resend or timeout) more often than this: give up."""
    window: int = 4
    """Lines on the wire at most, and only when the firmware reports free buffer (ADVANCED_OK)."""
    ok_after_resend: bool = True
    """Marlin sends ``ok`` after every ``Resend:``; set False for firmware that does not."""
    settle_s: float = 0.03
    """Window mode: after a Resend, wait this long at most for the lines behind the bad one to be refused
    before sending it again (a refusal empties the firmware's receive buffer, with whatever is in it).
    Lines still on their way need a few ms at 250 kbaud, plus a USB adapter's latency timer."""


@dataclass(slots=True)
class _Line:
    n: int
    tag: int
    payload: bytes
    wire: bytes
    waits_for_heat: bool
    sent_at: float = 0.0
    attempts: int = 0


@dataclass
class _Recovery:
    """What the resend and probe rules remember between lines."""

    swallow_oks: int = 0
    rewound_to: int | None = None
    dead_answers: int = 0
    probed: int | None = None
    probes: int = 0
    stale_probe: int | None = None
    stale_left: int = 0
    hold_until: float | None = None
    last_error: str | None = None
    handshakes_out: int = 1


class HostProtocol:
    """Feed it the firmware's lines (``receive``) and the clock (``poll``); send with ``send`` when
    ``can_send``; write out ``take_output()`` after each call. Lines carry an int ``tag`` of the
    caller's choosing that comes back in ``Acked`` (negative tags are free except ``SYNC_TAG``)."""

    def __init__(self, config: ProtocolConfig | None = None) -> None:
        self.config = config or ProtocolConfig()
        self._unacked: deque[_Line] = deque()
        self._cursor = 0  # self._unacked[:cursor] are on the wire; the rest wait to go (again)
        self._next_n = 1
        self._out: list[bytes] = []
        self._window = 1
        self._rec = _Recovery()
        self._ok_deadline: float | None = None
        self._alive_at = 0.0
        self._synced = False
        self._failure: Reason | None = None
        self._round_trip_s = self.config.settle_s / 2.0  # until measured: line out -> its ok back

    # --- state -------------------------------------------------------------------------------------

    @property
    def synced(self) -> bool:
        """The ``M110 N0`` handshake was acknowledged: numbered lines may go."""
        return self._synced

    @property
    def failure(self) -> Reason | None:
        return self._failure

    @property
    def idle(self) -> bool:
        """Nothing on the wire and nothing waiting to go again."""
        return not self._unacked

    @property
    def in_flight(self) -> int:
        return self._cursor

    @property
    def window(self) -> int:
        return self._window

    @property
    def waiting_for_heat(self) -> bool:
        """An M109/M190/M191 is on the wire: the firmware is heating and waiting."""
        return any(line.waits_for_heat for line in self._unacked)

    @property
    def wake_at(self) -> float | None:
        """When ``poll`` must run next for a resend held back (sooner than any timeout), if one is."""
        return self._rec.hold_until

    def can_send(self) -> bool:
        return (
            self._synced
            and self._failure is None
            and self._cursor == len(self._unacked)
            and self._cursor < self._window
        )

    def take_output(self) -> bytes:
        """Bytes to write to the port now (empty when there are none)."""
        out = self._out
        if not out:
            return b""
        self._out = []
        return out[0] if len(out) == 1 else b"".join(out)

    # --- the host's side ---------------------------------------------------------------------------

    def reset(self, now: float) -> None:
        """Forget everything and start over with ``N0 M110 N0`` (connect and every reconnect)."""
        self._unacked.clear()
        self._cursor = 0
        self._out = []
        self._window = 1
        self._rec = _Recovery()
        self._ok_deadline = None
        self._alive_at = now
        self._synced = False
        self._failure = None
        self._next_n = 1
        payload = b"M110 N0"
        self._unacked.append(_Line(0, SYNC_TAG, payload, numbered(0, payload), False))
        self._transmit(now)

    def send(self, payload: bytes, tag: int, now: float) -> int:
        """Number ``payload`` (one G-code line, no comment, no N, no checksum) and put it on the wire;
        returns its N. Only when ``can_send()``."""
        if not self.can_send():
            raise RuntimeError("send() while the protocol cannot send: check can_send() first")
        n = self._next_n
        self._next_n = n + 1
        head = b"N%d %s" % (n, payload)
        line = _Line(n, tag, payload, b"%s*%d\n" % (head, reduce(xor, head, 0)), payload.startswith(_HEAT_WAITS), now)
        self._unacked.append(line)
        if self._cursor == 0:
            self._ok_deadline = now + self.config.ok_timeout_s
            self._alive_at = max(self._alive_at, now)
        self._cursor += 1
        self._out.append(line.wire)
        return n

    def _transmit(self, now: float) -> None:
        """Put the lines that wait to go (again) on the wire, as far as the window allows."""
        if self._rec.hold_until is not None:
            return
        if self._cursor == 0 and self._unacked:
            self._ok_deadline = now + self.config.ok_timeout_s
            self._alive_at = max(self._alive_at, now)
        while self._cursor < len(self._unacked) and self._cursor < self._window:
            line = self._unacked[self._cursor]
            line.sent_at = now
            self._out.append(line.wire)
            self._cursor += 1

    # --- the firmware's side -----------------------------------------------------------------------

    def receive(self, line: str, now: float) -> list[Event]:
        """One line from the firmware, without its line end."""
        self._alive_at = now
        response = parse(line)
        kind = response.kind
        if kind is Kind.OK:
            return self._on_ok(response, now)
        if kind is Kind.RESEND:
            return self._on_resend(response, now)
        if kind is Kind.BUSY:
            if self._cursor:
                self._ok_deadline = now + self.config.ok_timeout_s
        elif kind is Kind.TEMPERATURE:
            if self._cursor and self._unacked[0].waits_for_heat:
                self._ok_deadline = now + self.config.ok_timeout_s
        elif kind is Kind.LINE_ERROR:
            self._rec.last_error = response.text
        elif kind is Kind.ERROR:
            return [Message(response), self._fail("firmware_error", f"the firmware reported {response.text!r}")]
        elif kind is Kind.START:
            if self._synced:
                return [Message(response), self._fail("firmware_restarted", "the printer restarted ('start')")]
            self._cursor = 0  # it booted after the handshake went out: copies sent before are void
            self._rec.handshakes_out = 1
            self._transmit(now)
        return [Message(response)]

    def poll(self, now: float) -> list[Event]:
        """Timeouts: call it often (each loop turn); cheap when nothing is due."""
        if self._failure is not None:
            return []
        hold = self._rec.hold_until
        if hold is not None and now >= hold:
            self._rec.hold_until = None
            self._rec.dead_answers = 0  # those that did not answer by now were dropped by the flush
            self._transmit(now)
        if not self._cursor:
            return []
        if now - self._alive_at > self.config.silent_timeout_s:
            silent = now - self._alive_at
            return [self._fail("printer_silent", f"no bytes from the printer for {silent:.1f} s while a line waited")]
        deadline = self._ok_deadline
        if deadline is None or now < deadline:
            return []
        # the newest line on the wire: its answer (ok, or a refusal naming what is missing) covers
        # every line before it; a copy of an older one would land behind newer lines
        newest = self._unacked[self._cursor - 1]
        newest.attempts += 1
        if newest.attempts > self.config.max_attempts:
            return [self._fail("no_ok", f"no ok for line {newest.n} after {newest.attempts - 1} attempts")]
        rec = self._rec
        rec.probes = rec.probes + 1 if rec.probed == newest.n else 1
        rec.probed = newest.n
        if newest.tag == SYNC_TAG:
            rec.handshakes_out += 1  # M110 skips the line-number check: each copy will be answered
        self._out.append(newest.wire)
        self._ok_deadline = now + self.config.ok_timeout_s
        return [Resending(newest.n, newest.attempts, f"no ok within {self.config.ok_timeout_s:g} s")]

    def _on_ok(self, response: Response, now: float) -> list[Event]:
        rec = self._rec
        number = response.number
        if number is None:
            if rec.swallow_oks:
                rec.swallow_oks -= 1  # the ok of the line a Resend refused
                return []
            rec.stale_probe = None
            if not self._cursor:
                return [Message(response)]  # an ok nobody waited for (an unnumbered command's)
            return [self._ack_front(response.text, now, plain_ok=True)]
        if response.buffer_free is not None:
            self._window = max(1, min(self.config.window, response.buffer_free))
        if not self._cursor or number < self._unacked[0].n:
            return [Message(response)]  # a line a Resend already acknowledged, executed now
        rec.stale_probe = None
        events: list[Event] = []
        while self._cursor and self._unacked[0].n <= number:
            events.append(self._ack_front(response.text, now, numbered_ok=True))
        self._transmit(now)
        return events

    def _ack_front(self, reply: str, now: float, plain_ok: bool = False, numbered_ok: bool = False) -> Acked:
        line = self._unacked.popleft()
        if self._cursor:
            self._cursor -= 1
            if (plain_ok or numbered_ok) and not line.attempts:
                self._round_trip_s += 0.1 * (now - line.sent_at - self._round_trip_s)
        rec = self._rec
        if rec.probed == line.n:
            rec.probed = None
            if (plain_ok or numbered_ok) and line.tag != SYNC_TAG:
                rec.stale_probe, rec.stale_left = line.n, rec.probes  # its copies may be refused: see the module doc
        if rec.rewound_to == line.n:
            rec.rewound_to = None
            rec.dead_answers = 0
        if line.tag == SYNC_TAG:
            self._synced = True
            if plain_ok:  # with ADVANCED_OK the copies' oks carry N0 and are told apart by it
                rec.swallow_oks += rec.handshakes_out - 1
            rec.handshakes_out = 0
        self._ok_deadline = now + self.config.ok_timeout_s if self._cursor else None
        return Acked(line.n, line.tag, line.payload, reply)

    def _on_resend(self, response: Response, now: float) -> list[Event]:
        rec = self._rec
        if self.config.ok_after_resend:
            rec.swallow_oks += 1
        wanted = response.number
        assert wanted is not None  # parse() gives RESEND only with a number
        message = Message(response)
        stale = rec.stale_probe
        if stale is not None and wanted == stale + 1 and _about_line_number(rec.last_error):
            rec.last_error = None
            rec.stale_left -= 1
            if rec.stale_left <= 0:
                rec.stale_probe = None
            return [message]  # the refusal of a probe whose line had been done already
        rec.stale_probe = None
        if not self._synced:
            return [message, *self._again(self._unacked[0], response, now)]  # its counter is not ours yet
        if not self._unacked:
            if wanted == self._next_n:
                return [message]
            return [message, self._out_of_step(wanted)]
        first, last = self._unacked[0].n, self._unacked[-1].n
        if wanted < first or wanted > last + 1:
            return [message, self._out_of_step(wanted)]
        events: list[Event] = [message]
        while self._unacked and self._unacked[0].n < wanted:
            events.append(self._ack_front(response.text, now))  # it has everything before
        if not self._unacked:
            return events
        if rec.rewound_to == wanted and rec.dead_answers:
            rec.dead_answers -= 1  # a line sent before the rewind, refused in its turn
            if not rec.dead_answers and rec.hold_until is not None:
                rec.hold_until = None  # all of them answered: the receive buffer stays ours now
                self._transmit(now)
            return events
        if rec.rewound_to == wanted and rec.last_error is not None and _about_line_number(rec.last_error):
            # Only a line numbered after the rewound one can be refused this way, and after a rewind
            # nothing newer goes out until it is acknowledged: a line of the old window, refused late.
            rec.last_error = None
            return events
        return events + self._again(self._unacked[0], response, now)

    def _again(self, front: _Line, response: Response, now: float) -> list[Event]:
        """Honour a Resend of ``front``: it and everything after it go out again."""
        rec = self._rec
        front.attempts += 1
        why = rec.last_error or response.text
        rec.last_error = None
        if front.attempts > self.config.max_attempts:
            return [self._fail("resend_limit", f"line {front.n} asked for {front.attempts - 1} times; last: {why}")]
        rec.dead_answers = max(0, self._cursor - 1)
        if rec.dead_answers:
            # the lines behind it are refused in turn, or were dropped by the receive flush; the
            # newest of them has reached the firmware about a round trip after it went out
            newest = max(self._unacked[i].sent_at for i in range(1, self._cursor))
            hold = min(now + self.config.settle_s, newest + 2.0 * self._round_trip_s + 0.002)
            if hold > now:
                rec.hold_until = hold
            else:
                rec.dead_answers = 0  # they reached it long ago: the flush took them
        rec.rewound_to = front.n
        rec.probed = None
        self._cursor = 0
        self._window = 1
        self._ok_deadline = None
        self._transmit(now)
        return [Resending(front.n, front.attempts, why)]

    def _out_of_step(self, wanted: int) -> Failed:
        first = self._unacked[0].n if self._unacked else self._next_n
        return self._fail(
            "protocol_out_of_step",
            f"the printer asked for line {wanted}, but the lines it may ask for are {first}..{self._next_n - 1}"
            " (it restarted, or another program talks to it)",
        )

    def _fail(self, kind: str, detail: str) -> Failed:
        if self._failure is None:
            self._failure = Reason(kind=kind, detail=detail[:2000])
        self._cursor = 0
        return Failed(self._failure)
