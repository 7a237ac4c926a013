"""fusion_server.paths on hand-built tiles: corridor, line integral, profile, evaluation, planner."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fusion_server import paths
from fusion_server.paths import PathInputError, Prior, Weights
from schemas.geometry import flat_index, tile_of_cell
from schemas.tile import TileData

RES = 1.0


class Grid:
    """A dict of TileData with setters by cell index (what a MissionMap's fused tiles are)."""

    def __init__(self) -> None:
        self.tiles: dict[tuple[int, int], TileData] = {}

    def _at(self, ix: int, iy: int) -> tuple[TileData, int]:
        tx, ty = (int(v) for v in tile_of_cell(ix, iy))
        return self.tiles.setdefault((tx, ty), TileData()), int(flat_index(ix, iy))

    def stats(self, ix: int, iy: int, layer: str, mean: float, vmin: float | None = None) -> None:
        tile, k = self._at(ix, iy)
        s = tile.stats[layer]
        s.n[k], s.mean[k], s.m2[k] = 1, mean, 0.0
        s.min[k] = mean if vmin is None else vmin
        s.max[k] = mean

    def slip(self, ix: int, iy: int, footholds: int, events: int) -> None:
        tile, k = self._at(ix, iy)
        tile.footholds[k], tile.events[k] = footholds, events

    def get(self, tx: int, ty: int) -> TileData | None:
        return self.tiles.get((tx, ty))


def test_segment_pieces_cut_at_cell_borders_including_negative_cells() -> None:
    ix, iy, length = paths.segment_pieces(np.array([-1.5, 0.5]), np.array([1.5, 0.5]), 1.0)
    assert ix.tolist() == [-2, -1, 0, 1]
    assert iy.tolist() == [0, 0, 0, 0]
    assert length.tolist() == pytest.approx([0.5, 1.0, 1.0, 0.5])
    # a diagonal through cell corners spends its length in the cells it crosses, none in the corner's others
    ix, iy, length = paths.segment_pieces(np.array([0.5, 0.5]), np.array([2.5, 2.5]), 1.0)
    assert list(zip(ix.tolist(), iy.tolist(), strict=True)) == [(0, 0), (1, 1), (2, 2)]
    assert length.sum() == pytest.approx(2 * math.sqrt(2))


def test_corridor_counts_each_cell_once_and_uses_centres() -> None:
    # An L-shaped path: both segments pass near cell (2, 0); it must appear once.
    pts = np.array([[0.5, 0.5], [2.5, 0.5], [2.5, 2.5]])
    ix, iy = paths.corridor_cells(pts, 0.5, 1.0)
    cells = list(zip(ix.tolist(), iy.tolist(), strict=True))
    assert sorted(cells) == [(0, 0), (1, 0), (2, 0), (2, 1), (2, 2)]
    # width 2: centres within 1 m of the polyline (distance exactly 1 counts)
    ix, iy = paths.corridor_cells(np.array([[0.5, 0.5], [2.5, 0.5]]), 2.0, 1.0)
    assert len(set(zip(ix.tolist(), iy.tolist(), strict=True))) == len(ix) == 3 * 3 + 2


def test_profile_samples_every_res_and_the_end() -> None:
    s, xy = paths.profile_points(np.array([[0.0, 0.0], [2.5, 0.0]]), 1.0)
    assert s.tolist() == [0.0, 1.0, 2.0, 2.5]
    assert xy[:, 0].tolist() == [0.0, 1.0, 2.0, 2.5]


def _row_map() -> Grid:
    """Cells (0..9, 0): cot 1, giim 0.5 (min 0.25), giam 2 (min 1), 10 footholds, ix events."""
    g = Grid()
    for ix in range(10):
        g.stats(ix, 0, "cot", 1.0)
        g.stats(ix, 0, "giim", 0.5, vmin=0.25 if ix != 4 else 0.125)
        g.stats(ix, 0, "giam", 2.0, vmin=1.0)
        g.stats(ix, 0, "elevation", 0.1 * ix)
        g.slip(ix, 0, 10, ix)
    return g


def test_evaluate_matches_a_hand_computed_map() -> None:
    g = _row_map()
    w = Weights()
    ev = paths.evaluate(g.get, RES, [[0.5, 0.5], [9.5, 0.5]], 0.5, w, Prior())
    assert ev.length == pytest.approx(9.0)
    assert ev.corridor_cells == 10 and ev.known_cells == 10 and ev.coverage == 1.0
    assert ev.slip_events == sum(range(10))
    assert ev.slip_rate == pytest.approx(45 / 100)
    assert (ev.cot_mean, ev.giim_mean, ev.giam_mean) == pytest.approx((1.0, 0.5, 2.0))
    assert (ev.giim_min, ev.giam_min) == (0.125, 1.0)
    cell_cost = [w.length + w.cot * 1.0 + w.slip * ix / 10 - w.giim * 0.5 - w.giam * 2.0 for ix in range(10)]
    pieces = [0.5] + [1.0] * 8 + [0.5]
    assert ev.cost == pytest.approx(sum(c * p for c, p in zip(cell_cost, pieces, strict=True)))
    assert [p["s"] for p in ev.profile] == [float(i) for i in range(10)]
    assert [p["slip"] for p in ev.profile] == pytest.approx([ix / 10 for ix in range(10)])
    assert ev.profile[3]["elevation"] == pytest.approx(0.3)


def test_unknown_cells_cost_unknown_and_lower_coverage() -> None:
    g = _row_map()
    ev = paths.evaluate(g.get, RES, [[0.5, 0.5], [0.5, 3.5]], 0.5, Weights(unknown=7.0), Prior())
    assert ev.corridor_cells == 4 and ev.known_cells == 1 and ev.coverage == 0.25
    known_cost = 1 + 0.5 - 0.25 - 0.1  # cell (0, 0): rate 0
    assert ev.cost == pytest.approx(0.5 * known_cost + 2.5 * 7.0)


def test_missing_term_takes_the_prior_and_cost_is_floored() -> None:
    g = Grid()
    g.stats(0, 0, "elevation", 1.0)  # known, but no cost layer
    g.stats(1, 0, "giim", 100.0)  # margin so large the cost would be negative
    prior = Prior(cot=2.0, rate=0.1, giim=0.0, giam=0.0)
    w = Weights()
    ev = paths.evaluate(g.get, RES, [[0.0, 0.5], [2.0, 0.5]], 0.5, w, prior)
    first = w.length + w.cot * 2.0 + w.slip * 0.1
    assert ev.cost == pytest.approx(first * 1.0 + paths.COST_FLOOR * 1.0)


def test_mission_prior_is_the_mean_of_known_cells() -> None:
    g = _row_map()
    prior = paths.mission_prior(g.get, list(g.tiles))
    assert prior.cot == pytest.approx(1.0) and prior.rate == pytest.approx(0.45)


@pytest.mark.parametrize(
    ("points", "width", "message"),
    [([[0.0, 0.0]], 0.5, "at least 2 points"), ([[0.0, 0.0], [1.0, 1.0]], 0.0, "width"),
     ([[0.0, 0.0], [1.0, math.nan]], 0.5, "finite"), ([[0.0, 0.0], [1e9, 0.0]], 0.5, "too long")],
)
def test_bad_paths_are_refused_with_a_reason(points: list[list[float]], width: float, message: str) -> None:
    with pytest.raises(PathInputError, match=message):
        paths.evaluate(Grid().get, RES, points, width)


def _band_map() -> Grid:
    """20 × 11 known cells; a band x ∈ 9..11, y ∈ 0..5 slips 9 times in 10 footholds."""
    g = Grid()
    for ix in range(20):
        for iy in range(11):
            g.stats(ix, iy, "cot", 1.0)
            band = 9 <= ix <= 11 and iy <= 5
            g.slip(ix, iy, 10, 9 if band else 0)
    return g


def test_plan_goes_around_a_slip_band_only_when_slip_is_weighted() -> None:
    g = _band_map()
    start, goal = (2.5, 2.5), (17.5, 2.5)
    region = paths.plan_region((0.0, 0.0, 20.0, 11.0), start, goal, 2.0)
    through = paths.plan(g.get, RES, start, goal, region, Weights(slip=0.0), Prior())
    around = paths.plan(g.get, RES, start, goal, region, Weights(slip=5.0), Prior())
    ev_through = paths.evaluate(g.get, RES, through.points, 0.5, Weights(slip=0.0))
    ev_around = paths.evaluate(g.get, RES, around.points, 0.5, Weights(slip=5.0))
    assert through.points[0] == start and through.points[-1] == goal
    assert ev_through.length == pytest.approx(15.0)  # straight
    assert ev_through.slip_events > 0
    assert ev_around.slip_events == 0
    assert max(y for _, y in around.points) > 5.0
    # optimality: the straight line, evaluated with slip weighted, costs more than the detour
    assert paths.evaluate(g.get, RES, through.points, 0.5, Weights(slip=5.0)).cost > ev_around.cost


def _heapq_dijkstra(cost: dict[tuple[int, int], float], start: tuple[int, int], goal: tuple[int, int]) -> float:
    """An independent 8-connected shortest path (edge = step × mean of the two cells' costs)."""
    import heapq

    dist = {start: 0.0}
    heap = [(0.0, start)]
    while heap:
        d, (x, y) = heapq.heappop(heap)
        if (x, y) == goal:
            return d
        if d > dist[(x, y)]:
            continue
        for dx in (-1, 0, 1):
            for dy in (-1, 0, 1):
                nb = (x + dx, y + dy)
                if (dx, dy) == (0, 0) or nb not in cost:
                    continue
                nd = d + math.hypot(dx, dy) * RES * (cost[(x, y)] + cost[nb]) / 2
                if nd < dist.get(nb, math.inf):
                    dist[nb] = nd
                    heapq.heappush(heap, (nd, nb))
    raise AssertionError("unreachable")


def test_plan_cost_equals_the_grid_optimum() -> None:
    """The returned polyline's line integral equals an independent search's optimum."""
    g = _band_map()
    w = Weights()
    start, goal = (2.5, 2.5), (17.5, 2.5)  # cell centres: no partial first/last piece
    region = paths.plan_region((0.0, 0.0, 20.0, 11.0), start, goal, 2.0)
    result = paths.plan(g.get, RES, start, goal, region, w, Prior())
    ix0, iy0, nx, ny = -2, -2, 24, 15
    sampler = paths.CellSampler(g.get)
    gx, gy = np.meshgrid(np.arange(ix0, ix0 + nx), np.arange(iy0, iy0 + ny))
    costs = sampler.cost(gx.ravel(), gy.ravel(), w, Prior())
    cost = dict(zip(zip(gx.ravel().tolist(), gy.ravel().tolist(), strict=True), costs.tolist(), strict=True))
    best = _heapq_dijkstra(cost, (2, 2), (17, 2))
    assert paths.evaluate(g.get, RES, result.points, 0.5, w).cost == pytest.approx(best, rel=1e-12)
    assert result.grid_cells == nx * ny


def test_plan_refuses_a_grid_over_the_limit() -> None:
    region = paths.plan_region(None, (0.0, 0.0), (5000.0, 5000.0), 1.0)
    with pytest.raises(PathInputError, match="limit"):
        paths.plan(Grid().get, RES, (0.0, 0.0), (5000.0, 5000.0), region)


def test_plan_off_the_map_crosses_unknown_ground() -> None:
    g = _band_map()
    start, goal = (-3.5, 2.5), (2.5, 2.5)  # start 3.5 m west of the map
    region = paths.plan_region((0.0, 0.0, 20.0, 11.0), start, goal, 1.0)
    result = paths.plan(g.get, RES, start, goal, region)
    assert result.points[0] == start and result.points[-1] == goal
    assert paths.evaluate(g.get, RES, result.points, 0.5).coverage < 1.0


def test_plan_inside_one_cell_is_the_straight_segment() -> None:
    result = paths.plan(Grid().get, RES, (0.2, 0.2), (0.7, 0.9), (-1.0, -1.0, 2.0, 2.0))
    assert result.points == [(0.2, 0.2), (0.7, 0.9)]
