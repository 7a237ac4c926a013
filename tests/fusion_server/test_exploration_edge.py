"""The exploration planner's edge band (fusion_server.exploration.hazard.edge_mask): paths between edge
blocks run a margin inside the field, so a scout whose estimate drifted does not walk off the simulated
ground. Pure: hand-made maps, no registry, Zenoh or HTTP."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fusion_server.exploration.field import FieldGrid
from fusion_server.exploration.hazard import HazardCost, add_hazard, edge_mask
from fusion_server.exploration.planner import PlannerConfig
from fusion_server.exploration.travel import cheapest_cells, cost_graph, segment_cells, smooth_cells

RES = 0.25
FIELD = (-10.0, -10.0, 10.0, 10.0)
MARGIN = 4


def _window() -> tuple[int, int, int, int]:
    fg = FieldGrid.of(FIELD, RES, 2.0)
    return fg.ix0 - MARGIN, fg.iy0 - MARGIN, fg.nx + 2 * MARGIN, fg.ny + 2 * MARGIN


def _centre(ix0: int, iy0: int, r: int, c: int) -> tuple[float, float]:
    return (ix0 + c + 0.5) * RES, (iy0 + r + 0.5) * RES


def _cell(ix0: int, iy0: int, x: float, y: float) -> tuple[int, int]:
    return math.floor(y / RES) - iy0, math.floor(x / RES) - ix0


def test_the_edge_band_is_the_cells_within_edge_m_of_the_border_and_all_outside() -> None:
    ix0, iy0, nx, ny = _window()
    mask = edge_mask(ix0, iy0, nx, ny, RES, FIELD, 1.0)
    for r, c in itertools.product(range(ny), range(nx)):
        x, y = _centre(ix0, iy0, r, c)
        inner = -9.0 < x < 9.0 and -9.0 < y < 9.0
        assert bool(mask[r, c]) == (not inner)
    # an edge block's centre (1 m inside) lies in a cell just inside the band's inner border
    assert not mask[_cell(ix0, iy0, -9.0, -9.0)] and not mask[_cell(ix0, iy0, 0.0, -9.0)]
    assert mask[_cell(ix0, iy0, 0.0, -9.2)] and mask[_cell(ix0, iy0, 0.0, -10.5)]
    assert not edge_mask(ix0, iy0, nx, ny, RES, FIELD, 0.0)[MARGIN:-MARGIN, MARGIN:-MARGIN].any()


def test_the_edge_cost_is_added_on_the_band_only() -> None:
    ix0, iy0, nx, ny = _window()
    edge = edge_mask(ix0, iy0, nx, ny, RES, FIELD, 1.0)
    known = np.ones((ny, nx), bool)
    cost, mask = add_hazard(np.full((ny, nx), 1.5), np.zeros((ny, nx)), known, RES, HazardCost(), edge)
    assert (mask == edge).all()
    assert np.allclose(cost[edge], 1.5 + HazardCost().edge_cost) and np.allclose(cost[~edge], 1.5)
    with pytest.raises(ValueError, match="edge_m"):
        HazardCost(edge_m=-1.0).check()


def _path_points(start: tuple[float, float], goal: tuple[float, float], edge_m: float) -> list[tuple[float, float]]:
    """The exploration service's path rule over uniform unknown ground with the edge band: the cheapest
    8-connected path, smoothed by line of sight, its inner vertices at cell centres."""
    ix0, iy0, nx, ny = _window()
    edge = edge_mask(ix0, iy0, nx, ny, RES, FIELD, edge_m)
    known = np.zeros((ny, nx), bool)
    cost, _ = add_hazard(np.full((ny, nx), 1.5), np.zeros((ny, nx)), known, RES, HazardCost(edge_m=edge_m), edge)
    a, b = _cell(ix0, iy0, *start), _cell(ix0, iy0, *goal)
    cells = smooth_cells(cheapest_cells(cost_graph(cost, RES), (ny, nx), a, b), cost)
    out: list[tuple[float, float]] = []
    for p, q in itertools.pairwise(cells):
        rows, cols = segment_cells(p, q)
        out.extend(_centre(ix0, iy0, int(r), int(c)) for r, c in zip(rows, cols, strict=True))
    return out


def _inset_m(p: tuple[float, float]) -> float:
    """Distance of a point inside the field to the field's border."""
    return min(p[0] - FIELD[0], FIELD[2] - p[0], p[1] - FIELD[1], FIELD[3] - p[1])


def test_a_scout_drifted_into_the_band_leaves_it_at_once_and_walks_along_its_inner_border() -> None:
    start, goal = (-9.0, -9.7), (9.0, -9.0)  # a scout 0.3 m from the border, bound for a corner block
    pts = _path_points(start, goal, 1.0)
    away = [p for p in pts if math.dist(p, start) > 1.0]
    assert away and min(_inset_m(p) for p in away) >= 1.0 - RES / 2
    # without the band the straight line along the edge keeps it at the border for metres
    near_border = [p for p in _path_points(start, goal, 0.0) if math.dist(p, start) > 1.0 and _inset_m(p) < 0.75]
    assert len(near_border) > 10


@settings(max_examples=25, deadline=None)
@given(a=st.tuples(st.integers(0, 9), st.integers(0, 9)), b=st.tuples(st.integers(0, 9), st.integers(0, 9)))
def test_paths_between_block_centres_never_enter_the_band(a: tuple[int, int], b: tuple[int, int]) -> None:
    """Any two block centres (every target is one): the path's cells all lie at least the band's width
    inside the field, less half a cell (a cell centre beside the border)."""
    start = (-9.0 + 2.0 * a[0], -9.0 + 2.0 * a[1])
    goal = (-9.0 + 2.0 * b[0], -9.0 + 2.0 * b[1])
    pts = _path_points(start, goal, 1.0)
    assert min((_inset_m(p) for p in pts), default=math.inf) >= 1.0 - RES / 2


def test_the_services_task_path_for_a_scout_by_the_edge_runs_inside_the_band() -> None:
    """The exploration service end to end (a real Registry, the planner, the path): a scout whose status
    puts it 0.3 m from the field's lower border gets a path that leaves the band within a metre and then
    stays out of it to its target."""
    from fusion_server.exploration.service import Exploration
    from fusion_server.registry import Registry
    from schemas.messages import AgentStatus, Pose, Twist

    registry = Registry(default_res_m=RES)
    with registry.lock:
        agent = registry.create_mission("m").agent("scout-1")
        agent.observe_status(AgentStatus(mission="m", agent="scout-1", epoch=1, t=1.0, robot="laikago",
                                         pose=Pose(p=(-9.0, -9.7, 0.4), q=(0.0, 0.0, 0.0, 1.0)),
                                         twist=Twist(v=(0, 0, 0), w=(0, 0, 0))), 0.0, 0.5, 1.0)
    registry.set_online("m", "scout-1", True)
    task = Exploration(registry, FIELD).task("m", "scout-1")
    assert task.reason == "frontier" and task.target is not None and len(task.path) >= 2
    assert _inset_m(task.target) >= 1.0 - 1e-9  # a block centre
    # a near target, as for a scout off the band (leaving the band does not make every target "far")
    assert math.dist(task.target, (-9.0, -9.7)) <= PlannerConfig().near_cost / PlannerConfig().unknown_cost + 1.0
    assert task.path[0] == (-9.0, -9.7)
    dense = []
    for p, q in itertools.pairwise(task.path):
        n = max(2, math.ceil(math.dist(p, q) / 0.05))
        dense += [(p[0] + (q[0] - p[0]) * k / n, p[1] + (q[1] - p[1]) * k / n) for k in range(n + 1)]
    away = [p for p in dense if math.dist(p, task.path[0]) > 1.0]
    assert away and min(_inset_m(p) for p in away) >= 1.0 - RES
