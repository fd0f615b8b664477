"""HTTP ``Range: bytes=`` parsing (RFC 9110 section 14) for artifact downloads: one range or none."""

from __future__ import annotations

import re
from dataclasses import dataclass

_SPEC = re.compile(r"^\s*(\d*)\s*-\s*(\d*)\s*$")


class UnsatisfiableRange(ValueError):
    """Every range of the header lies past the end of the content (answer 416)."""


@dataclass(frozen=True)
class ByteRange:
    start: int
    end: int
    """Exclusive."""

    @property
    def length(self) -> int:
        return self.end - self.start

    def content_range(self, size: int) -> str:
        return f"bytes {self.start}-{self.end - 1}/{size}"


def parse_range(header: str | None, size: int) -> ByteRange | None:
    """The single byte range ``header`` asks of content of ``size`` bytes, or None to send it whole.

    A missing or malformed header, another unit, or several ranges answer None: the server may
    ignore Range (RFC 9110 14.2), and one whole body is simpler for clients than multipart/byteranges.
    Raises UnsatisfiableRange when the one range starts at or after ``size`` (or asks a suffix of 0).
    """
    if header is None:
        return None
    unit, _, specs = header.partition("=")
    if unit.strip().lower() != "bytes" or not specs or "," in specs:
        return None
    match = _SPEC.match(specs)
    if match is None:
        return None
    first, last = match.groups()
    if not first and not last:
        return None
    if not first:
        suffix = int(last)
        if suffix == 0 or size == 0:
            raise UnsatisfiableRange(f"suffix range of {suffix} bytes on {size} bytes")
        return ByteRange(max(0, size - suffix), size)
    start = int(first)
    end = size if not last else int(last) + 1
    if last and end <= start:
        return None  # "bytes=5-2" is invalid syntax: ignore it
    if start >= size:
        raise UnsatisfiableRange(f"range starts at byte {start} of {size}")
    return ByteRange(start, min(end, size))
