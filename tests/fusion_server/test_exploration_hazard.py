"""The exploration planner's hazard cost, its grid paths smoothed by line of sight, and its target
preferences (own region, near candidates). Pure: hand-made maps, no registry, Zenoh or HTTP."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fusion_server.exploration.field import FieldGrid
from fusion_server.exploration.grid import MapGrid
from fusion_server.exploration.hazard import HazardCost, add_hazard, hazard_mask, slope_rad
from fusion_server.exploration.planner import Planner, PlannerConfig, ScoutView
from fusion_server.exploration.travel import cheapest_cells, cost_graph, segment_cells, smooth_cells

RES = 0.25


def test_slope_of_a_known_plane_is_its_angle_and_unknown_cells_have_none() -> None:
    ny, nx = 12, 16
    yy, xx = np.mgrid[0:ny, 0:nx] * RES
    z = math.tan(math.radians(20.0)) * xx + 0.0 * yy
    z[5, 5] = np.nan
    slope = slope_rad(z, RES)
    finite = np.isfinite(slope)
    assert not finite[5, 5] and finite.sum() == ny * nx - 1
    assert np.allclose(np.degrees(slope[finite]), 20.0, atol=1e-9)  # one-sided beside the hole, still exact


def test_an_isolated_known_cell_has_no_slope() -> None:
    z = np.full((5, 5), np.nan)
    z[2, 2] = 1.0
    assert np.isnan(slope_rad(z, RES)).all()


def test_a_known_crater_wall_marks_itself_and_the_unknown_beyond_it_but_not_the_mapped_level_ground() -> None:
    ny, nx = 40, 40
    known = np.zeros((ny, nx), bool)
    z = np.zeros((ny, nx))
    known[:, :10] = True  # level ground, x < 2.5 m
    known[:, 10:14] = True  # a wall dropping 25° toward +x
    z[:, 10:14] = -np.tan(np.radians(25.0)) * (np.arange(10, 14) - 9) * RES
    rule = HazardCost(steep_deg=14.0, rim_m=1.5, hazard_cost=20.0)
    mask = hazard_mask(z, known, RES, rule)
    assert mask[:, 11:14].all()  # the wall
    assert mask[:, 14:14 + 5].all()  # unknown within 1.5 m (6 cells) of it
    assert not mask[:, 14 + 7:].any()  # farther unknown ground stays as it was
    assert not mask[:, :9].any()  # known level ground is never marked
    cost = np.ones((ny, nx))
    out, m2 = add_hazard(cost, z, known, RES, rule)
    assert (m2 == mask).all() and np.allclose(out[mask], 21.0) and np.allclose(out[~mask], 1.0)


def test_a_gentle_undulation_is_not_a_hazard() -> None:
    yy, xx = np.mgrid[0:40, 0:40] * RES
    z = 0.4 * np.sin(xx / 2.0) * np.cos(yy / 3.0)  # slopes within about 11°
    known = np.ones_like(z, bool)
    assert np.degrees(np.nanmax(slope_rad(z, RES))) < 14.0
    assert not hazard_mask(z, known, RES, HazardCost()).any()


def test_the_hazard_rule_checks_its_numbers() -> None:
    with pytest.raises(ValueError, match="steep_deg"):
        HazardCost(steep_deg=95.0).check()
    with pytest.raises(ValueError, match="rim_m"):
        HazardCost(rim_m=float("nan")).check()


# ---- grid paths and their smoothing -------------------------------------------------------------


def _path_cost(cells: list[tuple[int, int]], cost: np.ndarray) -> float:
    """Line integral (cell units) of the polyline through the cell centres, sampled finely."""
    total = 0.0
    for a, b in itertools.pairwise(cells):
        rows, cols = segment_cells(a, b)
        total += math.hypot(b[0] - a[0], b[1] - a[1]) * float(cost[rows, cols].mean())
    return total


def test_over_uniform_ground_the_smoothed_path_is_the_straight_line() -> None:
    cost = np.full((30, 30), 1.5)
    graph = cost_graph(cost, RES)
    cells = cheapest_cells(graph, cost.shape, (2, 3), (25, 17))
    assert cells[0] == (2, 3) and cells[-1] == (25, 17) and len(cells) > 10  # the 8-connected staircase
    assert smooth_cells(cells, cost) == [(2, 3), (25, 17)]


def test_the_smoothed_path_goes_round_a_costly_patch_and_never_cuts_across_it() -> None:
    cost = np.ones((30, 30))
    cost[5:25, 10:14] = 50.0  # a wall with a gap at the top
    graph = cost_graph(cost, RES)
    cells = cheapest_cells(graph, cost.shape, (10, 2), (10, 25))
    smooth = smooth_cells(cells, cost)
    assert 2 < len(smooth) < len(cells)
    for a, b in itertools.pairwise(smooth):
        rows, cols = segment_cells(a, b)
        assert cost[rows, cols].max() == 1.0  # no shortcut crosses the patch
    assert _path_cost(smooth, cost) <= _path_cost(cells, cost) + 1e-9


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_smoothing_keeps_the_ends_and_never_crosses_dearer_ground_than_the_path(seed: int) -> None:
    rng = np.random.default_rng(seed)
    cost = rng.choice([1.0, 1.5, 20.0], size=(20, 20), p=[0.5, 0.3, 0.2])
    start, goal = (int(rng.integers(0, 20)), int(rng.integers(0, 20))), (int(rng.integers(0, 20)),
                                                                          int(rng.integers(0, 20)))
    cells = cheapest_cells(cost_graph(cost, RES), cost.shape, start, goal)
    smooth = smooth_cells(cells, cost)
    assert smooth[0] == start and smooth[-1] == goal
    dearest = max(cost[r, c] for r, c in cells)
    for a, b in itertools.pairwise(smooth):
        if max(abs(a[0] - b[0]), abs(a[1] - b[1])) <= 1:
            continue  # the grid's own move (a diagonal one touches the corner cells' boundary only)
        rows, cols = segment_cells(a, b)
        assert cost[rows, cols].max() <= dearest
    assert set(smooth) <= set(cells)


def test_an_unreachable_goal_has_no_path() -> None:
    cost = np.ones((10, 10))
    cost[:, 5] = np.inf
    assert cheapest_cells(cost_graph(cost, RES), cost.shape, (0, 0), (0, 9)) == []


# ---- target preferences -------------------------------------------------------------------------

FIELD = (0.0, 0.0, 20.0, 8.0)  # 10 × 4 blocks of 2 m


def _grid(known_cols_m: tuple[float, float]) -> MapGrid:
    fg = FieldGrid.of(FIELD, 0.5, 2.0)
    margin = 2
    ny, nx = fg.ny + 2 * margin, fg.nx + 2 * margin
    cx = (np.arange(fg.ix0 - margin, fg.ix0 - margin + nx) + 0.5) * 0.5
    known = np.zeros((ny, nx), bool)
    known[:, (cx >= known_cols_m[0]) & (cx < known_cols_m[1])] = True
    cost = np.where(known, 1.0, 1.5)
    return MapGrid.of(known, cost, fg, margin)


def test_each_scout_takes_a_target_in_its_own_region() -> None:
    grid = _grid((8.0, 12.0))  # the middle strip is known; frontiers left and right of it
    left, right = ScoutView("a", 8.5, 4.0, 1.0), ScoutView("b", 11.5, 4.0, 1.0)
    got = Planner(PlannerConfig(separation_m=0.0)).step(grid, [left, right], {}).assignments
    assert got["a"].target is not None and got["b"].target is not None
    assert got["a"].target[0] < 8.0 and got["b"].target[0] > 12.0


def test_near_candidates_win_over_a_long_walk_through_unknown_ground() -> None:
    grid = _grid((0.0, 0.0))  # nothing known yet: every block is a candidate
    scout = ScoutView("a", 1.0, 1.0, 1.0)
    near = Planner(PlannerConfig(near_cost=6.0)).step(grid, [scout], {}).assignments["a"]
    far = Planner(PlannerConfig(near_cost=1e9)).step(grid, [scout], {}).assignments["a"]
    assert near.target is not None and far.target is not None
    assert math.dist(far.target, (1.0, 1.0)) >= 10.0  # the long straight walk gains the most blocks
    assert math.dist(near.target, (1.0, 1.0)) <= 6.0 / 1.5 + 0.5
