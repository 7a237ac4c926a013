"""The trunk IMU: accelerometer (specific force) and gyroscope (angular rate), both in the base frame.

Each axis reads truth + bias + white noise, the bias starting at a turn-on value and walking. In
discrete time at the control period dt (the usual sampling of the continuous model): white-noise
std = density / sqrt(dt); bias-walk step std = walk density * sqrt(dt), so the bias variance grows as
walk² · t whatever dt is. The six axes are one ``BiasedChannels``.
"""

from __future__ import annotations

import math

import numpy as np

from sim_fleet.sensors.noise import NoiseRows
from sim_fleet.sensors.presets import ImuParams


def _per_channel(name: str, value: float | np.ndarray, channels: int) -> np.ndarray:
    """``value`` as a (channels,) array of finite numbers >= 0; names the bad parameter."""
    a = np.broadcast_to(np.asarray(value, dtype=float), (channels,)).copy()
    if not (np.isfinite(a).all() and (a >= 0.0).all()):
        raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
    return a


class BiasedChannels:
    """Channels with white noise and a random-walk bias that starts at a Gaussian turn-on value.

    ``noise_density``, ``bias_walk`` and ``turn_on_bias`` (the turn-on std) are per channel or one
    value for all, in the reading's unit (per √Hz, per s per √Hz, and as is). The bias of tick k has
    taken k steps (the first tick's reading already carries one).
    """

    def __init__(self, noise_density: float | np.ndarray, bias_walk: float | np.ndarray,
                 turn_on_bias: float | np.ndarray, dt_s: float, rng: np.random.Generator,
                 channels: int = 3) -> None:
        if not (math.isfinite(dt_s) and dt_s > 0.0):
            raise ValueError(f"the sensor period dt_s must be finite and > 0, got {dt_s!r}")
        self.white_std = _per_channel("noise_density", noise_density, channels) / math.sqrt(dt_s)
        self.walk_std = _per_channel("bias_walk", bias_walk, channels) * math.sqrt(dt_s)
        turn_on = _per_channel("turn_on_bias", turn_on_bias, channels)
        self._bias = turn_on * rng.standard_normal(channels) if turn_on.any() else np.zeros(channels)
        self._walk_end = self._bias.copy()  # the bias after the last tick made (not yet read)
        self._c = channels
        noisy = bool(self.white_std.any() or self.walk_std.any())
        self._rows = NoiseRows(rng, 2 * channels, self._make_rows) if noisy else None

    @property
    def bias(self) -> np.ndarray:
        """The bias (channels,) of the last tick read (the turn-on bias before any)."""
        return self._bias.copy()

    def _make_rows(self, z: np.ndarray) -> np.ndarray:
        """Rows [noise + bias | bias] of the ticks of ``z`` (white noise, then bias steps, per row)."""
        c = self._c
        # a cumsum started at the bias so far adds in tick order: exact whatever the block sizes
        bias = np.cumsum(np.vstack((self._walk_end, self.walk_std * z[:, c:])), axis=0)[1:]
        self._walk_end = bias[-1].copy()
        return np.hstack((bias + self.white_std * z[:, :c], bias))

    def errors(self, n: int) -> np.ndarray:
        """What the next ``n`` ticks' readings add to the truth: bias + white noise, (n, channels)
        (a (1, channels) row of the constant bias when nothing is random)."""
        if self._rows is None:
            return self._bias[None]
        rows = self._rows.take(n)
        self._bias = rows[-1, self._c:]
        return rows[:, :self._c]

    def read(self, truth: np.ndarray) -> np.ndarray:
        """Readings (n, channels) of the true values ``truth`` (n, channels), one row per tick."""
        return truth + self.errors(len(truth))


class ImuModel:
    """Accelerometer (m/s²) and gyroscope (rad/s) of the trunk IMU: channels 0-2 and 3-5 of one
    ``BiasedChannels``."""

    def __init__(self, params: ImuParams, dt_s: float, rng: np.random.Generator) -> None:
        p = params
        self.channels = BiasedChannels(
            np.repeat([p.acc_noise_mps2_rthz, p.gyro_noise_radps_rthz], 3),
            np.repeat([p.acc_bias_walk_mps3_rthz, p.gyro_bias_walk_radps2_rthz], 3),
            np.repeat([p.acc_turn_on_bias_mps2, p.gyro_turn_on_bias_radps], 3), dt_s, rng, channels=6)

    @property
    def acc_bias_mps2(self) -> np.ndarray:
        """The accelerometer's bias (3,) at the last tick read, m/s²."""
        return self.channels.bias[:3]

    @property
    def gyro_bias_radps(self) -> np.ndarray:
        """The gyroscope's bias (3,) at the last tick read, rad/s."""
        return self.channels.bias[3:]

    def read(self, acc_true_mps2: np.ndarray, gyro_true_radps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Measured specific force (n, 3) m/s² and angular rate (n, 3) rad/s, base frame."""
        err = self.channels.errors(len(acc_true_mps2))  # one draw for both: accelerometer, then gyroscope
        return acc_true_mps2 + err[:, :3], gyro_true_radps + err[:, 3:]

    def read_tick(self, acc_gyro_true: np.ndarray) -> np.ndarray:
        """One tick's readings (6,): specific force then angular rate, from the true six (6,) (the
        scout's per-tick path: one addition; the same values as :meth:`read` of that row)."""
        return acc_gyro_true + self.channels.errors(1)[0]
