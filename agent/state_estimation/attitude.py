"""Attitude: the gyroscope integrated on SO(3), roll and pitch corrected towards the accelerometer's
gravity direction (a Mahony complementary filter without the integral term).

Why a separate filter (the MIT Cheetah 3 split): attitude makes the translation filter nonlinear; with
the attitude given, position, velocity and foot points are a *linear* Kalman filter with constant
structure, which is what makes ~10⁴ frames/s in Python possible. Yaw is unobservable from gravity: it
drifts with the gyroscope's residual bias, as on any robot without a compass; that drift is kept.

The loop is plain Python floats, one tick at a time: for a 3-vector that is faster than numpy, and
``math`` gives the same bits whatever the batch size, which the offline re-estimation relies on.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


@dataclass
class AttitudeState:
    """The filter's memory between batches."""

    q_xyzw: tuple[float, float, float, float]
    bias_rps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gyro_prev_rps: tuple[float, float, float] | None = None
    t_prev_s: float | None = None
    f_avg_w: tuple[float, float, float] | None = None
    """Running average of the specific force rotated into the mission frame (``tilt_average_s``)."""


def _mul(a: tuple[float, float, float, float], b: tuple[float, float, float, float]
         ) -> tuple[float, float, float, float]:
    """Hamilton product a ⊗ b of (x, y, z, w) quaternions."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz)


def _exp(wx: float, wy: float, wz: float, dt: float) -> tuple[float, float, float, float]:
    """Quaternion of the rotation vector ω·dt."""
    n = math.sqrt(wx * wx + wy * wy + wz * wz)
    half = 0.5 * n * dt
    if half < 1e-8:
        s = 0.5 * dt  # sin(half)/n to second order
        return (wx * s, wy * s, wz * s, 1.0 - 0.5 * half * half)
    s = math.sin(half) / n
    return (wx * s, wy * s, wz * s, math.cos(half))


def integrate_attitude(
    state: AttitudeState,
    t_s: FloatArray,
    gyro_rps: FloatArray,
    acc_mps2: FloatArray,
    gravity_mps2: float,
    tilt_gain_per_s: float,
    tilt_gate_frac: float,
    still: npt.NDArray[np.bool_] | None = None,
    bias_time_constant_s: float = 0.0,
    tilt_average_s: float = 0.0,
) -> tuple[FloatArray, FloatArray]:
    """Attitudes ``world_R_base`` as (x, y, z, w) quaternions (N, 4) and the gyro bias used (N, 3),
    advancing ``state`` in place.

    Per tick: the bias-corrected gyro, averaged over the interval (trapezoid), plus the tilt
    correction ``k·(u_meas × u_est)`` (both "up" in the base frame) when the specific force's norm is
    within ``tilt_gate_frac`` of g; the first frame ever keeps the start attitude. On ``still`` ticks
    (standing: the body does not turn) that also pass the gravity gate, the bias follows the raw gyro
    with ``bias_time_constant_s`` (0: the bias stays as it is).

    With ``tilt_average_s`` > 0 the correction uses, instead of the tick's specific force, its running
    average in the mission frame (time constant ``tilt_average_s``), gated on that average's norm: the
    body's accelerations average out over gait cycles, and no phase of the gait is preferred (the
    instantaneous gate picks the phases where |f| ≈ g, whose horizontal accelerations do not average to
    zero: a steady pitch error of about 17 mrad on a flat trot with an exact IMU).
    """
    bx, by, bz = state.bias_rps
    q = state.q_xyzw
    prev = state.gyro_prev_rps
    t_prev = state.t_prev_s
    n_ticks = len(t_s)
    out = np.empty((n_ticks, 4))
    out_bias = np.empty((n_ticks, 3))
    gate = tilt_gate_frac * gravity_mps2
    learn = bias_time_constant_s > 0.0 and still is not None
    avg = tilt_average_s > 0.0
    fa = state.f_avg_w
    still_list = still.tolist() if still is not None and learn else [False] * n_ticks
    rows = zip(t_s.tolist(), gyro_rps.tolist(), acc_mps2.tolist(), still_list, strict=True)
    for i, (t, g, f, standing) in enumerate(rows):
        if prev is not None and t_prev is not None and t > t_prev:
            dt = t - t_prev
            fn = math.sqrt(f[0] * f[0] + f[1] * f[1] + f[2] * f[2])
            level = abs(fn - gravity_mps2) < gate
            if standing and level:
                a = min(1.0, dt / bias_time_constant_s)
                bx, by, bz = bx + a * (g[0] - bx), by + a * (g[1] - by), bz + a * (g[2] - bz)
            wx = 0.5 * (prev[0] + g[0]) - bx
            wy = 0.5 * (prev[1] + g[1]) - by
            wz = 0.5 * (prev[2] + g[2]) - bz
            if avg:
                x, y, z, w = q  # f in the mission frame with the current attitude
                f0 = (1.0 - 2.0 * (y * y + z * z)) * f[0] + 2.0 * (x * y - w * z) * f[1] + 2.0 * (x * z + w * y) * f[2]
                f1 = 2.0 * (x * y + w * z) * f[0] + (1.0 - 2.0 * (x * x + z * z)) * f[1] + 2.0 * (y * z - w * x) * f[2]
                f2 = 2.0 * (x * z - w * y) * f[0] + 2.0 * (y * z + w * x) * f[1] + (1.0 - 2.0 * (x * x + y * y)) * f[2]
                if fa is None:
                    fa = (f0, f1, f2)
                else:
                    a = min(1.0, dt / tilt_average_s)
                    fa = (fa[0] + a * (f0 - fa[0]), fa[1] + a * (f1 - fa[1]), fa[2] + a * (f2 - fa[2]))
                fan = math.sqrt(fa[0] * fa[0] + fa[1] * fa[1] + fa[2] * fa[2])
                if tilt_gain_per_s > 0.0 and abs(fan - gravity_mps2) < gate:
                    # k·R^T (m̂_w × ẑ): the base-frame rotation that turns the averaged "up" onto ẑ
                    k = tilt_gain_per_s / fan
                    cx, cy = k * fa[1], -k * fa[0]
                    wx += (1.0 - 2.0 * (y * y + z * z)) * cx + 2.0 * (x * y + w * z) * cy
                    wy += 2.0 * (x * y - w * z) * cx + (1.0 - 2.0 * (x * x + z * z)) * cy
                    wz += 2.0 * (x * z + w * y) * cx + 2.0 * (y * z - w * x) * cy
            elif tilt_gain_per_s > 0.0 and level:
                x, y, z, w = q
                ex, ey, ez = 2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)
                ux, uy, uz = f[0] / fn, f[1] / fn, f[2] / fn
                k = tilt_gain_per_s
                wx += k * (uy * ez - uz * ey)
                wy += k * (uz * ex - ux * ez)
                wz += k * (ux * ey - uy * ex)
            q = _mul(q, _exp(wx, wy, wz, dt))
            n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
            q = (q[0] / n, q[1] / n, q[2] / n, q[3] / n)
        out[i] = q
        out_bias[i] = (bx, by, bz)
        prev = (g[0], g[1], g[2])
        t_prev = t
    state.q_xyzw, state.bias_rps, state.gyro_prev_rps, state.t_prev_s = q, (bx, by, bz), prev, t_prev
    state.f_avg_w = fa
    return out, out_bias


def rotation_matrices(q_xyzw: FloatArray) -> FloatArray:
    """``world_R_base`` of unit quaternions (N, 4) -> (N, 3, 3), elementwise (batch-size independent bits)."""
    x, y, z, w = q_xyzw[:, 0], q_xyzw[:, 1], q_xyzw[:, 2], q_xyzw[:, 3]
    r = np.empty((len(q_xyzw), 3, 3))
    r[:, 0, 0] = 1.0 - 2.0 * (y * y + z * z)
    r[:, 0, 1] = 2.0 * (x * y - w * z)
    r[:, 0, 2] = 2.0 * (x * z + w * y)
    r[:, 1, 0] = 2.0 * (x * y + w * z)
    r[:, 1, 1] = 1.0 - 2.0 * (x * x + z * z)
    r[:, 1, 2] = 2.0 * (y * z - w * x)
    r[:, 2, 0] = 2.0 * (x * z - w * y)
    r[:, 2, 1] = 2.0 * (y * z + w * x)
    r[:, 2, 2] = 1.0 - 2.0 * (x * x + y * y)
    return r


def rotate(r: FloatArray, v: FloatArray) -> FloatArray:
    """``R·v`` for (N, 3, 3) and (N, ..., 3), written out elementwise (no einsum or matmul: their
    summation paths may depend on the array sizes, and the re-estimation must not)."""
    lead = (slice(None),) + (None,) * (v.ndim - 2)
    out = v[..., 0, None] * r[(*lead, slice(None), 0)]
    out += v[..., 1, None] * r[(*lead, slice(None), 1)]
    out += v[..., 2, None] * r[(*lead, slice(None), 2)]
    return np.asarray(out)


__all__ = ["AttitudeState", "integrate_attitude", "rotate", "rotation_matrices"]
