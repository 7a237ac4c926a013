"""Stances as the slip detector bridges them, computed the slow and obvious way (the reference the
foothold tests compare the tracker with)."""

from __future__ import annotations

import numpy as np


def stances(t_s: np.ndarray, contact: np.ndarray, gap_s: float) -> tuple[int, np.ndarray]:
    """The reference, one foot and one frame at a time: stances closed (a contact loss lasting
    ``gap_s``) and the feet still in a stance at the end."""
    closed, open_at_end = 0, np.zeros(4, bool)
    for f in range(4):
        in_stance, last_contact_t = False, -np.inf
        for t, c in zip(t_s, contact[:, f], strict=True):
            if c:
                in_stance, last_contact_t = True, t
            elif in_stance and t - last_contact_t >= gap_s - 1e-9:
                in_stance, closed = False, closed + 1
        open_at_end[f] = in_stance
    return closed, open_at_end
