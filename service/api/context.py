"""What routes get from the app: the database and the settings, via dependencies."""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Annotated

from fastapi import Depends, Path, Request

from service.calibration.model import ID_PATTERN
from service.config import Settings
from service.errors import NotFound
from service.storage import Database

_EPISODE = re.compile(r"^[A-Za-z0-9._:-]{1,128}$")


@dataclass(frozen=True, slots=True, kw_only=True)
class ApiContext:
    db: Database
    settings: Settings
    head_revision: str


async def get_ctx(request: Request) -> ApiContext:
    ctx: ApiContext = request.app.state.ctx
    return ctx


def check_rig_id(rig: str) -> str:
    """``rig`` if it is a well-formed rig id; an id that cannot exist is simply not found."""
    if not ID_PATTERN.match(rig):
        raise NotFound(
            f"no rig {rig!r}; rig ids match {ID_PATTERN.pattern}", details={"rig_id": rig}
        )
    return rig


# The dependencies are ``async``: they do no I/O, and FastAPI runs a plain ``def`` dependency
# in the thread pool, a thread hop per dependency per request (measured on frame ingest).


async def rig_path(rig: Annotated[str, Path(description="rig id")]) -> str:
    """The rig id of the path (an id that cannot exist is simply not found)."""
    return check_rig_id(rig)


async def episode_path(episode: Annotated[str, Path(description="episode id")]) -> str:
    if not _EPISODE.match(episode):
        raise NotFound(f"no episode {episode!r}", details={"episode_id": episode})
    return episode


Ctx = Annotated[ApiContext, Depends(get_ctx)]
RigId = Annotated[str, Depends(rig_path)]
EpisodeIdPath = Annotated[str, Depends(episode_path)]
