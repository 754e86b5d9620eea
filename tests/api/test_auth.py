"""Every route declares its role: 401 without a token, 403 with a lower role, for each."""

from __future__ import annotations

import hashlib
import re

import pytest
from api_helpers import TOKENS, auth
from fastapi.routing import APIRoute
from fastapi.testclient import TestClient

from service.api import ROLE_RANK, Authenticator, Requires
from service.config import TokenConfig

OPEN = {"/healthz", "/readyz", "/openapi.json", "/docs", "/docs/oauth2-redirect", "/redoc"}
#: The status page checks its token itself (cookie or ?token=, HTML answers): test_status_page.py
SELF_CHECKED = {"/"}
SAMPLE_PARAMS = {
    "rig": "arm-1",
    "version_id": "1",
    "cam": "wrist",
    "episode": "ep-1",
    "alert_id": "1",
    "job_id": "1",
    "run": "1",
    "name": "log",  # an alert sink (routes/sinks.py)
}


def declared_role(route: APIRoute) -> str | None:
    roles = [d.call.role for d in route.dependant.dependencies if isinstance(d.call, Requires)]
    assert len(roles) <= 1, f"{route.path} declares {roles}"
    return roles[0] if roles else None


def walk(routes) -> list[APIRoute]:
    """Every APIRoute, also inside included routers (FastAPI >= 0.16x keeps them nested)."""
    out: list[APIRoute] = []
    for route in routes:
        if isinstance(route, APIRoute):
            out.append(route)
        elif hasattr(route, "original_router"):
            out += walk(route.original_router.routes)
    return out


def api_routes(app) -> list[tuple[str, str, str]]:
    out = []
    for route in walk(app.routes):
        if route.path in OPEN or route.path in SELF_CHECKED:
            continue
        r = declared_role(route)
        assert r is not None, f"{sorted(route.methods)} {route.path} declares no role"
        assert (route.openapi_extra or {}).get("x-required-role") == r
        path = re.sub(r"\{(\w+)\}", lambda m: SAMPLE_PARAMS[m.group(1)], route.path)
        for method in sorted(route.methods):
            out.append((method, path, r))
    return out


def test_every_route_declares_a_role_and_enforces_it(client: TestClient) -> None:
    routes = api_routes(client.app)
    # Every operation of the OpenAPI schema is among the walked routes.
    schema_ops = {
        (m.upper(), p) for p, ops in client.app.openapi()["paths"].items() for m in ops
    } - {("GET", p) for p in OPEN | SELF_CHECKED}
    walked = {(m, r.path) for r in walk(client.app.routes) for m in r.methods}
    assert schema_ops <= walked
    assert len(routes) >= 14
    for method, path, needed in routes:
        r = client.request(method, path)
        assert r.status_code == 401, (method, path, r.status_code)
        assert r.json()["error"]["code"] == "unauthorized"
        r = client.request(method, path, headers={"Authorization": "Bearer not-a-token"})
        assert r.status_code == 401, (method, path)
        for lower, rank in ROLE_RANK.items():
            if rank < ROLE_RANK[needed]:
                r = client.request(method, path, headers=auth(lower))
                assert r.status_code == 403, (method, path, lower, r.status_code)
                assert r.json()["error"]["code"] == "forbidden"
        r = client.request(method, path, headers=auth(needed))
        assert r.status_code not in (401, 403), (method, path, r.status_code)


def test_open_endpoints_need_no_token(client: TestClient) -> None:
    assert client.get("/healthz").status_code == 200
    r = client.get("/readyz")
    assert r.status_code == 200 and r.json()["status"] == "ready"


def test_a_higher_role_includes_the_lower(client: TestClient) -> None:
    for role in ("read", "ingest", "admin"):
        assert client.get("/v1/rigs", headers=auth(role)).status_code == 200


@pytest.mark.parametrize("role", ["read", "ingest", "admin"])
def test_tokens_are_matched_by_their_sha256(role: str) -> None:
    tok = TOKENS[role]
    a = Authenticator(
        [TokenConfig(name="t", role=role, sha256=hashlib.sha256(tok.encode()).hexdigest())]
    )
    who = a.identify(tok)
    assert who is not None and who.role == role
    assert a.identify(tok + "x") is None
