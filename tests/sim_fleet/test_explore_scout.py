"""A simulated scout re-targeted while it walks (MuJoCo): it joins the new path ahead of itself instead
of walking back to the path's first point, and reaches the new goal."""

from __future__ import annotations

import math

from sim_fleet.scout import SimScout
from sim_fleet.terrains.registry import make_terrain


def test_a_new_path_planned_from_behind_the_scout_is_joined_ahead_and_walked_to_its_end() -> None:
    scout = SimScout(terrain=make_terrain("flat"), route=[(0.0, 0.0), (3.0, 0.0)], state_estimate="truth",
                     sensors="ideal")
    while scout.t < 5.0:
        scout.step_batch(0.1)
    x0, y0 = (float(v) for v in scout.data.qpos[0:2])
    assert x0 > 0.4 and not scout.fallen
    # a path from where the scout was a while ago (0.4 m behind it), then 1.2 m to its left
    scout.set_route([(x0 - 0.4, y0), (x0 + 0.3, y0), (x0 + 0.3, y0 + 1.2)])
    assert not scout.reached_goal
    xs = []
    while scout.t < 25.0 and not scout.reached_goal:
        scout.step_batch(0.1)
        xs.append(float(scout.data.qpos[0]))
    x, y = (float(v) for v in scout.data.qpos[0:2])
    assert scout.reached_goal and not scout.fallen
    assert math.hypot(x - (x0 + 0.3), y - (y0 + 1.2)) < 0.45
    assert min(xs) > x0 - 0.15  # never went back for the path's first point
    # an empty route stops it where it stands
    scout.set_route([])
    here = scout.data.qpos[0:2].copy()
    t_stop = scout.t + 3.0
    while scout.t < t_stop:
        scout.step_batch(0.1)
    assert math.hypot(*(scout.data.qpos[0:2] - here)) < 0.25 and scout.reached_goal
