"""The Python side of the per-tick fast path: the filter's state packed for the compiled
:func:`agent.state_estimation.tick.tick`, the legs' kinematics of one frame, and the estimate of a tick.

:class:`TickPath` is created from the batch path's state objects (:class:`AttitudeState`, the contact
clock, :class:`LegKalmanFilter`) and hands its state back to them (:meth:`TickPath.unpack`), so a
:class:`~agent.state_estimation.StateEstimator` can switch between the two paths at any frame. The
Kalman filter's ``x``, ``P`` and ``footholds`` are shared, not copied: the kernel updates them in place.
Numba is imported here, when the first fast tick is made, not with :mod:`agent`.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from agent.kinematics import RobotModel
from agent.state_estimation import slots as k
from agent.state_estimation.attitude import AttitudeState
from agent.state_estimation.config import EstimatorConfig
from agent.state_estimation.kalman import LegKalmanFilter
from agent.state_estimation.legs import foot_kinematics

if TYPE_CHECKING:
    from agent.state_estimation.estimator import _ContactClock

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


class TickEstimate:
    """The estimate of one frame (views of one fresh array, so a caller may keep them).

    The same quantities as one row of :class:`~agent.state_estimation.EstimateBatch`."""

    __slots__ = ("_out",)

    def __init__(self, out: FloatArray) -> None:
        self._out = out

    @property
    def base_p(self) -> FloatArray:
        """(3,) m, mission frame."""
        return self._out[k.O_P:k.O_Q]

    @property
    def base_q(self) -> FloatArray:
        """(4,) world_R_base (x, y, z, w), w >= 0."""
        return self._out[k.O_Q:k.O_V]

    @property
    def base_v(self) -> FloatArray:
        """(3,) m/s, mission frame."""
        return self._out[k.O_V:k.O_W]

    @property
    def base_w(self) -> FloatArray:
        """(3,) rad/s, base frame, bias-corrected gyro."""
        return self._out[k.O_W:k.O_BIAS]

    @property
    def gyro_bias(self) -> FloatArray:
        """(3,) rad/s, the bias subtracted."""
        return self._out[k.O_BIAS:k.O_COV]

    @property
    def cov_diag(self) -> FloatArray:
        """(18,) diagonal of P."""
        return self._out[k.O_COV:k.O_CHI2]

    @property
    def chi2(self) -> FloatArray:
        """(4,) velocity-innovation χ² of the trusted feet, NaN otherwise."""
        return self._out[k.O_CHI2:k.O_TRUSTED]

    @property
    def trusted(self) -> BoolArray:
        """(4,) in contact and past the touchdown blank."""
        return self._out[k.O_TRUSTED:k.O_USED] != 0.0

    @property
    def used(self) -> BoolArray:
        """(4,) fused in this tick's update."""
        return self._out[k.O_USED:k.O_REJECTED] != 0.0

    @property
    def rejected(self) -> BoolArray:
        """(4,) trusted but beyond the χ² gate (or held for a blank after it)."""
        return self._out[k.O_REJECTED:k.N_OUT] != 0.0


def _config_array(config: EstimatorConfig, foot_radius_m: FloatArray) -> FloatArray:
    """The kernel's configuration slots (``tick.C_*``)."""
    c = config
    cf = np.zeros(k.N_CONFIG)
    cf[k.C_TILT_GAIN], cf[k.C_TILT_GATE], cf[k.C_BIAS_TAU] = c.tilt_gain_per_s, c.tilt_gate_frac, c.bias_time_constant_s
    cf[k.C_TILT_AVG], cf[k.C_STILL_QD], cf[k.C_BLANK] = c.tilt_average_s, c.still_qd_rps, c.touchdown_blank_s
    cf[k.C_GATE], cf[k.C_MAX_GAP] = c.gate_chi2, c.max_unsupported_s
    cf[k.C_RV], cf[k.C_RP] = c.kin_velocity_noise_mps**2, c.kin_position_noise_m**2
    cf[k.C_ROLLING] = 1.0 if c.foot_model == "rolling" else 0.0
    cf[k.C_SLOPE] = 1.0 if c.foot_model == "rolling" and c.ground_normal == "footholds" else 0.0
    cf[k.C_RADIUS:k.C_RADIUS + 4] = foot_radius_m
    return cf


class TickPath:
    """The packed state of one estimator and the buffers of its per-tick calls."""

    def __init__(self, robot: RobotModel, config: EstimatorConfig, attitude: AttitudeState,
                 clock: _ContactClock, kf: LegKalmanFilter) -> None:
        from agent.state_estimation import tick  # numba: imported by the first compiled frame

        self._k = k
        self.kernel = tick.tick
        self.batch_kernel = tick.ticks
        self.kf = kf
        self.robot = robot
        self.cf = _config_array(config, robot.foot_radius_m)
        self.st = np.zeros(k.N_SLOTS)
        self.pack(attitude, clock, kf)
        model = robot.model
        self.q_all = np.zeros(model.nq)
        self.q_all[6] = 1.0  # identity base quaternion, pinocchio order (x, y, z, w)
        self.v_all = np.zeros(model.nv)
        self.foot = np.empty((3, 4, 3))
        self._fk, self._placement, self._velocity, self._lwa = (
            pin.forwardKinematics, pin.updateFramePlacement, pin.getFrameVelocity, pin.LOCAL_WORLD_ALIGNED,
        )

    def pack(self, attitude: AttitudeState, clock: _ContactClock, kf: LegKalmanFilter) -> None:
        """The batch path's state into ``st`` (``tick.S_*``)."""
        k, st = self._k, self.st
        a = attitude
        st[k.S_Q:k.S_Q + 4] = a.q_xyzw
        st[k.S_BIAS:k.S_BIAS + 3] = a.bias_rps
        st[k.S_HAS_GPREV] = 0.0 if a.gyro_prev_rps is None else 1.0
        st[k.S_GPREV:k.S_GPREV + 3] = a.gyro_prev_rps if a.gyro_prev_rps is not None else (0.0, 0.0, 0.0)
        st[k.S_HAS_T_ATT] = 0.0 if a.t_prev_s is None else 1.0
        st[k.S_T_ATT] = a.t_prev_s if a.t_prev_s is not None else 0.0
        st[k.S_HAS_FAVG] = 0.0 if a.f_avg_w is None else 1.0
        st[k.S_FAVG:k.S_FAVG + 3] = a.f_avg_w if a.f_avg_w is not None else (0.0, 0.0, 0.0)
        st[k.S_CPREV:k.S_CPREV + 4] = clock.prev
        st[k.S_TD:k.S_TD + 4] = clock.touchdown_s
        st[k.S_ANCH] = kf.anchored
        st[k.S_HOLD:k.S_HOLD + 4] = kf.hold_until_s
        st[k.S_HAS_T_KF] = 0.0 if kf.t_prev_s is None else 1.0
        st[k.S_T_KF] = kf.t_prev_s if kf.t_prev_s is not None else 0.0
        st[k.S_HAS_T_SUP] = 0.0 if kf.t_supported_s is None else 1.0
        st[k.S_T_SUP] = kf.t_supported_s if kf.t_supported_s is not None else 0.0
        st[k.S_NORMAL:k.S_NORMAL + 3] = kf.normal
        st[k.S_TICKS] = kf._ticks

    def unpack(self, attitude: AttitudeState, clock: _ContactClock, kf: LegKalmanFilter) -> None:
        """``st`` back into the batch path's state objects (``x``, ``P``, ``footholds`` are shared)."""
        k = self._k
        s = self.st.tolist()

        def vec3(i: int) -> tuple[float, float, float]:
            return (s[i], s[i + 1], s[i + 2])

        attitude.q_xyzw = (s[k.S_Q], s[k.S_Q + 1], s[k.S_Q + 2], s[k.S_Q + 3])
        attitude.bias_rps = vec3(k.S_BIAS)
        attitude.gyro_prev_rps = vec3(k.S_GPREV) if s[k.S_HAS_GPREV] else None
        attitude.t_prev_s = s[k.S_T_ATT] if s[k.S_HAS_T_ATT] else None
        attitude.f_avg_w = vec3(k.S_FAVG) if s[k.S_HAS_FAVG] else None
        clock.prev = self.st[k.S_CPREV:k.S_CPREV + 4] != 0.0
        clock.touchdown_s = self.st[k.S_TD:k.S_TD + 4].copy()
        kf.anchored = int(s[k.S_ANCH])
        kf.hold_until_s = s[k.S_HOLD:k.S_HOLD + 4]
        kf.t_prev_s = s[k.S_T_KF] if s[k.S_HAS_T_KF] else None
        kf.t_supported_s = s[k.S_T_SUP] if s[k.S_HAS_T_SUP] else None
        kf.normal = vec3(k.S_NORMAL)
        kf._ticks = int(s[k.S_TICKS])

    def step(self, t_s: float, q: FloatArray, qd: FloatArray, imu_acc: FloatArray, imu_gyro: FloatArray,
             contact: BoolArray, gravity_mps2: float) -> TickEstimate:
        """One frame: the feet's kinematics (pinocchio, as :func:`~agent.state_estimation.legs.foot_kinematics`),
        then the compiled filter."""
        robot, foot = self.robot, self.foot
        model, data = robot.model, robot.data
        self.q_all[7:] = q
        self.v_all[6:] = qd
        self._fk(model, data, self.q_all, self.v_all)
        placement, velocity, lwa = self._placement, self._velocity, self._lwa
        for j, fid in enumerate(robot.foot_frame_ids):
            foot[0, j] = placement(model, data, fid).translation
            motion = velocity(model, data, fid, lwa)
            foot[1, j] = motion.linear
            foot[2, j] = motion.angular
        out = np.empty(self._k.N_OUT)
        kf = self.kf
        self.kernel(self.st, kf.x, kf.P, kf.footholds, kf.q_density, self.cf, t_s, imu_gyro, imu_acc, qd,
                    contact, gravity_mps2, foot, out)
        return TickEstimate(out)

    def run(self, t_s: FloatArray, q: FloatArray, qd: FloatArray, imu_acc: FloatArray, imu_gyro: FloatArray,
            contact: BoolArray, gravity_mps2: float) -> FloatArray:
        """N frames: the feet's kinematics of the batch (:func:`foot_kinematics`, the same pinocchio
        calls as :meth:`step`'s), then the compiled filter frame by frame; the (N, N_OUT) outputs."""
        kin = foot_kinematics(self.robot, q, qd)
        foot = np.stack([kin.foot_p_base_m, kin.foot_v_base_mps, kin.foot_w_base_rps], axis=1)
        out = np.empty((len(t_s), self._k.N_OUT))
        kf = self.kf
        f64 = np.float64
        self.batch_kernel(self.st, kf.x, kf.P, kf.footholds, kf.q_density, self.cf, np.ascontiguousarray(t_s, f64),
                          np.ascontiguousarray(imu_gyro, f64), np.ascontiguousarray(imu_acc, f64),
                          np.ascontiguousarray(qd, f64), np.ascontiguousarray(contact, np.bool_), gravity_mps2,
                          foot, out)
        return out


def check_tick(t_s: float, t_prev_s: float | None, gravity_mps2: float) -> str | None:
    """What is wrong with a tick's time or gravity (None: nothing); the fast path's only checks."""
    if not gravity_mps2 > 0:
        return f"gravity must be > 0 m/s², got {gravity_mps2}"
    if not math.isfinite(t_s):
        return f"t_s must be finite, got {t_s}"
    if t_prev_s is not None and t_s < t_prev_s:
        return f"tick at t={t_s} before the previous frame's {t_prev_s}"
    return None


__all__ = ["TickEstimate", "TickPath", "check_tick"]
