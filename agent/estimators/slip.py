"""Foot-slip detection after Nisticò et al. (paper eq. 1-3), per stance foot, in the base frame.

Per stance sample of a foot::

    ΔV = sqrt(Σ_i ((xd_des_i - xd_i) / (|xd_des_i| + h))²)          i over x, y, z   (eq. 1)
    ΔP = ||x_des|| - ||x||        (mode "paper", eq. 2, one-sided)
    ΔP = ||x_des - x||            (mode "displacement")
    β  = ΔV > ε_v  and  ΔP > ε_p                                                     (eq. 3)

``x``, ``xd`` come from leg kinematics. The desired stance motion is the controller's ``foot_v_des``
where the frames carry it (finite), else the non-slip prediction of a world-fixed foot,
``xd_des = -(v_B + ω_B × x)``, in the base frame. ``v_B`` is whatever the caller passes: one base velocity
per sample, or one per sample and foot. The pipeline passes, per foot, a velocity that foot never
updated (``SlipConfig.velocity_source``: the other feet's leg odometry carried through the stance by the
accelerometer, :mod:`agent.estimators.reference_velocity`), or the state estimate's. ``x_des`` is
``foot_p_des`` where finite, else ``xd_des`` integrated (trapezoid) from the touchdown, where
``x_des = x``.

Choices beyond the paper (all in :class:`agent.config.SlipConfig`):

- ε_v is a percentile of ΔV over the last ``eps_v_window_s`` of *non-slip*, non-blanked stance samples
  of all feet (slip samples stay out, or a long slip would raise its own threshold). It is recomputed
  on a fixed grid of mission time (``eps_v_update_s``), which keeps the detector causal, vectorised
  within an update period, and independent of how frames are batched. Until the window holds
  ``eps_v_min_samples`` samples there is no threshold and nothing is flagged (ε_v = +inf): at the start
  of a stream the robot is still settling onto its feet. Samples whose ΔP already exceeds ε_p during
  that warm-up stay out of the window too (they may be slips that could not be flagged yet).
- A stance is the contact flag with losses shorter than ``contact_gap_s`` bridged: a foot sliding on a
  slippery surface chatters (loses and regains contact every few ms), and without bridging every
  bounce would restart the touchdown blank and the stance, so a long slide would never be tested, or
  would count as many slips. Bridged samples are not tested; β keeps its value across them.
- The first ``touchdown_blank_s`` of a stance is not tested (impact transient).
- When β falls the desired position is re-anchored at the foot's new place (``rearm_after_slip``), so a
  slip counts as one event; the foot is tested afresh from there, against ``xd_des`` integrated from
  the new anchor (the controller's ``foot_p_des`` still names the old foothold, so it is not used for
  the rest of that stance).

An *event* is a rising edge of β; the detector also reports touchdowns and liftoffs of the contact flag
(unbridged), the stances (bridged: what a foothold is, for the slip layer's counts and the elevation
observations), and ``valid`` — the contact samples that are neither slipping nor blanked, which feed
elevation. ``beta`` is reported on contact samples only.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from agent.config import SlipConfig
from agent.estimators.stability import cross3

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
IntArray = npt.NDArray[np.int64]


@dataclass(frozen=True)
class SlipOutput:
    """Per frame and foot, (N, 4) unless noted."""

    beta: BoolArray  # slip flag β (contact samples only)
    onset: BoolArray  # rising edges of β (events)
    touchdown: BoolArray  # first contact frame after a frame without contact (the flag's edges)
    liftoff: BoolArray  # first frame without contact after a contact
    valid: BoolArray  # contact, not blanked, not slipping
    dv: FloatArray  # ΔV (NaN without contact)
    dp_m: FloatArray  # ΔP (NaN without contact)
    eps_v: FloatArray  # (N,) threshold used at each frame
    stance: BoolArray  # contact, or a loss of it still shorter than contact_gap_s (bridged)
    stance_start: BoolArray  # first frame of a stance (a touchdown after a loss that was not bridged)
    stance_end: BoolArray  # first frame after a stance (its loss has lasted contact_gap_s)


def predicted_foot_velocity_base(
    v_base_b_mps: FloatArray, w_base_b_rps: FloatArray, foot_p_base_m: FloatArray
) -> FloatArray:
    """Non-slip prediction ``-(v_B + ω_B × x)`` of the base-frame foot velocity, (N, 4, 3); ``v_B`` is
    (N, 3), or (N, 4, 3) for a reference velocity per foot."""
    v = v_base_b_mps if v_base_b_mps.ndim == 3 else v_base_b_mps[:, None, :]
    return -(v + cross3(w_base_b_rps[:, None, :], foot_p_base_m))


def percentile_linear(values: FloatArray, q: float) -> float:
    """``np.percentile(values, q)`` (its default "linear" method, same interpolation) by a partial sort:
    on the ~2000 samples of the ε_v window it takes a tenth of np.percentile's time, which was a third
    of the detector's."""
    n = values.size
    pos = q / 100.0 * (n - 1)
    lo = min(math.floor(pos), n - 1)
    hi = min(lo + 1, n - 1)
    part = np.partition(values, (lo, hi))
    frac = pos - lo
    a, b = float(part[lo]), float(part[hi])
    return a + (b - a) * frac if frac < 0.5 else b - (b - a) * (1.0 - frac)


def _shift(first: npt.NDArray[Any], a: npt.NDArray[Any]) -> npt.NDArray[Any]:
    """``a`` delayed by one sample along axis 0, with ``first`` (the previous batch's last row) in front."""
    return np.concatenate([first[None], a[:-1]])


def _last_index(mask: BoolArray) -> IntArray:
    """Per sample and column, the index of the latest True at or before it (-1: none in this batch)."""
    ar = np.arange(mask.shape[0])[:, None]
    return np.asarray(np.maximum.accumulate(np.where(mask, ar, -1), axis=0), np.int64)


class SlipDetector:
    """Stateful detector: call :meth:`update` with consecutive batches of frames."""

    def __init__(self, config: SlipConfig | None = None) -> None:
        self.config = config or SlipConfig()
        self._prev_contact = np.zeros(4, bool)
        self._prev_stance = np.zeros(4, bool)
        self._prev_beta = np.zeros(4, bool)  # internal β (carried across bridged samples)
        self._prev_t_s: float | None = None
        self._prev_xd_des = np.zeros((4, 3))
        self._prev_x_des = np.zeros((4, 3))
        self._prev_rearmed = np.zeros(4, bool)  # the current stance was re-anchored after a slip
        self._last_contact_t = np.full(4, -math.inf)
        self._td_t_s = np.full(4, -math.inf)
        self._win: deque[tuple[FloatArray, FloatArray]] = deque()  # ε_v window: (t, ΔV) chunks, in time order
        self._seg_id: int | None = None
        self._seg_eps = math.inf

    # ---- threshold --------------------------------------------------------------------------------

    def _threshold(self, seg_id: int) -> float:
        """ε_v of update period ``seg_id`` from the window that ends at its start (cached per period)."""
        if seg_id == self._seg_id:
            return self._seg_eps
        cfg = self.config
        t_start = seg_id * cfg.eps_v_update_s
        lo = t_start - cfg.eps_v_window_s
        win = self._win
        while win and win[0][0][-1] < lo:  # chunks are kept whole (no copy) until they leave the window
            win.popleft()
        if win and win[0][0][0] < lo:
            keep = win[0][0] >= lo
            win[0] = (win[0][0][keep], win[0][1][keep])
        size = sum(c[1].size for c in win)
        if size >= cfg.eps_v_min_samples:
            dv = np.concatenate([c[1] for c in win])
            eps = max(percentile_linear(dv, cfg.eps_v_percentile), cfg.eps_v_min)
        else:
            eps = math.inf  # no threshold yet (start of the stream, or a long time without stance)
        self._seg_id, self._seg_eps = seg_id, eps
        return eps

    # ---- main entry -------------------------------------------------------------------------------

    def update(
        self,
        t_s: FloatArray,
        contact: BoolArray,
        foot_p_base_m: FloatArray,
        foot_v_base_mps: FloatArray,
        v_base_b_mps: FloatArray,
        w_base_b_rps: FloatArray,
        foot_p_des_m: FloatArray | None = None,
        foot_v_des_mps: FloatArray | None = None,
    ) -> SlipOutput:
        """Detect slips in one batch.

        Shapes: ``t_s`` (N,), ``contact`` (N, 4), feet (N, 4, 3), ``w_base_b_rps`` (N, 3), ``v_base_b_mps``
        (N, 3) or per foot (N, 4, 3), all base frame.
        """
        cfg = self.config
        n = len(t_s)
        contact = np.asarray(contact, bool)
        x = foot_p_base_m
        xd_des = predicted_foot_velocity_base(v_base_b_mps, w_base_b_rps, x)
        if foot_v_des_mps is not None:
            ok = np.isfinite(foot_v_des_mps).all(axis=2, keepdims=True)
            xd_des = np.where(ok, foot_v_des_mps, xd_des)
        err = (xd_des - foot_v_base_mps) / (np.abs(xd_des) + cfg.h_mps)
        dv = np.sqrt(np.einsum("nfi,nfi->nf", err, err))

        prev_contact = _shift(self._prev_contact, contact)
        touchdown = contact & ~prev_contact
        liftoff = ~contact & prev_contact

        # Stance = contact with short losses bridged (causal: a loss is bridged until it lasts too long).
        lc_idx = _last_index(contact)
        last_c_t = np.where(lc_idx >= 0, t_s[np.maximum(lc_idx, 0)], self._last_contact_t[None, :])
        bridged = ~contact & (t_s[:, None] - last_c_t < cfg.contact_gap_s - 1e-9)
        stance = contact | bridged
        prev_stance = _shift(self._prev_stance, stance)
        start = stance & ~prev_stance
        cont = stance & prev_stance

        t_prev = np.empty(n)
        t_prev[1:] = t_s[:-1]
        t_prev[0] = t_s[0] if self._prev_t_s is None else self._prev_t_s
        xd_prev = _shift(self._prev_xd_des, xd_des)
        inc = 0.5 * (xd_prev + xd_des) * (t_s - t_prev)[:, None, None]
        inc[~cont] = 0.0
        csum = np.cumsum(inc, axis=0)

        # Start time of each sample's stance (for the blank), carried over from earlier batches.
        st_idx = _last_index(start)
        td_t = np.where(st_idx >= 0, t_s[np.maximum(st_idx, 0)], self._td_t_s[None, :])
        testable = contact & (t_s[:, None] - td_t >= cfg.touchdown_blank_s)

        rearm = np.zeros((n, 4), bool)  # re-anchors after a slip
        feet = np.arange(4)[None, :]
        x_norm = np.sqrt(np.einsum("nfi,nfi->nf", x, x))
        p_des_ok: BoolArray | None = None
        if foot_p_des_m is not None:
            p_des_ok = np.asarray(np.isfinite(foot_p_des_m).all(axis=2))

        def positions() -> tuple[FloatArray, FloatArray, BoolArray]:
            """x_des, ΔP and whether the sample's stance has been re-anchored (given the anchors)."""
            a_idx = _last_index(start | rearm)
            a0 = np.maximum(a_idx, 0)
            has = a_idx >= 0
            x_des = np.where(has[..., None], x[a0, feet] - csum[a0, feet], self._prev_x_des[None]) + csum
            rearmed = np.where(has, rearm[a0, feet], self._prev_rearmed[None, :])
            if p_des_ok is not None and foot_p_des_m is not None:
                x_des = np.where((p_des_ok & ~rearmed)[..., None], foot_p_des_m, x_des)
            if cfg.mode == "paper":
                dp = np.sqrt(np.einsum("nfi,nfi->nf", x_des, x_des)) - x_norm
            else:
                d = x_des - x
                dp = np.sqrt(np.einsum("nfi,nfi->nf", d, d))
            return np.asarray(x_des), np.asarray(dp), np.asarray(rearmed)

        x_des, dp, rearmed = positions()
        beta = np.zeros((n, 4), bool)
        eps_frame = np.empty(n)
        # Bridged samples carry β of the latest contact sample (from this batch, or the last batch's β).
        b_rows, b_feet = np.nonzero(bridged)
        b_src = lc_idx[b_rows, b_feet]
        # The tiny bias keeps t = k·period on the k-th period despite rounding (0.3/0.1 = 2.999...).
        seg_ids = np.floor(t_s / cfg.eps_v_update_s + 1e-9).astype(np.int64)
        bounds = np.flatnonzero(np.diff(seg_ids)) + 1
        starts = np.concatenate([[0], bounds])
        ends = np.concatenate([bounds, [n]])
        for s0, s1 in zip(starts.tolist(), ends.tolist(), strict=True):
            eps = self._threshold(int(seg_ids[s0]))
            eps_frame[s0:s1] = eps
            in_seg = (b_rows >= s0) & (b_rows < s1)
            rows, fs, src = b_rows[in_seg], b_feet[in_seg], b_src[in_seg]
            while True:
                beta[s0:s1] = testable[s0:s1] & (dv[s0:s1] > eps) & (dp[s0:s1] > cfg.eps_p_m)
                beta[rows, fs] = np.where(src >= 0, beta[np.maximum(src, 0), fs], self._prev_beta[fs])
                if not cfg.rearm_after_slip:
                    break
                seg_beta = beta[s0:s1]
                before = beta[s0 - 1] if s0 > 0 else self._prev_beta
                prev_b = np.concatenate([before[None], seg_beta[:-1]])
                falls = prev_b & ~seg_beta & cont[s0:s1] & ~start[s0:s1] & ~rearm[s0:s1]
                if not falls.any():
                    break
                # Earliest pending fall per foot; later falls of that foot may vanish once re-anchored.
                first = np.argmax(falls, axis=0)
                has = falls.any(axis=0)
                rearm[s0 + first[has], np.flatnonzero(has)] = True
                x_des, dp, rearmed = positions()
            ok = testable[s0:s1] & ~beta[s0:s1]
            if math.isinf(eps):  # warm-up: a foot already off its place may be a slip not flagged yet
                ok &= ~(dp[s0:s1] > cfg.eps_p_m)
            if ok.any():
                self._win.append((np.broadcast_to(t_s[s0:s1, None], ok.shape)[ok], dv[s0:s1][ok]))

        onset = beta & ~_shift(self._prev_beta, beta)
        valid = testable & ~beta
        self._prev_contact = contact[-1].copy()
        self._prev_stance = stance[-1].copy()
        self._prev_beta = beta[-1].copy()
        self._prev_t_s = float(t_s[-1])
        self._prev_xd_des = xd_des[-1].copy()
        self._prev_x_des = x_des[-1].copy()
        self._prev_rearmed = rearmed[-1].copy()
        self._last_contact_t = last_c_t[-1].copy()
        self._td_t_s = td_t[-1].copy()
        swing = ~contact
        dv = np.where(swing, np.nan, dv)
        dp = np.where(swing, np.nan, dp)
        stance_end = ~stance & prev_stance
        return SlipOutput(beta & contact, onset, touchdown, liftoff, valid, dv, dp, eps_frame, stance, start,
                          stance_end)
