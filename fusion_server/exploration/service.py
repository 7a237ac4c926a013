"""Exploration over the live registry: each mission's planner, its tasks, the coverage, the overrides.

:class:`Exploration` is what the Zenoh queryable (fusion_server.task_io) and the REST router
(fusion_server.routers.tasks) call. It reads the registry the way the REST handlers do (the lock per
tile), turns the agents' newest statuses into :class:`ScoutView` s and steps the mission's
:class:`Planner` when something changed since the last step (the map version, a status, a liveliness
change, an override). Reading a task therefore has no side effect of its own: the same inputs give the
same claims however often scouts or operators ask. With several replicas only the holder of the planner
lock steps; the others answer with their last plan.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass
from dataclasses import field as dc_field

import numpy as np
from scipy.sparse import csr_matrix

from fusion_server import paths
from fusion_server.errors import NotFoundError, RequestError
from fusion_server.exploration.field import DEFAULT_FIELD, Bbox, FieldError, FieldGrid, field_around
from fusion_server.exploration.grid import MapGrid, layer_known
from fusion_server.exploration.hazard import HazardCost
from fusion_server.exploration.overrides import MemoryTaskStore, TaskStore
from fusion_server.exploration.planner import Assignment, Planner, PlannerConfig, ScoutView
from fusion_server.exploration.travel import cheapest_cells, cost_graph, smooth_cells
from fusion_server.fused_map import MissionMap
from fusion_server.registry import Registry
from schemas import limits
from schemas.messages import Task
from schemas.raster import GetTile
from schemas.tile import TileData

MARGIN_CELLS = 4
"""Cells around the field in the planner's grid (room for paths along its edge)."""
REPLAN_PERIOD_S = 2.0
"""Wall seconds a plan is kept while only the map and the scouts' positions changed: every status (each
scout every 0.5 s) and every delta used to re-step the plan, which made task queries miss the scouts'
1 s timeout under load. A change of a scout's task state, liveliness or fall, or of an override,
or a scout's arrival at its target re-plans at once."""


@dataclass
class MissionPlan:
    """One step's outcome for one mission, as the routes show it."""

    key: tuple[object, ...]
    field: Bbox
    block_m: float
    assignments: dict[str, Assignment]
    scouts: dict[str, ScoutView]
    frontier: list[tuple[float, float]]
    """Centres of the frontier blocks (m)."""
    covered: float
    """Share of the field's blocks holding a known cell."""
    grid: MapGrid
    get_tile: GetTile
    """The map this plan was made on (tiles read once)."""
    paths: dict[str, list[tuple[float, float]]] = dc_field(default_factory=dict)
    made_s: float = 0.0
    """``time.monotonic()`` when the plan was made."""
    events: tuple[object, ...] = ()
    """The inputs that re-plan at once (task states, liveliness, falls, overrides)."""
    graph: csr_matrix | None = None
    """The cost grid's graph (built on the first path asked of this plan)."""


def _getter(registry: Registry, mm: MissionMap, agent: str | None = None) -> GetTile:
    """``get_tile`` over the fused map (or one agent's part), the lock taken per tile, each tile read once
    (a plan reads every layer of the same tiles several times)."""
    with registry.lock:
        present = set(mm.tiles())
    cache: dict[tuple[int, int], TileData | None] = {}

    def get_tile(tx: int, ty: int) -> TileData | None:
        key = (tx, ty)
        if key not in present:
            return None
        if key not in cache:
            with registry.lock:
                cache[key] = mm.fused_tile(tx, ty) if agent is None else mm.agent_tile(agent, tx, ty)
        return cache[key]

    return get_tile


class Exploration:
    """Planners per mission over ``registry`` (see the module docstring)."""

    def __init__(self, registry: Registry, field: Bbox | None = None, config: PlannerConfig | None = None,
                 store: TaskStore | None = None, hazard: HazardCost | None = None) -> None:
        self.registry = registry
        self.config = config or PlannerConfig()
        self.config.check()
        self.replan_period_s = REPLAN_PERIOD_S
        self.hazard = hazard or HazardCost()
        self.hazard.check()
        self.store: TaskStore = store or MemoryTaskStore()
        self._field_setting = field
        self._fields: dict[str, Bbox] = {}
        self._planners: dict[str, Planner] = {}
        self._plans: dict[str, MissionPlan] = {}
        self._priors: dict[str, tuple[int, paths.Prior]] = {}
        self._lock = threading.Lock()
        self.weights = paths.Weights(unknown=self.config.unknown_cost)

    # ---- inputs -------------------------------------------------------------------------------------

    def _mission(self, m: str) -> MissionMap:
        with self.registry.lock:
            mm = self.registry.mission(m)
        if mm is None:
            raise NotFoundError(f"unknown mission {m!r}")
        return mm

    def _scouts(self, mm: MissionMap) -> dict[str, ScoutView]:
        with self.registry.lock:
            out = {}
            for name, info in mm.agents.items():
                if info.pose is None:
                    continue
                out[name] = ScoutView(name, float(info.pose.p[0]), float(info.pose.p[1]), float(info.t or 0.0),
                                      online=info.online, fallen=info.fallen,
                                      task_state=info.task_state,  # type: ignore[arg-type]
                                      task_target=info.task_target)
            return out

    def field_of(self, m: str, scouts: dict[str, ScoutView] | None = None) -> Bbox:
        """The setting, else the default field around the mission's first scout (fixed once seen)."""
        if self._field_setting is not None:
            return self._field_setting
        known = self._fields.get(m)
        if known is not None:
            return known
        if scouts:
            first = min(scouts.values(), key=lambda s: (s.t, s.agent))
            self._fields[m] = field_around(first.x, first.y, DEFAULT_FIELD)
            return self._fields[m]
        return DEFAULT_FIELD

    def _prior(self, mm: MissionMap, get_tile: GetTile) -> paths.Prior:
        with self.registry.lock:
            version, tiles = mm.version, mm.tiles()
        hit = self._priors.get(mm.mission)
        if hit is not None and hit[0] == version:
            return hit[1]
        prior = paths.mission_prior(get_tile, tiles)
        self._priors[mm.mission] = (version, prior)
        return prior

    # ---- planning -----------------------------------------------------------------------------------

    def plan(self, m: str) -> MissionPlan:
        """The mission's plan, stepped first when its inputs changed (NotFoundError for a mission that
        does not exist)."""
        mm = self._mission(m)
        with self._lock:
            scouts = self._scouts(mm)
            overrides = self.store.task_overrides(m)
            with self.registry.lock:
                version = mm.version
            key = (version, tuple(sorted((a, s.t, s.online, s.fallen, s.task_state, s.task_target)
                                         for a, s in scouts.items())), tuple(sorted(overrides.items())))
            claims = self.claims(m)
            reach = self.config.reach_m

            def arrived(a: str, s: ScoutView) -> bool:
                c = claims.get(a)
                return c is not None and c.target is not None and math.dist((s.x, s.y), c.target) <= reach

            events = (tuple(sorted((a, s.online, s.fallen, s.task_state, s.task_target, arrived(a, s))
                                   for a, s in scouts.items())), tuple(sorted(overrides.items())))
            old = self._plans.get(m)
            if old is not None and (old.key == key or (
                    old.events == events and time.monotonic() - old.made_s < self.replan_period_s)):
                return old
            fg = FieldGrid.of(self.field_of(m, scouts), mm.res_m, self.config.block_m)
            if fg.nx * fg.ny > paths.MAX_PLAN_CELLS:
                raise RequestError(f"the field's {fg.nx}×{fg.ny} cells exceed the planner's limit of "
                                   f"{paths.MAX_PLAN_CELLS} cells")
            if old is not None and old.key[0] == version and (old.field, old.block_m) == (fg.field, fg.block_m):
                get_tile, grid = old.get_tile, old.grid  # only statuses or overrides changed
            else:
                get_tile = _getter(self.registry, mm)
                grid = MapGrid.read(get_tile, fg, self.weights, self._prior(mm, get_tile), MARGIN_CELLS,
                                    self.hazard)
            planner = self._planners.setdefault(m, Planner(self.config))
            if self.store.planner_lock(m):
                result = planner.step(grid, scouts.values(), overrides)
                for agent in result.reached_overrides:
                    self.store.clear_task_override(m, agent)
                assignments = result.assignments
            else:
                assignments = dict(planner.last)
            bk = grid.block_known()
            fb = grid.frontier_blocks() & ~bk
            frontier = [fg.block_centre(int(bx), int(by)) for by, bx in zip(*np.nonzero(fb), strict=True)]
            plan = MissionPlan(key, fg.field, fg.block_m, assignments, scouts, frontier, float(bk.mean()), grid,
                               get_tile, made_s=time.monotonic(), events=events)
            self._plans[m] = plan
            return plan

    def claims(self, m: str) -> dict[str, Assignment]:
        """The targets the mission's planner holds now (empty before its first step)."""
        planner = self._planners.get(m)
        return planner.claims() if planner is not None else {}

    def task(self, m: str, agent: str) -> Task:
        """The task message of ``agent``: target, path from its last position, reason."""
        try:
            plan = self.plan(m)
        except NotFoundError:
            return Task(mission=m, agent=agent, reason="unknown_agent")
        except RequestError:
            return Task(mission=m, agent=agent, reason="no_target")
        with self.registry.lock:
            mm = self.registry.mission(m)
            known_agent = mm is not None and agent in mm.agents
        a = plan.assignments.get(agent)
        if a is None:
            return Task(mission=m, agent=agent, reason="no_target" if known_agent else "unknown_agent")
        if a.target is None:
            return Task(mission=m, agent=agent, reason=a.reason)
        return Task(mission=m, agent=agent, target=a.target, path=self._path(m, plan, agent, a.target),
                    reason=a.reason)

    def _path(self, m: str, plan: MissionPlan, agent: str, target: tuple[float, float]) -> list[tuple[float, float]]:
        """The cheapest path from the scout to its target over the plan's cost grid (paths.plan's cost with
        the exploration weights and the hazard term), straightened by line of sight; cached per plan."""
        cached = plan.paths.get(agent)
        if cached is not None and cached[-1] == target:
            return cached
        s = plan.scouts.get(agent)
        if s is None:  # a claim from an earlier plan (another replica plans): no position to start from
            return [target]
        grid = plan.grid
        start_cell, goal_cell = grid.cell_of(s.x, s.y), grid.cell_of(*target)
        if start_cell is not None and goal_cell is not None:
            if plan.graph is None:
                plan.graph = cost_graph(grid.cost, grid.res_m)
            cells = smooth_cells(cheapest_cells(plan.graph, (grid.ny, grid.nx), start_cell, goal_cell), grid.cost)
            if cells:
                points = [(s.x, s.y), *(grid.cell_centre(r, c) for r, c in cells[1:-1]), target]
                if len(points) > limits.MAX_TASK_PATH_POINTS:
                    points = [*points[:limits.MAX_TASK_PATH_POINTS - 1], target]
                plan.paths[agent] = points
                return points
        mm = self._mission(m)
        get_tile = plan.get_tile
        margin = MARGIN_CELLS * mm.res_m
        region = paths.plan_region(plan.field, (s.x, s.y), target, margin)
        try:
            result = paths.plan(get_tile, mm.res_m, (s.x, s.y), target, region, self.weights,
                                self._prior(mm, get_tile))
            points = result.points
        except paths.PathInputError:  # a scout too far off the field for the grid: walk straight
            points = [(s.x, s.y), target]
        if len(points) > limits.MAX_TASK_PATH_POINTS:
            points = [*points[:limits.MAX_TASK_PATH_POINTS - 1], target]
        plan.paths[agent] = points
        return points

    # ---- overrides ------------------------------------------------------------------------------------

    def set_override(self, m: str, agent: str, target: tuple[float, float] | None) -> None:
        """Send ``agent`` to ``target`` (None clears): NotFoundError for an unknown mission or agent,
        RequestError for a target that is not finite or outside the mission's field."""
        mm = self._mission(m)
        with self.registry.lock:
            agents = sorted(mm.agents)
        if agent not in agents:
            raise NotFoundError(f"unknown agent {agent!r} in mission {m!r} (known: {', '.join(agents) or 'none'})")
        if target is None:
            self.store.clear_task_override(m, agent)
            return
        x, y = float(target[0]), float(target[1])
        if not (math.isfinite(x) and math.isfinite(y)):
            raise RequestError(f"target must be finite numbers, got {list(target)!r}")
        fg_field = self.field_of(m, self._scouts(mm))
        xmin, ymin, xmax, ymax = fg_field
        if not (xmin <= x <= xmax and ymin <= y <= ymax):
            raise RequestError(f"target ({x:g}, {y:g}) lies outside the mission's field "
                               f"[{xmin:g}, {ymin:g}, {xmax:g}, {ymax:g}]")
        self.store.save_task_override(m, agent, x, y, time.time())

    def overrides(self, m: str) -> dict[str, tuple[float, float]]:
        return self.store.task_overrides(m)

    # ---- coverage -------------------------------------------------------------------------------------

    def coverage(self, m: str, block_m: float | None = None) -> dict[str, object]:
        """Share of the field's blocks holding a known cell: any layer, per layer, per agent."""
        mm = self._mission(m)
        try:
            fg = FieldGrid.of(self.field_of(m, self._scouts(mm)), mm.res_m, block_m)
        except FieldError as err:
            raise RequestError(str(err)) from None
        window = (fg.ix0, fg.iy0, fg.nx, fg.ny)
        per_layer = layer_known(_getter(self.registry, mm), *window)
        any_known = np.zeros((fg.ny, fg.nx), bool)
        for mask in per_layer.values():
            any_known |= mask
        blocks = fg.nbx * fg.nby

        def share(mask: np.ndarray) -> float:
            return float(fg.block_any(mask).sum()) / blocks

        with self.registry.lock:
            agents = sorted(mm.agents)
        per_agent = {}
        for agent in agents:
            masks = layer_known(_getter(self.registry, mm, agent), *window)
            known = np.zeros((fg.ny, fg.nx), bool)
            for mask in masks.values():
                known |= mask
            per_agent[agent] = share(known)
        return {"mission": m, "field": list(fg.field), "block_m": fg.block_m, "blocks": blocks,
                "blocks_x": fg.nbx, "blocks_y": fg.nby, "covered": share(any_known),
                "layers": {layer: share(mask) for layer, mask in per_layer.items()}, "agents": per_agent}

