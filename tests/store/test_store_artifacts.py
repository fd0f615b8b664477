"""DirectoryStore: content addressing, atomic writes (abort, size limit, crash) and byte ranges."""

import hashlib
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pentaslice_contracts import InputError
from pentaslice_store import ArtifactTooLarge, DirectoryStore, S3Store, open_store


def stored_files(root: Path) -> list[Path]:
    """Every file under the store root, partial files included."""
    return sorted(p for p in root.rglob("*") if p.is_file())


def test_key_is_the_sha256_of_the_content_and_names_the_path(tmp_path: Path) -> None:
    store = DirectoryStore(tmp_path)
    data = b"solid\nendsolid\n" * 100
    key = store.put_bytes(data)
    assert key == hashlib.sha256(data).hexdigest()
    assert (tmp_path / key[:2] / key[2:]).read_bytes() == data
    assert store.get_bytes(key) == data
    assert store.exists(key)
    assert store.size(key) == len(data)


def test_same_content_is_stored_once(tmp_path: Path) -> None:
    store = DirectoryStore(tmp_path)
    first = store.put_bytes(b"abc")
    with store.writer() as writer:
        writer.write(b"a")
        writer.write(b"bc")
        second, size = writer.commit()
    assert (first, size) == (second, 3)
    assert stored_files(tmp_path) == [tmp_path / first[:2] / first[2:]]


def test_streamed_write_commits_key_and_size(tmp_path: Path) -> None:
    store = DirectoryStore(tmp_path)
    chunks = [bytes([i]) * 1000 for i in range(50)]
    writer = store.writer(max_bytes=50_000)
    for chunk in chunks:
        writer.write(chunk)
    key, size = writer.commit()
    assert size == 50_000
    assert store.get_bytes(key) == b"".join(chunks)


def test_abort_leaves_nothing(tmp_path: Path) -> None:
    store = DirectoryStore(tmp_path)
    writer = store.writer()
    writer.write(b"x" * 10_000)
    assert len(stored_files(tmp_path)) == 1  # the partial file exists while writing...
    writer.abort()
    assert stored_files(tmp_path) == []  # ...and is gone after abort
    assert store.keys() == []
    writer.abort()  # twice is harmless
    with pytest.raises(ValueError):
        writer.write(b"more")


def test_exception_inside_the_writer_block_aborts(tmp_path: Path) -> None:
    store = DirectoryStore(tmp_path)
    with pytest.raises(RuntimeError), store.writer() as writer:
        writer.write(b"half an upload")
        raise RuntimeError("client went away")
    assert stored_files(tmp_path) == []


def test_size_limit_overflow_raises_and_leaves_nothing(tmp_path: Path) -> None:
    store = DirectoryStore(tmp_path)
    writer = store.writer(max_bytes=1000)
    writer.write(b"a" * 600)
    writer.write(b"a" * 400)  # exactly at the limit is allowed
    with pytest.raises(ArtifactTooLarge) as caught:
        writer.write(b"a")
    assert caught.value.limit == 1000
    assert isinstance(caught.value, InputError)  # a user error: the API answers 4xx (413)
    assert "1000 bytes" in caught.value.reason
    assert stored_files(tmp_path) == []
    with pytest.raises(ValueError):
        writer.commit()


def test_a_process_killed_mid_write_leaves_no_artifact(tmp_path: Path) -> None:
    script = (
        "import os, sys\n"
        "from pentaslice_store import DirectoryStore\n"
        "writer = DirectoryStore(sys.argv[1]).writer()\n"
        "writer.write(b'x' * 100_000)\n"
        "os._exit(9)\n"
    )
    subprocess.run([sys.executable, "-c", script, str(tmp_path)], check=False, timeout=30)
    store = DirectoryStore(tmp_path)
    assert store.keys() == []
    assert [p.suffix for p in stored_files(tmp_path)] == [".part"]
    assert store.sweep_temp(older_than_s=3600) == 0  # a fresh partial file may still be in use
    assert store.sweep_temp(older_than_s=0) == 1
    assert stored_files(tmp_path) == []


def test_missing_and_malformed_keys(tmp_path: Path) -> None:
    store = DirectoryStore(tmp_path / "store")
    (tmp_path / "secret").write_bytes(b"not an artifact")
    missing = hashlib.sha256(b"nothing").hexdigest()
    for key in (missing, "../secret", "../../secret", "ab", missing.upper()):
        assert not store.exists(key)
        with pytest.raises(KeyError):
            store.get_bytes(key)
        with pytest.raises(KeyError):
            store.size(key)
        with pytest.raises(KeyError):
            store.iter_range(key)
        store.delete(key)  # deleting what is not there is not an error
    assert (tmp_path / "secret").exists()


def test_delete(tmp_path: Path) -> None:
    store = DirectoryStore(tmp_path)
    key = store.put_bytes(b"gone soon")
    store.delete(key)
    assert not store.exists(key)
    store.delete(key)


@settings(max_examples=60, deadline=None)
@given(
    data=st.binary(min_size=0, max_size=3000),
    start=st.integers(min_value=-10, max_value=3100),
    length=st.one_of(st.none(), st.integers(min_value=-10, max_value=3100)),
    chunk=st.integers(min_value=1, max_value=700),
)
def test_iter_range_matches_slicing(
    tmp_path_factory: pytest.TempPathFactory, data: bytes, start: int, length: int | None, chunk: int
) -> None:
    store = DirectoryStore(tmp_path_factory.getbasetemp() / "ranges")
    key = store.put_bytes(data)
    end = None if length is None else start + length
    pieces = list(store.iter_range(key, start, end, chunk=chunk))
    first = max(0, start)
    stop = len(data) if end is None else max(0, min(end, len(data)))
    assert b"".join(pieces) == (data[first:stop] if first < stop else b"")
    assert all(0 < len(p) <= chunk for p in pieces)


def test_open_store_urls(tmp_path: Path) -> None:
    plain = open_store(str(tmp_path / "a"))
    assert isinstance(plain, DirectoryStore) and plain.root == tmp_path / "a"
    as_file_url = open_store(f"file://{tmp_path / 'b'}")
    assert isinstance(as_file_url, DirectoryStore) and as_file_url.root == tmp_path / "b"
    s3 = open_store("s3://bucket/some/prefix?endpoint_url=http://127.0.0.1:1&region=us-east-1")
    assert isinstance(s3, S3Store)
    assert (s3.bucket, s3.prefix) == ("bucket", "some/prefix")
    assert s3.object_name("0" * 64) == "some/prefix/" + "0" * 64
    with pytest.raises(ValueError, match="ftp"):
        open_store("ftp://host/path")
    with pytest.raises(ValueError, match="bucket"):
        open_store("s3:///prefix")
