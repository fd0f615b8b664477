"""Content-addressed artifact store: the key of an artifact is the sha256 hex digest of its bytes.

Stage outputs and uploads live here, never on the broker: tasks pass keys. Because a key names its
content, writing the same bytes twice is harmless (a redelivered task rewrites nothing new), and a
write is atomic: the bytes go to a temporary file that is renamed into place only when complete.
"""

from __future__ import annotations

import hashlib
import os
import re
import time
import uuid
from collections.abc import Iterator
from pathlib import Path
from types import TracebackType
from typing import IO, BinaryIO, Protocol
from urllib.parse import parse_qs, unquote, urlparse

from pentaslice_contracts import InputError

KEY_PATTERN = re.compile(r"^[0-9a-f]{64}$")
DEFAULT_CHUNK = 1 << 20


class ArtifactTooLarge(InputError):
    """An upload went past the size limit; nothing of it was kept (the API answers 413)."""

    def __init__(self, limit: int) -> None:
        super().__init__(f"the file is larger than the limit of {limit} bytes ({limit / 1e6:.0f} MB)")
        self.limit = limit


class ArtifactWriter(Protocol):
    """Incremental write of one artifact (a streamed upload)."""

    def write(self, chunk: bytes) -> None:
        """Append ``chunk``; past ``max_bytes`` abort and raise ArtifactTooLarge."""

    def commit(self) -> tuple[str, int]:
        """Make the artifact visible atomically and return (key, size in bytes)."""

    def abort(self) -> None:
        """Drop the partial data; nothing half-written remains. Safe to call twice."""


class ArtifactStore(Protocol):
    def writer(self, max_bytes: int | None = None) -> ArtifactWriter: ...

    def put_bytes(self, data: bytes) -> str: ...

    def get_bytes(self, key: str) -> bytes:
        """The artifact's bytes; KeyError when there is no such artifact."""

    def exists(self, key: str) -> bool: ...

    def size(self, key: str) -> int:
        """Size in bytes; KeyError when missing."""

    def iter_range(
        self, key: str, start: int = 0, end: int | None = None, chunk: int = DEFAULT_CHUNK
    ) -> Iterator[bytes]:
        """Bytes ``start`` up to ``end`` (exclusive, clamped to the size) in pieces of ``chunk`` bytes."""

    def delete(self, key: str) -> None:
        """Remove the artifact; no error when it is already gone."""


def is_key(key: str) -> bool:
    """True for a well-formed artifact key (64 lowercase hex digits); anything else names no artifact."""
    return bool(KEY_PATTERN.match(key))


def clamp_range(size: int, start: int, end: int | None) -> tuple[int, int]:
    """(start, end) clamped to ``0..size`` with ``start <= end``."""
    stop = size if end is None else max(0, min(end, size))
    return min(max(0, start), stop), stop


class HashingWriter:
    """What every ArtifactWriter shares: the size limit, the running digest, one commit or abort.

    Subclasses write chunks to ``sink`` and say how a finished file is published under its key
    (``_publish``) or thrown away (``_discard``).
    """

    def __init__(self, sink: IO[bytes], max_bytes: int | None) -> None:
        self._sink = sink
        self._max_bytes = max_bytes
        self._hash = hashlib.sha256()
        self._size = 0
        self._done = False

    def write(self, chunk: bytes) -> None:
        if self._done:
            raise ValueError("write() after commit() or abort()")
        if self._max_bytes is not None and self._size + len(chunk) > self._max_bytes:
            self.abort()
            raise ArtifactTooLarge(self._max_bytes)
        self._sink.write(chunk)
        self._hash.update(chunk)
        self._size += len(chunk)

    def commit(self) -> tuple[str, int]:
        if self._done:
            raise ValueError("commit() after commit() or abort()")
        self._done = True
        key = self._hash.hexdigest()
        self._publish(key)
        return key, self._size

    def abort(self) -> None:
        self._done = True
        self._discard()

    def _publish(self, key: str) -> None:
        raise NotImplementedError

    def _discard(self) -> None:
        raise NotImplementedError

    def __enter__(self) -> HashingWriter:
        return self

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        if not self._done:
            self.abort()


class _DirectoryWriter(HashingWriter):
    def __init__(self, store: DirectoryStore, max_bytes: int | None) -> None:
        self._store = store
        self._temp = store.temp_dir / f"{uuid.uuid4().hex}.part"
        super().__init__(open(self._temp, "xb"), max_bytes)  # noqa: SIM115 - kept open across write() calls

    def _publish(self, key: str) -> None:
        try:
            self._sink.flush()
            os.fsync(self._sink.fileno())
            self._sink.close()
            final = self._store.path_of(key)
            if final.exists():
                self._temp.unlink()  # same key, same bytes: the stored copy stands
            else:
                final.parent.mkdir(exist_ok=True)
                os.replace(self._temp, final)
                _fsync_dir(final.parent)
        except BaseException:
            self._discard()
            raise

    def _discard(self) -> None:
        self._sink.close()
        self._temp.unlink(missing_ok=True)


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


class DirectoryStore:
    """Artifacts as files ``root/ab/cdef...`` (the first two hex digits name a sub-directory).

    Partial writes live in ``root/tmp`` on the same file system, so the final ``os.replace`` is atomic.
    """

    def __init__(self, root: Path) -> None:
        self.root = Path(root)
        self.temp_dir = self.root / "tmp"
        self.temp_dir.mkdir(parents=True, exist_ok=True)

    def __repr__(self) -> str:
        return f"DirectoryStore({str(self.root)!r})"

    def path_of(self, key: str) -> Path:
        """Where artifact ``key`` lives; KeyError for a malformed key (no path outside the root)."""
        if not is_key(key):
            raise KeyError(key)
        return self.root / key[:2] / key[2:]

    def writer(self, max_bytes: int | None = None) -> _DirectoryWriter:
        return _DirectoryWriter(self, max_bytes)

    def put_bytes(self, data: bytes) -> str:
        with self.writer() as writer:
            writer.write(data)
            key, _ = writer.commit()
        return key

    def get_bytes(self, key: str) -> bytes:
        try:
            return self.path_of(key).read_bytes()
        except FileNotFoundError:
            raise KeyError(key) from None

    def exists(self, key: str) -> bool:
        return is_key(key) and self.path_of(key).is_file()

    def size(self, key: str) -> int:
        try:
            return self.path_of(key).stat().st_size
        except FileNotFoundError:
            raise KeyError(key) from None

    def iter_range(
        self, key: str, start: int = 0, end: int | None = None, chunk: int = DEFAULT_CHUNK
    ) -> Iterator[bytes]:
        try:
            handle = self.path_of(key).open("rb")
        except FileNotFoundError:
            raise KeyError(key) from None
        return _read_range(handle, start, end, chunk)

    def delete(self, key: str) -> None:
        if is_key(key):
            self.path_of(key).unlink(missing_ok=True)

    def keys(self) -> list[str]:
        """Every stored key (for tests and maintenance; walks the directory)."""
        return sorted(p.parent.name + p.name for p in self.root.glob("??/*") if is_key(p.parent.name + p.name))

    def sweep_temp(self, older_than_s: float = 3600.0) -> int:
        """Remove partial files left by a process that died mid-write; returns how many were removed."""
        cutoff = time.time() - older_than_s
        removed = 0
        for path in self.temp_dir.glob("*.part"):
            try:
                if path.stat().st_mtime < cutoff:
                    path.unlink()
                    removed += 1
            except FileNotFoundError:
                continue
        return removed


def _read_range(handle: BinaryIO, start: int, end: int | None, chunk: int) -> Iterator[bytes]:
    # the file is opened eagerly (so a missing key fails at the call), read lazily here
    with handle:
        size = os.fstat(handle.fileno()).st_size
        position, stop = clamp_range(size, start, end)
        handle.seek(position)
        while position < stop:
            piece = handle.read(min(chunk, stop - position))
            if not piece:
                return
            position += len(piece)
            yield piece


def open_store(url: str) -> ArtifactStore:
    """The artifact store named by ``url``.

    ``/path`` or ``file:///path`` -> DirectoryStore; ``s3://bucket/prefix`` -> S3Store (boto3 finds the
    credentials as usual; ``?endpoint_url=http://host:9000&region=...`` selects an S3-compatible server).
    """
    parsed = urlparse(url)
    if parsed.scheme in ("", "file"):
        path = unquote(parsed.path if parsed.scheme == "file" else url)
        if not path:
            raise ValueError(f"artifact store url {url!r} names no directory")
        return DirectoryStore(Path(path).expanduser())
    if parsed.scheme == "s3":
        query = {name: values[-1] for name, values in parse_qs(parsed.query).items()}
        if not parsed.netloc:
            raise ValueError(f"artifact store url {url!r} names no bucket")
        return S3Store(
            parsed.netloc,
            parsed.path.strip("/"),
            endpoint_url=query.get("endpoint_url"),
            region=query.get("region"),
        )
    raise ValueError(f"artifact store url {url!r}: use a directory path, file:///path or s3://bucket/prefix")


# S3Store lives in its own module (it needs the helpers above); importing it here costs no boto3 import.
from pentaslice_store.s3 import S3Store  # noqa: E402

__all__ = [
    "ArtifactStore",
    "ArtifactTooLarge",
    "ArtifactWriter",
    "DirectoryStore",
    "S3Store",
    "clamp_range",
    "is_key",
    "open_store",
]
