"""Bearer tokens, stored hashed: Redis holds the sha256 of each token, never the token itself.

- ``pentaslice:token:{sha256 hex}``  TokenInfo JSON
- ``pentaslice:tokens``              hash token id -> sha256 hex (for list and revoke by id)

Tokens are 256 random bits, so a plain sha256 is enough (no password stretching needed); ``verify``
is one GET. The admin token of a deployment has the fixed id ``admin`` (see ``ensure_admin``).
"""

from __future__ import annotations

import hashlib
import os
import secrets
from datetime import datetime
from pathlib import Path
from typing import Any

import redis
import redis.asyncio
from pydantic import BaseModel, ConfigDict, Field

from pentaslice_contracts.jobs import utcnow
from pentaslice_store._records import PREFIX, text

ADMIN_TOKEN_ID = "admin"
ADMIN_TOKEN_FILE = "admin_token"
TOKEN_PREFIX = "ps_"
INDEX_KEY = f"{PREFIX}tokens"


class TokenInfo(BaseModel):
    """What a token grants; the token itself is shown once, at creation."""

    model_config = ConfigDict(frozen=True)

    id: str
    name: str
    admin: bool = False
    created_at: datetime = Field(default_factory=utcnow)


def token_hash(token: str) -> str:
    return hashlib.sha256(token.encode()).hexdigest()


def token_key(digest: str) -> str:
    return f"{PREFIX}token:{digest}"


def new_token() -> str:
    return TOKEN_PREFIX + secrets.token_urlsafe(32)


def _parse_list(raws: list[Any]) -> list[TokenInfo]:
    infos = [TokenInfo.model_validate_json(raw) for raw in raws if raw is not None]
    return sorted(infos, key=lambda info: (info.created_at, info.id))


class TokenStore:
    def __init__(self, client: redis.Redis) -> None:
        self.redis = client

    def create(self, name: str, admin: bool = False) -> tuple[str, TokenInfo]:
        """A new token: (the plaintext, shown once; its info). Only the hash is stored."""
        token = new_token()
        return token, self.register(token, name, admin, token_id=secrets.token_hex(8))

    def register(self, token: str, name: str, admin: bool = False, token_id: str | None = None) -> TokenInfo:
        """Store a token chosen elsewhere (an operator's env var); replaces a token of the same id."""
        info = TokenInfo(id=token_id or secrets.token_hex(8), name=name, admin=admin)
        digest = token_hash(token)
        previous = self.redis.hget(INDEX_KEY, info.id)
        pipe = self.redis.pipeline(transaction=True)
        if previous is not None and text(previous) != digest:
            pipe.delete(token_key(text(previous)))
        pipe.set(token_key(digest), info.model_dump_json())
        pipe.hset(INDEX_KEY, info.id, digest)
        pipe.execute()
        return info

    def verify(self, token: str) -> TokenInfo | None:
        raw = self.redis.get(token_key(token_hash(token)))
        return None if raw is None else TokenInfo.model_validate_json(raw)

    def revoke(self, token_id: str) -> bool:
        """Invalidate the token with this id; False when there is none."""
        digest = self.redis.hget(INDEX_KEY, token_id)
        if digest is None:
            return False
        pipe = self.redis.pipeline(transaction=True)
        pipe.delete(token_key(text(digest)))
        pipe.hdel(INDEX_KEY, token_id)
        pipe.execute()
        return True

    def list(self) -> list[TokenInfo]:
        hashes = [text(h) for h in self.redis.hvals(INDEX_KEY)]
        raws = self.redis.mget([token_key(h) for h in hashes]) if hashes else []
        return _parse_list(raws)


class AsyncTokenStore:
    """TokenStore over redis.asyncio (the API verifies a token on every request)."""

    def __init__(self, client: redis.asyncio.Redis) -> None:
        self.redis = client

    async def create(self, name: str, admin: bool = False) -> tuple[str, TokenInfo]:
        token = new_token()
        return token, await self.register(token, name, admin, token_id=secrets.token_hex(8))

    async def register(self, token: str, name: str, admin: bool = False, token_id: str | None = None) -> TokenInfo:
        info = TokenInfo(id=token_id or secrets.token_hex(8), name=name, admin=admin)
        digest = token_hash(token)
        previous = await self.redis.hget(INDEX_KEY, info.id)
        pipe = self.redis.pipeline(transaction=True)
        if previous is not None and text(previous) != digest:
            pipe.delete(token_key(text(previous)))
        pipe.set(token_key(digest), info.model_dump_json())
        pipe.hset(INDEX_KEY, info.id, digest)
        await pipe.execute()
        return info

    async def verify(self, token: str) -> TokenInfo | None:
        raw = await self.redis.get(token_key(token_hash(token)))
        return None if raw is None else TokenInfo.model_validate_json(raw)

    async def revoke(self, token_id: str) -> bool:
        digest = await self.redis.hget(INDEX_KEY, token_id)
        if digest is None:
            return False
        pipe = self.redis.pipeline(transaction=True)
        pipe.delete(token_key(text(digest)))
        pipe.hdel(INDEX_KEY, token_id)
        await pipe.execute()
        return True

    async def list(self) -> list[TokenInfo]:
        hashes = [text(h) for h in await self.redis.hvals(INDEX_KEY)]
        raws = await self.redis.mget([token_key(h) for h in hashes]) if hashes else []
        return _parse_list(raws)


def ensure_admin(store: TokenStore, data_dir: Path, env_token: str | None) -> tuple[str, bool]:
    """The deployment's admin token, registered (hashed) under the id ``admin``: (token, created now).

    ``env_token`` (PENTASLICE_ADMIN_TOKEN) wins when given. Otherwise the token saved in
    ``data_dir/admin_token`` (mode 0600) is reused, or a new one is generated and saved there; the
    caller prints it once when ``created now`` is True. Registering again on every start keeps it valid
    after Redis lost its data, and replaces an earlier admin token of another value.
    """
    if env_token:
        store.register(env_token, "admin (PENTASLICE_ADMIN_TOKEN)", admin=True, token_id=ADMIN_TOKEN_ID)
        return env_token, False
    path = Path(data_dir) / ADMIN_TOKEN_FILE
    token, created = _read_or_create_token_file(path)
    store.register(token, "admin", admin=True, token_id=ADMIN_TOKEN_ID)
    return token, created


def _read_or_create_token_file(path: Path) -> tuple[str, bool]:
    if path.exists():
        os.chmod(path, 0o600)  # tighten a file an operator copied in with looser rights
        token = path.read_text().strip()
        if token:
            return token, False
        path.unlink()
    path.parent.mkdir(parents=True, exist_ok=True)
    token = new_token()
    temp = path.with_name(f".{path.name}.{secrets.token_hex(4)}")
    fd = os.open(temp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    try:
        os.fchmod(fd, 0o600)
        os.write(fd, (token + "\n").encode())
        os.fsync(fd)
    finally:
        os.close(fd)
    try:
        os.link(temp, path)  # fails if another process saved its token first: theirs wins
    except FileExistsError:
        return path.read_text().strip(), False
    finally:
        temp.unlink()
    return token, True
