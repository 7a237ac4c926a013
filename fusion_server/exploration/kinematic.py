"""Kinematic scouts for tests and benchmarks of the planner (no simulator, no server): points that walk
straight to their targets at a constant speed and map every cell within a radius of where they are.

It answers "how much of the field does the planner's choice of targets cover in a given walk" apart from
the controller and the estimators: each scout walks ``speed_mps`` toward its target every ``dt_s`` and
marks the cells whose centres lie within ``foot_radius_m`` (a scout maps about 0.5 m around its feet);
the planner is stepped every ``replan_s`` from the scouts' positions, as the server steps on statuses.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from fusion_server.exploration.field import Bbox, FieldGrid
from fusion_server.exploration.grid import MapGrid
from fusion_server.exploration.planner import Planner, PlannerConfig, ScoutView

MARGIN_CELLS = 4


@dataclass
class KinematicRun:
    """What one run measured."""

    covered: float
    """Share of the field's blocks known at the end."""
    walked_m: float
    """Metres walked by all scouts together."""
    history: list[tuple[float, float]] = field(default_factory=list)
    """``(mission time s, share of blocks known)`` at every re-plan."""
    claimed: set[tuple[int, int]] = field(default_factory=set)
    """Every block ever claimed."""
    step_s: list[float] = field(default_factory=list)
    """Wall time of each planner step (s)."""
    known: np.ndarray | None = None
    """``(ny, nx)`` the cells known at the end, over the field and a margin of MARGIN_CELLS."""
    origin_cell: tuple[int, int] = (0, 0)
    """``(ix, iy)`` of ``known[0, 0]``."""

    def known_centres(self, res_m: float) -> np.ndarray:
        """``(n, 2)`` centres (m) of the known cells."""
        if self.known is None:
            return np.zeros((0, 2))
        rows, cols = np.nonzero(self.known)
        return np.stack([(self.origin_cell[0] + cols + 0.5) * res_m, (self.origin_cell[1] + rows + 0.5) * res_m], 1)

    def time_to(self, share: float) -> float | None:
        """Mission time at which ``share`` of the blocks was first known, None if never."""
        return next((t for t, c in self.history if c >= share), None)


def explore(starts: list[tuple[float, float]], field_bbox: Bbox = (-10.0, -10.0, 10.0, 10.0),
            duration_s: float = 300.0, speed_mps: float = 0.2, res_m: float = 0.25, foot_radius_m: float = 0.5,
            dt_s: float = 0.5, replan_s: float = 1.0, config: PlannerConfig | None = None) -> KinematicRun:
    """Run kinematic scouts from ``starts`` for ``duration_s`` (see the module docstring)."""
    planner = Planner(config)
    fg = FieldGrid.of(field_bbox, res_m, planner.config.block_m)
    ny, nx = fg.ny + 2 * MARGIN_CELLS, fg.nx + 2 * MARGIN_CELLS
    cx = (np.arange(fg.ix0 - MARGIN_CELLS, fg.ix0 - MARGIN_CELLS + nx) + 0.5) * res_m
    cy = (np.arange(fg.iy0 - MARGIN_CELLS, fg.iy0 - MARGIN_CELLS + ny) + 0.5) * res_m
    gx, gy = np.meshgrid(cx, cy)
    known = np.zeros((ny, nx), bool)
    pos = {f"scout-{i + 1}": [float(x), float(y)] for i, (x, y) in enumerate(starts)}

    def mark(x: float, y: float) -> None:
        known[(gx - x) ** 2 + (gy - y) ** 2 <= foot_radius_m**2] = True

    for p in pos.values():
        mark(*p)
    run = KinematicRun(0.0, 0.0)
    targets: dict[str, tuple[float, float] | None] = {}
    every = max(1, round(replan_s / dt_s))
    for i in range(round(duration_s / dt_s)):
        t = i * dt_s
        if i % every == 0:
            grid = MapGrid.of(known, np.where(known, 1.0, planner.config.unknown_cost), fg, MARGIN_CELLS)
            run.history.append((t, float(grid.block_known().mean())))
            t0 = time.perf_counter()
            result = planner.step(grid, [ScoutView(a, p[0], p[1], t) for a, p in pos.items()], {})
            run.step_s.append(time.perf_counter() - t0)
            targets = {a: asg.target for a, asg in result.assignments.items()}
            run.claimed |= {asg.block for asg in result.assignments.values() if asg.block is not None}
        for agent, p in pos.items():
            target = targets.get(agent)
            if target is None:
                continue
            d = math.hypot(target[0] - p[0], target[1] - p[1])
            step = min(d, speed_mps * dt_s)
            if d > 0:
                p[0] += (target[0] - p[0]) / d * step
                p[1] += (target[1] - p[1]) / d * step
            run.walked_m += step
            mark(*p)
    final = MapGrid.of(known, np.ones((ny, nx)), fg, MARGIN_CELLS)
    run.covered = float(final.block_known().mean())
    run.known, run.origin_cell = known, (fg.ix0 - MARGIN_CELLS, fg.iy0 - MARGIN_CELLS)
    run.history.append((duration_s, run.covered))
    return run
