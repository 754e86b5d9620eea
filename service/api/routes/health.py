"""Liveness and readiness (open: no token)."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter

from service.api.context import Ctx
from service.errors import Unavailable
from service.storage import current_revision

router = APIRouter(tags=["health"])


@router.get("/healthz")
def healthz() -> dict[str, Any]:
    """The process is up."""
    return {"status": "ok"}


@router.get("/readyz", responses={503: {"description": "database unreachable or not migrated"}})
def readyz(ctx: Ctx) -> dict[str, Any]:
    """The database answers and its schema is at the head revision."""
    try:
        ctx.db.ping()
        rev = current_revision(ctx.db.engine)
    except Exception as e:
        raise Unavailable(
            f"the database does not answer ({type(e).__name__}); check database_url",
            details={"database": ctx.db.dialect},
        ) from None
    if rev != ctx.head_revision:
        raise Unavailable(
            f"the database schema is at {rev}, not {ctx.head_revision}: "
            "run calwatch db upgrade --config FILE",
            details={"schema_revision": rev, "head_revision": ctx.head_revision},
        )
    return {"status": "ready", "database": ctx.db.dialect, "schema_revision": rev}
