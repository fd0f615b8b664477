"""A minimal serial host for the simulator tests: opens the pty like a host opens a port (raw), writes
lines and reads answer lines with timeouts. Standard library only, so the tests need no pyserial."""

from __future__ import annotations

import os
import select
import time
import tty
from types import TracebackType

from pentaslice_sim import with_checksum


class HostClosed(Exception):
    """The printer side of the pty went away (the simulator closed it)."""


class PtyHost:
    def __init__(self, port: str) -> None:
        self.fd = os.open(port, os.O_RDWR | os.O_NOCTTY)
        tty.setraw(self.fd)
        self._buffer = b""

    def __enter__(self) -> PtyHost:
        return self

    def __exit__(self, *exc: type[BaseException] | BaseException | TracebackType | None) -> None:
        self.close()

    def close(self) -> None:
        if self.fd >= 0:
            os.close(self.fd)
            self.fd = -1

    def send(self, line: str) -> None:
        os.write(self.fd, line.encode("latin-1") + b"\n")

    def send_numbered(self, number: int, command: str) -> None:
        self.send(with_checksum(number, command))

    def read_raw(self, timeout_s: float) -> bytes:
        """Whatever arrives within the timeout (at least one read), unchanged."""
        ready, _, _ = select.select([self.fd], [], [], timeout_s)
        if not ready:
            return b""
        try:
            data = os.read(self.fd, 65536)
        except OSError as exc:  # EIO: the master side was closed
            raise HostClosed(str(exc)) from exc
        if not data:
            raise HostClosed("end of file")
        return data

    def line(self, timeout_s: float = 5.0) -> str:
        """The next answer line; TimeoutError when none comes in time."""
        deadline = time.monotonic() + timeout_s
        while b"\n" not in self._buffer:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"no line within {timeout_s} s (have {self._buffer!r})")
            self._buffer += self.read_raw(left)
        line, _, self._buffer = self._buffer.partition(b"\n")
        return line.decode("latin-1")

    def until_ok(self, timeout_s: float = 5.0) -> list[str]:
        """Answer lines up to and including the next one starting with ``ok``."""
        lines = [self.line(timeout_s)]
        while not lines[-1].startswith("ok"):
            lines.append(self.line(timeout_s))
        return lines

    def silent_for(self, seconds: float) -> bool:
        """True when nothing at all arrives for ``seconds``."""
        if self._buffer:
            return False
        data = self.read_raw(seconds)
        self._buffer += data
        return not data

    def command(self, number: int, command: str, timeout_s: float = 5.0) -> list[str]:
        """Send one numbered line and return its answers up to its ok."""
        self.send_numbered(number, command)
        return self.until_ok(timeout_s)
