"""The estimator's per-tick fast path: one frame of the whole filter in one compiled call (numba).

Why: a scout's controller needs its estimate every control tick, one frame at a time. Through the numpy
path (:meth:`StateEstimator.step_sensors` with N = 1) a frame cost ~400 µs of CPU, nearly all of it
numpy's and Python's per-call overhead on (1, ...) arrays (the filter's arithmetic is a few thousand
flops): as much as the controller and the physics step together. :func:`tick` runs the attitude filter, the
touchdown clock, the leg measurements, the predict, the χ² gate, the update and the re-anchoring of
one frame on preallocated arrays; only the legs' kinematics (pinocchio) stays in Python.

It is the numpy reference's maths, operation for operation (:mod:`~agent.state_estimation.attitude`,
:mod:`~agent.state_estimation.legs`, :mod:`~agent.state_estimation.kalman`): the attitude, the leg
measurements and the gate are the same floating-point expressions in the same order, so they agree bit
for bit; the update's products with H are exact selections and differences either way, but the
Cholesky solve and the products ``y·K``, ``P·Hᵀ·K`` are summed here in a fixed loop order, not in
LAPACK's and BLAS's, so the covariance and the state differ from the numpy path's in the last bits
(1e-16 m after 1,250 frames of a sliding, sloped trot; tested to 1e-12, the same feet used and
rejected). Batches run :func:`ticks`, this same code over their rows: ticks and batches agree bit for
bit.

The filter's memory between ticks is the float array ``st`` (the ``S_*`` slots of
:mod:`~agent.state_estimation.slots`) plus the Kalman filter's own ``x``, ``P`` and ``footholds``
arrays, updated in place, so the estimator can hand its state back to the numpy path at any frame
(:meth:`StateEstimator._leave_fast_path`).

Compiled at first use and cached next to this module (``cache=True``: ``__pycache__``, nothing
downloaded); :func:`warm` compiles (11 s) or loads (0.3 s) it before a run. Importing this module
imports numba (about a second): :mod:`agent.state_estimation.estimator` imports it only at the first
compiled frame (or :meth:`StateEstimator.prepare`).
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np
from numba import njit

from agent.state_estimation.slots import (
    C_BIAS_TAU,
    C_BLANK,
    C_GATE,
    C_MAX_GAP,
    C_RADIUS,
    C_ROLLING,
    C_RP,
    C_RV,
    C_SLOPE,
    C_STILL_QD,
    C_TILT_AVG,
    C_TILT_GAIN,
    C_TILT_GATE,
    N_CONFIG,
    N_OUT,
    N_SLOTS,
    O_BIAS,
    O_CHI2,
    O_COV,
    O_P,
    O_Q,
    O_REJECTED,
    O_TRUSTED,
    O_USED,
    O_V,
    O_W,
    S_ANCH,
    S_BIAS,
    S_CPREV,
    S_FAVG,
    S_GPREV,
    S_HAS_FAVG,
    S_HAS_GPREV,
    S_HAS_T_ATT,
    S_HAS_T_KF,
    S_HAS_T_SUP,
    S_HOLD,
    S_NORMAL,
    S_Q,
    S_T_ATT,
    S_T_KF,
    S_T_SUP,
    S_TD,
    S_TICKS,
)

__all__ = ["N_CONFIG", "N_OUT", "N_SLOTS", "tick", "ticks", "warm"]


@njit(cache=True)
def _normal(footholds: Any) -> Any:  # pragma: no cover (compiled)
    """:meth:`LegKalmanFilter._normal`: the least-squares plane through the four footholds."""
    for f in range(4):
        for i in range(3):
            if not math.isfinite(footholds[f, i]):
                return 0.0, 0.0, 1.0
    d = np.empty((4, 3))
    for i in range(3):
        mean = (((footholds[0, i] + footholds[1, i]) + footholds[2, i]) + footholds[3, i]) / 4.0
        for f in range(4):
            d[f, i] = footholds[f, i] - mean
    sxx = sxy = syy = sxz = syz = 0.0
    for f in range(4):
        sxx += d[f, 0] * d[f, 0]
        sxy += d[f, 0] * d[f, 1]
        syy += d[f, 1] * d[f, 1]
        sxz += d[f, 0] * d[f, 2]
        syz += d[f, 1] * d[f, 2]
    det = sxx * syy - sxy * sxy
    if det <= 1e-6 * (sxx + syy) * (sxx + syy):
        return 0.0, 0.0, 1.0
    b = (sxz * syy - syz * sxy) / det
    c = (syz * sxx - sxz * sxy) / det
    if b * b + c * c > 1.0:
        return 0.0, 0.0, 1.0
    norm = math.sqrt(1.0 + b * b + c * c)
    return -b / norm, -c / norm, 1.0 / norm


@njit(cache=True)
def _update(x: Any, P: Any, st: Any, cf: Any, acc: int, anch: int, v_legs: Any, rel: Any) -> None:  # pragma: no cover
    """:meth:`LegKalmanFilter._update`: the accepted feet's mean velocity and the anchored feet's
    relative positions, one joint update (Cholesky of S, then K = P Hᵀ S⁻¹)."""
    n = x.shape[0]
    feet = np.empty(4, np.int64)
    na = 0
    for f in range(4):
        if anch >> f & 1:
            feet[na] = f
            na += 1
    m = 3 + 3 * na
    sx = sy = sz = 0.0
    k = 0
    for f in range(4):
        if acc >> f & 1:
            sx += v_legs[f, 0]
            sy += v_legs[f, 1]
            sz += v_legs[f, 2]
            k += 1
    inv_k = 1.0 / k
    # H has one +1 per row (v, or the contact point) and, for contact rows, a -1 on p: col[a], neg[a]
    col = np.empty(m, np.int64)
    neg = np.empty(m, np.int64)
    y = np.empty(m)
    zv = (sx * inv_k, sy * inv_k, sz * inv_k)
    for i in range(3):
        col[i] = 3 + i
        neg[i] = -1
        y[i] = zv[i] - x[3 + i]
    for j in range(na):
        f = feet[j]
        for i in range(3):
            a = 3 + 3 * j + i
            col[a] = 6 + 3 * f + i
            neg[a] = i
            y[a] = rel[f, i] - (x[col[a]] - x[i])
    pht = np.empty((n, m))
    for r in range(n):
        for a in range(m):
            pht[r, a] = P[r, col[a]] if neg[a] < 0 else P[r, col[a]] - P[r, neg[a]]
    s = np.empty((m, m))
    for a in range(m):
        for b in range(m):
            s[a, b] = pht[col[a], b] if neg[a] < 0 else pht[col[a], b] - pht[neg[a], b]
    rv_k = cf[C_RV] / k
    for a in range(m):
        s[a, a] += rv_k if a < 3 else cf[C_RP]
    # Cholesky S = L Lᵀ (lower triangle of s), then S·G = phtᵀ for the gain's transpose G (m, n)
    for j in range(m):
        acc_d = s[j, j]
        for q in range(j):
            acc_d -= s[j, q] * s[j, q]
        if not acc_d > 0.0:
            raise np.linalg.LinAlgError("innovation covariance not positive definite")
        ljj = math.sqrt(acc_d)
        s[j, j] = ljj
        for i in range(j + 1, m):
            v = s[i, j]
            for q in range(j):
                v -= s[i, q] * s[j, q]
            s[i, j] = v / ljj
    g = np.empty((m, n))
    for c in range(n):
        for i in range(m):  # L·u = pht[c]
            v = pht[c, i]
            for q in range(i):
                v -= s[i, q] * g[q, c]
            g[i, c] = v / s[i, i]
        for i in range(m - 1, -1, -1):  # Lᵀ·g = u
            v = g[i, c]
            for q in range(i + 1, m):
                v -= s[q, i] * g[q, c]
            g[i, c] = v / s[i, i]
    for c in range(n):
        v = 0.0
        for a in range(m):
            v += y[a] * g[a, c]
        x[c] += v
    for r in range(n):
        for c in range(n):
            v = 0.0
            for a in range(m):
                v += pht[r, a] * g[a, c]
            P[r, c] -= v
    st[S_TICKS] += 1.0
    if int(st[S_TICKS]) % 64 == 0:  # rounding makes P drift from symmetry, slowly
        for r in range(n):
            for c in range(r + 1, n):
                v = 0.5 * (P[r, c] + P[c, r])
                P[r, c] = v
                P[c, r] = v


@njit(cache=True)
def _anchor(x: Any, P: Any, footholds: Any, rp: float, f: int, rel: Any) -> None:  # pragma: no cover
    """:meth:`LegKalmanFilter._anchor`: c = p + m, Cov(c, ·) = Cov(p, ·) + R_m."""
    n = x.shape[0]
    c0 = 6 + 3 * f
    for i in range(3):
        x[c0 + i] = x[i] + rel[f, i]
        footholds[f, i] = x[c0 + i]
    for i in range(3):
        for c in range(n):
            P[c0 + i, c] = P[i, c]
    for r in range(n):
        for i in range(3):
            P[r, c0 + i] = P[r, i]
    for i in range(3):
        P[c0 + i, c0 + i] += rp


@njit(cache=True)
def tick(st: Any, x: Any, P: Any, footholds: Any, q_density: Any, cf: Any, t: float, gyro: Any, f_imu: Any,
         qd: Any, contact: Any, gravity: float, foot: Any, out: Any) -> None:  # pragma: no cover (compiled)
    """One frame: ``foot`` (3, 4, 3) is the legs' kinematics in the base frame (foot centre, J·qd, the
    foot link's angular velocity, as :func:`~agent.state_estimation.legs.foot_kinematics`); ``out``
    (N_OUT,) receives p, q (w >= 0), v, ω, bias, diag P, χ², trusted, used, rejected (``O_*``)."""
    n = x.shape[0]
    # -- attitude (attitude.integrate_attitude, one sample) --
    qx, qy, qz, qw = st[S_Q], st[S_Q + 1], st[S_Q + 2], st[S_Q + 3]
    bx, by, bz = st[S_BIAS], st[S_BIAS + 1], st[S_BIAS + 2]
    g0, g1, g2 = gyro[0], gyro[1], gyro[2]
    f0, f1, f2 = f_imu[0], f_imu[1], f_imu[2]
    tau_b, tau_avg, gain = cf[C_BIAS_TAU], cf[C_TILT_AVG], cf[C_TILT_GAIN]
    if st[S_HAS_GPREV] != 0.0 and st[S_HAS_T_ATT] != 0.0 and t > st[S_T_ATT]:
        dt = t - st[S_T_ATT]
        gate = cf[C_TILT_GATE] * gravity
        fn = math.sqrt(f0 * f0 + f1 * f1 + f2 * f2)
        level = abs(fn - gravity) < gate
        standing = False
        if tau_b > 0.0:
            standing = True
            for f in range(4):
                if not contact[f]:
                    standing = False
            for j in range(qd.shape[0]):
                if not abs(qd[j]) < cf[C_STILL_QD]:
                    standing = False
        if standing and level:
            a = min(1.0, dt / tau_b)
            bx, by, bz = bx + a * (g0 - bx), by + a * (g1 - by), bz + a * (g2 - bz)
        wx = 0.5 * (st[S_GPREV] + g0) - bx
        wy = 0.5 * (st[S_GPREV + 1] + g1) - by
        wz = 0.5 * (st[S_GPREV + 2] + g2) - bz
        if tau_avg > 0.0:
            x_, y_, z_, w_ = qx, qy, qz, qw  # f in the mission frame with the current attitude
            h0 = ((1.0 - 2.0 * (y_ * y_ + z_ * z_)) * f0 + 2.0 * (x_ * y_ - w_ * z_) * f1
                  + 2.0 * (x_ * z_ + w_ * y_) * f2)
            h1 = (2.0 * (x_ * y_ + w_ * z_) * f0 + (1.0 - 2.0 * (x_ * x_ + z_ * z_)) * f1
                  + 2.0 * (y_ * z_ - w_ * x_) * f2)
            h2 = (2.0 * (x_ * z_ - w_ * y_) * f0 + 2.0 * (y_ * z_ + w_ * x_) * f1
                  + (1.0 - 2.0 * (x_ * x_ + y_ * y_)) * f2)
            if st[S_HAS_FAVG] == 0.0:
                fa0, fa1, fa2 = h0, h1, h2
            else:
                a = min(1.0, dt / tau_avg)
                fa0 = st[S_FAVG] + a * (h0 - st[S_FAVG])
                fa1 = st[S_FAVG + 1] + a * (h1 - st[S_FAVG + 1])
                fa2 = st[S_FAVG + 2] + a * (h2 - st[S_FAVG + 2])
            st[S_FAVG], st[S_FAVG + 1], st[S_FAVG + 2], st[S_HAS_FAVG] = fa0, fa1, fa2, 1.0
            fan = math.sqrt(fa0 * fa0 + fa1 * fa1 + fa2 * fa2)
            if gain > 0.0 and abs(fan - gravity) < gate:
                k = gain / fan
                cx, cy = k * fa1, -k * fa0
                wx += (1.0 - 2.0 * (y_ * y_ + z_ * z_)) * cx + 2.0 * (x_ * y_ + w_ * z_) * cy
                wy += 2.0 * (x_ * y_ - w_ * z_) * cx + (1.0 - 2.0 * (x_ * x_ + z_ * z_)) * cy
                wz += 2.0 * (x_ * z_ + w_ * y_) * cx + 2.0 * (y_ * z_ - w_ * x_) * cy
        elif gain > 0.0 and level:
            ex, ey, ez = 2.0 * (qx * qz - qw * qy), 2.0 * (qy * qz + qw * qx), 1.0 - 2.0 * (qx * qx + qy * qy)
            ux, uy, uz = f0 / fn, f1 / fn, f2 / fn
            wx += gain * (uy * ez - uz * ey)
            wy += gain * (uz * ex - ux * ez)
            wz += gain * (ux * ey - uy * ex)
        # q ⊗ exp(ω·dt), normalised (attitude._mul, attitude._exp)
        wn = math.sqrt(wx * wx + wy * wy + wz * wz)
        half = 0.5 * wn * dt
        if half < 1e-8:
            sh = 0.5 * dt
            ex_, ey_, ez_, ew_ = wx * sh, wy * sh, wz * sh, 1.0 - 0.5 * half * half
        else:
            sh = math.sin(half) / wn
            ex_, ey_, ez_, ew_ = wx * sh, wy * sh, wz * sh, math.cos(half)
        nqx = qw * ex_ + qx * ew_ + qy * ez_ - qz * ey_
        nqy = qw * ey_ - qx * ez_ + qy * ew_ + qz * ex_
        nqz = qw * ez_ + qx * ey_ - qy * ex_ + qz * ew_
        nqw = qw * ew_ - qx * ex_ - qy * ey_ - qz * ez_
        qn = math.sqrt(nqx * nqx + nqy * nqy + nqz * nqz + nqw * nqw)
        qx, qy, qz, qw = nqx / qn, nqy / qn, nqz / qn, nqw / qn
    st[S_Q], st[S_Q + 1], st[S_Q + 2], st[S_Q + 3] = qx, qy, qz, qw
    st[S_BIAS], st[S_BIAS + 1], st[S_BIAS + 2] = bx, by, bz
    st[S_GPREV], st[S_GPREV + 1], st[S_GPREV + 2], st[S_HAS_GPREV] = g0, g1, g2, 1.0
    st[S_T_ATT], st[S_HAS_T_ATT] = t, 1.0
    # -- world_R_base (attitude.rotation_matrices) and the rotated vectors (attitude.rotate) --
    R = np.empty((3, 3))
    R[0, 0] = 1.0 - 2.0 * (qy * qy + qz * qz)
    R[0, 1] = 2.0 * (qx * qy - qw * qz)
    R[0, 2] = 2.0 * (qx * qz + qw * qy)
    R[1, 0] = 2.0 * (qx * qy + qw * qz)
    R[1, 1] = 1.0 - 2.0 * (qx * qx + qz * qz)
    R[1, 2] = 2.0 * (qy * qz - qw * qx)
    R[2, 0] = 2.0 * (qx * qz - qw * qy)
    R[2, 1] = 2.0 * (qy * qz + qw * qx)
    R[2, 2] = 1.0 - 2.0 * (qx * qx + qy * qy)
    om0, om1, om2 = g0 - bx, g1 - by, g2 - bz
    # -- leg measurements (legs.leg_measurements) --
    rel = np.empty((4, 3))
    v_legs = np.empty((4, 3))
    c_v = np.empty((4, 3))
    w_foot = np.empty((4, 3))
    rolling = cf[C_ROLLING] != 0.0
    for f in range(4):
        p0, p1, p2 = foot[0, f, 0], foot[0, f, 1], foot[0, f, 2]
        cb0 = foot[1, f, 0] + (om1 * p2 - om2 * p1)
        cb1 = foot[1, f, 1] + (om2 * p0 - om0 * p2)
        cb2 = foot[1, f, 2] + (om0 * p1 - om1 * p0)
        wb0, wb1, wb2 = om0 + foot[2, f, 0], om1 + foot[2, f, 1], om2 + foot[2, f, 2]
        for i in range(3):
            rel[f, i] = p0 * R[i, 0] + p1 * R[i, 1] + p2 * R[i, 2]
            w_foot[f, i] = wb0 * R[i, 0] + wb1 * R[i, 1] + wb2 * R[i, 2]
            centre = cb0 * R[i, 0] + cb1 * R[i, 1] + cb2 * R[i, 2]
            v_legs[f, i] = -centre
            c_v[f, i] = 0.0
        if rolling:
            r = cf[C_RADIUS + f]
            rel[f, 2] -= r
            c_v[f, 0] = r * w_foot[f, 1]
            c_v[f, 1] = -r * w_foot[f, 0]
            for i in range(3):
                v_legs[f, i] = c_v[f, i] + v_legs[f, i]  # roll - centre
    acc_w = np.empty(3)
    for i in range(3):
        acc_w[i] = f0 * R[i, 0] + f1 * R[i, 1] + f2 * R[i, 2]
    acc_w[2] -= gravity
    # -- touchdown clock (estimator.trusted_feet) --
    code = 0
    blank = cf[C_BLANK]
    for f in range(4):
        on = bool(contact[f])
        td = st[S_TD + f]
        if on and st[S_CPREV + f] == 0.0:
            td = max(td, t)
        st[S_TD + f] = td
        st[S_CPREV + f] = 1.0 if on else 0.0
        trusted = on and t - td >= blank - 1e-9
        out[O_TRUSTED + f] = 1.0 if trusted else 0.0
        if trusted:
            code |= 1 << f
    # -- Kalman filter (kalman.LegKalmanFilter.run, one tick) --
    dt = t - st[S_T_KF] if st[S_HAS_T_KF] != 0.0 else 0.0
    if dt < 0.0:
        dt = 0.0
    slope = cf[C_SLOPE] != 0.0
    nx, ny, nz = st[S_NORMAL], st[S_NORMAL + 1], st[S_NORMAL + 2]
    if slope and (nx != 0.0 or ny != 0.0 or nz != 1.0):
        dz = nz - 1.0
        for f in range(4):
            r = cf[C_RADIUS + f]
            ax, ay, az = r * nx, r * ny, r * dz
            wx, wy, wz = w_foot[f, 0], w_foot[f, 1], w_foot[f, 2]
            cx, cy, cz = wy * az - wz * ay, wz * ax - wx * az, wx * ay - wy * ax
            v_legs[f, 0] += cx
            v_legs[f, 1] += cy
            v_legs[f, 2] += cz
            rel[f, 0] -= ax
            rel[f, 1] -= ay
            rel[f, 2] -= az
            if dt > 0.0:
                x[6 + 3 * f] += cx * dt
                x[7 + 3 * f] += cy * dt
                x[8 + 3 * f] += cz * dt
    if dt > 0.0:
        dt2 = dt * dt
        for i in range(3):
            x[i] += x[3 + i] * dt
        for i in range(3):
            x[i] += 0.5 * acc_w[i] * dt2
            x[3 + i] += acc_w[i] * dt
        for f in range(4):
            for i in range(3):
                x[6 + 3 * f + i] += c_v[f, i] * dt
        for i in range(3):
            for c in range(n):
                P[i, c] += dt * P[3 + i, c]
        for r in range(n):
            for i in range(3):
                P[r, i] += dt * P[r, 3 + i]
        for i in range(n):
            P[i, i] += q_density[i] * dt
    held = 0
    for f in range(4):
        if code >> f & 1 and t < st[S_HOLD + f]:
            held |= 1 << f
    code &= ~held
    anchored = int(st[S_ANCH])
    acc = 0
    for f in range(4):
        out[O_CHI2 + f] = math.nan
    if code:
        a_, b_, c_ = P[3, 3] + cf[C_RV], P[3, 4], P[3, 5]
        d_, e_, f_ = P[4, 4] + cf[C_RV], P[4, 5], P[5, 5] + cf[C_RV]
        i00, i01, i02 = d_ * f_ - e_ * e_, c_ * e_ - b_ * f_, b_ * e_ - c_ * d_
        det = a_ * i00 + b_ * i01 + c_ * i02
        i11, i12, i22 = a_ * f_ - c_ * c_, b_ * c_ - a_ * e_, a_ * d_ - b_ * b_
        vx, vy, vz = x[3], x[4], x[5]
        for f in range(4):
            if code >> f & 1:
                ex, ey, ez = v_legs[f, 0] - vx, v_legs[f, 1] - vy, v_legs[f, 2] - vz
                chi = (ex * (i00 * ex + 2.0 * (i01 * ey + i02 * ez)) + ey * (i11 * ey + 2.0 * i12 * ez)
                       + i22 * ez * ez) / det
                out[O_CHI2 + f] = chi
                if chi < cf[C_GATE]:
                    acc |= 1 << f
        if acc == 0 and st[S_HAS_T_SUP] != 0.0 and t - st[S_T_SUP] > cf[C_MAX_GAP]:
            acc = code  # every trusted foot disagrees for too long: the prior is the outlier
        if acc != code:
            for f in range(4):
                if (code & ~acc) >> f & 1:
                    st[S_HOLD + f] = t + blank
        if acc:
            st[S_T_SUP], st[S_HAS_T_SUP] = t, 1.0
            _update(x, P, st, cf, acc, anchored & acc, v_legs, rel)
            new = acc & ~anchored
            for f in range(4):
                if new >> f & 1:
                    _anchor(x, P, footholds, cf[C_RP], f, rel)
            if new and slope:
                st[S_NORMAL], st[S_NORMAL + 1], st[S_NORMAL + 2] = _normal(footholds)
        anchored = acc
    else:
        anchored = 0
    st[S_ANCH] = anchored
    rejected = held | code & ~acc
    for f in range(4):
        out[O_USED + f] = 1.0 if acc >> f & 1 else 0.0
        out[O_REJECTED + f] = 1.0 if rejected >> f & 1 else 0.0
    if st[S_HAS_T_SUP] == 0.0:
        st[S_T_SUP], st[S_HAS_T_SUP] = t, 1.0
    st[S_T_KF], st[S_HAS_T_KF] = t, 1.0
    # -- outputs --
    for i in range(3):
        out[O_P + i] = x[i]
        out[O_V + i] = x[3 + i]
    sign = -1.0 if qw < 0.0 else 1.0
    out[O_Q], out[O_Q + 1], out[O_Q + 2], out[O_Q + 3] = sign * qx, sign * qy, sign * qz, sign * qw
    out[O_W], out[O_W + 1], out[O_W + 2] = om0, om1, om2
    out[O_BIAS], out[O_BIAS + 1], out[O_BIAS + 2] = bx, by, bz
    for i in range(n):
        out[O_COV + i] = P[i, i]


@njit(cache=True)
def ticks(st: Any, x: Any, P: Any, footholds: Any, q_density: Any, cf: Any, t: Any, gyro: Any, f_imu: Any,
          qd: Any, contact: Any, gravity: float, foot: Any, out: Any) -> None:  # pragma: no cover (compiled)
    """:func:`tick` over the N rows of a batch ((N,) times, (N, 3, 4, 3) kinematics, (N, N_OUT) out):
    the same code per frame, so a batch gives the bits of its frames stepped one by one."""
    for k in range(t.shape[0]):
        tick(st, x, P, footholds, q_density, cf, t[k], gyro[k], f_imu[k], qd[k], contact[k], gravity, foot[k], out[k])


def warm() -> float:
    """Compile (or load from the cache) :func:`tick` at the dtypes the estimator passes; returns the
    seconds it took."""
    t0 = time.perf_counter()
    st = np.zeros(N_SLOTS)
    st[S_Q + 3] = 1.0
    st[S_TD:S_TD + 4] = -np.inf
    st[S_HOLD:S_HOLD + 4] = -np.inf
    st[S_NORMAL + 2] = 1.0
    cf = np.zeros(N_CONFIG)
    cf[C_GATE], cf[C_RV], cf[C_RP], cf[C_MAX_GAP] = 11.3, 1e-4, 1e-5, 0.2
    x, P = np.zeros(18), np.eye(18)
    tick(st, x, P, np.full((4, 3), np.nan), np.full(18, 1e-6), cf, 0.0, np.zeros(3), np.array([0.0, 0.0, 1.6]),
         np.zeros(12), np.ones(4, np.bool_), 1.62, np.zeros((3, 4, 3)), np.empty(N_OUT))
    ticks(st, x, P, np.full((4, 3), np.nan), np.full(18, 1e-6), cf, np.ones(1), np.zeros((1, 3)),
          np.array([[0.0, 0.0, 1.6]]), np.zeros((1, 12)), np.ones((1, 4), np.bool_), 1.62, np.zeros((1, 3, 4, 3)),
          np.empty((1, N_OUT)))
    return time.perf_counter() - t0
