"""The one I/O seam between the agent and a printer: ``Transport.open() -> Link``.

Like httpx's ``BaseTransport.handle_request``, one method stands for "the port": everything above it
(protocol, job, watchdogs, streamer) only sees a ``Link``, three calls on raw bytes, so a printer on
a serial port, a pty (the virtual printer) or a TCP bridge are one line of difference. Reconnecting
is opening again. A link that fails (unplugged, EOF, I/O error) raises ``LinkClosed``, whatever the
cause underneath: the streamer turns it into an ``interrupted`` print.

``SerialTransport`` uses pyserial's ``serial_for_url`` (a device path, a pty path, ``rfc2217://``,
``socket://``). Reading is chunked: one ``select`` and one ``read`` of whatever has arrived, never a
syscall per byte, and the caller splits lines itself.
"""

from __future__ import annotations

import contextlib
import os
import select
import time
from typing import Protocol

import serial  # pyserial ships no type hints (mypy config ignores them)

WRITE_TIMEOUT_S = 10.0


class LinkClosed(Exception):
    """The printer's port is gone; ``str()`` says what happened."""


class Link(Protocol):
    def read(self, timeout_s: float) -> bytes:
        """What has arrived, waiting up to ``timeout_s`` for the first byte; ``b""`` when nothing came."""
        ...

    def write(self, data: bytes) -> None:
        """All of ``data``, in order (safe to call from another thread than ``read``'s)."""
        ...

    def close(self) -> None: ...


class Transport(Protocol):
    def open(self) -> Link:
        """A fresh connection to the printer; raises ``LinkClosed`` when it cannot be opened."""
        ...


class SerialTransport:
    """A printer on a serial port (or anything pyserial's ``serial_for_url`` opens)."""

    def __init__(self, port: str, baud: int = 250000) -> None:
        self.port = port
        self.baud = baud

    def open(self) -> SerialLink:
        try:
            port = serial.serial_for_url(
                self.port, baudrate=self.baud, timeout=0, write_timeout=WRITE_TIMEOUT_S, exclusive=True
            )
        except (serial.SerialException, OSError, ValueError) as error:
            raise LinkClosed(f"cannot open {self.port}: {error}") from error
        return SerialLink(port)


class SerialLink:
    """A pyserial port. On POSIX ports with a file descriptor the reads and writes go straight to it
    (select + os.read/os.write: two syscalls per chunk); elsewhere through pyserial's calls."""

    def __init__(self, port: serial.SerialBase) -> None:
        self._port = port
        self._fd: int | None = None
        if os.name == "posix" and hasattr(port, "fileno"):
            try:
                self._fd = port.fileno()
            except (serial.SerialException, OSError, AttributeError):
                self._fd = None

    def read(self, timeout_s: float) -> bytes:
        fd = self._fd
        if fd is None:
            return self._read_portable(timeout_s)
        try:
            ready, _, _ = select.select([fd], [], [], timeout_s)
            if not ready:
                return b""
            data = os.read(fd, 65536)
        except BlockingIOError:
            return b""
        except (OSError, ValueError) as error:
            raise LinkClosed(f"reading {self._port.port}: {error}") from error
        if not data:
            raise LinkClosed(f"{self._port.port} reports data but gives none: the printer went away")
        return data

    def _read_portable(self, timeout_s: float) -> bytes:
        try:
            waiting = self._port.in_waiting
            if not waiting:
                self._port.timeout = timeout_s
                first = self._port.read(1)
                self._port.timeout = 0
                if not first:
                    return b""
                waiting = self._port.in_waiting
                return bytes(first + self._port.read(waiting)) if waiting else bytes(first)
            return bytes(self._port.read(waiting))
        except (serial.SerialException, OSError) as error:
            raise LinkClosed(f"reading {self._port.port}: {error}") from error

    def write(self, data: bytes) -> None:
        fd = self._fd
        try:
            if fd is None:
                self._port.write(data)
                return
            view = memoryview(data)
            deadline: float | None = None
            while view:
                try:
                    written = os.write(fd, view)
                except BlockingIOError:  # the port's output buffer is full: the printer is not reading
                    now = time.monotonic()
                    deadline = deadline or now + WRITE_TIMEOUT_S
                    if now > deadline:
                        raise LinkClosed(f"{self._port.port} took no bytes for {WRITE_TIMEOUT_S:g} s") from None
                    select.select([], [fd], [], 0.5)
                    continue
                view = view[written:]
        except (serial.SerialException, OSError, ValueError) as error:
            raise LinkClosed(f"writing {self._port.port}: {error}") from error

    def close(self) -> None:
        with contextlib.suppress(serial.SerialException, OSError):  # a port that is already gone
            self._port.close()
