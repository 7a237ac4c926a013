"""Exploring scouts, the pure parts: the task follower (agent.tasking), path geometry for the navigator,
coverage blocks, pacing, start poses and the explore/demo flags."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.tasking import TaskFollower, TaskingConfig, remaining_path_m
from schemas.messages import Task
from sim_fleet.cli import NOT_FOR, build_parser, demo_settings, main
from sim_fleet.control.navigation import nearest_leg_end, thin_path
from sim_fleet.fleet.coverage import BlockGrid, team_curve
from sim_fleet.fleet.explorer import estimated_tilt_cos, explore_start
from sim_fleet.fleet.pacing import Pacer
from sim_fleet.settings import parse_field_text

coords = st.floats(-50, 50, allow_nan=False)
points = st.tuples(coords, coords)


def task(target: tuple[float, float] | None, path: list[tuple[float, float]] | None = None,
         reason: str = "frontier") -> Task:
    return Task(mission="m", agent="scout-1", target=target, path=path or ([] if target is None else [target]),
                reason=reason)  # type: ignore[arg-type]


# ---- remaining path ---------------------------------------------------------------------------------

def test_remaining_path_on_an_l_shaped_path() -> None:
    path = [(0.0, 0.0), (4.0, 0.0), (4.0, 3.0)]
    assert remaining_path_m(path, (0.0, 0.0)) == pytest.approx(7.0)
    assert remaining_path_m(path, (2.0, 1.0)) == pytest.approx(1.0 + 2.0 + 3.0)  # 1 m off the first leg
    assert remaining_path_m(path, (4.0, 3.0)) == pytest.approx(0.0)
    assert remaining_path_m([(1.0, 1.0)], (4.0, 5.0)) == pytest.approx(5.0)
    assert remaining_path_m([], (4.0, 5.0)) == 0.0


@settings(max_examples=200, deadline=None)
@given(st.lists(points, min_size=1, max_size=8), points)
def test_remaining_path_is_never_shorter_than_the_straight_line_to_its_end(path: list[tuple[float, float]],
                                                                          xy: tuple[float, float]) -> None:
    r = remaining_path_m(path, xy)
    assert r >= math.hypot(xy[0] - path[-1][0], xy[1] - path[-1][1]) - 1e-6
    total = sum(math.hypot(b[0] - a[0], b[1] - a[1]) for a, b in itertools.pairwise(path))
    assert remaining_path_m(path, path[0]) <= total + 1e-6


# ---- the task follower ------------------------------------------------------------------------------

def test_a_task_is_taken_followed_and_reached() -> None:
    f = TaskFollower()
    assert f.due(0.0) and f.state == "idle"
    path = f.offer(task((3.0, 0.0), [(0.0, 0.0), (3.0, 0.0)]), 0.0, (0.0, 0.0))
    assert path == [(0.0, 0.0), (3.0, 0.0)] and f.state == "en_route" and f.target == (3.0, 0.0)
    assert not f.due(1.0) and f.due(TaskingConfig().ask_period_s)
    assert f.offer(task((3.0, 0.0), [(1.0, 0.0), (3.0, 0.0)]), 3.0, (1.0, 0.0)) is None  # same target: carry on
    assert f.update(4.0, (2.0, 0.0)) == "en_route"
    assert f.update(5.0, (2.7, 0.1)) == "reached"
    assert f.due(5.0)  # asks at once for the next one
    assert f.report() == {"task_target": (3.0, 0.0), "task_state": "reached", "fallen": False}
    assert f.counters() == {"tasks_taken": 1, "tasks_reached": 1, "tasks_abandoned": 0, "hazards": 0}


def test_a_finished_target_sent_again_is_ignored_for_a_grace_period_then_taken() -> None:
    cfg = TaskingConfig()
    f = TaskFollower(cfg)
    f.offer(task((3.0, 0.0)), 0.0, (0.0, 0.0))
    f.update(10.0, (3.0, 0.0), arrived=True)
    assert f.state == "reached"
    assert f.offer(task((3.0, 0.0)), 10.5, (3.0, 0.0)) is None and f.state == "reached"
    assert f.offer(task((3.0, 0.0)), 10.0 + cfg.reoffer_grace_s + 0.1, (3.0, 0.0)) == [(3.0, 0.0)]
    new = f.offer(task((-2.0, 1.0), [(3.0, 0.0), (-2.0, 1.0)]), 20.0, (3.0, 0.0))
    assert new == [(3.0, 0.0), (-2.0, 1.0)] and f.target == (-2.0, 1.0) and f.tasks_taken == 3


def test_no_progress_abandons_the_task_and_a_different_target_is_taken() -> None:
    cfg = TaskingConfig(stall_window_s=10.0, stall_progress_m=0.3)
    f = TaskFollower(cfg)
    f.offer(task((5.0, 0.0)), 0.0, (0.0, 0.0))
    t = 0.0
    while t < 9.9:  # progress at first (1 m in the first second) ...
        t += 0.1
        assert f.update(t, (min(t, 1.0), 0.0)) == "en_route"
    while f.state == "en_route" and t < 30:  # ... then stuck at x = 1
        t += 0.1
        f.update(t, (1.0 + 0.01 * math.sin(t), 0.0))
    # abandoned once the window no longer holds 0.3 m of progress: its start past t = 0.7 s, at t = 10.8 s
    assert f.state == "abandoned" and 10.7 <= t <= 10.9
    assert f.report()["task_target"] == (5.0, 0.0)
    assert f.offer(task((5.0, 0.0)), t + 0.5, (1.0, 0.0)) is None  # the server has not re-planned yet
    assert f.offer(task((0.0, 4.0)), t + 1.5, (1.0, 0.0)) == [(0.0, 4.0)]
    assert f.counters()["tasks_abandoned"] == 1


def test_slow_but_steady_progress_is_not_abandoned() -> None:
    f = TaskFollower(TaskingConfig(stall_window_s=10.0, stall_progress_m=0.3))
    f.offer(task((50.0, 0.0)), 0.0, (0.0, 0.0))
    for k in range(1, 600):
        assert f.update(0.1 * k, (0.004 * k, 0.0)) == "en_route"  # 0.04 m/s


def test_no_target_stops_the_scout_and_covered_ends_the_exploration() -> None:
    f = TaskFollower()
    f.offer(task((5.0, 0.0)), 0.0, (0.0, 0.0))
    assert f.offer(task(None, reason="no_target"), 3.0, (1.0, 0.0)) == [] and f.state == "idle"
    assert not f.covered and f.report()["task_target"] is None
    assert f.offer(task(None, reason="covered"), 4.0, (1.0, 0.0)) is None and f.covered


def test_a_fall_abandons_the_task_and_stops_asking() -> None:
    f = TaskFollower()
    f.offer(task((5.0, 0.0)), 0.0, (0.0, 0.0))
    assert f.update(2.0, (0.5, 0.0), fallen=True) == "abandoned"
    assert f.report()["fallen"] is True and not f.due(100.0)
    assert f.offer(task((1.0, 1.0)), 3.0, (0.5, 0.0)) is None


def test_bad_tasking_numbers_are_refused() -> None:
    with pytest.raises(ValueError, match="stall_window_s"):
        TaskingConfig(stall_window_s=0.0)


# ---- path geometry for the navigator -----------------------------------------------------------------

@settings(max_examples=200, deadline=None)
@given(st.lists(points, min_size=1, max_size=30), st.floats(0.1, 3.0))
def test_a_thinned_path_keeps_its_ends_and_spaces_its_waypoints(path: list[tuple[float, float]],
                                                               spacing: float) -> None:
    out = thin_path(path, spacing)
    assert out[0] == path[0] and out[-1] == path[-1]
    assert all(p in path for p in out)
    if len(path) > 2:
        for a, b in itertools.pairwise(out[:-1]):
            assert math.hypot(b[0] - a[0], b[1] - a[1]) >= spacing - 1e-9


def test_a_new_route_is_joined_past_its_point_nearest_the_scout() -> None:
    route = [np.array(p, dtype=float) for p in [(0, 0), (2, 0), (2, 2), (0, 2)]]
    assert nearest_leg_end(route, np.array([1.0, 0.2])) == 1
    assert nearest_leg_end(route, np.array([2.3, 1.0])) == 2
    assert nearest_leg_end(route, np.array([0.5, 2.5])) == 3
    assert nearest_leg_end(route[:1], np.array([5.0, 5.0])) == 0


# ---- coverage, pacing, starts ---------------------------------------------------------------------------

def test_blocks_of_points_at_the_field_edges() -> None:
    grid = BlockGrid((-4.0, -4.0, 4.0, 4.0), 2.0)
    assert (grid.nbx, grid.nby, grid.count) == (4, 4, 16)
    assert grid.blocks_of_points([-4.0, -2.01, -1.99, 4.0, 4.01, np.nan], [-4.0, -4.0, -4.0, 4.0, 0.0, 0.0]) \
        == {0, 1, 15}
    odd = BlockGrid((0.0, 0.0, 5.0, 3.0), 2.0)  # narrower last column and row
    assert (odd.nbx, odd.nby) == (3, 2) and odd.blocks_of_points([4.9], [2.9]) == {5}


def test_team_coverage_is_the_union_of_each_scouts_newest_sample() -> None:
    grid = BlockGrid((0.0, 0.0, 4.0, 4.0), 2.0)
    series = [[(0.0, []), (5.0, [0]), (10.0, [0, 1])], [(0.0, [1]), (10.0, [1, 3])]]
    assert team_curve(series, grid, [0.0, 5.0, 7.0, 10.0, math.inf]) == [0.25, 0.5, 0.5, 0.75, 0.75]


def test_the_pacer_holds_mission_time_to_the_wall_clock() -> None:
    now = [0.0]

    def sleep(s: float) -> None:
        now[0] += s

    pacer = Pacer(2.0, clock=lambda: now[0], sleep=sleep)
    pacer.wait(0.0)
    now[0] += 0.01  # simulating 0.1 s took 0.01 s of wall time
    pacer.wait(0.1)
    assert now[0] == pytest.approx(0.05)  # 0.1 mission s at 2x real time
    now[0] += 3.0  # a stall: behind by far more than MAX_LAG_S
    pacer.wait(0.2)
    assert pacer.behind_s > 2.0
    now[0] += 0.01
    pacer.wait(0.3)  # the schedule restarted at the stall: no sprint to catch up
    assert now[0] == pytest.approx(3.05 + 0.05)
    free = Pacer(0.0, clock=lambda: 1 / 0, sleep=lambda s: 1 / 0)  # never reads the clock
    free.wait(5.0)


def test_explore_starts_on_landmarks_then_on_a_ring_facing_the_centre() -> None:
    field = (-10.0, -10.0, 10.0, 10.0)
    landmarks = [(-8.0, -8.0), (8.0, 8.0), (30.0, 0.0)]  # the last is outside the field
    starts = [explore_start(field, i, 4, landmarks) for i in range(4)]
    assert [s for s, _ in starts[:2]] == landmarks[:2]
    for (sx, sy), (ax, ay) in starts:
        assert math.hypot(ax - sx, ay - sy) == pytest.approx(1.0)
        assert math.hypot(ax, ay) < math.hypot(sx, sy)  # one metre towards the centre
    ring = [s for s, _ in starts[2:]]
    assert all(math.hypot(x, y) == pytest.approx(6.0) for x, y in ring) and ring[0] != ring[1]


def test_the_estimated_tilt() -> None:
    assert estimated_tilt_cos(np.array([0.0, 0.0, 0.3, 0.95])) == pytest.approx(1.0)  # yaw only
    s = math.sin(math.radians(70) / 2)
    assert estimated_tilt_cos(np.array([s, 0.0, 0.0, math.cos(math.radians(70) / 2)])) == \
        pytest.approx(math.cos(math.radians(70)))


# ---- flags -----------------------------------------------------------------------------------------------

def test_the_field_text_is_checked() -> None:
    assert parse_field_text("-4,-4,4,4") == (-4.0, -4.0, 4.0, 4.0)
    for bad in ("1,2,3", "0,0,0,1", "a,b,c,d", "0,0,nan,1"):
        with pytest.raises(ValueError, match="field"):
            parse_field_text(bad)


def test_explore_and_demo_flags(capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("SCOUTMAP_SCOUTS", raising=False)
    monkeypatch.delenv("SCOUTMAP_DURATION_S", raising=False)
    parser = build_parser()
    args = parser.parse_args(["explore", "--scouts", "2", "--field=-4,-4,4,4", "--speedup", "0",
                              "--server-url", "http://127.0.0.1:9"])
    assert (args.scouts, args.field, args.speedup, args.server_url) == ("2", "-4,-4,4,4", "0", "http://127.0.0.1:9")
    for flag in ("--route", "--http", "--listen"):
        with pytest.raises(SystemExit):
            parser.parse_args(["explore", flag, "x"])
    assert "server_url" in NOT_FOR["demo"] and "field" in NOT_FOR["run"]
    demo = demo_settings(parser.parse_args(["demo", "--exit-when-done"]))
    assert (demo.scouts, demo.duration_s, demo.speedup) == (3, 300.0, 1.0)
    assert demo_settings(parser.parse_args(["demo", "--scouts", "4", "--duration", "20"])).scouts == 4
    assert main(["explore", "--field", "1,2,3", "--no-publish"]) == 2
    assert "field" in capsys.readouterr().err


def test_explore_without_a_router_is_a_clear_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["explore", "--terrain", "flat", "--field=-4,-4,4,4", "--duration", "1", "--no-progress",
                 "--connect", "tcp/127.0.0.1:9", "--out", str(tmp_path)]) == 2
    assert "cannot connect" in capsys.readouterr().err


def test_the_fleet_figures_table_and_coverage_picture(tmp_path: Path) -> None:
    from rich.console import Console

    from sim_fleet.fleet.explore import summarize
    from sim_fleet.fleet.explore_plots import plot_coverage
    from sim_fleet.fleet.explore_report import print_exploration

    grid = BlockGrid((0.0, 0.0, 4.0, 4.0), 2.0)

    def scout(series: list[tuple[float, list[int], list[int]]], odometer: float) -> dict[str, object]:
        return {"odometer_m": odometer, "fell": False, "sim_time_s": series[-1][0],
                "exploration": {"coverage_series": [list(s) for s in series],
                                "tasks": {"tasks_taken": 2, "tasks_reached": 1, "tasks_abandoned": 0}}}

    summaries = [scout([(0.0, [0], [0]), (5.0, [0, 1], [0, 1]), (10.0, [0, 1], [0, 1, 2])], 3.0),
                 scout([(0.0, [3], [3]), (10.0, [3], [3])], 1.5)]
    figures = summarize(summaries, grid, 10.0, None, {0, 1, 3})  # type: ignore[arg-type]
    assert figures["times_s"] == [0.0, 5.0, 10.0]
    assert figures["team_own"] == [0.5, 0.75, 0.75] and figures["team_footprint"] == [0.5, 0.75, 1.0]
    final = figures["final"]
    assert (final["fused"], final["distance_m"], final["falls"], final["mission_time_s"]) == (0.75, 4.5, 0, 10.0)
    assert final["tasks"] == {"tasks_taken": 4, "tasks_reached": 2, "tasks_abandoned": 0, "hazards": 0}
    console = Console(width=120, record=True)
    print_exploration(figures, console)
    text = console.export_text()
    assert "team exploration" in text and "fused map 75 %" in text and "4 m walked" in text
    assert plot_coverage(figures, tmp_path / "c.png").stat().st_size > 1000
