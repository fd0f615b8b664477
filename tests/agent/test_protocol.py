"""The host protocol state machine, table-tested: scripts of what the host sends, what the firmware
answers (Marlin's words) and the clock, with the line numbers written and acknowledged at each step."""

from dataclasses import dataclass, field

import pytest

from pentaslice_agent.protocol import SYNC_TAG, HostProtocol, ProtocolConfig
from pentaslice_agent.wire import Acked, Failed, Message, Resending, checksum, numbered

OK_TIMEOUT = 2.0
SILENT = 9.0


@dataclass
class Host:
    """The protocol with a clock; remembers every N written and acknowledged."""

    config: ProtocolConfig = field(default_factory=lambda: ProtocolConfig(ok_timeout_s=OK_TIMEOUT,
                                                                          silent_timeout_s=SILENT))
    now: float = 0.0
    written: list[int] = field(default_factory=list)
    acked: list[int] = field(default_factory=list)
    events: list[object] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.protocol = HostProtocol(self.config)
        self.protocol.reset(self.now)
        self._take_output()

    def step(self, action: str) -> tuple[list[int], list[int]]:
        """``>payload`` host sends, ``<line`` firmware says, ``+s`` clock advances; returns (written, acked)."""
        written_before, acked_before = len(self.written), len(self.acked)
        if action.startswith(">"):
            self.protocol.send(action[1:].encode(), 100 + len(self.acked), self.now)
            events = []
        elif action.startswith("<"):
            events = self.protocol.receive(action[1:], self.now)
        elif action.startswith("+"):
            self.now += float(action[1:])
            events = self.protocol.poll(self.now)
        else:
            raise ValueError(action)
        self.events.extend(events)
        self.acked.extend(e.n for e in events if isinstance(e, Acked))
        self._take_output()
        return self.written[written_before:], self.acked[acked_before:]

    def _take_output(self) -> None:
        for raw in self.protocol.take_output().splitlines():
            head, _, cs = raw.partition(b"*")
            assert int(cs) == checksum(head), raw
            self.written.append(int(head.split(b" ", 1)[0][1:]))


def synced_host(**config: object) -> Host:
    host = Host(ProtocolConfig(**{"ok_timeout_s": OK_TIMEOUT, "silent_timeout_s": SILENT, **config}))  # type: ignore[arg-type]
    assert host.step("<ok") == ([], [0])
    return host


def test_a_line_goes_out_numbered_with_its_checksum() -> None:
    # N1 G28: 'N'^'1'^' '^'G'^'2'^'8' = 18
    assert numbered(1, b"G28") == b"N1 G28*18\n"
    assert checksum(b"N0 M110 N0") == 125


def test_the_handshake_is_m110_n0_and_numbering_starts_at_1() -> None:
    host = Host()
    assert host.written == [0]
    assert not host.protocol.can_send()
    assert host.step("<ok") == ([], [0])
    assert host.protocol.synced and host.protocol.can_send()
    assert host.step(">G28") == ([1], [])
    assert not host.protocol.can_send(), "one line in flight"


def test_the_handshake_is_said_again_when_the_board_boots_after_it() -> None:
    host = Host()
    assert host.step("<start") == ([0], [])
    assert host.step("<echo:Marlin 2.1.2.1") == ([], [])
    assert host.step("<ok") == ([], [0])


def test_a_resend_before_the_handshake_answers_with_the_handshake() -> None:
    """The firmware's counter is still the last session's: whatever it asks for, M110 goes again."""
    host = Host()
    host.step("<Error:checksum mismatch, Last Line: 5120")
    assert host.step("<Resend: 5121") == ([0], [])
    assert host.step("<ok") == ([], []), "the ok of the refused line is swallowed"
    assert host.step("<ok") == ([], [0])


Script = list[tuple[str, list[int], list[int]]]

SCRIPTS: dict[str, Script] = {
    "ok-driven: one line, one ok": [
        (">G28", [1], []),
        ("<ok", [], [1]),
        (">G1 X1", [2], []),
        ("<ok", [], [2]),
    ],
    "a garbled line goes again once; the ok after Resend is not an ack": [
        (">G1 X1", [1], []),
        ("<Error:checksum mismatch, Last Line: 0", [], []),
        ("<Resend: 1", [1], []),
        ("<ok", [], []),
        ("<ok", [], [1]),
        (">G1 X2", [2], []),
        ("<ok", [], [2]),
    ],
    "Teacup's rs": [
        (">G1 X1", [1], []),
        ("<rs N1 Expected checksum 67", [1], []),
        ("<ok", [], []),
        ("<ok", [], [1]),
    ],
    "the same line garbled twice goes a third time": [
        (">G1 X1", [1], []),
        ("<Error:checksum mismatch, Last Line: 0", [], []),
        ("<Resend: 1", [1], []),
        ("<ok", [], []),
        ("<Error:checksum mismatch, Last Line: 0", [], []),
        ("<Resend: 1", [1], []),
        ("<ok", [], []),
        ("<ok", [], [1]),
    ],
    "dropped ok, the line never arrived: the probe is executed": [
        (">G1 X1", [1], []),
        ("+1.9", [], []),
        ("+0.2", [1], []),
        ("<ok", [], [1]),
        (">G1 X2", [2], []),
        ("<ok", [], [2]),
    ],
    "dropped ok, the line was executed: the refusal of the probe acknowledges it": [
        (">G1 X1", [1], []),
        ("+2.1", [1], []),
        ("<Error:Line Number is not Last Line Number+1, Last Line: 1", [], []),
        ("<Resend: 2", [], [1]),
        (">G1 X2", [2], []),
        ("<ok", [], []),
        ("<ok", [], [2]),
    ],
    "slow line: its own ok, then the late refusal of the probe, which is ignored": [
        (">G4 S5", [1], []),
        ("+2.1", [1], []),
        ("<ok", [], [1]),
        (">G1 X2", [2], []),
        ("<Error:Line Number is not Last Line Number+1, Last Line: 1", [], []),
        ("<Resend: 2", [], []),
        ("<ok", [], []),
        ("<ok", [], [2]),
        (">G1 X3", [3], []),
        ("<ok", [], [3]),
    ],
    "slow line whose successor the refusal's flush ate: the timeout brings it": [
        (">G4 S5", [1], []),
        ("+2.1", [1], []),
        ("<ok", [], [1]),
        (">G1 X2", [2], []),
        ("<Error:Line Number is not Last Line Number+1, Last Line: 1", [], []),
        ("<Resend: 2", [], []),
        ("<ok", [], []),
        ("+2.1", [2], []),
        ("<ok", [], [2]),
    ],
    "a garbled line right after a probe is not mistaken for the probe's refusal": [
        (">G1 X1", [1], []),
        ("+2.1", [1], []),
        ("<ok", [], [1]),
        (">G1 X2", [2], []),
        ("<Error:checksum mismatch, Last Line: 1", [], []),
        ("<Resend: 2", [2], []),
        ("<ok", [], []),
        ("<ok", [], [2]),
    ],
    "the ok after a Resend lost: the re-sent line's ok is swallowed, the timeout recovers": [
        (">G1 X1", [1], []),
        ("<Error:checksum mismatch, Last Line: 0", [], []),
        ("<Resend: 1", [1], []),
        ("<ok", [], []),
        ("+2.1", [1], []),
        ("<Error:Line Number is not Last Line Number+1, Last Line: 1", [], []),
        ("<Resend: 2", [], [1]),
        ("<ok", [], []),
    ],
    "busy: keep-alives hold off the timeout": [
        (">G28", [1], []),
        ("+1.5", [], []),
        ("<echo:busy: processing", [], []),
        ("+1.5", [], []),
        ("<echo:busy: processing", [], []),
        ("+1.9", [], []),
        ("<ok", [], [1]),
    ],
    "temperature reports do not count as an ok": [
        (">G1 X1", [1], []),
        ("+1.5", [], []),
        ("< T:20.00 /0.00 B:20.00 /0.00 @:0 B@:0", [], []),
        ("+0.6", [1], []),
    ],
    "temperature reports hold off the timeout while M109 waits": [
        (">M109 S210", [1], []),
        ("+1.5", [], []),
        ("< T:150.00 /210.00 B:60.00 /60.00 @:127 B@:0 W:?", [], []),
        ("+1.5", [], []),
        ("< T:180.00 /210.00 B:60.00 /60.00 @:127 B@:0 W:?", [], []),
        ("+1.5", [], []),
        ("<ok", [], [1]),
    ],
    "an ok when nothing waits changes nothing": [
        ("<ok", [], []),
        (">G1 X1", [1], []),
        ("<ok", [], [1]),
    ],
}


@pytest.mark.parametrize("name", list(SCRIPTS))
def test_script(name: str) -> None:
    host = synced_host()
    for number, (action, wrote, acked) in enumerate(SCRIPTS[name]):
        assert host.step(action) == (wrote, acked), f"step {number}: {action!r}"
    assert host.protocol.failure is None


WINDOWED: dict[str, Script] = {
    "ADVANCED_OK opens a window of B lines; each ok N acknowledges up to N": [
        ("<ok N0 P15 B3", [], [0]),
        (">G1 X1", [1], []),
        (">G1 X2", [2], []),
        (">G1 X3", [3], []),
        ("<ok N2 P13 B2", [], [1, 2]),
        (">G1 X4", [4], []),
        ("<ok N4 P13 B3", [], [3, 4]),
    ],
    "window: the lines behind a garbled one are refused in turn; it goes again once they have answered": [
        ("<ok N0 P15 B3", [], [0]),
        (">G1 X1", [1], []),
        (">G1 X2", [2], []),
        (">G1 X3", [3], []),
        ("<Error:checksum mismatch, Last Line: 0", [], []),
        ("<Resend: 1", [], []),  # held: the refusals of 2 and 3 would empty the receive buffer
        ("<ok", [], []),
        ("<Error:Line Number is not Last Line Number+1, Last Line: 0", [], []),
        ("<Resend: 1", [], []),  # line 2's refusal: not obeyed again
        ("<ok", [], []),
        ("<Error:Line Number is not Last Line Number+1, Last Line: 0", [], []),
        ("<Resend: 1", [1], []),  # line 3's: every line behind has answered
        ("<ok", [], []),
        ("<ok N1 P15 B3", [2, 3], [1]),
        ("<ok N3 P15 B3", [], [2, 3]),
    ],
    "window: a line behind the bad one eaten by the receive flush: it goes again after a round trip": [
        ("<ok N0 P15 B3", [], [0]),
        (">G1 X1", [1], []),
        (">G1 X2", [2], []),
        (">G1 X3", [3], []),
        ("<Error:checksum mismatch, Last Line: 0", [], []),
        ("<Resend: 1", [], []),
        ("<ok", [], []),
        ("<Error:Line Number is not Last Line Number+1, Last Line: 0", [], []),
        ("<Resend: 1", [], []),
        ("<ok", [], []),
        ("+0.02", [], []),
        ("+0.02", [1], []),
        ("<ok N1 P15 B3", [2, 3], [1]),
        ("<ok N3 P15 B3", [], [2, 3]),
    ],
    "window: lines behind the bad one sent long before its refusal came are no reason to wait": [
        ("<ok N0 P15 B3", [], [0]),
        (">G1 X1", [1], []),
        (">G1 X2", [2], []),
        ("+1.0", [], []),
        ("<Error:checksum mismatch, Last Line: 0", [], []),
        ("<Resend: 1", [1], []),
        ("<ok", [], []),
        ("<ok N1 P15 B3", [2], [1]),
        ("<ok N2 P15 B3", [], [2]),
    ],
    "window: a Resend in the middle acknowledges the lines before it": [
        ("<ok N0 P15 B3", [], [0]),
        (">G1 X1", [1], []),
        (">G1 X2", [2], []),
        (">G1 X3", [3], []),
        ("<ok N1 P15 B2", [], [1]),
        ("<Error:checksum mismatch, Last Line: 1", [], []),
        ("<Resend: 2", [], []),
        ("<ok", [], []),
        ("<Error:Line Number is not Last Line Number+1, Last Line: 1", [], []),
        ("<Resend: 2", [2], []),
        ("<ok", [], []),
        ("<ok N2 P15 B3", [3], [2]),
        ("<ok N3 P15 B3", [], [3]),
    ],
    "window: oks of lines a Resend acknowledged early come later and change nothing": [
        ("<ok N0 P15 B3", [], [0]),
        (">G1 X1", [1], []),
        (">G1 X2", [2], []),
        ("<Error:checksum mismatch, Last Line: 1", [], []),
        ("<Resend: 2", [2], [1]),
        ("<ok", [], []),
        ("<ok N1 P15 B2", [], []),  # line 1 was queued, executes now
        ("<ok N2 P15 B3", [], [2]),
    ],
}


@pytest.mark.parametrize("name", list(WINDOWED))
def test_windowed_script(name: str) -> None:
    host = Host()
    for number, (action, wrote, acked) in enumerate(WINDOWED[name]):
        assert host.step(action) == (wrote, acked), f"step {number}: {action!r}"
    assert host.protocol.failure is None


def test_the_window_stays_one_without_advanced_ok() -> None:
    host = synced_host(window=8)
    host.step(">G1 X1")
    assert not host.protocol.can_send()


FAILURES: dict[str, tuple[list[str], str]] = {
    "a fatal firmware error": ([">G1 X1", "<Error:Printer halted. kill() called!"], "firmware_error"),
    "thermal runaway": ([">G1 X1", "<Error:Thermal Runaway, system stopped! Heater_ID: 0"], "firmware_error"),
    "the board restarted mid-print": ([">G1 X1", "<start"], "firmware_restarted"),
    "a Resend for a line already acknowledged": ([">G1 X1", "<ok", ">G1 X2", "<Resend: 1"], "protocol_out_of_step"),
    "a Resend for a line never sent": ([">G1 X1", "<Resend: 7"], "protocol_out_of_step"),
    "the same line asked for over and over": (
        [">G1 X1"] + ["<Error:checksum mismatch, Last Line: 0", "<Resend: 1", "<ok"] * 11,
        "resend_limit",
    ),
    "no bytes at all": ([">G1 X1", "+2.1", "+2.1", "+2.1", "+2.1", "+2.1"], "printer_silent"),
}


@pytest.mark.parametrize("name", list(FAILURES))
def test_failure(name: str) -> None:
    actions, kind = FAILURES[name]
    host = synced_host()
    for action in actions:
        host.step(action)
    assert host.protocol.failure is not None and host.protocol.failure.kind == kind
    assert any(isinstance(e, Failed) and e.reason.kind == kind for e in host.events)
    assert not host.protocol.can_send()


def test_no_ok_after_max_attempts_gives_up_while_the_printer_still_talks() -> None:
    host = synced_host(max_attempts=3)
    host.step(">G1 X1")
    for _ in range(3):
        assert host.step("+2.1") == ([1], [])
        host.step("< T:20.00 /0.00 B:20.00 /0.00 @:0 B@:0")
    host.step("+2.1")
    assert host.protocol.failure is not None and host.protocol.failure.kind == "no_ok"


def test_silence_is_counted_from_when_a_line_went_out() -> None:
    """Quiet while nothing waits is not silence: a line sent after a long idle gets its full time."""
    host = synced_host()
    host.step("+60")
    host.step(">G1 X1")
    host.step("+2.1")
    assert host.protocol.failure is None


def test_events_carry_tags_replies_and_reasons() -> None:
    host = synced_host()
    host.protocol.send(b"M105", 7, host.now)
    host.protocol.take_output()
    [ack] = host.protocol.receive("ok T:20.0 /0.0 B:20.0 /0.0 @:0 B@:0", host.now)
    assert isinstance(ack, Acked) and (ack.tag, ack.payload) == (7, b"M105") and ack.reply.startswith("ok T:")
    host.protocol.send(b"G1 X1", 8, host.now)
    host.protocol.take_output()
    [message] = host.protocol.receive("Error:checksum mismatch, Last Line: 1", host.now)
    assert isinstance(message, Message)
    events = host.protocol.receive("Resend: 2", host.now)
    [resending] = [e for e in events if isinstance(e, Resending)]
    assert (resending.n, resending.attempt) == (2, 1) and "checksum mismatch" in resending.why
    assert SYNC_TAG == -1


def test_send_when_it_cannot_is_a_programming_error() -> None:
    host = Host()
    with pytest.raises(RuntimeError, match="can_send"):
        host.protocol.send(b"G28", 1, 0.0)
