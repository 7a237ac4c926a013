"""The attitude filter's averaged tilt correction and the ground normal from the footholds, on synthetic
cases with known answers (no simulator)."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.state_estimation.attitude import AttitudeState, integrate_attitude
from agent.state_estimation.config import EstimatorConfig
from agent.state_estimation.kalman import LegKalmanFilter

G = 1.62
DT = 0.002


def _pitch(q_xyzw: np.ndarray) -> float:
    x, y, z, w = q_xyzw
    return math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))


def _final_pitch_error(tilt_average_s: float, duration_s: float = 60.0) -> float:
    """A level body that does not turn, whose forward acceleration A·cos(2ωt) peaks exactly when its
    vertical acceleration A·sin(ωt) crosses zero: the ticks where |f| ≈ g carry a forward push."""
    t = np.arange(0.0, duration_s, DT)
    omega, amp = 2.0 * math.pi * 2.0, 0.3  # 2 Hz trot, 0.3 m/s²
    f = np.zeros((len(t), 3))
    f[:, 0] = amp * np.cos(2.0 * omega * t)
    f[:, 2] = G + amp * np.sin(omega * t)
    state = AttitudeState((0.0, 0.0, 0.0, 1.0))
    quat, _ = integrate_attitude(state, t, np.zeros((len(t), 3)), f, G, 0.05, 0.05,
                                 tilt_average_s=tilt_average_s)
    return _pitch(quat[-1])  # the truth is level: the pitch is the error


def test_the_averaged_tilt_correction_is_not_biased_by_the_gait_phase() -> None:
    instantaneous = abs(_final_pitch_error(0.0))
    averaged = abs(_final_pitch_error(1.0))
    assert instantaneous > 0.1 * 0.3 / G  # the gate's selection bias: a good share of A/g
    assert averaged < 0.1 * instantaneous


def test_the_averaged_tilt_correction_removes_a_start_error() -> None:
    """Standing level, started 20 mrad off in pitch: the error decays with the gain (k = 0.05/s)."""
    t = np.arange(0.0, 40.0, DT)
    f = np.tile([0.0, 0.0, G], (len(t), 1))
    half = 0.5 * 0.02
    state = AttitudeState((0.0, math.sin(half), 0.0, math.cos(half)))
    quat, _ = integrate_attitude(state, t, np.zeros((len(t), 3)), f, G, 0.05, 0.05, tilt_average_s=1.0)
    err = abs(_pitch(quat[-1]))
    assert err < 0.02 * math.exp(-0.05 * 40.0) * 1.5
    assert err > 0.0


@settings(max_examples=40, deadline=None)
@given(st.floats(-0.4, 0.4), st.floats(-0.4, 0.4), st.floats(-5.0, 5.0))
def test_the_ground_normal_is_the_plane_through_the_footholds(slope_x: float, slope_y: float, z0: float) -> None:
    kf = LegKalmanFilter(EstimatorConfig(), np.zeros(3))
    xy = np.array([[0.22, 0.13], [0.22, -0.13], [-0.22, 0.13], [-0.22, -0.13]]) + np.array([3.0, -1.0])
    kf.footholds = np.column_stack([xy, z0 + slope_x * xy[:, 0] + slope_y * xy[:, 1]])
    n = np.array(kf._normal())
    want = np.array([-slope_x, -slope_y, 1.0]) / math.sqrt(1.0 + slope_x**2 + slope_y**2)
    np.testing.assert_allclose(n, want, atol=1e-9)


def test_the_ground_normal_is_vertical_until_every_foot_has_a_foothold() -> None:
    kf = LegKalmanFilter(EstimatorConfig(), np.zeros(3))
    kf.footholds[:3] = [[0.2, 0.1, 0.05], [0.2, -0.1, 0.05], [-0.2, 0.1, 0.0]]
    assert kf._normal() == (0.0, 0.0, 1.0)
