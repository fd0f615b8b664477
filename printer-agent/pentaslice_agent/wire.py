"""The protocol's vocabulary: a line's wire form and the events the state machine reports."""

from __future__ import annotations

from dataclasses import dataclass
from functools import reduce
from operator import xor

from pentaslice_agent.responses import Response
from pentaslice_contracts.farm import Reason


def checksum(data: bytes) -> int:
    """Marlin's line checksum: the XOR of every byte."""
    return reduce(xor, data, 0)


def numbered(n: int, payload: bytes) -> bytes:
    """The wire form of one line: ``N<n> <payload>*<checksum>\\n``."""
    head = b"N%d %s" % (n, payload)
    return b"%s*%d\n" % (head, checksum(head))


@dataclass(frozen=True, slots=True)
class Acked:
    """The firmware has line ``n`` (executed it or queued it for execution)."""

    n: int
    tag: int
    payload: bytes
    reply: str
    """The ok that answered it (``ok T:..`` for an M105), or the Resend that implied it."""


@dataclass(frozen=True, slots=True)
class Message:
    """Anything else the firmware said: echo, busy, temperatures, command output, host actions."""

    response: Response


@dataclass(frozen=True, slots=True)
class Resending:
    """Line ``n`` goes out again (attempt ``attempt``), because of ``why``."""

    n: int
    attempt: int
    why: str


@dataclass(frozen=True, slots=True)
class Failed:
    reason: Reason


Event = Acked | Message | Resending | Failed
