"""The onboard state estimator: raw proprioception in, ``ProprioFrames.base_*`` out.

Why the MIT Cheetah 3 split (an attitude filter, then a linear KF of p, v and the four contact points)
rather than Bloesch et al.'s EKF: with the attitude given, the translation filter is linear with a
constant structure and a covariance that depends only on which feet are used, so a frame is a few
thousand flops (compiled, :mod:`~agent.state_estimation.tick`: ~30 µs with the kinematics) and exactly
reproducible; the EKF's extra coupling (attitude and biases in the
state) buys little here, since yaw is unobservable either way and roll/pitch come from gravity.

A robot knows its start pose in the mission frame: the first frame's ``base_p`` and ``base_q`` (or the
``start_p``/``start_q`` given). Nothing else of ``base_*`` is read. Outputs depend only on the frames'
values, not on how they are batched (tested bit for bit), so a logged run can be re-estimated offline.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from agent.kinematics import RobotModel
from agent.state_estimation.attitude import AttitudeState, integrate_attitude, rotate, rotation_matrices
from agent.state_estimation.config import EstimatorConfig
from agent.state_estimation.fast_path import TickEstimate, TickPath, check_tick
from agent.state_estimation.kalman import N_STATE, LegKalmanFilter
from agent.state_estimation.legs import foot_kinematics, leg_measurements
from agent.state_estimation.slots import O_BIAS, O_CHI2, O_COV, O_P, O_Q, O_REJECTED, O_TRUSTED, O_USED, O_V, O_W
from schemas.messages import ProprioFrames

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


class EstimationError(ValueError):
    """Frames the estimator cannot use (another robot, joint order, gravity, time going back)."""


@dataclass(frozen=True)
class EstimateBatch:
    """The estimate of N frames, and the filter's diagnostics."""

    t_s: FloatArray  # (N,)
    base_p: FloatArray  # (N, 3) m, mission frame
    base_q: FloatArray  # (N, 4) world_R_base (x, y, z, w), w >= 0
    base_v: FloatArray  # (N, 3) m/s, mission frame
    base_w: FloatArray  # (N, 3) rad/s, base frame, bias-corrected gyro
    gyro_bias: FloatArray  # (N, 3) rad/s, the bias subtracted
    trusted: BoolArray  # (N, 4) in contact and past the touchdown blank
    used: BoolArray  # (N, 4) fused in that tick's update
    rejected: BoolArray  # (N, 4) trusted but beyond the χ² gate (or held for a blank after it)
    chi2: FloatArray  # (N, 4) velocity-innovation χ² of trusted feet, NaN otherwise
    cov_diag: FloatArray  # (N, 18) diagonal of P: p, v, then the four contact points


@dataclass(frozen=True)
class SensorBatch:
    """Raw proprioception of N samples: what a robot's own sensors give (no pose)."""

    t_s: FloatArray  # (N,) s, non-decreasing
    q: FloatArray  # (N, 12) rad, pinocchio joint order
    qd: FloatArray  # (N, 12) rad/s
    imu_acc: FloatArray  # (N, 3) m/s², specific force, base frame
    imu_gyro: FloatArray  # (N, 3) rad/s, base frame
    contact: BoolArray  # (N, 4) FL FR RL RR
    gravity_mps2: float


@dataclass
class _ContactClock:
    """Per foot: the previous contact flag and the time of the current contact's touchdown."""

    prev: BoolArray
    touchdown_s: FloatArray


def trusted_feet(clock: _ContactClock, t_s: FloatArray, contact: BoolArray, blank_s: float) -> BoolArray:
    """Contact flags past ``blank_s`` since their touchdown (the first frame ever counts as one)."""
    prev = np.vstack([clock.prev[None, :], contact[:-1]])
    rising = contact & ~prev
    td = np.where(rising, t_s[:, None], -np.inf)
    td = np.maximum.accumulate(np.vstack([clock.touchdown_s[None, :], td]), axis=0)[1:]
    clock.prev = contact[-1].copy()
    clock.touchdown_s = td[-1].copy()
    return np.asarray(contact & (t_s[:, None] - td >= blank_s - 1e-9))


def _check_sensors(s: SensorBatch, n: int) -> None:
    """Shapes and finiteness of a sensor batch, naming the field at fault."""
    shapes = {"t_s": (n,), "q": (n, 12), "qd": (n, 12), "imu_acc": (n, 3), "imu_gyro": (n, 3), "contact": (n, 4)}
    for name, shape in shapes.items():
        value = np.asarray(getattr(s, name))
        if value.shape != shape:
            raise EstimationError(f"{name}: shape {value.shape}, expected {shape}")
        if name != "contact" and not np.isfinite(value).all():
            raise EstimationError(f"{name}: non-finite values")
    if bool((np.diff(np.asarray(s.t_s)) < 0).any()):
        raise EstimationError("t_s must not decrease")


class StateEstimator:
    """One robot's estimator state; feed consecutive batches to :meth:`step` (or :meth:`reestimate`)."""

    def __init__(
        self,
        robot: RobotModel,
        config: EstimatorConfig | None = None,
        start_p: npt.ArrayLike | None = None,
        start_q: npt.ArrayLike | None = None,
        compiled: bool = True,
    ) -> None:
        self.robot = robot
        self.compiled = compiled
        """Batches through the compiled filter (:mod:`agent.state_estimation.tick`, the per-tick fast
        path's code, so both give the same bits); False: the numpy reference (:mod:`.kalman`,
        :mod:`.attitude`, :mod:`.legs`), equal to the last bits of P and x."""
        self.config = config or EstimatorConfig()
        self._start = (start_p, start_q)
        self._attitude: AttitudeState | None = None
        self._kf: LegKalmanFilter | None = None
        self._clock = _ContactClock(np.zeros(4, bool), np.full(4, -np.inf))
        self.t_s: float | None = None
        """Mission time of the newest frame estimated."""
        self._fast: TickPath | None = None
        """The per-tick fast path's packed state while it is in use (:meth:`step_tick`)."""

    def _check(self, frames: ProprioFrames) -> None:
        if frames.robot != self.robot.name:
            raise EstimationError(f"frames of robot {frames.robot!r} given to a {self.robot.name!r} estimator")
        if tuple(frames.joints) != self.robot.joint_names:
            raise EstimationError(f"joint order {frames.joints} differs from {self.robot.joint_names}")

    def _start_filters(self, start_p: npt.ArrayLike | None, start_q: npt.ArrayLike | None) -> None:
        p_arg = self._start[0] if self._start[0] is not None else start_p
        q_arg = self._start[1] if self._start[1] is not None else start_q
        if p_arg is None or q_arg is None:
            raise EstimationError("no start pose: give start_p and start_q to StateEstimator (or step frames)")
        p0 = np.asarray(p_arg, dtype=np.float64)
        q0 = np.asarray(q_arg, dtype=np.float64)
        norm = float(np.linalg.norm(q0)) if q0.shape == (4,) else 0.0
        if p0.shape != (3,) or not np.isfinite(p0).all() or not (math.isfinite(norm) and norm > 0.0):
            raise EstimationError(f"start pose must be a finite (3,) position and (4,) quaternion, got {p0}, {q0}")
        if abs(norm - 1.0) > 1e-12:  # a unit quaternion is kept bit for bit (a logged start re-estimates exactly)
            q0 = q0 / norm
        self._attitude = AttitudeState((float(q0[0]), float(q0[1]), float(q0[2]), float(q0[3])),
                                       self.config.gyro_bias_rps)
        self._kf = LegKalmanFilter(self.config, p0)

    def step(self, frames: ProprioFrames) -> EstimateBatch:
        """Estimate one batch of frames (consecutive with the previous ones); the start pose, unless given
        to the constructor, is the first frame's ``base_p``/``base_q``."""
        self._check(frames)
        if self._kf is None:
            self._start_filters(frames.base_p[0], frames.base_q[0])
        return self._step(SensorBatch(
            t_s=frames.t, q=frames.q, qd=frames.qd, imu_acc=frames.imu_acc, imu_gyro=frames.imu_gyro,
            contact=frames.contact.astype(bool), gravity_mps2=float(frames.gravity),
        ), checked=True)

    def step_sensors(self, sensors: SensorBatch, validate: bool = True) -> EstimateBatch:
        """Estimate one batch of raw sensor samples (e.g. a controller's tick, without a ProprioFrames).

        ``validate=False`` skips the shape and finiteness checks: for readings the caller made itself
        (the simulated scout's own sensors, 50 µs a tick); data from outside (a log, a robot stream)
        is checked, at the boundary."""
        return self._step(sensors, checked=not validate)

    def step_tick(
        self, t_s: float, q: FloatArray, qd: FloatArray, imu_acc: FloatArray, imu_gyro: FloatArray,
        contact: BoolArray, gravity_mps2: float,
    ) -> TickEstimate:
        """Estimate one frame of raw readings ((12,) joints, (3,) IMU, (4,) contact flags): the closed
        loop's call, compiled (:mod:`agent.state_estimation.tick`), ~30 µs instead of ~400 µs for a
        one-frame :meth:`step_sensors`, with the same results (the update's sums in another order: the
        last bits of ``P`` and ``x``). Only the time and gravity are checked (the caller's own readings,
        as ``step_sensors(validate=False)``); batches and ticks may alternate."""
        problem = check_tick(t_s, self.t_s, gravity_mps2)
        if problem is not None:
            raise EstimationError(problem)
        contact = np.asarray(contact, dtype=np.bool_)
        est = self._fast_path().step(float(t_s), q, qd, imu_acc, imu_gyro, contact, gravity_mps2)
        self.t_s = float(t_s)
        return est

    @staticmethod
    def prepare() -> float:
        """Load the compiled filter now (numba's import and its cache, about 1.3 s; 11 s to compile on
        the first use after an install), so that a closed loop's first tick does not pay for it;
        returns the seconds the load took (after the import)."""
        from agent.state_estimation import tick

        return tick.warm()

    def _fast_path(self) -> TickPath:
        """The compiled path's packed state (made from the batch path's objects on first use)."""
        if self._fast is None:
            if self._kf is None:
                self._start_filters(None, None)
            assert self._attitude is not None and self._kf is not None
            self._fast = TickPath(self.robot, self.config, self._attitude, self._clock, self._kf)
        return self._fast

    def _leave_fast_path(self) -> None:
        """Hand the fast path's state back to the batch path's objects (before a batch)."""
        if self._fast is not None:
            assert self._attitude is not None and self._kf is not None
            self._fast.unpack(self._attitude, self._clock, self._kf)
            self._fast = None

    def _step(self, sensors: SensorBatch, checked: bool) -> EstimateBatch:
        """``checked``: the arrays come from a validated ProprioFrames (shapes, finite values, order)."""
        s = sensors
        if not s.gravity_mps2 > 0:
            raise EstimationError(f"gravity must be > 0 m/s², got {s.gravity_mps2}")
        t = np.asarray(s.t_s, dtype=np.float64)
        if t.ndim != 1 or t.size == 0:
            raise EstimationError(f"t_s must be a non-empty 1-D array, got shape {t.shape}")
        if self.t_s is not None and float(t[0]) < self.t_s:
            raise EstimationError(f"batch starts at t={t[0]} before the previous batch's end {self.t_s}")
        if not checked:
            _check_sensors(s, len(t))
        if self.compiled:
            return self._step_compiled(t, s)
        self._leave_fast_path()
        if self._kf is None:
            self._start_filters(None, None)
        assert self._attitude is not None and self._kf is not None
        cfg = self.config
        still: BoolArray | None = None
        if cfg.bias_time_constant_s > 0.0:
            still = np.asarray(s.contact.all(axis=1) & (np.abs(s.qd) < cfg.still_qd_rps).all(axis=1), dtype=bool)
        quat, bias = integrate_attitude(
            self._attitude, t, s.imu_gyro, s.imu_acc, s.gravity_mps2, cfg.tilt_gain_per_s, cfg.tilt_gate_frac,
            still, cfg.bias_time_constant_s, cfg.tilt_average_s,
        )
        world_R_base = rotation_matrices(quat)
        omega_b = s.imu_gyro - bias
        kin = foot_kinematics(self.robot, s.q, s.qd)
        legs = leg_measurements(kin, world_R_base, omega_b, self.robot.foot_radius_m, cfg.foot_model)
        acc_w = rotate(world_R_base, s.imu_acc)  # (N, 3): rotate's one-vector path
        acc_w[:, 2] -= s.gravity_mps2
        trusted = trusted_feet(self._clock, t, s.contact, cfg.touchdown_blank_s)
        slope = cfg.foot_model == "rolling" and cfg.ground_normal == "footholds"
        trace = self._kf.run(t, acc_w, legs.rel_p_w_m, legs.base_v_w_mps, legs.contact_v_w_mps, trusted,
                             legs.foot_w_w_rps if slope else None, self.robot.foot_radius_m if slope else None)
        self.t_s = float(t[-1])
        quat = np.where(quat[:, 3:4] < 0.0, -quat, quat)
        return EstimateBatch(
            t_s=t, base_p=trace.x[:, 0:3].copy(), base_q=quat, base_v=trace.x[:, 3:6].copy(), base_w=omega_b,
            gyro_bias=bias,
            trusted=trusted, used=trace.used, rejected=trace.rejected, chi2=trace.chi2, cov_diag=trace.p_diag,
        )

    def _step_compiled(self, t: FloatArray, s: SensorBatch) -> EstimateBatch:
        """The batch through the compiled filter, frame by frame (the fast path's code)."""
        out = self._fast_path().run(t, s.q, s.qd, s.imu_acc, s.imu_gyro, s.contact, s.gravity_mps2)
        self.t_s = float(t[-1])
        return EstimateBatch(
            t_s=t, base_p=out[:, O_P:O_P + 3].copy(), base_q=out[:, O_Q:O_Q + 4].copy(),
            base_v=out[:, O_V:O_V + 3].copy(), base_w=out[:, O_W:O_W + 3].copy(),
            gyro_bias=out[:, O_BIAS:O_BIAS + 3].copy(), trusted=out[:, O_TRUSTED:O_TRUSTED + 4] != 0.0,
            used=out[:, O_USED:O_USED + 4] != 0.0, rejected=out[:, O_REJECTED:O_REJECTED + 4] != 0.0,
            chi2=out[:, O_CHI2:O_CHI2 + 4].copy(), cov_diag=out[:, O_COV:O_COV + N_STATE].copy(),
        )

    def reestimate(self, frames: ProprioFrames) -> ProprioFrames:
        """The same frames with ``base_p``, ``base_q``, ``base_v``, ``base_w`` from this estimator."""
        est = self.step(frames)
        return frames.model_copy(update={
            "base_p": est.base_p, "base_q": est.base_q, "base_v": est.base_v, "base_w": est.base_w,
        })


__all__ = ["EstimateBatch", "EstimationError", "SensorBatch", "StateEstimator", "trusted_feet"]
