"""Marlin's serial line rules: how received bytes become command lines, and which lines are accepted.

Follows Marlin 2.1's ``GCodeQueue::get_serial_commands``: a line ends at CR or LF; ``;`` starts a
comment (a backslash keeps the next character literally); a line is cut at ``MAX_CMD_SIZE``. A line
that starts with ``N`` must carry the next line number (unless it holds ``M110``) and an XOR
checksum after its last ``*``; the first failing check answers ``Error:<reason><last line>``,
``Resend: <last line + 1>`` and ``ok``, and the rest of the receive buffer is dropped. Lines without
``N`` are accepted as they are (hosts send some that way). Everything here is pure.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

MAX_CMD_SIZE = 96
"""Marlin's line buffer: a line keeps at most MAX_CMD_SIZE - 1 characters; the rest is skipped."""

ERR_LINE_NO = "Line Number is not Last Line Number+1, Last Line: "
ERR_CHECKSUM_MISMATCH = "checksum mismatch, Last Line: "
ERR_NO_CHECKSUM = "No Checksum with line number, Last Line: "

_NUMBERED = re.compile(rb"N(\d+) +([^*]*)\*(\d+)")
"""The usual numbered line, ``N<n> <command>*<xor>``: checked on a fast path, Marlin's rules unchanged."""
_EMERGENCY = re.compile(rb" *(?:N[-0-9 ]*)?M *(108|112|410)")
"""Marlin's emergency parser, as a pattern: it acts on a line that starts (after spaces and an
optional line number) with M108, M112 or M410, whatever follows up to the end of the line."""


def split_lines(pending: bytes, data: bytes) -> tuple[list[bytes], bytes]:
    """Complete lines in ``pending + data`` (CR and LF both end one; empty lines dropped) and the rest."""
    buffer = pending + data
    if b"\r" in buffer:
        buffer = buffer.replace(b"\r", b"\n")
    parts = buffer.split(b"\n")
    rest = parts.pop()
    return [part for part in parts if part], rest


def emergency_command(raw: bytes) -> str | None:
    """"M108", "M112" or "M410" when Marlin's emergency parser would act on this received line."""
    found = _EMERGENCY.match(raw)
    return None if found is None else "M" + found.group(1).decode()


def strip_line(raw: bytes) -> bytes:
    """The line as Marlin stores it: comment removed, backslash escapes resolved, cut at MAX_CMD_SIZE."""
    if b"\\" in raw:
        raw = _strip_escaped(raw)
    else:
        cut = raw.find(b";")
        if cut != -1:
            raw = raw[:cut]
    return raw[: MAX_CMD_SIZE - 1]


def _strip_escaped(raw: bytes) -> bytes:
    kept = bytearray()
    escaped = False
    for byte in raw:
        if escaped:
            kept.append(byte)
            escaped = False
        elif byte == 0x5C:  # backslash: keep the next character whatever it is
            escaped = True
        elif byte == 0x3B:  # ';'
            break
        else:
            kept.append(byte)
    return bytes(kept)


def strtol(text: bytes, start: int) -> int:
    """C's ``strtol(text + start, NULL, 10)``: spaces, a sign, digits; 0 when no digit follows."""
    end = len(text)
    i = start
    while i < end and text[i] in b" \t\n\v\f\r":
        i += 1
    sign = 1
    if i < end and text[i] in b"+-":
        sign = -1 if text[i] == 0x2D else 1
        i += 1
    j = i
    while j < end and 0x30 <= text[j] <= 0x39:
        j += 1
    return sign * int(text[i:j]) if j > i else 0


def checksum(data: bytes) -> int:
    """The XOR of every byte: what a host writes after ``*``."""
    value = 0
    for byte in data:
        value ^= byte
    return value


def with_checksum(line_number: int, command: str) -> str:
    """``N<n> <command>*<xor>``, the way hosts number a line (for tests and benchmarks)."""
    body = f"N{line_number} {command}"
    return f"{body}*{checksum(body.encode('latin-1'))}"


def command_text(line: bytes) -> str:
    """What Marlin's parser sees: the line without its ``N`` word and checksum, trailing spaces trimmed."""
    text = line.lstrip(b" ")
    if len(text) > 1 and text[0] == 0x4E and text[1] in b"-0123456789":  # 'N'
        i = 2
        while i < len(text) and 0x30 <= text[i] <= 0x39:
            i += 1
        text = text[i:].lstrip(b" ")
    star = text.find(b"*")
    if star != -1:
        text = text[:star]
    return text.rstrip(b" ").decode("latin-1")


@dataclass(frozen=True, slots=True)
class Accepted:
    """A line that passed the checks: its own line number (None without ``N``) and its command text."""

    number: int | None
    text: str


@dataclass(frozen=True, slots=True)
class Rejected:
    """A line Marlin refuses: the reply lines (Error, Resend, ok)."""

    replies: tuple[str, ...]


class LineNumbers:
    """The last accepted line number and the checks Marlin makes on every numbered line."""

    def __init__(self) -> None:
        self.last = 0

    def check(self, line: bytes) -> Accepted | Rejected | None:
        """Accept or reject one stripped line; None for a line with nothing in it."""
        command = line.lstrip(b" ")
        if not command:
            return None
        if command[0] != 0x4E:  # no 'N': no line number, no checksum required
            return Accepted(None, command_text(command))
        is_m110 = b"M110" in command
        usual = None if is_m110 else _NUMBERED.fullmatch(command)
        if usual is not None:
            number = int(usual.group(1))
            if number != self.last + 1:
                return self._reject(ERR_LINE_NO)
            if int(usual.group(3)) != checksum(command[: usual.start(3) - 1]):
                return self._reject(ERR_CHECKSUM_MISMATCH)
            self.last = number
            return Accepted(number, usual.group(2).rstrip(b" ").decode("latin-1"))
        number_at = 0
        if is_m110:
            second = command.find(b"N", 4)
            if second != -1:
                number_at = second
        number = strtol(command, number_at + 1)
        if number != self.last + 1 and not is_m110:
            return self._reject(ERR_LINE_NO)
        star = command.rfind(b"*")
        if star == -1:
            return self._reject(ERR_NO_CHECKSUM)
        if strtol(command, star + 1) != checksum(command[:star]):
            return self._reject(ERR_CHECKSUM_MISMATCH)
        self.last = number
        own_number = number if number_at == 0 else strtol(command, 1)
        return Accepted(own_number, command_text(command))

    def _reject(self, reason: str) -> Rejected:
        return Rejected((f"Error:{reason}{self.last}", f"Resend: {self.last + 1}", "ok"))
