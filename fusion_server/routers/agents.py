"""``/api/v1/missions/{m}/agents``: each agent's pose, trail, last message, epoch and delta counters."""

from __future__ import annotations

import time
from typing import Annotated

from fastapi import APIRouter, Depends, Path, Query

from fusion_server.api_models import MAX_TRAIL_POINTS, AgentList, AgentView
from fusion_server.auth import require
from fusion_server.errors import NotFoundError
from fusion_server.fused_map import AgentInfo
from fusion_server.routers import AUTH_ERRORS, ERRORS, MissionDep, RegistryDep
from schemas.limits import ID_PATTERN

router = APIRouter(prefix="/api/v1/missions/{m}/agents", tags=["agents"], dependencies=[Depends(require("read"))],
                   responses=AUTH_ERRORS)
TrailMax = Annotated[int, Query(ge=0, le=MAX_TRAIL_POINTS, description="newest trail points returned")]


def view(info: AgentInfo, now: float, trail_max: int) -> AgentView:
    """A JSON-ready copy of an AgentInfo (call under the registry lock)."""
    trail = list(info.trail)[-trail_max:] if trail_max else []
    return AgentView(
        agent=info.agent, mission=info.mission, epoch=info.epoch, epochs=sorted(info.epochs), robot=info.robot,
        online=info.online, t=info.t, last_seen=info.last_seen or None,
        age_s=(now - info.last_seen) if info.last_seen else None,
        pose={"p": list(info.pose.p), "q": list(info.pose.q)} if info.pose is not None else None,
        twist={"v": list(info.twist.v), "w": list(info.twist.w)} if info.twist is not None else None,
        trail=[[t, x, y] for t, x, y in trail],
        applied=info.applied, duplicated=info.duplicated, resynced=info.resynced, gaps=info.gaps,
        counters=dict(getattr(info, "counters", {})),
    )


@router.get("", response_model=AgentList, responses=ERRORS, summary="every agent of the mission")
def list_agents(mm: MissionDep, registry: RegistryDep, trail_max: TrailMax = 2000) -> AgentList:
    now = time.time()
    with registry.lock:
        agents = [view(mm.agents[a], now, trail_max) for a in sorted(mm.agents)]
    return AgentList(mission=mm.mission, agents=agents)


@router.get("/{agent}", response_model=AgentView, responses=ERRORS, summary="one agent")
def one_agent(
    mm: MissionDep, registry: RegistryDep, agent: Annotated[str, Path(pattern=ID_PATTERN)],
    trail_max: TrailMax = 2000,
) -> AgentView:
    with registry.lock:
        info = mm.agents.get(agent)
        if info is None:
            raise NotFoundError(f"unknown agent {agent!r} in mission {mm.mission!r}")
        return view(info, time.time(), trail_max)
