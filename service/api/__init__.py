"""HTTP API: FastAPI routers, schemas, auth and pages.

Others import :func:`create_app`, the role helpers (:func:`role`, :class:`Requires`) for new
routers, :class:`ApiContext` and the renderers in :mod:`service.api.render`.
"""

from service.api.app import create_app
from service.api.auth import ROLE_RANK, Authenticator, Principal, Requires, role
from service.api.context import ApiContext, Ctx, RigId, get_ctx

__all__ = [
    "ROLE_RANK",
    "ApiContext",
    "Authenticator",
    "Ctx",
    "Principal",
    "Requires",
    "RigId",
    "create_app",
    "get_ctx",
    "role",
]
