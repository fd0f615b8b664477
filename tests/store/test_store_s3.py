"""S3Store against a real S3-compatible HTTP server on loopback (moto's server mode), not AWS."""

import hashlib
from collections.abc import Iterator

import pytest

from pentaslice_store import ArtifactTooLarge, S3Store, open_store

moto_server = pytest.importorskip("moto.server", reason="moto[server] provides the local S3-compatible server")


@pytest.fixture(scope="module")
def s3_endpoint() -> Iterator[str]:
    server = moto_server.ThreadedMotoServer(ip_address="127.0.0.1", port=0, verbose=False)
    server.start()
    host, port = server.get_host_and_port()
    yield f"http://{host}:{port}"
    server.stop()


@pytest.fixture
def s3(s3_endpoint: str, monkeypatch: pytest.MonkeyPatch) -> S3Store:
    monkeypatch.setenv("AWS_ACCESS_KEY_ID", "testing")
    monkeypatch.setenv("AWS_SECRET_ACCESS_KEY", "testing")
    store = open_store(f"s3://artifacts/jobs/v1?endpoint_url={s3_endpoint}&region=us-east-1")
    assert isinstance(store, S3Store)
    store.client.create_bucket(Bucket="artifacts")
    return store


def test_put_get_exists_size_delete(s3: S3Store) -> None:
    data = b"G1 X1 Y1 E0.1\n" * 1000
    key = s3.put_bytes(data)
    assert key == hashlib.sha256(data).hexdigest()
    assert s3.get_bytes(key) == data
    assert s3.exists(key) and s3.size(key) == len(data)
    listed = s3.client.list_objects_v2(Bucket="artifacts")["Contents"]
    assert [o["Key"] for o in listed] == [f"jobs/v1/{key}"]
    s3.delete(key)
    assert not s3.exists(key)
    with pytest.raises(KeyError):
        s3.get_bytes(key)
    with pytest.raises(KeyError):
        s3.size(key)
    with pytest.raises(KeyError):
        s3.get_bytes("../escape")


def test_streamed_write_is_invisible_until_commit_and_abort_leaves_nothing(s3: S3Store) -> None:
    writer = s3.writer(max_bytes=10_000)
    writer.write(b"a" * 6000)
    assert s3.client.list_objects_v2(Bucket="artifacts").get("KeyCount") == 0
    writer.abort()
    assert s3.client.list_objects_v2(Bucket="artifacts").get("KeyCount") == 0
    over = s3.writer(max_bytes=10)
    with pytest.raises(ArtifactTooLarge):
        over.write(b"b" * 11)
    assert s3.client.list_objects_v2(Bucket="artifacts").get("KeyCount") == 0
    ok = s3.writer()
    for _ in range(3):
        ok.write(b"c" * 1000)
    key, size = ok.commit()
    assert (size, s3.get_bytes(key)) == (3000, b"c" * 3000)


def test_ranges(s3: S3Store) -> None:
    data = bytes(range(256)) * 40
    key = s3.put_bytes(data)
    assert b"".join(s3.iter_range(key)) == data
    assert b"".join(s3.iter_range(key, 100, 5000, chunk=333)) == data[100:5000]
    assert b"".join(s3.iter_range(key, 10_000, None)) == data[10_000:]
    assert b"".join(s3.iter_range(key, 20_000, 30_000)) == b""
    assert b"".join(s3.iter_range(key, 50, 50)) == b""
