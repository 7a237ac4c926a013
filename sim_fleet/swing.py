"""Swing-foot trajectory: a cycloid in xy (zero velocity at both ends) plus a height bump.

``cycloid(p0, p1, height, s, duration)`` gives the desired foot centre and velocity (world frame) at
normalised swing time s ∈ [0, 1]; past s = 1 the foot keeps probing down (``probe_speed``).
"""

from __future__ import annotations

import math

import numpy as np

TWO_PI = 2.0 * math.pi


def cycloid(
    p0: np.ndarray,
    p1: np.ndarray,
    height: float,
    s: float,
    duration: float,
    late_s: float = 0.0,
    probe_speed: float = 0.3,
) -> tuple[np.ndarray, np.ndarray]:
    """Desired foot position and velocity (world) at swing fraction s.

    p0: lift-off foot centre, p1: target foot centre, height: apex above the p0→p1 line (m),
    duration: swing time (s), late_s: seconds past the nominal end (probing down at probe_speed).
    """
    if s >= 1.0:
        p = p1.copy()
        p[2] -= probe_speed * late_s
        v = np.array([0.0, 0.0, -probe_speed if late_s > 0.0 else 0.0])
        return p, v
    ang = TWO_PI * s
    c = s - math.sin(ang) / TWO_PI
    cd = (1.0 - math.cos(ang)) / duration
    d = p1 - p0
    p = p0 + d * c
    v = d * cd
    p[2] += 0.5 * height * (1.0 - math.cos(ang))
    v[2] += height * math.pi * math.sin(ang) / duration
    return p, v


def footstep_target(
    nominal_xy: np.ndarray,
    v_ref_xy: np.ndarray,
    v_xy: np.ndarray,
    t_remaining: float,
    t_stance: float,
    k_v: float,
) -> np.ndarray:
    """Raibert / capture-point placement in xy (world): where the foot should land."""
    return nominal_xy + v_ref_xy * (t_remaining + 0.5 * t_stance) + k_v * (v_xy - v_ref_xy)
