"""The terrain plane under the robot, estimated from the feet's last touchdown points.

The controller needs the local slope (to tilt the body, to project the velocity and height references,
and to aim the swing feet) without reading the terrain: only where its feet landed.
"""

from __future__ import annotations

import math

import numpy as np


class PlaneEstimate:
    """Least-squares plane z = a x + b y + c through the feet's last touchdown contact points,
    low-passed with time constant ``tau`` (s)."""

    def __init__(self, points: np.ndarray, tau: float = 0.25) -> None:
        self.points = points.copy()  # (4, 3) contact points, world
        self.tau = tau
        self.coef = self._fit()  # filtered (a, b, c)
        self._target = self.coef.copy()

    def _fit(self) -> np.ndarray:
        pts = self.points
        a = np.column_stack([pts[:, 0], pts[:, 1], np.ones(4)])
        sol, *_ = np.linalg.lstsq(a, pts[:, 2], rcond=None)
        return np.asarray(sol, dtype=float)

    def touchdown(self, leg: int, point: np.ndarray) -> None:
        """Leg ``leg`` touched down at ``point``: refit the plane the filter moves toward."""
        self.points[leg] = point
        self._target = self._fit()

    def step(self, dt: float) -> None:
        """First-order low-pass toward the last fit: one touchdown does not jerk the body."""
        self.coef += (dt / self.tau) * (self._target - self.coef)

    def height(self, x: float, y: float) -> float:
        """Plane height (m) at (x, y)."""
        a, b, c = self.coef.tolist()  # plain floats: the same arithmetic, without numpy scalars' cost
        return a * x + b * y + c

    def normal(self) -> np.ndarray:
        """Upward unit normal of the filtered plane."""
        a, b = float(self.coef[0]), float(self.coef[1])
        k = 1.0 / math.sqrt(a * a + b * b + 1.0)
        return np.array([-a * k, -b * k, k])
