"""Pacing a simulated scout to the wall clock: mission time advances ``speedup`` times as fast as the
wall clock (1: real time, as a robot would), never faster; 0 runs as fast as the machine allows.

A scout that falls behind (a loaded machine) is not made to catch up in a burst: the schedule starts
again from where it is, so the lag shows as a lower rate, not as a sprint afterwards.
"""

from __future__ import annotations

import time
from collections.abc import Callable

MAX_LAG_S = 1.0
"""Behind the schedule by more than this (wall s), the schedule restarts from now."""


class Pacer:
    """Sleeps so that mission time ``t_s`` is reached no earlier than ``t_s / speedup`` wall seconds
    after the first call."""

    def __init__(self, speedup: float, clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep) -> None:
        if not speedup >= 0:
            raise ValueError(f"speedup must be >= 0, got {speedup!r}")
        self.speedup = float(speedup)
        self.clock, self.sleep = clock, sleep
        self._anchor: tuple[float, float] | None = None
        self.slept_s = 0.0
        self.behind_s = 0.0
        """Wall seconds lost to being slower than the pace (the machine could not keep up)."""

    def wait(self, t_s: float) -> None:
        """Call after simulating up to mission time ``t_s``."""
        if self.speedup == 0:
            return
        now = self.clock()
        if self._anchor is None:
            self._anchor = (now, t_s)
            return
        wall0, t0 = self._anchor
        due = wall0 + (t_s - t0) / self.speedup
        ahead = due - now
        if ahead > 0:
            self.sleep(ahead)
            self.slept_s += ahead
        elif -ahead > MAX_LAG_S:
            self.behind_s += -ahead
            self._anchor = (now, t_s)
