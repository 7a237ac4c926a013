"""Trot controller pieces: stance-force QP, swing cycloid and legs, schedule, terrain plane, navigation,
body wrench, gain scaling."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim_fleet.control.gait import TrotSchedule
from sim_fleet.control.navigation import Navigator
from sim_fleet.control.params import TrotParams
from sim_fleet.control.plane import PlaneEstimate
from sim_fleet.control.stance import BalanceQP
from sim_fleet.control.state import BodyState
from sim_fleet.control.swing import SwingLegs, cycloid
from sim_fleet.control.wrench import BodyWrench
from sim_fleet.scout import SimScout
from sim_fleet.world import build_world

R_FEET = np.array([[0.2, 0.12, -0.39], [0.2, -0.12, -0.39], [-0.24, 0.12, -0.39], [-0.24, -0.12, -0.39]])


def _wrench(f: np.ndarray, r: np.ndarray) -> np.ndarray:
    return np.concatenate([f.sum(axis=0), np.cross(r, f).sum(axis=0)])


def test_qp_static_support_balances_weight() -> None:
    qp = BalanceQP(mu=0.5, f_min=1.0, f_max=150.0)
    w = np.array([0.0, 0.0, 41.2, 0.0, 0.0, 0.0])
    f = qp.solve(R_FEET, w, (True,) * 4, np.array([0.0, 0.0, 1.0]))
    np.testing.assert_allclose(_wrench(f, R_FEET), w, atol=0.05)
    assert (f[:, 2] >= 1.0 - 1e-3).all()


def test_qp_swing_feet_carry_no_force_and_friction_holds() -> None:
    qp = BalanceQP(mu=0.5, f_min=1.0, f_max=150.0)
    normal = np.array([-math.sin(0.3), 0.0, math.cos(0.3)])  # a 17° slope
    w = np.array([3.0, 0.5, 41.2, 0.2, 0.4, 0.0])
    for _ in range(5):  # warm start settles
        f = qp.solve(R_FEET, w, (True, False, False, True), normal)
    np.testing.assert_allclose(f[[1, 2]], 0.0, atol=1e-6)
    for i in (0, 3):
        fn = f[i] @ normal
        ft = np.linalg.norm(f[i] - fn * normal)
        assert fn >= 1.0 - 1e-2
        assert ft <= 0.5 * fn + 1e-2  # the inscribed pyramid lies inside the cone


def _terrain_axes(normal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The QP's tangent axes for a plane normal: t1 up the x slope, t2 = n × t1 across it."""
    t1 = np.array([normal[2], 0.0, -normal[0]])
    t1 /= np.linalg.norm(t1)
    return t1, np.cross(normal, t1)


@pytest.mark.parametrize("lateral_n", [0.0, 6.0, 12.0])
def test_qp_forces_fit_the_inscribed_pyramid_on_a_slope(lateral_n: float) -> None:
    """On a 20° slope the weight alone needs tan 20° = 0.36 of μ 0.5 uphill; a wrench that also asks
    for a lateral force must get stance forces with |t1·f| + |t2·f| ≤ μ n·f (what MuJoCo's pyramidal
    cone and any round cone of μ let a foot take), never μ uphill *and* μ across (the box pyramid's
    corner, √2 μ: the ramp:20 falls). Pure uphill demand still reaches the full μ."""
    mu, slope = 0.5, math.radians(20.0)
    normal = np.array([-math.sin(slope), 0.0, math.cos(slope)])
    t1, t2 = _terrain_axes(normal)
    weight = 41.2
    # the weight, a strong uphill push (more than μ can give) and a lateral push, on two diagonal feet
    w = np.array([weight * math.tan(slope) + 30.0, lateral_n, weight, 0.0, 0.0, 0.0])
    qp = BalanceQP(mu=mu, f_min=1.0, f_max=150.0)
    stance = (True, False, False, True)
    for _ in range(20):  # warm start settles
        f = qp.solve(R_FEET, w, stance, normal)
    for i in (0, 3):
        fn, f1, f2 = f[i] @ normal, f[i] @ t1, f[i] @ t2
        assert fn > 1.0
        assert abs(f1) + abs(f2) <= mu * fn * (1.0 + 1e-2) + 1e-2, (i, fn, f1, f2)
    total_n = sum(f[i] @ normal for i in (0, 3))
    total_t = np.hypot(sum(f[i] @ t1 for i in (0, 3)), sum(f[i] @ t2 for i in (0, 3)))
    if lateral_n == 0.0:
        assert total_t == pytest.approx(mu * total_n, rel=2e-2)  # the uphill demand saturates at μ


def test_cycloid_ends_at_rest_with_apex() -> None:
    p0, p1 = np.array([0.0, 0.0, 0.0]), np.array([0.2, 0.05, 0.02])
    p, v = cycloid(p0, p1, 0.08, 0.0, 0.28)
    np.testing.assert_allclose(p, p0, atol=1e-12)
    np.testing.assert_allclose(v, 0.0, atol=1e-12)
    p, v = cycloid(p0, p1, 0.08, 1.0 - 1e-12, 0.28)
    np.testing.assert_allclose(p, p1, atol=1e-9)
    np.testing.assert_allclose(v, 0.0, atol=1e-6)
    p, _ = cycloid(p0, p1, 0.08, 0.5, 0.28)
    assert p[2] == pytest.approx(0.01 + 0.08)
    # past the end: probe down
    p, v = cycloid(p0, p1, 0.08, 1.0, 0.28, late_s=0.1, probe_speed=0.3)
    assert p[2] == pytest.approx(0.02 - 0.03) and v[2] == pytest.approx(-0.3)


def test_cycloid_velocity_is_the_derivative() -> None:
    p0, p1 = np.array([0.1, -0.1, 0.0]), np.array([0.3, 0.0, 0.05])
    dur, h = 0.3, 1e-6
    for s in (0.1, 0.37, 0.8):
        pa, _ = cycloid(p0, p1, 0.08, s - h / dur, dur)
        pb, _ = cycloid(p0, p1, 0.08, s + h / dur, dur)
        _, v = cycloid(p0, p1, 0.08, s, dur)
        np.testing.assert_allclose((pb - pa) / (2 * h), v, atol=1e-5)


def test_schedule_alternates_diagonal_pairs() -> None:
    sch = TrotSchedule(period=0.7, duty=0.6)
    feet = np.zeros((4, 3))
    sch.start(0.0, feet)
    swings = []
    t = 0.0
    while t < 1.4:  # feet touch down exactly at the end of their nominal swing
        contact = np.array([not leg.swing or sch.swing_fraction(i, t) >= 1.0
                            for i, leg in enumerate(sch.legs)])
        sch.update(t, feet, contact)
        swings.append([leg.swing for leg in sch.legs])
        t += 0.002
    s = np.array(swings)
    assert (s[:, 0] == s[:, 3]).all() and (s[:, 1] == s[:, 2]).all()  # FL+RR, FR+RL
    assert not (s[:, 0] & s[:, 1]).any()  # never both pairs in the air
    assert s[:, 1].any() and s[:, 0].any()


def test_schedule_early_touchdown_ends_swing() -> None:
    sch = TrotSchedule(period=0.7, duty=0.6)
    feet = np.zeros((4, 3))
    sch.start(0.0, feet)
    sch.update(0.071, feet, np.zeros(4, dtype=bool))  # FR, RL lift at 0.07 s
    assert sch.legs[1].swing
    touched = sch.update(0.07 + 0.5 * sch.t_swing, feet, np.ones(4, dtype=bool))
    assert touched == [] and sch.legs[1].swing  # too early (< 60 %) to count
    touched = sch.update(0.07 + 0.7 * sch.t_swing, feet, np.ones(4, dtype=bool))
    assert sorted(touched) == [1, 2] and not sch.legs[1].swing


def test_plane_estimate_fits_slope() -> None:
    pts = np.array([[0.2, 0.1, 0.0], [0.2, -0.1, 0.0], [-0.2, 0.1, 0.0], [-0.2, -0.1, 0.0]])
    plane = PlaneEstimate(pts, tau=0.1)
    slope = math.tan(math.radians(15))
    for i in range(4):
        p = pts[i].copy()
        p[2] = slope * p[0]
        plane.touchdown(i, p)
    for _ in range(2000):
        plane.step(0.002)
    np.testing.assert_allclose(plane.coef, [slope, 0.0, 0.0], atol=1e-6)
    assert plane.normal()[2] == pytest.approx(math.cos(math.radians(15)))


def test_params_scale_with_robot() -> None:
    _, laikago = build_world("laikago")
    _, a1 = build_world("a1")
    pl, pa = TrotParams().scaled(laikago), TrotParams().scaled(a1)
    assert pa.kp_swing / pl.kp_swing == pytest.approx(a1.mass_kg / laikago.mass_kg)
    assert pa.swing_height_m / pl.swing_height_m == pytest.approx(a1.leg_length_m / laikago.leg_length_m)
    assert pa.period_s < pl.period_s
    assert pl.height_m == pytest.approx(laikago.stand_height_m)


def test_controller_stands_on_flat_ground() -> None:
    scout = SimScout(robot="laikago", route=[(0.0, 0.0), (5.0, 0.0)])  # plain plane, truth estimate
    info, data, ctrl = scout.info, scout.data, scout.controller
    scout.step_batch(0.95)
    assert data.qpos[2] == pytest.approx(info.stand_height_m, abs=0.02)
    assert np.abs(data.qvel[0:3]).max() < 0.05
    assert ctrl.contact.all()
    np.testing.assert_allclose(ctrl.forces.sum(axis=0)[2], info.mass_kg * info.gravity, rtol=0.1)
    assert np.isnan(ctrl.foot_v_des_b).all()  # all stance: no desired velocity
    assert np.isfinite(ctrl.foot_p_des_b).all()


def _state(pos: tuple[float, float, float] = (0.0, 0.0, 0.4), yaw: float = 0.0, t_run: float = 2.0,
           vel: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> BodyState:
    c, s = math.cos(yaw), math.sin(yaw)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    quat = np.array([math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw)])
    feet = np.array(pos) + R_FEET @ rot.T
    return BodyState(t_s=t_run, dt_s=0.002, t_run_s=t_run, pos=np.array(pos), quat=quat, rot=rot,
                     vel=np.array(vel), w_b=np.zeros(3), omega=np.zeros(3), yaw_rad=yaw, feet=feet,
                     foot_v=np.zeros((4, 3)), contact=np.ones(4, dtype=bool))


def _flat_plane() -> PlaneEstimate:
    return PlaneEstimate(np.array([[0.2, 0.1, 0.0], [0.2, -0.1, 0.0], [-0.2, 0.1, 0.0], [-0.2, -0.1, 0.0]]))


def test_navigator_turns_toward_the_waypoint_within_its_limits() -> None:
    prm = TrotParams()
    route = [np.array([0.0, 0.0]), np.array([0.0, 5.0])]  # the goal lies 90° to the left
    nav = Navigator(route, 0.2, prm, 0.4, np.array([0.0, 0.0, 0.4]), 0.0)
    plane = _flat_plane()
    ref = nav.update(_state(), True, plane, plane.normal())
    assert nav.wp_index == 1  # the first waypoint is under the robot: reached at once
    assert ref.yaw_rate == pytest.approx(prm.yaw_rate_max)  # saturated left turn
    assert ref.v_ref[:2] == pytest.approx([0.0, 0.0], abs=1e-12)  # cos(90°) -> no forward speed yet
    for _ in range(2000):  # the body does not turn: the reference may not run away from it
        ref = nav.update(_state(), True, plane, plane.normal())
    assert ref.yaw_rad == pytest.approx(prm.yaw_lead_max_rad)
    assert ref.p_ref[2] == pytest.approx(0.4)  # stand height above the flat plane


def test_navigator_stops_at_the_goal() -> None:
    prm = TrotParams()
    nav = Navigator([np.array([1.0, 0.0])], 0.2, prm, 0.4, np.array([0.0, 0.0, 0.4]), 0.0)
    plane = _flat_plane()
    ref = nav.update(_state(pos=(0.9, 0.0, 0.4)), True, plane, plane.normal())
    assert nav.reached_goal and ref.yaw_rate == 0.0 and not ref.v_ref.any()


def test_body_wrench_at_the_reference_is_the_weight() -> None:
    prm = TrotParams()
    wrench = BodyWrench(prm, 25.0, 1.62, np.diag([0.2, 0.6, 0.7]))
    nav = Navigator([np.array([0.0, 0.0])], 0.2, prm, 0.4, np.array([0.0, 0.0, 0.4]), 0.3)
    plane = _flat_plane()
    state = _state(yaw=0.3)
    w = wrench.compute(state, nav.update(state, False, plane, plane.normal()))
    np.testing.assert_allclose(w, [0.0, 0.0, 25.0 * 1.62, 0.0, 0.0, 0.0], atol=1e-9)
    below = _state(pos=(0.0, 0.0, 0.35), yaw=0.3)  # 5 cm low: pushes up by kp · 5 cm · m
    w = wrench.compute(below, nav.update(below, False, plane, plane.normal()))
    assert w[2] - 25.0 * 1.62 == pytest.approx(25.0 * prm.kp_lin[2] * 0.05)


def test_swing_legs_stance_reports_touchdown_swing_tracks_the_cycloid() -> None:
    prm = TrotParams()
    legs = SwingLegs(prm, R_FEET.copy(), 0.02)
    gait = TrotSchedule(prm.period_s, prm.duty)
    state = _state(t_run=0.0)
    gait.start(0.0, state.feet)
    gait.update(0.2, state.feet, np.zeros(4, dtype=bool))  # FR and RL lift off
    plane = _flat_plane()
    nav = Navigator([np.array([5.0, 0.0])], 0.2, prm, 0.4, state.pos, 0.0)
    swing_state = _state(t_run=0.25)
    ref = nav.update(swing_state, True, plane, plane.normal())
    cmd = np.full((4, 3), 7.0)
    mask = legs.command(swing_state, ref, gait, plane, plane.normal(), cmd)
    assert mask[:, 0].tolist() == [0.0, 1.0, 1.0, 0.0]
    np.testing.assert_array_equal(cmd[[0, 3]], 7.0)  # stance rows untouched
    assert np.isnan(legs.v_des_b[[0, 3]]).all() and np.isfinite(legs.v_des_b[[1, 2]]).all()
    np.testing.assert_allclose(legs.p_des_b[[0, 3]], R_FEET[[0, 3]], atol=1e-12)  # touchdown points
    assert (legs.p_des_b[[1, 2], 2] > R_FEET[[1, 2], 2]).all()  # swing feet above their lift-off
    np.testing.assert_allclose(legs.targets[[1, 2], 2], 0.02)  # footholds on the plane (foot centre)
