"""Foot contact: a noisy normal force thresholded with hysteresis, one state per foot.

A plain threshold on a noisy force toggles every tick the force spends near it (touchdown, lift-off,
a light stance foot); a stance run broken into pieces looks like a string of touchdowns to the slip
detector and the state estimator. With hysteresis a foot switches on above ``f_on_n`` and off at or
below ``f_off_n``, and keeps its state in between: to toggle back, the noise must cross the whole band.
"""

from __future__ import annotations

import numpy as np

from sim_fleet.sensors.noise import NoiseRows, scaled_by
from sim_fleet.sensors.presets import ContactParams

N_FEET = 4


class ContactModel:
    """Contact flags (n, 4) uint8 from the true normal force of each foot, with hysteresis.

    Per tick the rule is one comparison: a foot is in contact when its force exceeds the threshold of
    its current state (``f_on_n`` while off, ``f_off_n`` while on).
    """

    def __init__(self, params: ContactParams, rng: np.random.Generator) -> None:
        self.params = params
        self.state = np.zeros(N_FEET, dtype=np.uint8)
        """Each foot's contact flag after the last tick read (all feet start off)."""
        self._threshold_n = np.array([params.f_on_n, params.f_off_n])  # indexed by the state
        std = np.full(N_FEET, params.force_noise_n)
        self._rows = NoiseRows(rng, N_FEET, scaled_by(std)) if params.force_noise_n > 0.0 else None

    def measure_force(self, force_true_n: np.ndarray) -> np.ndarray:
        """The measured normal force (n, 4) N: truth + white noise."""
        if self._rows is None:
            return np.array(force_true_n, dtype=float)
        return force_true_n + self._rows.take(len(force_true_n))

    def threshold(self, force_n: np.ndarray) -> np.ndarray:
        """Contact flags (n, 4) uint8 of measured forces (n, 4), continuing from ``state``."""
        if len(force_n) == 1:  # the per-tick path
            flags = (force_n > self._threshold_n[self.state]).view(np.uint8)
        else:
            # Outside the band the force alone decides; inside, a foot keeps the flag of its last
            # decided tick (a forward fill), or its state when no tick of the batch decided yet.
            on = force_n > self.params.f_on_n
            decided = on | (force_n <= self.params.f_off_n)
            n = len(force_n)
            last = np.maximum.accumulate(np.where(decided, np.arange(n)[:, None], -1), axis=0)
            filled = on[np.maximum(last, 0), np.arange(N_FEET)].view(np.uint8)
            flags = np.where(last >= 0, filled, self.state)
        self.state = flags[-1].copy()
        return flags

    def read_tick(self, force_true_n: np.ndarray) -> np.ndarray:
        """One tick's contact flags (4,) bool (a fresh array) from the true normal forces (4,): the
        measured force thresholded with the hysteresis (:meth:`measure_force` then :meth:`threshold`
        of that row, the same flags and state)."""
        force = np.array(force_true_n, dtype=float) if self._rows is None else force_true_n + self._rows.take(1)[0]
        flags = force > self._threshold_n[self.state]
        self.state = flags.view(np.uint8).copy()
        return flags
