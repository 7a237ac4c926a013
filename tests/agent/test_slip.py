"""Slip detector on synthetic trots: what each ΔP mode catches, and no false positives."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from agent.config import SlipConfig
from agent.estimators.slip import SlipDetector, SlipOutput
from agent.kinematics import RobotModel, quat_to_rot
from agent.synthetic import InjectedSlip, SyntheticTrace, TrotSpec, slope_ground, trot_trace
from schemas.limits import FEET


@pytest.fixture(scope="module")
def robot() -> RobotModel:
    return RobotModel.load("laikago")


def run(robot: RobotModel, trace: SyntheticTrace, mode: str = "displacement") -> SlipOutput:
    """Run the detector over a trace's batches; return the concatenated outputs."""
    det = SlipDetector(SlipConfig(mode=mode))  # type: ignore[arg-type]
    outs = []
    for fr in trace.frames:
        kin = robot.evaluate(fr.q, fr.qd)
        rot = quat_to_rot(fr.base_q)
        v_b = np.einsum("nji,nj->ni", rot, fr.base_v)
        outs.append(det.update(fr.t, fr.contact.astype(bool), kin.foot_p_base_m, kin.foot_v_base_mps, v_b,
                               fr.base_w, fr.foot_p_des, fr.foot_v_des))
    fields = SlipOutput.__dataclass_fields__
    return SlipOutput(**{k: np.concatenate([getattr(o, k) for o in outs]) for k in fields})


# FL/RR stance: [0.7k, 0.7k + 0.42]; FR/RL stance: [0.7k - 0.35, 0.7k + 0.07]
SIDEWAYS = InjectedSlip("FL", 2.9, 0.1, (0.0, 0.03, 0.0))  # outward: the foot ends farther from the base
BACKWARD = InjectedSlip("RL", 2.55, 0.1, (-0.047, 0.0, 0.0))  # a rear foot sliding back
SINK = InjectedSlip("FR", 2.55, 0.1, (0.0, 0.0, -0.03))
RISE = InjectedSlip("FR", 2.55, 0.1, (0.0, 0.0, 0.03))  # foot pushed towards the base (body settling)


def events(out: SlipOutput, trace: SyntheticTrace) -> list[tuple[str, float]]:
    return [(FEET[f], float(trace.t_s[i])) for i, f in np.argwhere(out.onset)]


@pytest.mark.parametrize("slip", [SIDEWAYS, BACKWARD], ids=["sideways", "backward"])
def test_displacement_catches_what_paper_misses(robot: RobotModel, slip: InjectedSlip) -> None:
    trace = trot_trace(robot, TrotSpec(duration_s=3.5, slips=(slip,)))
    ev = events(run(robot, trace, "displacement"), trace)
    assert len(ev) == 1
    foot, t = ev[0]
    assert foot == slip.foot and slip.t_start_s <= t <= slip.t_start_s + slip.duration_s
    # eq. 2 as written only sees slips that bring the foot closer to the base origin than desired
    assert events(run(robot, trace, "paper"), trace) == []


def test_vertical_sink(robot: RobotModel) -> None:
    trace = trot_trace(robot, TrotSpec(duration_s=3.5, slips=(SINK,)))
    assert [f for f, _ in events(run(robot, trace, "displacement"), trace)] == ["FR"]
    # A downward sink takes the foot *away* from the base: ΔP = ||x_des|| - ||x|| < 0, paper mode is
    # blind to it too. It catches the vertical displacement towards the base (RISE) below.
    assert events(run(robot, trace, "paper"), trace) == []


def test_vertical_rise_caught_by_both(robot: RobotModel) -> None:
    trace = trot_trace(robot, TrotSpec(duration_s=3.5, slips=(RISE,)))
    for mode in ("displacement", "paper"):
        ev = events(run(robot, trace, mode), trace)
        assert [f for f, _ in ev] == ["FR"], mode
        assert RISE.t_start_s <= ev[0][1] <= RISE.t_start_s + RISE.duration_s


@pytest.mark.parametrize("mode", ["displacement", "paper"])
def test_no_false_positives_on_clean_trot(robot: RobotModel, mode: str) -> None:
    spec = TrotSpec(duration_s=4.0, heading_rad=0.6, ground=slope_ground(0.1, -0.05), wobble_rad=0.04)
    trace = trot_trace(robot, spec)
    out = run(robot, trace, mode)
    assert not out.beta.any()
    assert out.touchdown.sum() >= 4 * 5  # ~5.7 gait cycles
    assert not (out.valid & ~trace.contact).any()
    assert out.valid.sum() > 0.9 * trace.contact.sum()  # all but the 20 ms touchdown blanks


def test_slip_is_one_event_and_blanks_touchdown(robot: RobotModel) -> None:
    long_slip = InjectedSlip("FL", 2.85, 0.3, (0.0, 0.08, 0.0))
    trace = trot_trace(robot, TrotSpec(duration_s=3.5, slips=(long_slip,)))
    out = run(robot, trace)
    assert out.onset.sum() == 1
    f = FEET.index("FL")
    assert out.beta[:, f].sum() > 50  # flagged while it slides
    assert not (out.beta & ~trace.contact).any()
    # samples inside the touchdown blank are never valid nor flagged
    blank = out.touchdown.copy()
    assert not out.valid[blank].any()


def test_result_does_not_depend_on_batching(robot: RobotModel) -> None:
    spec = TrotSpec(duration_s=3.5, slips=(SIDEWAYS, SINK))
    a = run(robot, trot_trace(robot, spec))
    b = run(robot, trot_trace(robot, replace(spec, batch_s=0.037)))
    np.testing.assert_array_equal(a.beta, b.beta)
    np.testing.assert_array_equal(a.onset, b.onset)
    np.testing.assert_allclose(a.eps_v, b.eps_v, rtol=0, atol=1e-12)


def test_controller_desired_velocity_is_used() -> None:
    """A stance foot moving in the base frame exactly as the controller asks is not slipping."""
    n = 200
    t = np.arange(n) * 0.002
    contact = np.ones((n, 4), bool)
    foot_v = np.zeros((n, 4, 3))
    foot_v[:, 0, 0] = -0.3  # FL sweeps backwards at 0.3 m/s relative to a base at rest
    foot_p = np.tile([0.2, 0.12, -0.39], (n, 4, 1)) + np.cumsum(foot_v, axis=0) * 0.002
    zeros = np.zeros((n, 3))
    flagged = SlipDetector().update(t, contact, foot_p, foot_v, zeros, zeros)
    assert flagged.beta[:, 0].any() and not flagged.beta[:, 1:].any()
    v_des = np.full((n, 4, 3), np.nan)
    v_des[:, 0] = foot_v[:, 0]
    clean = SlipDetector().update(t, contact, foot_p, foot_v, zeros, zeros, foot_v_des_mps=v_des)
    assert not clean.beta.any()
    p_des = np.full((n, 4, 3), np.nan)
    p_des[:, 0] = foot_p[:, 0]  # the controller's desired position, where defined, is x_des
    both = SlipDetector().update(t, contact, foot_p, foot_v, zeros, zeros, p_des, v_des)
    assert not both.beta.any()
