"""The navigator's retreat from steep ground (sim_fleet.control.navigation) and the task it gives up
(agent.tasking): pure kinematics on hand-made body states and terrain planes, no MuJoCo; then the
replayed crater walk in MuJoCo (slow)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agent.tasking import TaskFollower
from schemas.messages import Task
from sim_fleet.control.navigation import HazardConfig, Navigator, back_track, steep
from sim_fleet.control.params import TrotParams
from sim_fleet.control.plane import PlaneEstimate
from sim_fleet.control.state import BodyState

DT = 0.01


def _state(t: float, xy: tuple[float, float], yaw: float) -> BodyState:
    c, s = math.cos(yaw), math.sin(yaw)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    z = np.zeros(3)
    return BodyState(t_s=t, dt_s=DT, t_run_s=t, pos=np.array([xy[0], xy[1], 0.4]),
                     quat=np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]), rot=rot, vel=z, w_b=z,
                     omega=z, yaw_rad=yaw, feet=np.zeros((4, 3)), foot_v=np.zeros((4, 3)),
                     contact=np.ones(4, bool))


def _plane(slope_x_deg: float) -> PlaneEstimate:
    a = math.tan(math.radians(slope_x_deg))
    pts = np.array([[0.2, 0.1, 0.2 * a], [0.2, -0.1, 0.2 * a], [-0.2, 0.1, -0.2 * a], [-0.2, -0.1, -0.2 * a]])
    return PlaneEstimate(pts)


def _walk(nav: Navigator, plane_of_x: object, t_end: float, x0: float = 0.0) -> list[tuple[float, float, float]]:
    """Move a point body exactly as commanded (speed along the yaw reference) under the navigator;
    ``plane_of_x(x)`` gives the terrain plane at x. Returns (t, x, commanded speed)."""
    x, y, yaw, t = x0, 0.0, 0.0, 0.0
    out = []
    while t < t_end:
        plane = plane_of_x(x)  # type: ignore[operator]
        ref = nav.update(_state(t, (x, y), yaw), True, plane, plane.normal())
        speed = float(ref.v_ref[0] * ref.cos_yaw + ref.v_ref[1] * ref.sin_yaw)
        x += ref.v_ref[0] * DT
        y += ref.v_ref[1] * DT
        yaw = ref.yaw_rad
        t += DT
        out.append((t, x, speed))
    return out


def test_steepness_rule_downhill_along_the_heading_or_tilted_any_way() -> None:
    cfg = HazardConfig(downhill_deg=12.0, tilt_deg=18.0)
    down = np.array([math.tan(math.radians(-13.0)), 0.0, 0.0])  # z falls toward +x
    assert steep(down, 0.0, cfg) and not steep(down, math.pi, cfg)  # uphill the other way: walkable
    side = np.array([0.0, math.tan(math.radians(17.0)), 0.0])
    assert not steep(side, 0.0, cfg) and steep(side * math.tan(math.radians(19.0)) / side[1], 0.0, cfg)


def test_back_track_walks_the_track_backwards_for_the_asked_length() -> None:
    track = [np.array([0.1 * i, 0.0]) for i in range(20)]  # 0 .. 1.9 m
    here = np.array([2.0, 0.0])
    back = back_track(track, here, 1.2)
    assert np.allclose(back[-1], [0.8, 0.0]) and all(b[0] < here[0] for b in back)
    assert [round(float(b[0]), 6) for b in back] == sorted((round(float(b[0]), 6) for b in back), reverse=True)
    assert back_track([], here, 1.0) == []
    assert np.allclose(back_track(track[:3], here, 5.0)[-1], [0.0, 0.0])  # a short track: all of it


def test_a_scout_meeting_a_steep_drop_walks_back_along_its_track_without_turning_and_stops() -> None:
    prm = TrotParams()
    nav = Navigator([np.array([0.0, 0.0]), np.array([10.0, 0.0])], 0.2, prm, 0.4, np.array([0.0, 0.0, 0.4]), 0.0)
    nav.hazard = HazardConfig(back_m=1.0)

    def plane_at(x: float) -> PlaneEstimate:
        return _plane(-20.0 if x > 2.0 else 0.0)  # a crater wall from x = 2 m

    rows = _walk(nav, plane_at, 40.0)
    assert nav.retreats == 1 and nav.retreated and nav.reached_goal
    assert nav.hazard_xy is not None and 2.0 <= float(nav.hazard_xy[0]) < 2.1
    backwards = [r for r in rows if r[2] < 0]
    assert backwards, "never walked backwards"
    final_x = rows[-1][1]
    assert 0.9 <= 2.0 - final_x <= 1.1 + 0.1  # about back_m back on its own track
    assert abs(nav.yaw_ref) < 1e-6  # never turned
    assert max(r[1] for r in rows) < 2.15  # never went on down the wall


def test_without_the_hazard_rule_the_navigator_walks_on() -> None:
    nav = Navigator([np.array([0.0, 0.0]), np.array([4.0, 0.0])], 0.2, TrotParams(), 0.4,
                    np.array([0.0, 0.0, 0.4]), 0.0)
    rows = _walk(nav, lambda x: _plane(-20.0 if x > 2.0 else 0.0), 30.0)
    assert nav.retreats == 0 and max(r[1] for r in rows) > 3.5


def test_a_gentle_slope_starts_no_retreat() -> None:
    nav = Navigator([np.array([0.0, 0.0]), np.array([4.0, 0.0])], 0.2, TrotParams(), 0.4,
                    np.array([0.0, 0.0, 0.4]), 0.0)
    nav.hazard = HazardConfig()
    _walk(nav, lambda x: _plane(-9.0), 30.0)
    assert nav.retreats == 0 and nav.reached_goal and not nav.retreated


def test_a_task_given_up_for_a_hazard_is_abandoned_and_counted() -> None:
    f = TaskFollower()
    f.offer(Task(mission="m", agent="a", target=(5.0, 0.0), path=[(0.0, 0.0), (5.0, 0.0)], reason="frontier"),
            0.0, (0.0, 0.0))
    assert f.update(1.0, (1.0, 0.0)) == "en_route"
    assert f.update(2.0, (1.2, 0.0), hazard=True) == "abandoned"
    assert f.counters()["hazards"] == 1 and f.counters()["tasks_abandoned"] == 1
    assert f.due(2.0)  # asks at once for a target elsewhere


@pytest.mark.slow
def test_the_replayed_crater_walk_backs_off_instead_of_falling() -> None:
    """lunar:1's largest crater (R 1.22 m, 0.33 m deep) crossed straight through its centre: without the
    rule the scout walks down the wall and falls; with it, it backs out and stands on the rim."""
    from sim_fleet.scout import SimScout
    from sim_fleet.terrains.registry import make_terrain

    terrain = make_terrain("lunar:1")
    c = max(terrain.features["craters"], key=lambda k: k.radius_m)
    far = c.radius_m + 1.8
    scout = SimScout(terrain=terrain, route=[(c.x_m - far, c.y_m), (c.x_m + far, c.y_m)], state_estimate="truth",
                     sensors="ideal")
    while scout.t < 30.0 and not scout.fallen:
        scout.step_batch(0.1)
        nav = scout.controller.nav
        if nav is not None and nav.hazard is None:
            nav.hazard = HazardConfig()
        if nav is not None and nav.retreated:
            break
    assert not scout.fallen
    assert nav is not None and nav.retreated
    r = math.hypot(float(scout.data.qpos[0]) - c.x_m, float(scout.data.qpos[1]) - c.y_m)
    assert r > c.radius_m  # out of the bowl
