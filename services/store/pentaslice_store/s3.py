"""Artifacts in an S3-compatible bucket (AWS, MinIO, Ceph...) through boto3, imported lazily.

An object appears whole or not at all, so an upload is spooled locally (memory, then a temporary
file) while its digest is computed, and put under its key only on commit.
"""

from __future__ import annotations

import hashlib
import tempfile
from collections.abc import Iterator
from typing import Any

from pentaslice_store.artifacts import DEFAULT_CHUNK, HashingWriter, clamp_range, is_key

_SPOOL_IN_MEMORY = 16 << 20


class _S3Writer(HashingWriter):
    def __init__(self, store: S3Store, max_bytes: int | None) -> None:
        self._store = store
        super().__init__(tempfile.SpooledTemporaryFile(max_size=_SPOOL_IN_MEMORY), max_bytes)  # noqa: SIM115

    def _publish(self, key: str) -> None:
        try:
            if not self._store.exists(key):
                self._sink.seek(0)
                self._store.client.upload_fileobj(self._sink, self._store.bucket, self._store.object_name(key))
        finally:
            self._sink.close()

    def _discard(self) -> None:
        self._sink.close()


class S3Store:
    """Artifacts as objects ``prefix/<key>`` in ``bucket``; credentials come from boto3's usual chain."""

    def __init__(
        self,
        bucket: str,
        prefix: str = "",
        *,
        endpoint_url: str | None = None,
        region: str | None = None,
        client: Any = None,
    ) -> None:
        if client is None:
            import boto3  # lazily: only deployments that use S3 install it (extra "s3")

            client = boto3.client("s3", endpoint_url=endpoint_url, region_name=region)
        self.client = client
        self.bucket = bucket
        self.prefix = prefix.strip("/")

    def __repr__(self) -> str:
        return f"S3Store(bucket={self.bucket!r}, prefix={self.prefix!r})"

    def object_name(self, key: str) -> str:
        if not is_key(key):
            raise KeyError(key)
        return f"{self.prefix}/{key}" if self.prefix else key

    def writer(self, max_bytes: int | None = None) -> _S3Writer:
        return _S3Writer(self, max_bytes)

    def put_bytes(self, data: bytes) -> str:
        key = hashlib.sha256(data).hexdigest()
        if not self.exists(key):
            self.client.put_object(Bucket=self.bucket, Key=self.object_name(key), Body=data)
        return key

    def _get(self, key: str, byte_range: str | None = None) -> Any:
        args = {"Bucket": self.bucket, "Key": self.object_name(key)}
        if byte_range is not None:
            args["Range"] = byte_range
        try:
            return self.client.get_object(**args)
        except self.client.exceptions.NoSuchKey:
            raise KeyError(key) from None

    def get_bytes(self, key: str) -> bytes:
        body: bytes = self._get(key)["Body"].read()
        return body

    def exists(self, key: str) -> bool:
        try:
            self.size(key)
        except KeyError:
            return False
        return True

    def size(self, key: str) -> int:
        from botocore.exceptions import ClientError

        try:
            head = self.client.head_object(Bucket=self.bucket, Key=self.object_name(key))
        except ClientError as error:
            if error.response.get("Error", {}).get("Code") in ("404", "NoSuchKey", "NotFound"):
                raise KeyError(key) from None
            raise
        return int(head["ContentLength"])

    def iter_range(
        self, key: str, start: int = 0, end: int | None = None, chunk: int = DEFAULT_CHUNK
    ) -> Iterator[bytes]:
        first, stop = clamp_range(self.size(key), start, end)
        if first >= stop:
            return iter(())
        body = self._get(key, f"bytes={first}-{stop - 1}")["Body"]
        return _stream(body, chunk)

    def delete(self, key: str) -> None:
        if is_key(key):
            self.client.delete_object(Bucket=self.bucket, Key=self.object_name(key))


def _stream(body: Any, chunk: int) -> Iterator[bytes]:
    try:
        while piece := body.read(chunk):
            yield piece
    finally:
        body.close()
