"""Foothold elevation: contact heights of non-slipping stance feet equal the ground they stand on."""

from __future__ import annotations

import numpy as np
import pytest

from agent.config import SlipConfig
from agent.estimators.elevation import Footholds, FootholdTracker, contact_points_world
from agent.estimators.slip import SlipDetector
from agent.kinematics import RobotModel, quat_to_rot
from agent.synthetic import InjectedSlip, SyntheticTrace, TrotSpec, slope_ground, trot_trace


@pytest.fixture(scope="module")
def robot() -> RobotModel:
    return RobotModel.load("laikago")


def footholds(robot: RobotModel, trace: SyntheticTrace) -> tuple[Footholds, FootholdTracker]:
    det, tracker = SlipDetector(SlipConfig()), FootholdTracker()
    outs = []
    for fr in trace.frames:
        kin = robot.evaluate(fr.q, fr.qd)
        rot = quat_to_rot(fr.base_q)
        c = fr.contact.astype(bool)
        v_b = np.einsum("nji,nj->ni", rot, fr.base_v)
        s = det.update(fr.t, c, kin.foot_p_base_m, kin.foot_v_base_mps, v_b, fr.base_w)
        pts = contact_points_world(fr.base_p, rot, kin.foot_p_base_m, robot.foot_radius_m)
        outs.append(tracker.update(fr.t, c, pts, s.valid, s.touchdown, s.liftoff, s.onset))
    cat = Footholds(*(np.concatenate([getattr(o, k) for o in outs]) for k in Footholds.__dataclass_fields__))
    return cat, tracker


def test_contact_points_world() -> None:
    rot = quat_to_rot(np.array([[0.0, 0.0, np.sin(np.pi / 4), np.cos(np.pi / 4)]]))  # yaw 90°
    p = contact_points_world(np.array([[1.0, 2.0, 0.5]]), rot, np.array([[[0.2, 0.1, -0.4]] * 4]),
                             np.full(4, 0.02))
    np.testing.assert_allclose(p[0, 0], [1.0 - 0.1, 2.0 + 0.2, 0.5 - 0.4 - 0.02], atol=1e-12)


def test_flat_ground(robot: RobotModel) -> None:
    trace = trot_trace(robot, TrotSpec(duration_s=3.0))
    fh, _ = footholds(robot, trace)
    closed_stances = int((trace.contact[:-1] & ~trace.contact[1:]).sum())
    assert fh.foot.size == closed_stances
    assert np.all(fh.n_valid >= 20)  # the first two started mid-stance at t = 0
    np.testing.assert_allclose(fh.z_m, 0.0, atol=1e-9)
    assert np.all(fh.events == 0)


def test_sloped_ground(robot: RobotModel) -> None:
    ground = slope_ground(0.12, -0.07, z0_m=0.3)
    trace = trot_trace(robot, TrotSpec(duration_s=3.0, ground=ground, heading_rad=0.8))
    fh, _ = footholds(robot, trace)
    assert fh.foot.size > 10
    np.testing.assert_allclose(fh.z_m, ground(fh.x_m, fh.y_m), atol=1e-9)
    # the observation sits where the foot stood: its touchdown point, as the foot never moved
    np.testing.assert_allclose(fh.x_m, fh.td_x_m, atol=1e-9)


def test_slipping_samples_are_left_out(robot: RobotModel) -> None:
    sink = InjectedSlip("FR", 2.55, 0.1, (0.0, 0.0, -0.03))
    fh, _ = footholds(robot, trot_trace(robot, TrotSpec(duration_s=3.0, slips=(sink,))))
    hit = np.flatnonzero(fh.events > 0)
    assert hit.size == 1 and fh.foot[hit[0]] == 1
    others = np.delete(np.arange(fh.foot.size), hit)
    np.testing.assert_allclose(fh.z_m[others], 0.0, atol=1e-9)
    assert fh.n_valid[hit[0]] < np.median(fh.n_valid)
    assert -0.03 - 1e-6 < fh.z_m[hit[0]] < 0.0  # before the sink at 0, after it re-armed at -3 cm


def test_flush_closes_open_footholds(robot: RobotModel) -> None:
    trace = trot_trace(robot, TrotSpec(duration_s=1.0))
    _, tracker = footholds(robot, trace)
    open_feet = int(trace.contact[-1].sum())
    flushed = tracker.flush()
    assert flushed.foot.size == open_feet
    np.testing.assert_allclose(flushed.z_m, 0.0, atol=1e-9)
    assert tracker.flush().foot.size == 0
