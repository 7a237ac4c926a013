"""The planner's travel economy on the acceptance's numbers, with kinematic scouts (no simulator): 4 scouts
at 0.2 m/s for 300 s on a 20 × 20 m field, each mapping the cells within 0.5 m of its feet, re-planned
every second from their positions, must hold ≥ 80 % of the 2 m blocks known and walk ≤ 240 m in all.
The walk is the straight line to the target (the cost map is flat here, so the planned path is too)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fusion_server.exploration.field import FieldGrid
from fusion_server.exploration.grid import MapGrid
from fusion_server.exploration.planner import Planner, PlannerConfig, ScoutView

FIELD = (-10.0, -10.0, 10.0, 10.0)
RES_M = 0.25
SPEED_MPS = 0.2
FOOT_RADIUS_M = 0.5
DT_S = 0.5
MARGIN = 4


def explore(starts: list[tuple[float, float]], duration_s: float = 300.0,
            config: PlannerConfig | None = None) -> tuple[float, float, set[tuple[int, int]]]:
    """``(share of blocks known, metres walked, every block ever claimed)``."""
    fg = FieldGrid.of(FIELD, RES_M, 2.0)
    ny, nx = fg.ny + 2 * MARGIN, fg.nx + 2 * MARGIN
    cx = (np.arange(fg.ix0 - MARGIN, fg.ix0 - MARGIN + nx) + 0.5) * RES_M
    cy = (np.arange(fg.iy0 - MARGIN, fg.iy0 - MARGIN + ny) + 0.5) * RES_M
    gx, gy = np.meshgrid(cx, cy)
    known = np.zeros((ny, nx), bool)
    pos = {f"scout-{i}": list(p) for i, p in enumerate(starts)}

    def mark(x: float, y: float) -> None:
        known[(gx - x) ** 2 + (gy - y) ** 2 <= FOOT_RADIUS_M**2] = True

    for p in pos.values():
        mark(*p)
    planner = Planner(config)
    walked, claimed = 0.0, set()
    targets: dict[str, tuple[float, float] | None] = {}
    steps = round(duration_s / DT_S)
    for i in range(steps):
        t = i * DT_S
        if i % round(1.0 / DT_S) == 0:
            grid = MapGrid.of(known, np.where(known, 1.0, planner.config.unknown_cost), fg, MARGIN)
            result = planner.step(grid, [ScoutView(a, p[0], p[1], t) for a, p in pos.items()], {})
            targets = {a: asg.target for a, asg in result.assignments.items()}
            claimed |= {asg.block for asg in result.assignments.values() if asg.block is not None}
        for agent, p in pos.items():
            target = targets.get(agent)
            if target is None:
                continue
            d = math.hypot(target[0] - p[0], target[1] - p[1])
            step = min(d, SPEED_MPS * DT_S)
            if d > 0:
                p[0] += (target[0] - p[0]) / d * step
                p[1] += (target[1] - p[1]) / d * step
            walked += step
            mark(*p)
    final = MapGrid.of(known, np.ones((ny, nx)), fg, MARGIN)
    return float(final.block_known().mean()), walked, claimed


@pytest.mark.parametrize("starts", [
    [(-1.0, -1.0), (1.0, -1.0), (-1.0, 1.0), (1.0, 1.0)],   # a team landed in the middle
    [(-9.0, -9.0), (-8.0, -9.0), (-9.0, -8.0), (-8.0, -8.0)],  # ... or in a corner
], ids=["centre", "corner"])
def test_four_scouts_cover_80_percent_of_the_blocks_in_300_s(starts: list[tuple[float, float]]) -> None:
    covered, walked, _ = explore(starts)
    assert covered >= 0.80, f"{covered:.0%} of the blocks known after 300 s"
    assert walked <= 4 * SPEED_MPS * 300 + 1e-6


def test_idle_time_is_small_and_coverage_grows_with_time() -> None:
    starts = [(-1.0, -1.0), (1.0, -1.0), (-1.0, 1.0), (1.0, 1.0)]
    short, walked_short, _ = explore(starts, duration_s=60.0)
    assert walked_short >= 0.9 * 4 * SPEED_MPS * 60  # scouts walk, they do not wait for targets
    assert 0.0 < short < explore(starts, duration_s=150.0)[0]
