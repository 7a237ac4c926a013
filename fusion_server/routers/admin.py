"""Admin routes (role ``admin``, docs/security.md): the dead letters, and deleting a mission.

``DELETE /api/v1/missions/{m}`` forgets the mission in memory and in the store
(:meth:`~fusion_server.service.FusionService.delete_mission`). Scouts that still publish for it create
it anew from their next delta, as any new mission: deleting is for finished or mistaken missions.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, Query, Request

from fusion_server.api_models import MAX_DEAD_LETTERS, DeadLetter, DeadLetterList, MissionDeleted
from fusion_server.auth import require
from fusion_server.routers import AUTH_ERRORS, ERRORS, MissionDep

router = APIRouter(prefix="/api/v1", tags=["admin"], dependencies=[Depends(require("admin"))],
                   responses=AUTH_ERRORS)


@router.get("/dead-letters", response_model=DeadLetterList, responses=ERRORS,
            summary="the newest rejected wire messages (first bytes, reason, key)")
def dead_letters(
    request: Request,
    limit: Annotated[int, Query(ge=1, le=MAX_DEAD_LETTERS, description="newest letters returned")] = 100,
) -> DeadLetterList:
    letters = request.app.state.registry.dead_letters(limit)
    return DeadLetterList(dead_letters=[DeadLetter.model_validate(d) for d in letters])


@router.delete("/missions/{m}", response_model=MissionDeleted, responses=ERRORS,
               summary="forget a mission: its fused map, agents and stored contributions")
def delete_mission(mm: MissionDep, request: Request) -> MissionDeleted:
    request.app.state.prior_cache.pop(mm.mission, None)
    tiles, agents = request.app.state.service.delete_mission(mm.mission)
    return MissionDeleted(mission=mm.mission, tiles=tiles, agents=agents)
