"""Footholds: elevation from non-slipping stance feet (paper eq. 9-10) and the slip counters.

A contact point in the mission frame is ``world_T_base · p_base`` of the foot frame (the sphere centre)
minus the foot radius along the mission z axis (:func:`contact_points_world`). docs/design.md makes one
*foothold* (a foot's stance phase) one observation, so scouts with different control rates weigh the
same: per foothold this module keeps

- the touchdown contact point — where the foothold is counted for the slip layer, together with the
  number of slip onsets during it;
- the mean contact point of its *valid* samples (stance, not slipping, not in the touchdown blank) —
  the foothold's elevation observation and where it lands. A foothold with no valid sample gives no
  elevation (it still counts for slip).

A foothold is a *stance* as the slip detector bridges it (contact with losses shorter than its
``contact_gap_s``), not a run of the raw contact flag: a foot sliding on slippery ground chatters in
and out of contact every few ms, and counting the flag's touchdowns made one stance several footholds
(735 flag touchdowns for 134 stances on a ``ramp:20`` recording), so the slip layer's rate, events over
footholds, came out 3-5 times too low. A foothold is emitted when it is closed: when its stance ends,
or by :meth:`FootholdTracker.flush` (shutdown); after a flush the rest of that stance is ignored until
the next stance starts.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


def contact_points_world(
    base_p_w_m: FloatArray, world_R_base: FloatArray, foot_p_base_m: FloatArray, foot_radius_m: FloatArray
) -> FloatArray:
    """Contact points (N, 4, 3) in the mission frame: ``world_T_base · p_base - r·ẑ``."""
    p = base_p_w_m[:, None, :] + np.einsum("nij,nfj->nfi", world_R_base, foot_p_base_m)
    p[..., 2] -= foot_radius_m[None, :]
    return np.asarray(p)


@dataclass(frozen=True)
class Footholds:
    """Footholds closed in one batch (each array (K,))."""

    foot: npt.NDArray[np.int64]  # 0..3 = FL FR RL RR
    td_x_m: FloatArray  # touchdown contact point (slip counters go there)
    td_y_m: FloatArray
    events: npt.NDArray[np.int64]  # slip onsets during the foothold
    n_valid: npt.NDArray[np.int64]  # valid samples averaged
    x_m: FloatArray  # mean valid contact point (NaN when n_valid == 0)
    y_m: FloatArray
    z_m: FloatArray  # elevation observation
    t_s: FloatArray  # mission time the foothold closed

    @staticmethod
    def empty() -> Footholds:
        i, f = np.empty(0, np.int64), np.empty(0)
        return Footholds(i, f, f, i, i, f, f, f, f)


class FootholdTracker:
    """Accumulates each foot's current foothold across batches."""

    def __init__(self) -> None:
        self._open = np.zeros(4, bool)
        self._td_xy = np.zeros((4, 2))
        self._n = np.zeros(4, np.int64)
        self._sum = np.zeros((4, 3))
        self._events = np.zeros(4, np.int64)
        self._last_t = 0.0

    def update(
        self,
        t_s: FloatArray,
        stance: BoolArray,
        contact_p_w_m: FloatArray,
        valid: BoolArray,
        start: BoolArray,
        end: BoolArray,
        onset: BoolArray,
    ) -> Footholds:
        """One batch: (N,) times, (N, 4) masks, (N, 4, 3) contact points; returns the closed footholds.
        ``stance``, ``start`` and ``end`` are the stances and their first and first-after frames
        (:class:`~agent.estimators.slip.SlipOutput`'s); ``start`` frames are contact frames, whose
        contact point is the foothold's touchdown point.

        Vectorised over feet and samples: every (foot, stance-within-batch) pair gets a key, and the
        sums are bincounts over those keys; key ``f*(N+1)`` is the stance carried from the last batch.
        """
        n = len(t_s)
        stride = n + 1
        run = np.cumsum(start, axis=0)
        key = run + np.arange(4)[None, :] * stride
        size = 4 * stride
        kf = key.ravel()
        w = valid.ravel().astype(np.float64)
        p = contact_p_w_m.reshape(-1, 3)
        cnt: npt.NDArray[np.int64] = np.bincount(kf, weights=w, minlength=size).astype(np.int64)
        sums: FloatArray = np.stack(
            [np.bincount(kf, weights=w * p[:, k], minlength=size) for k in range(3)], axis=1
        )
        ev = np.bincount(kf, weights=onset.ravel().astype(np.float64), minlength=size).astype(np.int64)
        td_xy = np.zeros((size, 2))
        td_xy[key[start]] = contact_p_w_m[start][:, :2]
        carry = np.arange(4) * stride
        live = np.ones(size, bool)
        live[carry] = self._open
        open_ = self._open
        cnt[carry[open_]] += self._n[open_]
        sums[carry[open_]] += self._sum[open_]
        ev[carry[open_]] += self._events[open_]
        td_xy[carry[open_]] = self._td_xy[open_]

        lo_i, lo_f = np.nonzero(end)
        lo_key = key[lo_i, lo_f]
        emit = live[lo_key]
        lo_i, lo_f, lo_key = lo_i[emit], lo_f[emit], lo_key[emit]
        live[lo_key] = False
        last = key[-1]
        self._open = stance[-1] & live[last]
        self._td_xy = np.where(self._open[:, None], td_xy[last], 0.0)
        self._n = np.where(self._open, cnt[last], 0).astype(np.int64)
        self._sum = np.where(self._open[:, None], sums[last], 0.0).astype(np.float64)
        self._events = np.where(self._open, ev[last], 0).astype(np.int64)
        self._last_t = float(t_s[-1])
        return self._pack_arrays(lo_f, td_xy[lo_key], ev[lo_key], cnt[lo_key], sums[lo_key], t_s[lo_i])

    def flush(self) -> Footholds:
        """Close every open foothold now (e.g. at shutdown)."""
        rows = [
            self._row(f, self._td_xy[f], int(self._events[f]), int(self._n[f]), self._sum[f], self._last_t)
            for f in range(4)
            if self._open[f]
        ]
        self._open[:] = False
        return self._pack(rows)

    @staticmethod
    def _row(
        foot: int, td_xy: FloatArray, events: int, n: int, sums: FloatArray, t: float
    ) -> tuple[int, float, float, int, int, float, float, float, float]:
        mean = sums / n if n > 0 else np.full(3, np.nan)
        return (foot, float(td_xy[0]), float(td_xy[1]), events, n, float(mean[0]), float(mean[1]),
                float(mean[2]), t)

    @staticmethod
    def _pack_arrays(
        foot: npt.NDArray[np.intp], td_xy: FloatArray, events: npt.NDArray[np.int64],
        n: npt.NDArray[np.int64], sums: FloatArray, t_s: FloatArray,
    ) -> Footholds:
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = np.where((n > 0)[:, None], sums / np.maximum(n, 1)[:, None], np.nan)
        return Footholds(
            foot.astype(np.int64), td_xy[:, 0].copy(), td_xy[:, 1].copy(), events.astype(np.int64),
            n.astype(np.int64), mean[:, 0].copy(), mean[:, 1].copy(), mean[:, 2].copy(),
            t_s.astype(np.float64),
        )

    @staticmethod
    def _pack(rows: list[tuple[int, float, float, int, int, float, float, float, float]]) -> Footholds:
        if not rows:
            return Footholds.empty()
        cols = list(zip(*rows, strict=True))
        ints = [np.array(cols[i], np.int64) for i in (0, 3, 4)]
        flts = [np.array(cols[i], np.float64) for i in (1, 2, 5, 6, 7, 8)]
        return Footholds(ints[0], flts[0], flts[1], ints[1], ints[2], flts[2], flts[3], flts[4], flts[5])
