"""Bearer tokens with roles: read < ingest < admin.

The config holds each token's SHA-256; a presented token is hashed and compared with every
configured hash in constant time (no early exit, so timing says nothing about which matched).
"""

from __future__ import annotations

import hashlib
import hmac
from dataclasses import dataclass
from typing import Any

from fastapi import Depends, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from service.config import Role, TokenConfig
from service.errors import Forbidden, Unauthorized

ROLE_RANK: dict[str, int] = {"read": 0, "ingest": 1, "admin": 2}
#: The cookie a browser keeps its token in (set by the status page's ``?token=``).
TOKEN_COOKIE = "calwatch_token"

_bearer = HTTPBearer(auto_error=False, description="A Calwatch token (calwatch token new)")


def bearer_token(authorization: str) -> str:
    """The token of an ``Authorization: Bearer <token>`` header value ('' when none)."""
    scheme, _, value = authorization.partition(" ")
    return value.strip() if scheme.lower() == "bearer" else ""


@dataclass(frozen=True, slots=True, kw_only=True)
class Principal:
    name: str
    role: Role


class Authenticator:
    """Knows the configured tokens by their SHA-256 only."""

    def __init__(self, tokens: list[TokenConfig]) -> None:
        self._tokens = [(bytes.fromhex(t.sha256), t) for t in tokens]

    def identify(self, token: str) -> Principal | None:
        digest = hashlib.sha256(token.encode("utf-8")).digest()
        found: TokenConfig | None = None
        for known, cfg in self._tokens:
            if hmac.compare_digest(digest, known) and found is None:
                found = cfg
        return None if found is None else Principal(name=found.name, role=found.role)


class Requires:
    """A route dependency: the caller's token must carry ``role`` or a higher one."""

    def __init__(self, role: Role) -> None:
        self.role: Role = role

    async def __call__(
        self,
        request: Request,
        credentials: HTTPAuthorizationCredentials | None = Depends(_bearer),
    ) -> Principal:
        presented = credentials.credentials if credentials is not None else ""
        from_cookie = False
        if not presented and request.method in ("GET", "HEAD"):
            # a browser (status page, report pages) sends the token as a cookie; reads only,
            # so a cross-site form can never act with it
            presented = request.cookies.get(TOKEN_COOKIE, "")
            from_cookie = bool(presented)
        if not presented:
            raise Unauthorized(
                "this endpoint needs a token: send Authorization: Bearer <token>",
                details={"required_role": self.role},
            )
        auth: Authenticator = request.app.state.authenticator
        who = auth.identify(presented)
        if who is None:
            raise Unauthorized("the token is not one this service knows")
        if from_cookie and who.role != "read":
            # the status page keeps only read tokens in a browser (pages.py)
            raise Unauthorized(
                f"the {TOKEN_COOKIE} cookie holds a token of role {who.role}; a browser keeps "
                "only a read token: open /?token=<read token>"
            )
        if ROLE_RANK[who.role] < ROLE_RANK[self.role]:
            raise Forbidden(
                f"this endpoint needs the {self.role} role; token {who.name!r} has {who.role}",
                details={"required_role": self.role, "role": who.role},
            )
        return who


def role(r: Role) -> dict[str, Any]:
    """Route keyword arguments that declare (and enforce) the role a route needs."""
    return {"dependencies": [Depends(Requires(r))], "openapi_extra": {"x-required-role": r}}
