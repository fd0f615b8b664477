"""/v1/tokens: admins create, list and revoke user tokens (stored hashed; the secret is shown once)."""

from __future__ import annotations

import anyio.to_thread
from fastapi import APIRouter, Request, Response

from pentaslice_api.auth import Admin
from pentaslice_api.openapi import AUTH, problems
from pentaslice_api.problems import ProblemError
from pentaslice_api.state import services
from pentaslice_api.views import TokenCreated, TokenRequest, TokenView

router = APIRouter(prefix="/v1", tags=["tokens"])


@router.post(
    "/tokens",
    status_code=201,
    response_model=TokenCreated,
    responses=problems(400, *AUTH, 403, 422),
    summary="Create a token (admin); the secret is in this response only",
)
async def create_token(body: TokenRequest, request: Request, admin: Admin) -> TokenCreated:
    svc = services(request)
    token, info = await anyio.to_thread.run_sync(svc.tokens.create, body.name, body.admin)
    return TokenCreated(token=token, **info.model_dump())


@router.get("/tokens", response_model=list[TokenView], responses=problems(*AUTH, 403), summary="List tokens (admin)")
async def list_tokens(request: Request, admin: Admin) -> list[TokenView]:
    infos = await anyio.to_thread.run_sync(services(request).tokens.list)
    return [TokenView(**info.model_dump()) for info in infos]


@router.delete(
    "/tokens/{token_id}",
    status_code=204,
    response_class=Response,
    responses=problems(*AUTH, 403, 404),
    summary="Revoke a token (admin); other API processes forget it within their token cache time",
)
async def revoke_token(token_id: str, request: Request, admin: Admin) -> Response:
    svc = services(request)
    if not await anyio.to_thread.run_sync(svc.tokens.revoke, token_id):
        raise ProblemError(404, f"there is no token with id {token_id!r}", kind="token-not-found")
    svc.token_cache.clear()
    return Response(status_code=204)
