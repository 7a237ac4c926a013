"""``/api/v1/missions/{m}/tasks`` and ``/coverage``: exploration targets, operator overrides, coverage.

The planning is :class:`fusion_server.exploration.service.Exploration` (``app.state.exploration``); this
router only validates and shapes. ``GET .../tasks`` lists every scout's task (target, path, reason) with
the field, the frontier blocks and the covered share; ``PUT .../tasks/{agent}`` with ``{"target": [x, y]}``
sends a scout there (it wins over the planner until the scout reaches it) and ``{"target": null}`` clears
that; ``GET .../coverage`` is the share of the field's blocks holding a known cell, per layer and agent.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, Path, Query, Request
from pydantic import BaseModel, ConfigDict, Field

from fusion_server.api_models import XY, Finite
from fusion_server.exploration.service import Exploration
from fusion_server.routers import ERRORS, MissionDep
from schemas.limits import ID_PATTERN

router = APIRouter(prefix="/api/v1/missions/{m}", tags=["exploration"])
AgentId = Annotated[str, Path(description="agent id", pattern=ID_PATTERN)]


def get_exploration(request: Request) -> Exploration:
    exploration: Exploration = request.app.state.exploration
    return exploration


ExplorationDep = Annotated[Exploration, Depends(get_exploration)]


class TaskView(BaseModel):
    agent: str
    target: list[float] | None = Field(description="[x, y] (m), null without a target")
    reason: str = Field(description="frontier | operator | covered | no_target | unknown_agent")
    path: list[list[float]] = Field(description="planned polyline from the scout's last position")
    position: list[float] | None = Field(description="[x, y] of the scout's newest status")
    online: bool
    fallen: bool
    task_state: str | None = Field(description="the scout's own account: idle | en_route | reached | abandoned")
    override: list[float] | None = Field(description="the operator's target, when one is set")
    since_t: float | None = Field(description="mission time (s) the scout got this target")


class TaskList(BaseModel):
    mission: str
    field: list[float] = Field(description="[xmin, ymin, xmax, ymax] of the explored field (m)")
    block_m: float = Field(description="side of the planner's blocks (m)")
    covered: float = Field(description="share of the field's blocks holding a known cell")
    frontier: list[list[float]] = Field(description="centres of the frontier blocks (unknown, next to known)")
    tasks: list[TaskView]


class TaskOverride(BaseModel):
    model_config = ConfigDict(extra="forbid")
    target: XY | None = Field(description="[x, y] inside the field to send the scout there, null to clear")


class Coverage(BaseModel):
    mission: str
    field: list[float]
    block_m: float
    blocks: int
    blocks_x: int
    blocks_y: int
    covered: float = Field(description="share of blocks with a cell known in any layer")
    layers: dict[str, float] = Field(description="per layer: share of blocks with a cell known in it")
    agents: dict[str, float] = Field(description="per agent: share of blocks it has mapped a cell of")


def _tasks(exploration: Exploration, m: str) -> TaskList:
    plan = exploration.plan(m)
    overrides = exploration.overrides(m)
    views = []
    for agent in sorted(plan.scouts):
        s = plan.scouts[agent]
        task = exploration.task(m, agent)
        a = plan.assignments.get(agent)
        override = overrides.get(agent)
        views.append(TaskView(
            agent=agent, target=None if task.target is None else list(task.target), reason=task.reason,
            path=[list(p) for p in task.path], position=[s.x, s.y], online=s.online, fallen=s.fallen,
            task_state=s.task_state, override=None if override is None else list(override),
            since_t=None if a is None else a.since_t))
    return TaskList(mission=m, field=list(plan.field), block_m=plan.block_m, covered=plan.covered,
                    frontier=[list(p) for p in plan.frontier], tasks=views)


@router.get("/tasks", response_model=TaskList, responses=ERRORS, summary="every scout's exploration task")
def list_tasks(mm: MissionDep, exploration: ExplorationDep) -> TaskList:
    """The planner's current targets (stepped first when the map or a status changed); reading them
    changes nothing."""
    return _tasks(exploration, mm.mission)


@router.put("/tasks/{agent}", response_model=TaskView, responses=ERRORS,
            summary="send a scout to a point (an operator override), or clear the override")
def put_task(mm: MissionDep, agent: AgentId, body: TaskOverride, exploration: ExplorationDep) -> TaskView:
    """The override wins over the planner until the scout reaches it or it is cleared. A target outside
    the mission's field is a 422; an unknown agent a 404."""
    target = None if body.target is None else (float(body.target[0]), float(body.target[1]))
    exploration.set_override(mm.mission, agent, target)
    for view in _tasks(exploration, mm.mission).tasks:
        if view.agent == agent:
            return view
    task = exploration.task(mm.mission, agent)  # an agent with no status yet
    return TaskView(agent=agent, target=None if task.target is None else list(task.target), reason=task.reason,
                    path=[], position=None, online=False, fallen=False, task_state=None,
                    override=None if target is None else list(target), since_t=None)


@router.get("/coverage", response_model=Coverage, responses=ERRORS,
            summary="share of the field's blocks holding a known cell, per layer and per agent")
def coverage(mm: MissionDep, exploration: ExplorationDep,
             block_m: Annotated[Finite | None, Query(gt=0, le=1000, description="block side (m); default one cell")]
             = None) -> Coverage:
    return Coverage.model_validate(exploration.coverage(mm.mission, block_m))
