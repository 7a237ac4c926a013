"""The estimator's compiled per-tick fast path (``StateEstimator.step_tick``, ``agent.state_estimation.tick``)
against the batch path and against the numpy reference filter (``compiled=False``)."""

from __future__ import annotations

import itertools
import subprocess
import sys
from collections.abc import Sequence
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from agent.kinematics import RobotModel
from agent.state_estimation import EstimateBatch, EstimationError, EstimatorConfig, SensorBatch, StateEstimator
from agent.synthetic import ImuNoise, InjectedSlip, TrotSpec, rolling_trot_trace, slope_ground, with_imu_noise
from schemas.messages import ProprioFrames

SPEC = TrotSpec(duration_s=2.5, mission="est", agent="scout-1")
SLIP = InjectedSlip("FL", t_start_s=1.48, duration_s=0.25, displacement_w_m=(0.025, 0.0, 0.0))
FIELDS = tuple(EstimateBatch.__dataclass_fields__)
EXACT = ("t_s", "base_q", "base_w", "gyro_bias", "trusted", "used", "rejected")
"""Fields the two implementations compute with the same expressions: equal to the last bit."""


@pytest.fixture(scope="module")
def robot() -> RobotModel:
    return RobotModel.load("laikago")


@pytest.fixture(scope="module")
def slipping(robot: RobotModel) -> list[ProprioFrames]:
    """A noisy rolling trot on a 10 % slope whose FL foot slides: gate rejections, holds, re-anchors and
    a tilted ground normal all happen."""
    trace = rolling_trot_trace(robot, replace(SPEC, slips=(SLIP,), ground=slope_ground(0.1)))
    return with_imu_noise(trace.frames, ImuNoise(), seed=3)


@pytest.fixture(scope="module")
def stepped(robot: RobotModel, slipping: list[ProprioFrames]) -> EstimateBatch:
    """``slipping`` frame by frame through ``step_tick`` (default configuration)."""
    return ticks(robot, slipping)


def batches(robot: RobotModel, frames: Sequence[ProprioFrames], **kwargs: object) -> EstimateBatch:
    est = StateEstimator(robot, **kwargs)  # type: ignore[arg-type]
    outs = [est.step(f) for f in frames]
    return EstimateBatch(**{k: np.concatenate([getattr(o, k) for o in outs]) for k in FIELDS})


def sensor_rows(frames: Sequence[ProprioFrames]) -> list[tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                                               np.ndarray, float]]:
    return [(float(f.t[i]), f.q[i], f.qd[i], f.imu_acc[i], f.imu_gyro[i], f.contact[i].astype(bool), float(f.gravity))
            for f in frames for i in range(f.n)]


def ticks(robot: RobotModel, frames: Sequence[ProprioFrames], config: EstimatorConfig | None = None) -> EstimateBatch:
    """Frame by frame through ``step_tick``, from the first frame's pose (as ``step`` starts)."""
    est = StateEstimator(robot, config, start_p=frames[0].base_p[0], start_q=frames[0].base_q[0])
    outs = [est.step_tick(*row) for row in sensor_rows(frames)]
    t = np.concatenate([f.t for f in frames])
    return EstimateBatch(t_s=t, **{k: np.array([getattr(o, k) for o in outs]) for k in FIELDS if k != "t_s"})


def assert_same_bits(a: EstimateBatch, b: EstimateBatch) -> None:
    for name in FIELDS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def assert_close_to_reference(got: EstimateBatch, ref: EstimateBatch) -> None:
    """Same decisions and attitude bit for bit; position, velocity and covariance to rounding."""
    for name in EXACT:
        np.testing.assert_array_equal(getattr(got, name), getattr(ref, name), err_msg=name)
    np.testing.assert_allclose(got.base_p, ref.base_p, rtol=0, atol=1e-12)
    np.testing.assert_allclose(got.base_v, ref.base_v, rtol=0, atol=1e-12)
    np.testing.assert_allclose(got.cov_diag, ref.cov_diag, rtol=1e-9, atol=1e-18)
    np.testing.assert_array_equal(np.isnan(got.chi2), np.isnan(ref.chi2))
    np.testing.assert_allclose(got.chi2, ref.chi2, rtol=1e-9, atol=1e-12)


CONFIGS = {
    "default": EstimatorConfig(),
    "point_feet": EstimatorConfig(foot_model="point"),
    "vertical_normal": EstimatorConfig(ground_normal="vertical"),
    "instant_tilt": EstimatorConfig(tilt_average_s=0.0, tilt_gain_per_s=0.5),
    "bias_learning": EstimatorConfig(bias_time_constant_s=0.5, still_qd_rps=10.0, gyro_bias_rps=(1e-3, -2e-3, 5e-4)),
}


@pytest.mark.parametrize("name", list(CONFIGS))
def test_the_compiled_filter_equals_the_numpy_reference(
    robot: RobotModel, slipping: list[ProprioFrames], name: str
) -> None:
    config = CONFIGS[name]
    ref = batches(robot, slipping, config=config, compiled=False)
    assert ref.rejected.any() and ref.used.any()  # the gate and the update do real work
    if name == "bias_learning":
        assert np.abs(np.diff(ref.gyro_bias, axis=0)).max() > 0.0  # the bias moved
    assert_close_to_reference(batches(robot, slipping, config=config), ref)
    assert_same_bits(ticks(robot, slipping, config), batches(robot, slipping, config=config))


def test_a_whole_body_slide_opens_the_gate_the_same_way(robot: RobotModel) -> None:
    """Every stance foot slides at 15 cm/s through its first stance after 1 s: the feet are rejected
    until the gate opens after ``max_unsupported_s`` (the prior is then the outlier); both paths take
    the same decisions."""
    clean = rolling_trot_trace(robot, SPEC)
    slide = []
    for i, foot in enumerate(("FL", "FR", "RL", "RR")):  # each foot's first stance from 1 s on, whole
        on = clean.contact[:, i]
        starts = np.flatnonzero(on[1:] & ~on[:-1]) + 1
        a = int(starts[clean.t_s[starts] >= 1.0][0])
        b = a + int(np.argmin(on[a:]))
        t0, t1 = float(clean.t_s[a]) + 0.01, float(clean.t_s[b - 1]) - 0.01
        slide.append(InjectedSlip(foot, t_start_s=t0, duration_s=t1 - t0, displacement_w_m=(0.15 * (t1 - t0), 0, 0)))
    frames = with_imu_noise(rolling_trot_trace(robot, replace(SPEC, slips=tuple(slide))).frames, ImuNoise(), seed=5)
    ref = batches(robot, frames, compiled=False)
    t = ref.t_s
    opened = ref.used & (np.nan_to_num(ref.chi2) >= EstimatorConfig().gate_chi2)  # fused beyond the gate
    assert opened.any() and ref.rejected[(t >= 1.0) & (t <= 2.0)].any(axis=1).mean() > 0.2
    assert_close_to_reference(batches(robot, frames), ref)


def test_the_slope_tilts_the_ground_normal_in_both_paths(robot: RobotModel, slipping: list[ProprioFrames]) -> None:
    """The foothold plane is fitted (a 10 % slope: the normal's x is about -0.1) the same way."""
    fast, ref = StateEstimator(robot), StateEstimator(robot, compiled=False)
    for f in slipping:
        fast.step(f)
        ref.step(f)
    fast._leave_fast_path()
    assert ref._kf is not None and fast._kf is not None
    assert -0.11 < ref._kf.normal[0] < -0.09
    np.testing.assert_allclose(fast._kf.normal, ref._kf.normal, rtol=0, atol=1e-12)


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(cuts=st.lists(st.integers(min_value=1, max_value=1249), min_size=1, max_size=6, unique=True),
       reference=st.booleans())
def test_ticks_and_batches_may_alternate(
    robot: RobotModel, slipping: list[ProprioFrames], stepped: EstimateBatch, cuts: list[int], reference: bool
) -> None:
    """Spans of ticks and of batches, in any order: the compiled batches give the ticks' bits; numpy
    batches (the state handed back and forth) agree to rounding."""
    t = np.concatenate([f.t for f in slipping])
    arrays = {k: np.concatenate([getattr(f, k) for f in slipping]) for k in ("t", "q", "qd", "imu_acc", "imu_gyro")}
    contact = np.concatenate([f.contact for f in slipping]).astype(bool)
    bounds = [0, *sorted(cuts), len(t)]
    est = StateEstimator(robot, start_p=slipping[0].base_p[0], start_q=slipping[0].base_q[0], compiled=not reference)
    p, v, q = [], [], []
    for j, (a, b) in enumerate(itertools.pairwise(bounds)):
        if j % 2 == 0:
            for i in range(a, b):
                e = est.step_tick(float(t[i]), arrays["q"][i], arrays["qd"][i], arrays["imu_acc"][i],
                                  arrays["imu_gyro"][i], contact[i], 1.62)
                p.append(e.base_p)
                v.append(e.base_v)
                q.append(e.base_q)
        else:
            out = est.step_sensors(SensorBatch(t[a:b], arrays["q"][a:b], arrays["qd"][a:b], arrays["imu_acc"][a:b],
                                               arrays["imu_gyro"][a:b], contact[a:b], 1.62))
            p.extend(out.base_p)
            v.extend(out.base_v)
            q.extend(out.base_q)
    want = stepped
    np.testing.assert_array_equal(np.array(q), want.base_q)
    if reference:
        np.testing.assert_allclose(np.array(p), want.base_p, rtol=0, atol=1e-12)
        np.testing.assert_allclose(np.array(v), want.base_v, rtol=0, atol=1e-12)
    else:
        np.testing.assert_array_equal(np.array(p), want.base_p)
        np.testing.assert_array_equal(np.array(v), want.base_v)


def test_a_tick_estimate_is_a_fresh_array(robot: RobotModel, slipping: list[ProprioFrames]) -> None:
    rows = sensor_rows(slipping[:1])
    est = StateEstimator(robot, start_p=slipping[0].base_p[0], start_q=slipping[0].base_q[0])
    first = est.step_tick(*rows[0])
    kept = first.base_p.copy()
    for row in rows[1:]:
        est.step_tick(*row)
    np.testing.assert_array_equal(first.base_p, kept)  # later ticks do not overwrite it


def test_bad_ticks_are_named(robot: RobotModel, slipping: list[ProprioFrames]) -> None:
    rows = sensor_rows(slipping[:1])
    est = StateEstimator(robot, start_p=slipping[0].base_p[0], start_q=slipping[0].base_q[0])
    est.step_tick(*rows[5])
    with pytest.raises(EstimationError, match="before the previous frame"):
        est.step_tick(*rows[4])
    with pytest.raises(EstimationError, match="gravity"):
        est.step_tick(*rows[6][:-1], 0.0)
    with pytest.raises(EstimationError, match="finite"):
        est.step_tick(float("nan"), *rows[6][1:])
    with pytest.raises(EstimationError, match="start pose"):
        StateEstimator(robot).step_tick(*rows[0])
    est.step_tick(*rows[6])  # a refused tick changed nothing


def test_importing_the_estimator_does_not_load_numba() -> None:
    code = ("import sys, agent, agent.state_estimation, agent.state_estimation.estimator; "
            "print('numba' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
