"""Joint sensors: encoders (position and the drive's velocity estimate) and torques from motor current."""

from __future__ import annotations

import numpy as np

from sim_fleet.sensors.noise import NoiseRows, scaled_by
from sim_fleet.sensors.presets import EncoderParams, TorqueParams

N_JOINTS = 12


class EncoderModel:
    """Joint positions quantised to ``quantum_rad`` after a small white noise; velocities = truth + noise.

    The noise comes before the quantisation (it is on the sensed angle: vibration, electrical jitter),
    so a reading is always a whole number of counts, and the noise dithers the rounding. The velocity is
    the drive's own estimate with its own noise, independent of the position's: a finite difference of
    quantised positions would be ±quantum/dt = ±0.05 rad/s at 500 Hz, worse than the drive's estimate.
    """

    def __init__(self, params: EncoderParams, rng: np.random.Generator) -> None:
        self.params = params
        std = np.repeat([params.position_noise_rad, params.velocity_noise_radps], N_JOINTS)
        self._rows = NoiseRows(rng, 2 * N_JOINTS, scaled_by(std)) if std.any() else None

    def read(self, q_true_rad: np.ndarray, qd_true_radps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Measured positions (n, 12) rad and velocities (n, 12) rad/s of the true ones."""
        if self._rows is None:
            q, qd = q_true_rad.copy(), qd_true_radps.copy()
        else:
            rows = self._rows.take(len(q_true_rad))  # position noise (12), then velocity noise (12)
            q, qd = q_true_rad + rows[:, :N_JOINTS], qd_true_radps + rows[:, N_JOINTS:]
        quantum = self.params.quantum_rad
        if quantum > 0.0:
            q = np.rint(q / quantum, out=q)
            q *= quantum
        return q, qd

    def read_tick(self, q_true_rad: np.ndarray, qd_true_radps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One tick's positions (12,) and velocities (12,) (fresh arrays) of the true ones (12,): the
        scout's per-tick path, the same values as :meth:`read` of that row."""
        if self._rows is None:
            q, qd = q_true_rad.copy(), qd_true_radps.copy()
        else:
            row = self._rows.take(1)[0]  # position noise (12), then velocity noise (12)
            q, qd = q_true_rad + row[:N_JOINTS], qd_true_radps + row[N_JOINTS:]
        quantum = self.params.quantum_rad
        if quantum > 0.0:
            q = np.rint(q / quantum, out=q)
            q *= quantum
        return q, qd


class TorqueModel:
    """Torques from motor current: truth × (1 + gain error) + white noise.

    The gain error is each joint's torque-constant error, drawn once (Gaussian, std
    ``gain_error_std``) when the model is made and fixed afterwards, as on a real drive: a fixed scale
    error an estimator cannot average away, plus current-sense noise that it can.
    """

    def __init__(self, params: TorqueParams, rng: np.random.Generator) -> None:
        self.params = params
        error = params.gain_error_std * rng.standard_normal(N_JOINTS) if params.gain_error_std > 0.0 else 0.0
        self.gain = np.ones(N_JOINTS) + error
        """Each joint's measured/true torque ratio (12,), fixed."""
        std = np.full(N_JOINTS, params.noise_nm)
        self._rows = NoiseRows(rng, N_JOINTS, scaled_by(std)) if params.noise_nm > 0.0 else None

    def read(self, tau_true_nm: np.ndarray) -> np.ndarray:
        """Measured torques (n, 12) N·m of the true ones."""
        tau = tau_true_nm * self.gain
        if self._rows is not None:
            tau += self._rows.take(len(tau_true_nm))
        return tau
