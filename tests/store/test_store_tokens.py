"""Tokens are stored hashed; the admin token is bootstrapped from the env or a 0600 file."""

import asyncio
import hashlib
import os
import stat
from pathlib import Path

import pytest
import redis

from pentaslice_store import AsyncTokenStore, TokenStore, connect_async, ensure_admin


@pytest.fixture
def tokens(clean_redis: redis.Redis) -> TokenStore:
    return TokenStore(clean_redis)


def every_key_and_value(client: redis.Redis) -> str:
    """All keys and values in Redis as one text, whatever their type."""
    parts: list[str] = []
    for key in client.scan_iter("*"):
        parts.append(key)
        kind = client.type(key)
        if kind == "string":
            parts.append(str(client.get(key)))
        elif kind == "hash":
            parts.extend(f"{k}={v}" for k, v in client.hgetall(key).items())
        else:
            raise AssertionError(f"unexpected key type {kind} for {key}")
    return "\n".join(parts)


def test_create_verify_revoke(tokens: TokenStore) -> None:
    token, info = tokens.create("alice")
    assert token.startswith("ps_") and len(token) > 40
    assert (info.name, info.admin) == ("alice", False)
    assert tokens.verify(token) == info
    assert tokens.verify(token + "x") is None
    assert tokens.verify("") is None
    other, other_info = tokens.create("ops", admin=True)
    assert tokens.verify(other) == other_info and other_info.admin
    assert [t.id for t in tokens.list()] == [info.id, other_info.id]
    assert tokens.revoke(info.id) is True
    assert tokens.verify(token) is None
    assert tokens.revoke(info.id) is False
    assert tokens.verify(other) == other_info
    assert [t.id for t in tokens.list()] == [other_info.id]


def test_plaintext_tokens_never_reach_redis(tokens: TokenStore, clean_redis: redis.Redis, tmp_path: Path) -> None:
    created = [tokens.create(f"user{i}")[0] for i in range(3)]
    admin, _ = ensure_admin(tokens, tmp_path, None)
    env_admin = "operator-chosen-secret-token-1234567890"
    ensure_admin(tokens, tmp_path, env_admin)
    dump = every_key_and_value(clean_redis)
    for token in [*created, admin, env_admin]:
        assert token not in dump
    assert hashlib.sha256(created[0].encode()).hexdigest() in dump  # what is stored instead


def test_ensure_admin_generates_once_with_mode_0600_and_reuses(tokens: TokenStore, tmp_path: Path) -> None:
    old_umask = os.umask(0)  # even a permissive umask must not widen the file's rights
    try:
        token, created = ensure_admin(tokens, tmp_path / "data", None)
    finally:
        os.umask(old_umask)
    path = tmp_path / "data" / "admin_token"
    assert created is True
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert path.read_text().strip() == token
    info = tokens.verify(token)
    assert info is not None and info.admin and info.id == "admin"
    again, created_again = ensure_admin(tokens, tmp_path / "data", None)
    assert (again, created_again) == (token, False)
    assert [t.id for t in tokens.list()] == ["admin"]
    assert [p.name for p in (tmp_path / "data").iterdir()] == ["admin_token"]  # no temporary file left


def test_ensure_admin_reregisters_the_saved_token_after_redis_lost_its_data(
    tokens: TokenStore, clean_redis: redis.Redis, tmp_path: Path
) -> None:
    token, _ = ensure_admin(tokens, tmp_path, None)
    os.chmod(tmp_path / "admin_token", 0o644)
    clean_redis.flushall()
    assert tokens.verify(token) is None
    assert ensure_admin(tokens, tmp_path, None) == (token, False)
    assert tokens.verify(token) is not None
    assert stat.S_IMODE((tmp_path / "admin_token").stat().st_mode) == 0o600


def test_env_admin_token_wins_and_replaces_the_previous_admin(tokens: TokenStore, tmp_path: Path) -> None:
    saved, _ = ensure_admin(tokens, tmp_path, None)
    chosen = "from-the-environment-0123456789abcdef"
    assert ensure_admin(tokens, tmp_path, chosen) == (chosen, False)
    info = tokens.verify(chosen)
    assert info is not None and info.admin
    assert tokens.verify(saved) is None
    assert [t.id for t in tokens.list()] == ["admin"]


def test_async_token_store(redis_url: str, tokens: TokenStore) -> None:
    sync_token, sync_info = tokens.create("made-sync")

    async def scenario() -> None:
        client = connect_async(redis_url)
        store = AsyncTokenStore(client)
        try:
            assert await store.verify(sync_token) == sync_info
            token, info = await store.create("made-async", admin=True)
            assert await store.verify(token) == info
            assert {t.name for t in await store.list()} == {"made-sync", "made-async"}
            assert await store.revoke(sync_info.id)
            assert await store.verify(sync_token) is None
            assert not await store.revoke(sync_info.id)
        finally:
            await client.aclose()

    asyncio.run(scenario())
    assert tokens.verify(sync_token) is None
