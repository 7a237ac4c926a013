"""Foothold elevation: contact heights of non-slipping stance feet equal the ground they stand on."""

from __future__ import annotations

import numpy as np
import pytest
from stance_reference import stances

from agent.config import SlipConfig
from agent.estimators.elevation import Footholds, FootholdTracker, contact_points_world
from agent.estimators.slip import SlipDetector
from agent.kinematics import RobotModel, quat_to_rot
from agent.synthetic import InjectedSlip, SyntheticTrace, TrotSpec, slope_ground, trot_trace


@pytest.fixture(scope="module")
def robot() -> RobotModel:
    return RobotModel.load("laikago")


def footholds(robot: RobotModel, trace: SyntheticTrace, chatter_every: int = 0) -> tuple[Footholds, FootholdTracker]:
    """The tracker fed as the pipeline feeds it; with ``chatter_every`` the contact flag drops out for
    one frame every that many frames of a stance (a sliding foot's chatter)."""
    det, tracker = SlipDetector(SlipConfig()), FootholdTracker()
    outs = []
    frame = 0
    for fr in trace.frames:
        kin = robot.evaluate(fr.q, fr.qd)
        rot = quat_to_rot(fr.base_q)
        c = fr.contact.astype(bool)
        if chatter_every:
            drop = (frame + np.arange(c.shape[0])) % chatter_every == chatter_every // 2
            c = c & ~drop[:, None]
        frame += c.shape[0]
        v_b = np.einsum("nji,nj->ni", rot, fr.base_v)
        s = det.update(fr.t, c, kin.foot_p_base_m, kin.foot_v_base_mps, v_b, fr.base_w)
        pts = contact_points_world(fr.base_p, rot, kin.foot_p_base_m, robot.foot_radius_m)
        outs.append(tracker.update(fr.t, s.stance, pts, s.valid, s.stance_start, s.stance_end, s.onset))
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
    closed_stances, _ = stances(trace.t_s, trace.contact, SlipConfig().contact_gap_s)
    assert closed_stances >= 4 * 4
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
    open_feet = int(stances(trace.t_s, trace.contact, SlipConfig().contact_gap_s)[1].sum())
    flushed = tracker.flush()
    assert flushed.foot.size == open_feet
    np.testing.assert_allclose(flushed.z_m, 0.0, atol=1e-9)
    assert tracker.flush().foot.size == 0


def test_a_chattering_contact_flag_is_still_one_foothold_a_stance(robot: RobotModel) -> None:
    """A foot whose contact flag drops out every few ms (a sliding foot's chatter) stands once: one
    foothold per stance, at the same ground, not one per flag touchdown."""
    trace = trot_trace(robot, TrotSpec(duration_s=3.0))
    steady, _ = footholds(robot, trace)
    chattering, _ = footholds(robot, trace, chatter_every=9)
    flag = trace.contact & ~(np.arange(trace.t_s.size) % 9 == 9 // 2)[:, None]  # as footholds() drops it
    flag_touchdowns = int((flag[1:] & ~flag[:-1]).sum())
    assert chattering.foot.size == steady.foot.size
    assert flag_touchdowns > 5 * chattering.foot.size
    np.testing.assert_array_equal(chattering.foot, steady.foot)
    np.testing.assert_allclose(chattering.td_x_m, steady.td_x_m, atol=1e-9)
    np.testing.assert_allclose(chattering.z_m, 0.0, atol=1e-9)
    assert np.all(chattering.n_valid > 0) and np.all(chattering.n_valid <= steady.n_valid)
