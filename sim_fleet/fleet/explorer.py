"""The exploring side of one scout process: ask for tasks, hand their paths to the simulated scout,
report the task in the statuses, and sample coverage for evaluation (docs/design.md "Team exploration").

Everything the scout decides comes from its own estimate (the frames' ``base_*``): where it is, whether
it arrived, whether it fell (tilt of the estimated attitude, or the trunk touching the ground, which a
robot feels). The truth only feeds the evaluation's footprint coverage.
"""

from __future__ import annotations

import contextlib
import math
from concurrent.futures import Future, ThreadPoolExecutor

import numpy as np

from agent.grid import LocalGrid
from agent.task_client import TaskingNode
from agent.tasking import TaskFollower
from schemas.messages import ProprioFrames, Task
from sim_fleet.control.navigation import HazardConfig, thin_path
from sim_fleet.fleet.coverage import BlockGrid
from sim_fleet.fleet.job import ScoutJob
from sim_fleet.scout import FALL_TILT_DEG, SimScout
from sim_fleet.truth import TruthBatch

WAYPOINT_SPACING_M = 0.75
"""A task's path is thinned to legs at least this long before the navigator gets it."""
COS_FALL = math.cos(math.radians(FALL_TILT_DEG))


def estimated_tilt_cos(q_xyzw: np.ndarray) -> float:
    """cos of the tilt of the body's z axis from the vertical, for a quaternion (x, y, z, w)."""
    x, y, z, w = (float(v) for v in q_xyzw)
    n2 = x * x + y * y + z * z + w * w
    return 1.0 - 2.0 * (x * x + y * y) / n2 if n2 > 0 else 1.0


def explore_start(field: tuple[float, float, float, float], index: int, count: int,
                  landmarks: list[tuple[float, float]]) -> tuple[tuple[float, float], tuple[float, float]]:
    """Where scout ``index`` of ``count`` starts and the point 1 m ahead it first walks to.

    The terrain's landmarks inside the field first (level, crater-free ground), then points on a ring
    around the field's centre; every scout faces the centre (or away from it, at the centre)."""
    xmin, ymin, xmax, ymax = field
    cx, cy = 0.5 * (xmin + xmax), 0.5 * (ymin + ymax)
    inside = [p for p in landmarks if xmin + 1 <= p[0] <= xmax - 1 and ymin + 1 <= p[1] <= ymax - 1]
    if index < len(inside):
        sx, sy = inside[index]
    else:
        k, n = index - len(inside), max(1, count - len(inside))
        r = 0.3 * min(xmax - xmin, ymax - ymin)
        a = 2 * math.pi * k / n + math.pi / 4
        sx, sy = cx + r * math.cos(a), cy + r * math.sin(a)
    d = math.hypot(cx - sx, cy - sy)
    ux, uy = ((cx - sx) / d, (cy - sy) / d) if d > 1e-6 else (1.0, 0.0)
    return (sx, sy), (sx + ux, sy + uy)


class Explorer:
    """Per batch: advance the task follower on the estimate, ask when due, re-target the scout, sample
    coverage every ``job.coverage_period_s`` of mission time."""

    def __init__(self, job: ScoutJob, scout: SimScout, grid: LocalGrid, node: TaskingNode | None,
                 follower: TaskFollower) -> None:
        if job.field is None:
            raise ValueError("an exploring scout needs a field")
        self.job, self.scout, self.grid, self.node, self.follower = job, scout, grid, node, follower
        self.blocks = BlockGrid(tuple(job.field), job.block_m)  # type: ignore[arg-type]
        self.truth_blocks: set[int] = set()
        self.series: list[tuple[float, list[int], list[int]]] = []
        """``(t_s, own-grid blocks, footprint blocks)`` so far, one sample per coverage period."""
        self._next_sample_s = 0.0
        self.fallen_estimate = False
        self._asker = ThreadPoolExecutor(max_workers=1, thread_name_prefix=f"{job.agent}-task")
        self._pending: Future[Task | None] | None = None
        self.hazard = HazardConfig()
        """The navigator's retreat from steep ground (sim_fleet.control.navigation), set on its first tick."""

    @property
    def covered(self) -> bool:
        """The server says there is nothing left to explore."""
        return self.follower.covered

    def after_batch(self, frames: ProprioFrames, truth: TruthBatch) -> None:
        t = float(frames.t[-1])
        xy = (float(frames.base_p[-1, 0]), float(frames.base_p[-1, 1]))
        self.fallen_estimate = self.fallen_estimate or estimated_tilt_cos(frames.base_q[-1]) < COS_FALL \
            or bool(truth.trunk_contact.any())
        follower, scout = self.follower, self.scout
        nav = scout.controller.nav
        if nav is not None and nav.hazard is None:
            nav.hazard = self.hazard
        retreated = nav is not None and nav.retreated
        before = follower.state
        state = follower.update(t, xy, arrived=before == "en_route" and scout.reached_goal and not retreated,
                                fallen=self.fallen_estimate, hazard=before == "en_route" and retreated)
        if before == "en_route" and state == "abandoned":
            scout.set_route([])  # stop where it is until the next task
        self._ask(t, xy)
        contact = truth.contact_p
        self.truth_blocks |= self.blocks.blocks_of_points(contact[..., 0], contact[..., 1])
        if t >= self._next_sample_s:
            self.sample(t)

    def _ask(self, t: float, xy: tuple[float, float]) -> None:
        """Ask for the task on a thread of its own (a slow or absent server must not stall the walk: a
        query may wait ``ASK_TIMEOUT_S``), take the answer on the first batch after it arrives."""
        if self.node is None:
            return
        follower, pending = self.follower, self._pending
        if pending is not None and pending.done():
            self._pending = None
            task = pending.result()
            if task is None:
                follower.no_answer(t)
            else:
                path = follower.offer(task, t, xy)
                if path is not None:
                    self.scout.set_route(thin_path(path, WAYPOINT_SPACING_M) if path else [])
        elif pending is None and follower.due(t):
            self._pending = self._asker.submit(self.node.ask)

    def close(self) -> None:
        """Stop the query thread (a query under way is left to time out)."""
        self._asker.shutdown(wait=False, cancel_futures=True)

    def sample(self, t_s: float) -> None:
        """Record the coverage now (called per period and once at the end)."""
        # the node's queryable thread reads the grid too: read it under the node's lock
        with self.node.lock if self.node is not None else contextlib.nullcontext():
            own = sorted(self.blocks.blocks_of_grid(self.grid))
        self.series.append((t_s, own, sorted(self.truth_blocks)))
        self._next_sample_s = (math.floor(t_s / self.job.coverage_period_s) + 1) * self.job.coverage_period_s

    def summary(self) -> dict[str, object]:
        last = self.series[-1] if self.series else (0.0, [], [])
        return {
            "field": list(self.blocks.field), "block_m": self.blocks.block_m,
            "coverage_own": self.blocks.fraction(set(last[1])),
            "coverage_footprint": self.blocks.fraction(set(last[2])),
            "coverage_series": [[t, own, foot] for t, own, foot in self.series],
            "tasks": self.follower.counters(), "task_state": self.follower.state,
            "covered_by_server": self.follower.covered, "fallen_estimate": self.fallen_estimate,
        }
