"""The linear Kalman filter of the base translation (MIT Cheetah 3 style), one tick at a time.

State (18, mission frame): base position p, base velocity v, and the four contact points c_i.

- **Process**: ``p += v·dt + ½·a·dt²``, ``v += a·dt`` with ``a = R·f_imu + g_vec`` (an input, so F is
  constant given dt); ``c_i += ċ_i·dt``, the rolling advance of a stance contact. Q is diagonal: the
  accelerometer density on v, small terms on p and on anchored contacts.
- **Feet**: a foot is *anchored* (its c_i a filter state) from the first tick it is trusted and agrees
  with the prediction; it is re-initialised from the kinematics at that moment (``c_i = p + m_i``,
  covariance copied from p plus the measurement's), so the swing and untrusted periods need no
  large-noise bookkeeping. A contact loss or a gate rejection drops the anchor.
- **Measurements**: per trusted foot the base velocity it implies (rows on v), per anchored foot the
  relative contact position ``c_i - p`` (rows on c_i and p). The k velocity rows share H and have
  independent equal noise, so they are fused exactly as their mean with noise σ²/k: at most 3 + 12 rows.
- **Gate**: each trusted foot's velocity innovation against the IMU-propagated prior,
  ``χ² = eᵀ (P_vv + σ_v² I)⁻¹ e`` (3 dof); beyond ``gate_chi2`` the foot is left out of that tick.
  If every trusted foot fails for ``max_unsupported_s``, the gate opens (the prior is then the outlier).
  A rejected foot is then blanked like a new touchdown, so a slide that slows down below the gate
  does not pull the estimate while it ends.

Since Q and the measurement noises are isotropic, P does not depend on the attitude or on the state:
only on dt and on which feet are used. Everything is plain numpy on (18,)/(18, 18) arrays, the same
operations in the same order whatever the batch size.

This is the reference (``StateEstimator(compiled=False)``): the estimator runs the same filter compiled,
:mod:`agent.state_estimation.tick`, which agrees with it to the last bits of ``x`` and ``P``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.linalg.lapack import dposv

from agent.state_estimation.config import EstimatorConfig

FloatArray = npt.NDArray[np.float64]
N_STATE = 18
_DIAG = slice(None, None, N_STATE + 1)


def _feet(code: int) -> list[int]:
    return [i for i in range(4) if code >> i & 1]


def _h_matrix(anchored_code: int) -> FloatArray:
    """Rows: v (3), then ``c_i - p`` for each anchored foot."""
    feet = _feet(anchored_code)
    h = np.zeros((3 + 3 * len(feet), N_STATE))
    h[0:3, 3:6] = np.eye(3)
    for j, f in enumerate(feet):
        h[3 + 3 * j: 6 + 3 * j, 0:3] = -np.eye(3)
        h[3 + 3 * j: 6 + 3 * j, 6 + 3 * f: 9 + 3 * f] = np.eye(3)
    return h


@dataclass(frozen=True)
class KalmanTrace:
    """Per tick of one run: state, covariance diagonal, gate values and feet used."""

    x: FloatArray  # (N, 18)
    p_diag: FloatArray  # (N, 18)
    chi2: FloatArray  # (N, 4), NaN for feet not tested
    used: npt.NDArray[np.bool_]  # (N, 4) velocity (and, if anchored, position) rows used
    rejected: npt.NDArray[np.bool_]  # (N, 4) trusted but beyond the gate, or held after a rejection


class LegKalmanFilter:
    """The filter's state across batches; :meth:`run` advances it over a batch of prepared inputs."""

    def __init__(self, config: EstimatorConfig, start_p_m: npt.ArrayLike) -> None:
        c = config
        self.config = c
        self.x = np.zeros(N_STATE)
        self.x[0:3] = np.asarray(start_p_m, dtype=np.float64)
        self.P = np.zeros((N_STATE, N_STATE))
        self.P.reshape(-1)[_DIAG] = [c.initial_position_std_m**2] * 3 + [c.initial_velocity_std_mps**2] * 3 + [1.0] * 12
        self.q_density = np.array(
            [c.position_noise_m_rthz**2] * 3 + [c.accel_noise_mps2_rthz**2] * 3 + [c.foot_noise_m_rthz**2] * 12
        )
        self.anchored = 0
        self.hold_until_s = [-math.inf] * 4
        """A foot rejected by the gate is not trusted again before this time (a new touchdown blank)."""
        self.t_prev_s: float | None = None
        self.t_supported_s: float | None = None
        self.normal: tuple[float, float, float] = (0.0, 0.0, 1.0)
        """Ground normal under the feet (mission frame): the plane through the four latest footholds."""
        self.footholds = np.full((4, 3), np.nan)
        """Each foot's latest anchored contact point (mission frame), NaN before its first anchor."""
        self._rv = c.kin_velocity_noise_mps**2
        self._rp = c.kin_position_noise_m**2
        self._h = [_h_matrix(code) for code in range(16)]
        self._ht = [np.ascontiguousarray(h.T) for h in self._h]
        self._ticks = 0
        self._feet = [_feet(code) for code in range(16)]
        self._flat = [np.array([3 * f + i for f in _feet(code) for i in range(3)], np.int64) for code in range(16)]
        self._idx = [np.array(_feet(code), np.int64) for code in range(16)]
        self._rdiag = {
            (a, b): np.array([self._rv / bin(a).count("1")] * 3 + [self._rp] * (3 * bin(b).count("1")))
            for a in range(1, 16) for b in range(16) if b & ~a == 0
        }

    def run(
        self,
        t_s: FloatArray,
        acc_w_mps2: FloatArray,
        rel_p_w_m: FloatArray,
        base_v_w_mps: FloatArray,
        contact_v_w_mps: FloatArray,
        trusted: npt.NDArray[np.bool_],
        foot_w_w_rps: FloatArray | None = None,
        foot_radius_m: FloatArray | None = None,
    ) -> KalmanTrace:
        """Advance over N ticks: (N,) times, (N, 3) accelerations, (N, 4, 3) leg measurements, (N, 4) trust.

        With ``foot_w_w_rps`` (N, 4, 3: the feet's angular velocities, mission frame) and
        ``foot_radius_m`` (4,), the leg measurements (made with world z as the ground normal) are
        corrected tick by tick for the ground normal estimated from the footholds (:meth:`_normal`)."""
        n = len(t_s)
        slope = foot_w_w_rps is not None and foot_radius_m is not None
        w_feet = foot_w_w_rps.reshape(n, 12).tolist() if slope and foot_w_w_rps is not None else None
        radii = foot_radius_m.tolist() if foot_radius_m is not None else [0.0] * 4
        x, P = self.x, self.P
        p_flat = P.reshape(-1)  # a view: the diagonal is p_flat[::19]
        gate, max_gap, rv = self.config.gate_chi2, self.config.max_unsupported_s, self._rv
        out_x = np.empty((n, N_STATE))
        out_pd = np.empty((n, N_STATE))
        no_chi = [math.nan] * 4
        chi_rows: list[list[float]] = []
        used_codes: list[int] = []
        rej_codes: list[int] = []
        codes = (trusted.astype(np.int64) * np.array([1, 2, 4, 8])).sum(axis=1).tolist()
        rel_flat = rel_p_w_m.reshape(n, 12)
        v_legs = base_v_w_mps.tolist()
        ts = t_s.tolist()
        t_prev = self.t_prev_s
        dts = np.diff(np.concatenate([[ts[0] if t_prev is None else t_prev], t_s]))
        dts[dts < 0] = 0.0
        # Inputs' increments of the state and process noise per tick (elementwise: batch-size independent).
        inc = np.zeros((n, N_STATE))
        inc[:, 0:3] = 0.5 * acc_w_mps2 * (dts * dts)[:, None]
        inc[:, 3:6] = acc_w_mps2 * dts[:, None]
        inc[:, 6:] = contact_v_w_mps.reshape(n, 12) * dts[:, None]
        q_tick = self.q_density[None, :] * dts[:, None]
        dt_list = dts.tolist()
        anchored = self.anchored
        t_sup = self.t_supported_s
        hold_until = self.hold_until_s
        hold = True
        reblank = self.config.touchdown_blank_s
        for k in range(n):
            t = ts[k]
            dt = dt_list[k]
            code = codes[k]
            v_k = v_legs[k]
            rel_k = rel_flat[k]
            if w_feet is not None and self.normal != (0.0, 0.0, 1.0):
                v_k, rel_k, roll_k = self._slope_terms(self.normal, w_feet[k], radii, v_k, rel_k)
                if dt > 0.0:
                    x[6:] += roll_k * dt
            if dt > 0.0:
                x[0:3] += x[3:6] * dt
                x += inc[k]
                P[0:3] += dt * P[3:6]
                P[:, 0:3] += dt * P[:, 3:6]
                p_flat[_DIAG] += q_tick[k]
            held = 0
            if hold:
                for f in range(4):
                    if code >> f & 1 and t < hold_until[f]:
                        held |= 1 << f
                code &= ~held
                hold = any(t < h for h in hold_until)
            acc = 0
            if code:
                acc, chis = self._gate(code, P, x, v_k, rv, gate)
                chi_rows.append(chis)
                if acc == 0 and t_sup is not None and t - t_sup > max_gap:
                    acc = code  # every trusted foot disagrees for too long: the prior is the outlier
                if acc != code:
                    for f in self._feet[code & ~acc]:
                        hold_until[f] = t + reblank
                    hold = reblank > 0.0
                if acc:
                    t_sup = t
                    self._update(acc, anchored & acc, v_k, rel_k)
                    new_feet = self._feet[acc & ~anchored]
                    for f in new_feet:
                        self._anchor(f, rel_k[3 * f: 3 * f + 3])
                    if new_feet and slope:
                        self.normal = self._normal()
                anchored = acc
            else:
                chi_rows.append(no_chi)
                anchored = 0
            used_codes.append(acc)
            rej_codes.append(held | code & ~acc)
            if t_sup is None:
                t_sup = t
            out_x[k] = x
            out_pd[k] = p_flat[_DIAG]
        self.anchored, self.t_supported_s = anchored, t_sup
        self.t_prev_s = ts[-1] if n else t_prev
        bits = np.array([1, 2, 4, 8])
        used = (np.array(used_codes, np.int64)[:, None] & bits) != 0
        rejected = (np.array(rej_codes, np.int64)[:, None] & bits) != 0
        return KalmanTrace(out_x, out_pd, np.array(chi_rows, dtype=np.float64).reshape(n, 4), used, rejected)

    @staticmethod
    def _gate(
        code: int, P: FloatArray, x: FloatArray, v_legs: list[list[float]], rv: float, gate: float
    ) -> tuple[int, list[float]]:
        """Feet of ``code`` whose velocity innovation passes the χ² gate, and every foot's χ² (NaN if
        untested); plain floats: a 3x3 symmetric inverse is cheaper by hand than through numpy."""
        (a, b, c), (_, d, e), (_, _, f) = P[3:6, 3:6].tolist()
        a += rv
        d += rv
        f += rv
        i00, i01, i02 = d * f - e * e, c * e - b * f, b * e - c * d
        det = a * i00 + b * i01 + c * i02
        i11, i12, i22 = a * f - c * c, b * c - a * e, a * d - b * b
        vx, vy, vz = x[3:6].tolist()
        acc = 0
        chis = [math.nan] * 4
        for foot in range(4):
            if code >> foot & 1:
                ex, ey, ez = v_legs[foot][0] - vx, v_legs[foot][1] - vy, v_legs[foot][2] - vz
                chi = (ex * (i00 * ex + 2.0 * (i01 * ey + i02 * ez)) + ey * (i11 * ey + 2.0 * i12 * ez)
                       + i22 * ez * ez) / det
                chis[foot] = chi
                if chi < gate:
                    acc |= 1 << foot
        return acc, chis

    def _update(self, acc: int, anch: int, v_legs: list[list[float]], rel_flat: FloatArray) -> None:
        """The joint update: the mean velocity of the accepted feet, the anchored feet's positions."""
        x, P = self.x, self.P
        h, ht = self._h[anch], self._ht[anch]
        sx = sy = sz = 0.0
        feet = self._feet[acc]
        for f in feet:
            vf = v_legs[f]
            sx += vf[0]
            sy += vf[1]
            sz += vf[2]
        inv_k = 1.0 / len(feet)
        z = np.empty(h.shape[0])
        z[0:3] = (sx * inv_k, sy * inv_k, sz * inv_k)
        z[3:] = rel_flat[self._flat[anch]]
        y = z - h @ x
        pht = P @ ht
        s = h @ pht
        s.reshape(-1)[:: h.shape[0] + 1] += self._rdiag[(acc, anch)]
        _, gain_t, info = dposv(s, pht.T)
        if info != 0:  # pragma: no cover - S is a covariance plus a positive diagonal
            raise np.linalg.LinAlgError(f"innovation covariance not positive definite (info {info})")
        x += y @ gain_t
        P -= pht @ gain_t
        self._ticks += 1
        if self._ticks % 64 == 0:  # rounding makes P drift from symmetry, slowly
            P[...] = 0.5 * (P + P.T)

    @staticmethod
    def _slope_terms(
        normal: tuple[float, float, float], w_feet: list[float], radii: list[float], v_legs: list[list[float]],
        rel_flat: FloatArray,
    ) -> tuple[list[list[float]], FloatArray, FloatArray]:
        """The leg measurements with the ground normal ``n`` instead of world z: the contact point is
        r·n below the sphere centre (not r·ẑ), and the rolling velocity of the centre (the base velocity's
        term and the contact's advance) is ω_foot × r·n. Returns the velocities, the relative contact
        positions (12,) and the correction of the contacts' advance (12,)."""
        nx, ny, nz = normal
        dz = nz - 1.0
        v_out: list[list[float]] = []
        rel = rel_flat.copy()
        roll = np.empty(12)
        for f in range(4):
            r = radii[f]
            ax, ay, az = r * nx, r * ny, r * dz  # r·(n - ẑ)
            wx, wy, wz = w_feet[3 * f], w_feet[3 * f + 1], w_feet[3 * f + 2]
            cx, cy, cz = wy * az - wz * ay, wz * ax - wx * az, wx * ay - wy * ax
            vf = v_legs[f]
            v_out.append([vf[0] + cx, vf[1] + cy, vf[2] + cz])
            rel[3 * f] -= ax
            rel[3 * f + 1] -= ay
            rel[3 * f + 2] -= az
            roll[3 * f: 3 * f + 3] = (cx, cy, cz)
        return v_out, rel, roll

    def _normal(self) -> tuple[float, float, float]:
        """Upward unit normal of the least-squares plane z = a + b·x + c·y through the four latest
        footholds (world z until every foot has one, or if the fit is degenerate or steeper than 45°)."""
        h = self.footholds
        if not np.isfinite(h).all():
            return (0.0, 0.0, 1.0)
        d = h - h.mean(axis=0)
        sxx, sxy, syy = float(d[:, 0] @ d[:, 0]), float(d[:, 0] @ d[:, 1]), float(d[:, 1] @ d[:, 1])
        sxz, syz = float(d[:, 0] @ d[:, 2]), float(d[:, 1] @ d[:, 2])
        det = sxx * syy - sxy * sxy
        if det <= 1e-6 * (sxx + syy) ** 2:
            return (0.0, 0.0, 1.0)
        b = (sxz * syy - syz * sxy) / det
        c = (syz * sxx - sxz * sxy) / det
        if b * b + c * c > 1.0:
            return (0.0, 0.0, 1.0)
        norm = math.sqrt(1.0 + b * b + c * c)
        return (-b / norm, -c / norm, 1.0 / norm)

    def _anchor(self, f: int, rel: FloatArray) -> None:
        """Re-initialise contact f from the kinematics: c = p + m, Cov(c, ·) = Cov(p, ·) + R_m."""
        x, P = self.x, self.P
        c = slice(6 + 3 * f, 9 + 3 * f)
        x[c] = x[0:3] + rel
        self.footholds[f] = x[c]
        P[c, :] = P[0:3, :]
        P[:, c] = P[:, 0:3]
        P[c, c] += self._rp * np.eye(3)


__all__ = ["N_STATE", "KalmanTrace", "LegKalmanFilter"]
