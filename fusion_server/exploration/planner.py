"""The exploration planner: one target per scout, ranked by information over travel cost (pure).

Each call of :meth:`Planner.step` takes the map (:class:`~fusion_server.exploration.grid.MapGrid`), the
scouts as their own statuses describe them and the operator overrides, and returns every scout's
:class:`Assignment`. Rules (docs/design.md "Team exploration"):

- **Candidates** are frontier blocks (unknown blocks next to known ones, inside the field): the planner
  works on blocks of ``block_m`` (2 m), not single cells, so a target is worth a walk.
- **Information gain** of a block for a scout: the unknown blocks the straight walk from the scout to the
  block's centre passes through (the target block included), each counted once and not counted when
  another scout's claim (its target and its walk) already covers it.
- **Rank**: ``gain / (travel cost + overhead)``, the travel cost from one Dijkstra over the fused cost
  map (the cost of ``paths/plan``); the overhead (the cost of a few metres) makes a trip that gains more
  blocks worth more than several short ones.
- **Preferences**: while a candidate remains, the scout's own region (blocks nearer to it than to any
  other active scout), then candidates within ``near_cost``; each narrows the choice only while it
  leaves a candidate (scouts spread out, walks do not cross, no target across the whole field).
- **Claims**: one per scout, never shared; a new target keeps ``separation_m`` from every other claimed
  target while such a candidate exists (otherwise the best unshared one: covering beats idling).
  Scouts are served greedily, the scout with the best candidate first.
- **Re-planning**: a claim ends when the scout reaches it (within ``reach_m``, or its status says
  ``reached`` for that target), when its block becomes known (someone mapped it), when the scout
  abandons it (status ``abandoned`` for that target, or no progress of ``progress_m`` toward it for
  ``abandon_after_s`` of its mission time; the block is then avoided by everyone for
  ``avoid_abandoned_s``; a reached block for ``avoid_reached_s``, until its cells arrive), and when the
  scout falls or goes offline (its claim is released, it gets no
  target).
- **Operator overrides** win over the planner until the scout reaches them (``reached_overrides`` tells
  the caller to clear them) or the operator clears them; the override's block counts as claimed, so a
  scout the planner had sent to that block gets another target.

Nothing here reads a clock: time is each scout's own mission time, so a step depends only on its inputs
and on the statuses seen before (asking for a task changes nothing).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

import numpy as np

from fusion_server.exploration.grid import MapGrid
from fusion_server.exploration.travel import cost_graph, travel_costs
from schemas.messages import TaskReason, TaskState

Point = tuple[float, float]
Block = tuple[int, int]


@dataclass(frozen=True)
class PlannerConfig:
    """The planner's parameters, each with its reason (defaults of the server's ``explore_*`` settings)."""

    block_m: float = 2.0
    """Side of a target block: the coverage acceptance counts 2 m blocks, and a scout walking through a
    block maps it, so planning cells would waste walks on cells of blocks already counted."""
    reach_m: float = 0.6
    """A scout this close to its target has reached it (about a body length)."""
    separation_m: float = 4.0
    """Least distance between two scouts' targets: two blocks apart, so scouts spread out."""
    abandon_after_s: float = 40.0
    """Mission time without ``progress_m`` of progress toward the target before the server gives it up
    (a walk at 0.2 m/s makes 8 m in that time)."""
    progress_m: float = 0.5
    """Progress toward the target that counts (above the pose noise of a standing scout)."""
    avoid_abandoned_s: float = 120.0
    """Mission time an abandoned block stays out of every scout's candidates."""
    avoid_reached_s: float = 10.0
    """Mission time a reached block stays out of the candidates: the scout's deltas (every 0.5 s) may
    reach the map after its status says it arrived, and the block must not be handed out again."""
    overhead_cost: float = 3.0
    """Cost added to every trip (about 2 m of typical ground): prefers trips that gain several blocks."""
    near_cost: float = 12.0
    """Travel cost (about 8 m of unknown ground) within which candidates are preferred while any exists:
    a far target holds a scout for most of a mission and its walk crosses other scouts' regions."""
    regions: bool = True
    """Prefer candidates in the scout's own region (the blocks nearer to it than to any other active
    scout) while any exists: scouts spread over the field and their walks do not cross."""
    unknown_cost: float = 1.5
    """Cost per metre of unknown ground (the ``unknown`` weight of the path cost): about that of typical
    known ground, so scouts cross unmapped ground instead of detouring over mapped ground (paths/plan's
    default of 3 suits route planning, not exploration)."""

    def check(self) -> None:
        for name in ("block_m", "reach_m", "progress_m", "abandon_after_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
        for name in ("separation_m", "avoid_abandoned_s", "avoid_reached_s", "overhead_cost", "unknown_cost",
                     "near_cost"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")


@dataclass(frozen=True)
class ScoutView:
    """One scout as its newest status (and its liveliness token) describes it."""

    agent: str
    x: float
    y: float
    t: float
    """Mission time (s) of the newest status."""
    online: bool = True
    fallen: bool = False
    task_state: TaskState | None = None
    task_target: Point | None = None


@dataclass(frozen=True)
class Assignment:
    """A scout's task: a target and why (``reason`` as on the wire), None with the reason it has none."""

    target: Point | None
    reason: TaskReason
    block: Block | None = None
    since_t: float | None = None
    """Mission time the scout got this target."""


@dataclass
class _Claim:
    target: Point
    origin: Point
    """Where the scout stood when it got the claim."""
    block: Block | None
    reason: TaskReason
    since_t: float
    best_dist_m: float
    best_t: float


@dataclass
class StepResult:
    assignments: dict[str, Assignment]
    reached_overrides: list[str] = field(default_factory=list)
    """Agents that reached their operator override: the caller clears those overrides."""
    abandoned: list[str] = field(default_factory=list)
    """Agents whose claim was abandoned in this step."""


def _near(a: Point | None, b: Point, tol_m: float) -> bool:
    return a is not None and math.hypot(a[0] - b[0], a[1] - b[1]) <= tol_m


class Planner:
    """One mission's claims and memory (see the module docstring)."""

    def __init__(self, config: PlannerConfig | None = None) -> None:
        self.config = config or PlannerConfig()
        self.config.check()
        self._claims: dict[str, _Claim] = {}
        self._avoid: dict[Block, float] = {}
        """Abandoned blocks → the mission time until which they are avoided."""
        self.last: dict[str, Assignment] = {}

    def claims(self) -> dict[str, Assignment]:
        return {a: Assignment(c.target, c.reason, c.block, c.since_t) for a, c in self._claims.items()}

    def step(self, grid: MapGrid, scouts: Iterable[ScoutView], overrides: Mapping[str, Point]) -> StepResult:
        cfg = self.config
        scouts = sorted(scouts, key=lambda s: s.agent)
        out = StepResult({})
        block_known = grid.block_known()
        now_t = max((s.t for s in scouts), default=0.0)
        self._avoid = {b: until for b, until in self._avoid.items() if until > now_t}
        free: list[ScoutView] = []
        for s in scouts:
            claim = self._claims.get(s.agent)
            if not s.online or s.fallen:
                self._claims.pop(s.agent, None)
                out.assignments[s.agent] = Assignment(None, "no_target")
                continue
            override = overrides.get(s.agent)
            if override is not None:
                if self._reached(s, override):
                    out.reached_overrides.append(s.agent)
                    self._claims.pop(s.agent, None)
                    free.append(s)
                    continue
                if claim is None or claim.reason != "operator" or claim.target != override:
                    claim = self._new_claim(s, override, grid.field.block_of(*override), "operator")
                else:
                    self._track(claim, s)
                self._claims[s.agent] = claim
                continue
            if claim is not None and claim.reason == "operator":  # the override was cleared
                claim = None
                self._claims.pop(s.agent, None)
            if claim is not None:
                self._track(claim, s)
                done = self._reached(s, claim.target) or (
                    claim.block is not None and bool(block_known[claim.block[1], claim.block[0]]))
                abandoned = not done and (
                    (s.task_state == "abandoned" and _near(s.task_target, claim.target, cfg.reach_m))
                    or s.t - claim.best_t > cfg.abandon_after_s)
                if abandoned:
                    out.abandoned.append(s.agent)
                    if claim.block is not None:
                        self._avoid[claim.block] = s.t + cfg.avoid_abandoned_s
                elif done and claim.block is not None:  # reached; its cells may not have arrived yet
                    self._avoid[claim.block] = max(self._avoid.get(claim.block, 0.0), s.t + cfg.avoid_reached_s)
                if done or abandoned:
                    self._claims.pop(s.agent, None)
                    claim = None
            if claim is None:
                free.append(s)
        # an operator's target takes its block: a scout the planner sent there is re-planned
        operator_blocks = {c.block: a for a, c in self._claims.items() if c.reason == "operator" and c.block}
        for s in scouts:
            c = self._claims.get(s.agent)
            if c is not None and c.block is not None and c.reason == "frontier" \
                    and operator_blocks.get(c.block, s.agent) != s.agent:
                del self._claims[s.agent]
                free.append(s)
        if free:
            active = [s for s in scouts if s.online and not s.fallen]
            self._assign(grid, block_known, free, active)
        for s in scouts:
            if s.agent in out.assignments:
                continue
            c = self._claims.get(s.agent)
            if c is not None:
                out.assignments[s.agent] = Assignment(c.target, c.reason, c.block, c.since_t)
            else:
                out.assignments[s.agent] = Assignment(None, "no_target" if not block_known.all() else "covered")
        for agent in list(self._claims):
            if agent not in out.assignments:  # a scout no longer reported at all
                del self._claims[agent]
        self.last = out.assignments
        return out

    # ---- claims -----------------------------------------------------------------------------------

    def _reached(self, s: ScoutView, target: Point) -> bool:
        tol = self.config.reach_m
        return _near((s.x, s.y), target, tol) or (s.task_state == "reached" and _near(s.task_target, target, tol))

    def _new_claim(self, s: ScoutView, target: Point, block: Block | None, reason: TaskReason) -> _Claim:
        dist = math.hypot(target[0] - s.x, target[1] - s.y)
        return _Claim(target, (s.x, s.y), block, reason, s.t, dist, s.t)

    def _track(self, claim: _Claim, s: ScoutView) -> None:
        """Progress toward the claim: ``best_t`` moves on when the scout gets ``progress_m`` closer."""
        dist = math.hypot(claim.target[0] - s.x, claim.target[1] - s.y)
        if s.t < claim.best_t:  # a restarted scout (new epoch): its mission time starts again
            claim.best_t = s.t
        if dist <= claim.best_dist_m - self.config.progress_m:
            claim.best_dist_m, claim.best_t = dist, s.t

    # ---- assignment -------------------------------------------------------------------------------

    def _assign(self, grid: MapGrid, block_known: np.ndarray, free: list[ScoutView],
                active: list[ScoutView] | None = None) -> None:
        cfg, fg = self.config, grid.field
        candidates = grid.frontier_blocks() & ~block_known
        for b in self._avoid:
            candidates[b[1], b[0]] = False
        by, bx = np.nonzero(candidates)
        if by.size == 0:
            return
        centres = np.array([fg.block_centre(int(i), int(j)) for i, j in zip(bx, by, strict=True)])
        owner: np.ndarray | None = None
        team = active if active is not None else free
        if cfg.regions and len(team) > 1:
            pos = np.array([(s.x, s.y) for s in team])
            d = np.hypot(centres[:, None, 0] - pos[None, :, 0], centres[:, None, 1] - pos[None, :, 1])
            owner = np.array([team[k].agent for k in np.argmin(d, axis=1)])
        cand_rows = np.array([grid.nearest_cell(float(x), float(y)) for x, y in centres])
        graph = cost_graph(grid.cost, grid.res_m)
        travel: dict[str, np.ndarray] = {}
        escape: dict[str, float] = {}
        clear = None if grid.hazard is None else ~grid.hazard
        for s in free:
            dist = travel_costs(graph, (grid.ny, grid.nx), grid.nearest_cell(s.x, s.y))
            travel[s.agent] = dist[cand_rows[:, 0], cand_rows[:, 1]]
            reach = dist[clear] if clear is not None and clear.any() else np.zeros(1)
            escape[s.agent] = float(np.min(reach)) if np.isfinite(reach).any() else 0.0
        pending = list(free)
        while pending:
            unknown = ~block_known.copy()
            for c in self._claims.values():  # what other scouts' claims will map
                unknown &= ~self._walk_blocks(grid, c)
            taken = {c.block for c in self._claims.values() if c.block is not None}
            best: tuple[float, ScoutView, int] | None = None
            for s in pending:
                mine = None if owner is None else owner == s.agent
                choice = self._best_for(grid, s, centres, bx, by, travel[s.agent], unknown, taken, mine,
                                        escape[s.agent])
                if choice is not None and (best is None or choice[0] > best[0]):
                    best = (choice[0], s, choice[1])
            if best is None:
                return
            _, s, i = best
            target = (float(centres[i, 0]), float(centres[i, 1]))
            self._claims[s.agent] = self._new_claim(s, target, (int(bx[i]), int(by[i])), "frontier")
            pending.remove(s)

    def _best_for(self, grid: MapGrid, s: ScoutView, centres: np.ndarray, bx: np.ndarray, by: np.ndarray,
                  cost: np.ndarray, unknown: np.ndarray, taken: set[Block],
                  mine: np.ndarray | None = None, escape: float = 0.0) -> tuple[float, int] | None:
        """``(score, candidate index)`` of the best candidate for scout ``s``, None without one.

        Preferences narrow the candidates only while some remain: the scout's own region (``mine``),
        then those within ``near_cost`` beyond ``escape`` (the scout's cost of leaving the hazard or edge
        cells it stands on, 0 elsewhere: a scout in the field's edge band would otherwise find every
        candidate "far" and take the longest walk), then ``separation_m`` from other targets."""
        cfg = self.config
        ok = np.isfinite(cost) & np.array([(int(i), int(j)) not in taken for i, j in zip(bx, by, strict=True)])
        if not ok.any():
            return None
        for prefer in (mine, cost - escape <= cfg.near_cost):
            if prefer is not None and (ok & prefer).any():
                ok = ok & prefer
        gain = self._segment_gain(grid, (s.x, s.y), centres, unknown)
        score = np.where(ok, gain / (cost + cfg.overhead_cost + 1e-9), -np.inf)
        others = [c.target for a, c in self._claims.items() if a != s.agent]
        if others and cfg.separation_m > 0:
            o = np.array(others)
            d = np.hypot(centres[:, None, 0] - o[None, :, 0], centres[:, None, 1] - o[None, :, 1]).min(axis=1)
            apart = d >= cfg.separation_m
            if (apart & ok).any():
                score = np.where(apart, score, -np.inf)
        i = int(np.argmax(score))
        return (float(score[i]), i) if np.isfinite(score[i]) else None

    @staticmethod
    def _segment_ids(grid: MapGrid, start: Point, ends: np.ndarray) -> np.ndarray:
        """``(k, n)`` block ids (``by·nbx + bx``, -1 outside the field) sampled every half cell along
        the straight walks from ``start`` to each of ``ends``."""
        fg = grid.field
        length = np.hypot(ends[:, 0] - start[0], ends[:, 1] - start[1])
        n = max(2, math.ceil(float(length.max(initial=0.0)) / (grid.res_m / 2)) + 1)
        t = np.linspace(0.0, 1.0, n)
        px = start[0] + t[None, :] * (ends[:, 0:1] - start[0])
        py = start[1] + t[None, :] * (ends[:, 1:2] - start[1])
        xmin, ymin, xmax, ymax = fg.field
        inside = (px >= xmin) & (px <= xmax) & (py >= ymin) & (py <= ymax)
        bxs = np.clip(((px - xmin) // fg.block_m).astype(np.int64), 0, fg.nbx - 1)
        bys = np.clip(((py - ymin) // fg.block_m).astype(np.int64), 0, fg.nby - 1)
        return np.where(inside, bys * fg.nbx + bxs, -1)

    @staticmethod
    def _segment_gain(grid: MapGrid, start: Point, centres: np.ndarray, unknown: np.ndarray) -> np.ndarray:
        """Per candidate: distinct ``unknown`` blocks met by the straight walk from ``start`` to its centre."""
        raw = Planner._segment_ids(grid, start, centres)
        valid = raw >= 0
        ids = np.where(valid & unknown.ravel()[np.where(valid, raw, 0)], raw, -1)
        ids.sort(axis=1)
        new = np.ones_like(ids, bool)
        new[:, 1:] = ids[:, 1:] != ids[:, :-1]
        return ((ids >= 0) & new).sum(axis=1).astype(np.float64)

    @staticmethod
    def _walk_blocks(grid: MapGrid, claim: _Claim) -> np.ndarray:
        """Blocks a claim will map: those its straight walk from the claim's origin meets."""
        fg = grid.field
        target = np.array([claim.target])
        ids = Planner._segment_ids(grid, claim.origin, target)[0]
        out = np.zeros((fg.nby, fg.nbx), bool)
        ids = ids[ids >= 0]
        out[ids // fg.nbx, ids % fg.nbx] = True
        return out
