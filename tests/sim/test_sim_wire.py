"""Marlin's serial line rules, table-tested: checksums, line numbers, resend answers, comments, e-stop."""

from __future__ import annotations

from functools import reduce

import pytest

from pentaslice_sim.wire import (
    MAX_CMD_SIZE,
    Accepted,
    LineNumbers,
    Rejected,
    checksum,
    command_text,
    emergency_command,
    split_lines,
    strip_line,
    strtol,
    with_checksum,
)


def xor(text: str) -> int:
    return reduce(lambda a, b: a ^ b, text.encode(), 0)


@pytest.mark.parametrize("body", ["N0 M110 N0", "N1 G28", "N12345 G1 X10.5 Y-3 E0.01234 F1800", "N7 M117 hello world"])
def test_checksum_is_the_xor_of_every_byte(body: str) -> None:
    assert checksum(body.encode()) == xor(body)
    assert with_checksum(int(body.split()[0][1:]), body.split(" ", 1)[1]) == f"{body}*{xor(body)}"


def test_known_checksum() -> None:
    # the RepRap wiki's example of a numbered, checksummed line
    assert with_checksum(3, "T0") == "N3 T0*57"


def numbered(last: int) -> LineNumbers:
    lines = LineNumbers()
    lines.last = last
    return lines


def resend(error: str, last: int) -> Rejected:
    return Rejected((f"Error:{error}, Last Line: {last}", f"Resend: {last + 1}", "ok"))


LINE_CASES = [
    # (last line, received, verdict, last line afterwards)
    (0, with_checksum(1, "G28"), Accepted(1, "G28"), 1),
    (41, with_checksum(42, "G1 X1 Y2"), Accepted(42, "G1 X1 Y2"), 42),
    (41, "  " + with_checksum(42, "G1 X1"), Accepted(42, "G1 X1"), 42),
    (5, with_checksum(7, "G1 X1"), resend("Line Number is not Last Line Number+1", 5), 5),
    (5, with_checksum(5, "G1 X1"), resend("Line Number is not Last Line Number+1", 5), 5),
    (5, "N6 G1 X1*0", resend("checksum mismatch", 5), 5),
    (5, "N6 G1 X1", resend("No Checksum with line number", 5), 5),
    # the line number is checked before the checksum, as Marlin does
    (5, "N9 G1 X1*0", resend("Line Number is not Last Line Number+1", 5), 5),
    # without N nothing is checked (hosts send M105 and M112 this way); the parser drops a checksum
    (5, "M105", Accepted(None, "M105"), 5),
    (5, "G1 X1*99", Accepted(None, "G1 X1"), 5),
    # M110 sets the line number whatever it was: the number after M110's own N wins
    (5, with_checksum(0, "M110 N0"), Accepted(0, "M110 N0"), 0),
    (5, with_checksum(3, "M110 N100"), Accepted(3, "M110 N100"), 100),
    (5, with_checksum(77, "M110"), Accepted(77, "M110"), 77),
    (5, "N0 M110 N0*1", resend("checksum mismatch", 5), 5),
    # odd but legal spellings: no space after the number, spaces before the checksum
    (0, "N1G28*" + str(xor("N1G28")), Accepted(1, "G28"), 1),
    (0, "N1 G28 *" + str(xor("N1 G28 ")), Accepted(1, "G28"), 1),
]


@pytest.mark.parametrize(("last", "received", "verdict", "after"), LINE_CASES)
def test_line_numbers_and_checksums(last: int, received: str, verdict: Accepted | Rejected, after: int) -> None:
    lines = numbered(last)
    assert lines.check(strip_line(received.encode())) == verdict
    assert lines.last == after


def test_empty_and_comment_lines_are_nothing() -> None:
    lines = LineNumbers()
    assert lines.check(strip_line(b"   ")) is None
    assert lines.check(strip_line(b"; just a comment")) is None


@pytest.mark.parametrize(
    ("raw", "stored"),
    [
        (b"G1 X1 ; move", b"G1 X1 "),
        (b"M117 a\\;b ; c", b"M117 a;b "),
        (b"G1 X" + b"1" * 200, (b"G1 X" + b"1" * 200)[: MAX_CMD_SIZE - 1]),
    ],
)
def test_stored_line(raw: bytes, stored: bytes) -> None:
    assert strip_line(raw) == stored


def test_overlong_numbered_line_loses_its_checksum_like_in_marlin() -> None:
    long = with_checksum(1, "M117 " + "x" * 120)
    assert LineNumbers().check(strip_line(long.encode())) == resend("No Checksum with line number", 0)


@pytest.mark.parametrize(
    ("line", "text"),
    [(b"N12 G1 X1 *33", "G1 X1"), (b"  N-3 M105", "M105"), (b"NOPE", "NOPE"), (b"M117 hi there*5", "M117 hi there")],
)
def test_command_text(line: bytes, text: str) -> None:
    assert command_text(line) == text


@pytest.mark.parametrize(
    ("raw", "command"),
    [
        (b"M112", "M112"),
        (b"N5 M112*33", "M112"),
        (b"  M 112", "M112"),
        (b"N12 M108", "M108"),
        (b"M410", "M410"),
        (b"M1120", "M112"),  # Marlin's state machine only looks at the start
        (b"; M112", None),
        (b"G1 M112", None),
        (b"M11", None),
        (b"m112", None),  # the emergency parser is case-sensitive
    ],
)
def test_emergency_parser(raw: bytes, command: str | None) -> None:
    assert emergency_command(raw) == command


@pytest.mark.parametrize(
    ("pending", "data", "lines", "rest"),
    [
        (b"", b"G28\n", [b"G28"], b""),
        (b"", b"G28\r\nM105\r\n", [b"G28", b"M105"], b""),
        (b"G", b"28\rM10", [b"G28"], b"M10"),
        (b"", b"\n\n\n", [], b""),
    ],
)
def test_split_lines(pending: bytes, data: bytes, lines: list[bytes], rest: bytes) -> None:
    assert split_lines(pending, data) == (lines, rest)


@pytest.mark.parametrize(("text", "value"), [(b"N12", 12), (b"N  7x", 7), (b"N-4", -4), (b"Nx", 0), (b"N", 0)])
def test_strtol(text: bytes, value: int) -> None:
    assert strtol(text, 1) == value
