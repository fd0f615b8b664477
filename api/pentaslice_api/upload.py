"""Streaming multipart/form-data upload: the file goes straight into an ArtifactWriter.

Starlette's ``request.form()`` would spool the whole file first; here python-multipart's streaming
parser is fed from ``request.stream()``, file bytes are handed to the writer in large chunks from a
worker thread (hashing and disk writes release the GIL), and every refusal (size, format, fields)
happens as soon as the offending byte has arrived. The caller aborts the writer on any exception.
"""

from __future__ import annotations

import asyncio
import contextlib
import re
from collections.abc import Callable
from dataclasses import dataclass, field

import anyio.to_thread
from python_multipart.exceptions import FormParserError
from python_multipart.multipart import MultipartParser, parse_options_header
from starlette.requests import ClientDisconnect, Request

from pentaslice_api.problems import FieldProblem, ProblemError
from pentaslice_contracts.formats import SNIFF_BYTES
from pentaslice_store.artifacts import ArtifactWriter

FLUSH_BYTES = 4 * 1024 * 1024
"""File bytes gathered before one ``writer.write`` call (one thread hop per 4 MiB)."""
FIELD_LIMITS = {"settings": 64 * 1024, "printer": 256, "mode": 64}
FORM_OVERHEAD_BYTES = sum(FIELD_LIMITS.values()) + 64 * 1024
"""Room for the fields and part headers on top of the file when checking Content-Length."""
_UNSAFE_NAME = re.compile(r"[\x00-\x1f\x7f/\\]")


@dataclass
class Upload:
    filename: str = "upload"
    size: int = 0
    fields: dict[str, str] = field(default_factory=dict)
    has_file: bool = False


def _too_large(limit: int) -> ProblemError:
    return ProblemError(
        413, f"the upload is larger than the limit of {limit} bytes", kind="upload-too-large", title="Upload too large"
    )


def clean_filename(raw: bytes) -> str:
    """The last path component of a client's file name, without control characters, at most 200 chars."""
    name = raw.decode("utf-8", errors="replace").replace("\\", "/").rsplit("/", 1)[-1]
    name = _UNSAFE_NAME.sub("_", name).strip().strip(".") or "upload"
    return name[-200:]


def multipart_boundary(content_type: str | None) -> bytes:
    """The boundary of a ``multipart/form-data`` Content-Type; 415 for any other body."""
    kind, options = parse_options_header(content_type or "")
    if kind != b"multipart/form-data":
        shown = kind.decode("latin-1") or "none"
        raise ProblemError(
            415, f"send the model as multipart/form-data (Content-Type was {shown})", kind="unsupported-media-type"
        )
    boundary = options.get(b"boundary", b"")
    if not boundary or len(boundary) > 200:
        raise ProblemError(400, "the multipart/form-data Content-Type has no valid boundary", kind="malformed-body")
    return boundary


def check_content_length(request: Request, limit: int) -> None:
    """Refuse at once a body that announces more than the file limit plus the form's overhead."""
    announced = request.headers.get("content-length")
    if announced is not None and announced.isdigit() and int(announced) > limit + FORM_OVERHEAD_BYTES:
        refusal = _too_large(limit)
        refusal.headers["Connection"] = "close"
        raise refusal


class _FormCollector:
    """python-multipart callbacks: gathers fields, buffers file bytes, calls the two checks."""

    def __init__(
        self, limit: int, on_field: Callable[[str, str], None], on_head: Callable[[str, bytes], None]
    ) -> None:
        self.limit = limit
        self.on_field = on_field
        self.on_head = on_head
        self.upload = Upload()
        self.pending = bytearray()
        self.ended = False
        self._head = bytearray()
        self._head_checked = False
        self._headers: dict[str, str] = {}
        self._header_name = bytearray()
        self._header_value = bytearray()
        self._part: str | None = None
        self._value = bytearray()

    def callbacks(self) -> dict[str, Callable[..., None]]:
        return {
            "on_part_begin": self._part_begin,
            "on_header_field": lambda data, start, end: self._header_name.extend(data[start:end]),
            "on_header_value": lambda data, start, end: self._header_value.extend(data[start:end]),
            "on_header_end": self._header_end,
            "on_headers_finished": self._headers_finished,
            "on_part_data": self._part_data,
            "on_part_end": self._part_end,
            "on_end": self._end,
        }

    def take(self) -> bytes:
        chunk = bytes(self.pending)
        self.pending.clear()
        return chunk

    def _part_begin(self) -> None:
        self._headers = {}
        self._part = None
        self._value.clear()

    def _header_end(self) -> None:
        name = self._header_name.decode("latin-1").strip().lower()
        self._headers[name] = self._header_value.decode("latin-1").strip()
        self._header_name.clear()
        self._header_value.clear()

    def _headers_finished(self) -> None:
        disposition, options = parse_options_header(self._headers.get("content-disposition", ""))
        name = options.get(b"name", b"").decode("latin-1")
        if disposition != b"form-data" or not name:
            raise _form_problem("form", "every part needs Content-Disposition: form-data with a name")
        if name != "file" and name not in FIELD_LIMITS:
            allowed = "file, " + ", ".join(FIELD_LIMITS)
            raise _form_problem(name, f"unknown form field '{name}'", allowed)
        if (name == "file" and self.upload.has_file) or name in self.upload.fields:
            raise _form_problem(name, f"the form field '{name}' is given twice")
        self._part = name
        if name == "file":
            self.upload.has_file = True
            self.upload.filename = clean_filename(options.get(b"filename", b"upload"))

    def _part_data(self, data: bytes, start: int, end: int) -> None:
        if self._part == "file":
            self.upload.size += end - start
            if self.upload.size > self.limit:
                raise _too_large(self.limit)
            self.pending.extend(memoryview(data)[start:end])
            if not self._head_checked and len(self._head) < SNIFF_BYTES:
                self._head.extend(memoryview(data)[start : min(end, start + SNIFF_BYTES - len(self._head))])
                if len(self._head) >= SNIFF_BYTES:
                    self._check_head()
        elif self._part is not None:
            self._value.extend(memoryview(data)[start:end])
            if len(self._value) > FIELD_LIMITS[self._part]:
                raise _form_problem(self._part, f"longer than {FIELD_LIMITS[self._part]} bytes")

    def _part_end(self) -> None:
        if self._part == "file":
            self._check_head()
        elif self._part is not None:
            try:
                value = self._value.decode("utf-8")
            except UnicodeDecodeError:
                raise _form_problem(self._part, "not valid UTF-8 text") from None
            self.upload.fields[self._part] = value
            self.on_field(self._part, value)
        self._part = None

    def _check_head(self) -> None:
        if not self._head_checked:
            self._head_checked = True
            self.on_head(self.upload.filename, bytes(self._head))

    def _end(self) -> None:
        self.ended = True


class _WritePipe:
    """Writes chunks from a thread while the event loop parses the next ones (one write in flight).

    Hashing and disk writes release the GIL, so on two cores parsing and writing overlap. Every
    exit path waits for the write in flight, so the caller may abort the writer safely.
    """

    def __init__(self, writer: ArtifactWriter) -> None:
        self._writer = writer
        self._in_flight: asyncio.Future[None] | None = None

    async def write(self, chunk: bytes) -> None:
        await self.drain()
        self._in_flight = asyncio.get_running_loop().run_in_executor(None, self._writer.write, chunk)

    async def drain(self) -> None:
        in_flight, self._in_flight = self._in_flight, None
        if in_flight is not None:
            await in_flight

    async def settle(self) -> None:
        """Wait for the write in flight, whatever it ends with (the caller is failing with its own error)."""
        in_flight, self._in_flight = self._in_flight, None
        if in_flight is not None:
            with contextlib.suppress(BaseException):
                await asyncio.shield(in_flight)


def _form_problem(name: str, message: str, allowed: str | None = None) -> ProblemError:
    return ProblemError(
        422,
        f"{name}: {message}",
        kind="invalid-form",
        errors=[FieldProblem(field=name, message=message, allowed=allowed)],
    )


async def _pump(request: Request, parser: MultipartParser, collector: _FormCollector, pipe: _WritePipe) -> None:
    """Feed the body to the parser and the file bytes to the writer, turning failures into problems."""
    try:
        async for chunk in request.stream():
            parser.write(chunk)
            if len(collector.pending) >= FLUSH_BYTES:
                await pipe.write(collector.take())
        await pipe.drain()
    except ProblemError as exc:
        # Refused mid-body: closing the connection stops the client from sending the rest
        # (uvicorn would otherwise read and discard it all to keep the connection alive).
        exc.headers["Connection"] = "close"
        raise
    except FormParserError as exc:
        raise ProblemError(400, f"malformed multipart body: {exc}", kind="malformed-body") from None
    except ClientDisconnect:
        detail = "the client closed the connection before the upload ended"
        raise ProblemError(400, detail, kind="malformed-body") from None


async def receive_upload(
    request: Request,
    writer: ArtifactWriter,
    limit: int,
    on_field: Callable[[str, str], None],
    on_head: Callable[[str, bytes], None],
) -> Upload:
    """Parse the multipart body of ``request``, writing the ``file`` part into ``writer``.

    ``on_field(name, value)`` runs as each text field ends and ``on_head(filename, head)`` once the
    first SNIFF_BYTES of the file (or all of a shorter file) have arrived; either may raise
    ProblemError to refuse at once. Does not commit the writer.
    """
    boundary = multipart_boundary(request.headers.get("content-type"))
    collector = _FormCollector(limit, on_field, on_head)
    parser = MultipartParser(boundary, collector.callbacks())  # type: ignore[arg-type]
    pipe = _WritePipe(writer)
    try:
        await _pump(request, parser, collector, pipe)
    except BaseException:
        await pipe.settle()
        raise
    if not collector.ended:
        raise ProblemError(400, "the multipart body ends before its closing boundary", kind="malformed-body")
    if collector.pending:
        await anyio.to_thread.run_sync(writer.write, collector.take())
    if not collector.upload.has_file:
        raise _form_problem("file", "the form has no 'file' part: attach the model as 'file'")
    return collector.upload
