"""fusion_server.exploration on hand-made maps: field and blocks, frontier extraction, travel cost,
ranking (information over cost), claims never shared, separation, release on offline, falls and
abandonment, arrival, operator override precedence. Pure: no registry, Zenoh or HTTP."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fusion_server.exploration.field import FieldError, FieldGrid, field_around, parse_field
from fusion_server.exploration.grid import MapGrid, frontier
from fusion_server.exploration.overrides import MemoryTaskStore
from fusion_server.exploration.planner import Planner, PlannerConfig, ScoutView
from fusion_server.exploration.travel import cost_graph, travel_costs

RES = 0.5
MARGIN = 2
FIELD = (0.0, 0.0, 12.0, 8.0)  # 6 × 4 blocks of 2 m, 24 × 16 cells of 0.5 m


def grid_of(known_xy: list[tuple[float, float, float, float]] = (), cost: dict[tuple[int, int], float] | None = None,
            field: tuple[float, float, float, float] = FIELD) -> MapGrid:
    """A map over ``field`` where the rectangles ``known_xy`` (xmin, ymin, xmax, ymax, m) are known; known
    cells cost 1, unknown 1.5 per metre, and ``cost`` sets the cost of given field cells (col, row)."""
    fg = FieldGrid.of(field, RES, 2.0)
    ny, nx = fg.ny + 2 * MARGIN, fg.nx + 2 * MARGIN
    cx = (np.arange(fg.ix0 - MARGIN, fg.ix0 - MARGIN + nx) + 0.5) * RES
    cy = (np.arange(fg.iy0 - MARGIN, fg.iy0 - MARGIN + ny) + 0.5) * RES
    gx, gy = np.meshgrid(cx, cy)
    known = np.zeros((ny, nx), bool)
    for x0, y0, x1, y1 in known_xy:
        known |= (gx >= x0) & (gx <= x1) & (gy >= y0) & (gy <= y1)
    c = np.where(known, 1.0, 1.5)
    for (col, row), v in (cost or {}).items():
        c[row + MARGIN, col + MARGIN] = v
    return MapGrid.of(known, c, fg, MARGIN)


def scout(agent: str, x: float, y: float, t: float = 0.0, **kw: object) -> ScoutView:
    return ScoutView(agent, x, y, t, **kw)  # type: ignore[arg-type]


# ---- field and blocks ---------------------------------------------------------------------------------

def test_field_parsing_and_its_errors() -> None:
    assert parse_field("-10, -10, 10, 10") == (-10.0, -10.0, 10.0, 10.0)
    for bad, words in (("1,2,3", "4 numbers"), ("a,b,c,d", "4 numbers"), ("0,0,nan,1", "finite"),
                       ("5,0,1,1", "xmin < xmax"), ("0,0,5000,1", "at most")):
        with pytest.raises(FieldError, match=words):
            parse_field(bad)


def test_field_around_keeps_the_default_when_the_scout_is_inside_and_moves_it_otherwise() -> None:
    assert field_around(3.0, -2.0) == (-10.0, -10.0, 10.0, 10.0)
    assert field_around(30.0, 0.0) == (20.0, -10.0, 40.0, 10.0)


def test_blocks_of_a_field_whose_side_the_block_does_not_divide() -> None:
    fg = FieldGrid.of((0.0, 0.0, 5.0, 3.0), 0.5, 2.0)
    assert (fg.nx, fg.ny, fg.nbx, fg.nby) == (10, 6, 3, 2)
    assert fg.bx_of_col.tolist() == [0, 0, 0, 0, 1, 1, 1, 1, 2, 2]
    assert fg.block_centre(2, 1) == (4.5, 2.5)  # the narrow last block's own centre
    assert fg.block_of(4.9, 0.1) == (2, 0) and fg.block_of(5.1, 0.0) is None
    cells = np.zeros((6, 10), bool)
    cells[5, 9] = True
    assert fg.block_any(cells).tolist() == [[False, False, False], [False, False, True]]


# ---- frontier -----------------------------------------------------------------------------------------

def test_frontier_is_the_ring_of_unknown_cells_around_the_known_ones() -> None:
    known = np.zeros((7, 7), bool)
    known[2:5, 2:5] = True
    ring = frontier(known)
    assert ring.sum() == 16 and not (ring & known).any()
    assert ring[1, 1:6].all() and ring[5, 1:6].all() and ring[1:6, 1].all() and ring[1:6, 5].all()
    inside = np.zeros_like(known)
    inside[:, :4] = True
    assert frontier(known, inside).sum() == 9  # rows 1 and 5 cols 1..3, col 1 rows 2..4
    assert not frontier(np.zeros((5, 5), bool)).any() and not frontier(np.ones((5, 5), bool)).any()


def test_frontier_blocks_of_a_map() -> None:
    g = grid_of([(0.0, 0.0, 1.9, 1.9)])  # block (0, 0) known
    assert g.block_known().sum() == 1
    fb = g.frontier_blocks()
    assert sorted(zip(*np.nonzero(fb), strict=True)) == [(0, 1), (1, 0), (1, 1)]
    assert g.frontier_cells().sum() == 2 * 4 + 1  # the L around the 4 × 4 known cells
    assert grid_of().frontier_blocks().all()  # nothing known: anywhere goes


# ---- travel cost ---------------------------------------------------------------------------------------

def test_travel_cost_is_the_line_integral_of_the_cheapest_grid_path() -> None:
    cost = np.ones((5, 5))
    cost[:, 2] = 10.0  # a costly column, except at the top row
    cost[4, 2] = 1.0
    dist = travel_costs(cost_graph(cost, 0.5), (5, 5), (0, 0))
    assert dist[0, 1] == pytest.approx(0.5) and dist[1, 1] == pytest.approx(0.5 * math.sqrt(2))
    # crossing the costly column in row 0 is an upper bound of the optimum
    direct = 0.5 * (1 + 10) / 2 * 2 + 0.5 * 2  # crossing the costly column in row 0
    assert dist[0, 4] < direct + 1e-9


# ---- ranking ---------------------------------------------------------------------------------------------

def test_the_cheaper_of_two_equal_frontiers_wins_and_cost_turns_the_choice() -> None:
    known = [(4.0, 0.0, 7.9, 7.9)]  # blocks x 2..3 known; frontier blocks at x 1 and x 4
    planner = Planner(PlannerConfig(separation_m=0.0))
    got = planner.step(grid_of(known), [scout("a", 5.5, 4.0)], {}).assignments["a"]
    assert got.reason == "frontier" and got.block is not None and got.block[0] == 1  # nearer side
    # make the left frontier slippery (cost 20 per metre): the right one wins
    expensive = {(c, r): 20.0 for c in range(0, 8) for r in range(16)}
    got = Planner(PlannerConfig(separation_m=0.0)).step(grid_of(known, expensive), [scout("a", 5.5, 4.0)], {})
    assert got.assignments["a"].block is not None and got.assignments["a"].block[0] == 4


def test_unknown_blocks_on_the_way_count_and_the_overhead_favours_longer_trips() -> None:
    # rows 0 and 1 of blocks known except block (1, 1); rows 2 and 3 unknown; the scout in block (1, 0).
    # Block (1, 1): gain 1, cost 1 + 1.5 = 2.5; the row-2 blocks behind it: gain 2 (their straight walk
    # crosses (1, 1)), cost about 5.5 (a little less for (0, 2) and (2, 2), partly over known ground).
    known = [(0.0, 0.0, 11.9, 1.9), (0.0, 2.0, 1.9, 3.9), (4.0, 2.0, 11.9, 3.9)]
    with_overhead = Planner(PlannerConfig(separation_m=0.0, overhead_cost=3.0))  # 1/5.5 < 2/8.5
    far = with_overhead.step(grid_of(known), [scout("a", 3.0, 1.0)], {}).assignments["a"].block
    assert far is not None and far[1] == 2
    without = Planner(PlannerConfig(separation_m=0.0, overhead_cost=0.0))  # 1/2.5 > 2/5.5
    assert without.step(grid_of(known), [scout("a", 3.0, 1.0)], {}).assignments["a"].block == (1, 1)


# ---- claims ---------------------------------------------------------------------------------------------

@settings(max_examples=40, deadline=None)
@given(known=st.lists(st.tuples(st.integers(0, 5), st.integers(0, 3)), max_size=20),
       positions=st.lists(st.tuples(st.floats(0, 12), st.floats(0, 8)), min_size=1, max_size=6))
def test_claims_are_never_shared_and_always_unknown_blocks_of_the_field(
        known: list[tuple[int, int]], positions: list[tuple[float, float]]) -> None:
    rects = [(bx * 2.0, by * 2.0, bx * 2.0 + 1.9, by * 2.0 + 1.9) for bx, by in known]
    g = grid_of(rects)
    planner = Planner()
    scouts = [scout(f"s{i}", x, y) for i, (x, y) in enumerate(positions)]
    for t in (0.0, 1.0):
        result = planner.step(g, [scout(s.agent, s.x, s.y, t) for s in scouts], {})
        blocks = [a.block for a in result.assignments.values() if a.target is not None]
        assert len(blocks) == len(set(blocks))
        bk = g.block_known()
        for a in result.assignments.values():
            if a.target is not None:
                assert a.block is not None and not bk[a.block[1], a.block[0]]
                assert 0 <= a.target[0] <= 12 and 0 <= a.target[1] <= 8
            else:
                assert a.reason == ("covered" if bk.all() else "no_target")


def test_targets_keep_the_separation_while_the_field_has_room() -> None:
    planner = Planner(PlannerConfig(separation_m=4.0))
    result = planner.step(grid_of([(4.0, 2.0, 7.9, 5.9)]), [scout("a", 6.0, 4.0), scout("b", 6.1, 4.0)], {})
    ta, tb = result.assignments["a"].target, result.assignments["b"].target
    assert ta is not None and tb is not None and math.dist(ta, tb) >= 4.0


def test_an_offline_scout_releases_its_claim_for_the_others() -> None:
    g = grid_of([(4.0, 0.0, 7.9, 7.9)])
    planner = Planner(PlannerConfig(separation_m=0.0))
    first = planner.step(g, [scout("a", 4.5, 4.0), scout("b", 11.0, 4.0)], {}).assignments
    assert first["a"].target is not None
    second = planner.step(g, [scout("a", 4.5, 4.0, 1.0, online=False), scout("b", 11.0, 4.0, 1.0)], {})
    assert second.assignments["a"].target is None and second.assignments["a"].reason == "no_target"
    assert "a" not in planner.claims()
    # b's own claim stays (it has not arrived); a's block is free again for a newcomer
    c = planner.step(g, [scout("a", 4.5, 4.0, 2.0, online=False), scout("b", 11.0, 4.0, 2.0),
                         scout("c", 4.5, 4.0, 2.0)], {}).assignments
    assert c["c"].block == first["a"].block and c["b"].block == first["b"].block


def test_a_fallen_scout_gets_no_target() -> None:
    planner = Planner()
    g = grid_of([(4.0, 0.0, 7.9, 7.9)])
    assert planner.step(g, [scout("a", 5.0, 4.0)], {}).assignments["a"].target is not None
    got = planner.step(g, [scout("a", 5.0, 4.0, 1.0, fallen=True)], {}).assignments["a"]
    assert (got.target, got.reason) == (None, "no_target") and not planner.claims()


def test_no_progress_abandons_the_target_and_the_block_is_avoided() -> None:
    cfg = PlannerConfig(abandon_after_s=10.0, separation_m=0.0)
    planner = Planner(cfg)
    g = grid_of([(4.0, 0.0, 7.9, 7.9)])
    first = planner.step(g, [scout("a", 5.0, 4.0, 0.0)], {})
    assert planner.step(g, [scout("a", 5.0, 4.0, 9.0)], {}).assignments["a"] == first.assignments["a"]
    late = planner.step(g, [scout("a", 5.0, 4.0, 10.5)], {})
    assert late.abandoned == ["a"] and late.assignments["a"].block != first.assignments["a"].block
    assert late.assignments["a"].since_t == 10.5


def test_progress_keeps_the_target_and_the_scouts_own_abandon_ends_it() -> None:
    planner = Planner(PlannerConfig(abandon_after_s=10.0, separation_m=0.0))
    g = grid_of([(4.0, 0.0, 7.9, 7.9)])
    target = planner.step(g, [scout("a", 5.0, 4.0, 0.0)], {}).assignments["a"].target
    assert target is not None
    x = 5.0
    for t in range(1, 30):  # walking toward it at 0.1 m/s: progress, never abandoned
        x += 0.1 * (1 if target[0] > x else -1)
        got = planner.step(g, [scout("a", x, 4.0, float(t))], {}).assignments["a"]
        if got.target != target:
            break
        assert got.target == target
    abandoned = planner.step(g, [scout("a", x, 4.0, 31.0, task_state="abandoned", task_target=target)], {})
    assert abandoned.abandoned == ["a"] and abandoned.assignments["a"].target != target


def test_arrival_or_a_mapped_target_block_gives_a_new_target() -> None:
    planner = Planner(PlannerConfig(separation_m=0.0))
    g = grid_of([(4.0, 0.0, 7.9, 7.9)])
    first = planner.step(g, [scout("a", 5.0, 4.0)], {}).assignments["a"]
    assert first.target is not None
    arrived = planner.step(g, [scout("a", *first.target, 5.0)], {}).assignments["a"]
    assert arrived.target is not None and arrived.block != first.block
    # someone maps the new target's block: re-planned without the scout moving
    bx, by = arrived.block  # type: ignore[misc]
    g2 = grid_of([(4.0, 0.0, 7.9, 7.9), (bx * 2.0, by * 2.0, bx * 2.0 + 1.0, by * 2.0 + 1.0)])
    again = planner.step(g2, [scout("a", *first.target, 6.0)], {}).assignments["a"]
    assert again.block not in (first.block, arrived.block)


def test_a_reached_block_whose_cells_have_not_arrived_is_not_handed_out_again() -> None:
    planner = Planner(PlannerConfig(separation_m=0.0))
    g = grid_of([(4.0, 0.0, 7.9, 7.9)])
    first = planner.step(g, [scout("a", 5.0, 4.0)], {}).assignments["a"]
    assert first.target is not None
    # the status says it arrived, the map does not show the block yet (deltas lag the status)
    for t in (5.0, 6.0, 14.0):
        again = planner.step(g, [scout("a", *first.target, t)], {}).assignments["a"]
        assert again.block != first.block


def test_everything_known_is_covered() -> None:
    got = Planner().step(grid_of([FIELD]), [scout("a", 1.0, 1.0)], {}).assignments["a"]
    assert (got.target, got.reason) == (None, "covered")


# ---- operator overrides -----------------------------------------------------------------------------------

def test_an_operator_override_wins_until_reached_then_the_planner_resumes() -> None:
    planner = Planner(PlannerConfig(separation_m=0.0))
    g = grid_of([(4.0, 0.0, 7.9, 7.9)])
    store = MemoryTaskStore()
    store.save_task_override("m", "a", 6.0, 6.0, 0.0)  # inside the known area: the planner never picks it
    got = planner.step(g, [scout("a", 5.0, 4.0)], store.task_overrides("m"))
    assert (got.assignments["a"].target, got.assignments["a"].reason) == ((6.0, 6.0), "operator")
    # an override on a block another scout claims: both keep theirs, the override does not unclaim b
    assert planner.step(g, [scout("a", 5.5, 5.0, 1.0)], store.task_overrides("m")).assignments["a"].reason == "operator"
    reached = planner.step(g, [scout("a", 6.0, 5.7, 2.0)], store.task_overrides("m"))
    assert reached.reached_overrides == ["a"] and reached.assignments["a"].reason == "frontier"


def test_an_override_takes_its_block_from_the_scout_the_planner_sent_there() -> None:
    planner = Planner(PlannerConfig(separation_m=0.0))
    g = grid_of([(4.0, 0.0, 7.9, 7.9)])
    first = planner.step(g, [scout("a", 5.0, 4.0), scout("b", 9.0, 4.0)], {}).assignments
    assert first["a"].target is not None and first["a"].block is not None
    after = planner.step(g, [scout("a", 5.0, 4.0, 1.0), scout("b", 9.0, 4.0, 1.0)], {"b": first["a"].target})
    assert after.assignments["b"].reason == "operator" and after.assignments["b"].block == first["a"].block
    assert after.assignments["a"].reason == "frontier" and after.assignments["a"].block != first["a"].block


def test_clearing_an_override_returns_the_scout_to_the_planner() -> None:
    planner = Planner()
    g = grid_of([(4.0, 0.0, 7.9, 7.9)])
    assert planner.step(g, [scout("a", 5.0, 4.0)], {"a": (1.0, 1.0)}).assignments["a"].reason == "operator"
    after = planner.step(g, [scout("a", 5.0, 4.0, 1.0)], {}).assignments["a"]
    assert after.reason == "frontier" and after.target != (1.0, 1.0)


def test_the_scouts_own_reached_report_counts_as_arrival() -> None:
    planner = Planner()
    g = grid_of([(4.0, 0.0, 7.9, 7.9)])
    planner.step(g, [scout("a", 5.0, 4.0)], {"a": (1.0, 1.0)})
    got = planner.step(g, [scout("a", 1.9, 1.9, 3.0, task_state="reached", task_target=(1.0, 1.0))], {"a": (1.0, 1.0)})
    assert got.reached_overrides == ["a"]


def test_memory_store_round_trip() -> None:
    store = MemoryTaskStore()
    assert store.planner_lock("m") and store.task_overrides("m") == {}
    store.save_task_override("m", "a", 1.0, 2.0, 0.0)
    store.clear_task_override("m", "nobody")
    assert store.task_overrides("m") == {"a": (1.0, 2.0)} and store.task_overrides("other") == {}
    store.clear_task_override("m", "a")
    assert store.task_overrides("m") == {}
