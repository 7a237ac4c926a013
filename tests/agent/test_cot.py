"""Windowed cost of transport against an analytic torque/velocity trace."""

from __future__ import annotations

import numpy as np
import pytest

from agent.config import CotConfig
from agent.estimators.cot import CotEstimator, CotWindows

MASS_KG = 25.433
G = 1.62
RATE_HZ = 500.0


def trace(duration_s: float, speed_mps: float = 0.2) -> tuple[np.ndarray, ...]:
    """Constant |τ·q̇| = 12 × 2 N·m × 0.5 rad/s = 12 W (signs mixed), CoM along x at ``speed_mps``."""
    n = int(duration_s * RATE_HZ) + 1
    t = np.arange(n) / RATE_HZ
    tau = np.tile(np.array([2.0, -2.0] * 6), (n, 1))
    qd = np.tile(np.array([0.5, 0.5, -0.5] * 4), (n, 1))
    com = np.column_stack([speed_mps * t, np.full(n, 1.0), np.full(n, 0.4)])
    return t, tau, qd, com


def run(est: CotEstimator, t: np.ndarray, tau: np.ndarray, qd: np.ndarray, com: np.ndarray, batch: int,
        period: float | None = None) -> CotWindows:
    outs = [est.update(t[a:a + batch], tau[a:a + batch], qd[a:a + batch], com[a:a + batch], G, period)
            for a in range(0, len(t), batch)]
    fields = CotWindows.__dataclass_fields__
    return CotWindows(*(np.concatenate([getattr(o, k) for o in outs]) for k in fields))


def test_distance_windows_analytic() -> None:
    t, tau, qd, com = trace(4.6)
    out = run(CotEstimator(MASS_KG, CotConfig(window_m=0.3)), t, tau, qd, com, batch=37)
    assert out.cot.size == 3  # 0.92 m of travel
    # every window: 0.3 m at 0.2 m/s = 1.5 s of 12 W = 18 J
    np.testing.assert_allclose(out.distance_m, 0.3, atol=1e-9)
    np.testing.assert_allclose(out.energy_j, 18.0, atol=1e-6)
    np.testing.assert_allclose(out.cot, 18.0 / (MASS_KG * G * 0.3), rtol=1e-6)
    np.testing.assert_allclose(out.x_m, [0.15, 0.45, 0.75], atol=1e-3)  # mean CoM of each window
    np.testing.assert_allclose(out.y_m, 1.0)
    np.testing.assert_allclose(out.t_s, [1.5, 3.0, 4.5], atol=1e-9)


def test_batching_does_not_change_windows() -> None:
    t, tau, qd, com = trace(3.2)
    a = run(CotEstimator(MASS_KG), t, tau, qd, com, batch=len(t))
    b = run(CotEstimator(MASS_KG), t, tau, qd, com, batch=7)
    for k in CotWindows.__dataclass_fields__:
        np.testing.assert_allclose(getattr(a, k), getattr(b, k), rtol=1e-12, atol=1e-12)


def test_gait_cycle_windows() -> None:
    t, tau, qd, com = trace(3.0)
    out = run(CotEstimator(MASS_KG, CotConfig(window="gait_cycle")), t, tau, qd, com, batch=50, period=0.7)
    assert out.cot.size == 4
    np.testing.assert_allclose(out.distance_m, 0.14, atol=1e-9)
    np.testing.assert_allclose(out.cot, 12.0 * 0.7 / (MASS_KG * G * 0.14), rtol=1e-6)


def test_standing_still_gives_no_cot() -> None:
    t, tau, qd, com = trace(5.0, speed_mps=0.0)
    est = CotEstimator(MASS_KG, CotConfig(window="gait_cycle"))
    assert run(est, t, tau, qd, com, batch=50, period=0.7).cot.size == 0
    est = CotEstimator(MASS_KG, CotConfig(max_window_s=2.0))  # distance windows time out
    assert run(est, t, tau, qd, com, batch=50).cot.size == 0


def test_negative_work_counts_as_cost() -> None:
    t, tau, qd, com = trace(1.6)
    flipped = run(CotEstimator(MASS_KG), t, -tau, qd, com, batch=100)
    plain = run(CotEstimator(MASS_KG), t, tau, qd, com, batch=100)
    assert flipped.cot == pytest.approx(plain.cot)
