"""Bearer-token authentication with a short in-process cache (status polling must not hit Redis twice).

A revoked token keeps working in other API processes for at most ``ApiConfig.token_cache_s``; the
process that revokes it forgets it at once.
"""

from __future__ import annotations

import hashlib
import time
from collections.abc import Awaitable, Callable
from typing import Annotated, Any

from fastapi import Depends, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from pentaslice_api.problems import ProblemError
from pentaslice_store.tokens import TokenInfo

bearer_scheme = HTTPBearer(
    auto_error=False,
    description="A token from POST /v1/tokens, or the admin token (PENTASLICE_ADMIN_TOKEN or data_dir/admin_token).",
)


class TokenCache:
    """Remembers ``verify`` answers (hits and misses) for ``ttl_s`` seconds, keyed by the token's hash."""

    def __init__(
        self, verify: Callable[[str], Awaitable[TokenInfo | None]], ttl_s: float, max_entries: int = 10_000
    ) -> None:
        self._verify = verify
        self._ttl_s = ttl_s
        self._max_entries = max_entries
        self._entries: dict[bytes, tuple[TokenInfo | None, float]] = {}

    async def verify(self, token: str) -> TokenInfo | None:
        digest = hashlib.sha256(token.encode("utf-8", errors="surrogateescape")).digest()
        now = time.monotonic()
        entry = self._entries.get(digest)
        if entry is not None and entry[1] > now:
            return entry[0]
        info = await self._verify(token)
        if len(self._entries) >= self._max_entries:
            self._entries.clear()
        self._entries[digest] = (info, now + self._ttl_s)
        return info

    def clear(self) -> None:
        self._entries.clear()


def _unauthorized(detail: str, error: str | None) -> ProblemError:
    challenge = 'Bearer realm="pentaslice"' + (f', error="{error}"' if error else "")
    return ProblemError(401, detail, kind="unauthorized", headers={"WWW-Authenticate": challenge})


BEARER_SECURITY: dict[str, Any] = {"security": [{bearer_scheme.scheme_name: []}]}
"""``openapi_extra`` of a route that calls ``authenticate`` itself instead of depending on ``current_token``."""


async def authenticate(request: Request) -> TokenInfo:
    """The caller's token from the Authorization header, or 401."""
    scheme, _, token = request.headers.get("authorization", "").partition(" ")
    token = token.strip()
    if scheme.lower() != "bearer" or not token:
        raise _unauthorized("send 'Authorization: Bearer <token>'", None)
    cache: TokenCache = request.app.state.services.token_cache
    info = await cache.verify(token)
    if info is None:
        raise _unauthorized("the bearer token is unknown or revoked", "invalid_token")
    return info


async def current_token(
    request: Request, credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer_scheme)]
) -> TokenInfo:
    """The caller's token, or 401 (the dependency form: it also puts the scheme into OpenAPI)."""
    return await authenticate(request)


async def admin_token(caller: Annotated[TokenInfo, Depends(current_token)]) -> TokenInfo:
    """The caller's token when it is an admin token, else 403."""
    if not caller.admin:
        raise ProblemError(403, "only an admin token may manage tokens", kind="forbidden")
    return caller


Caller = Annotated[TokenInfo, Depends(current_token)]
Admin = Annotated[TokenInfo, Depends(admin_token)]
