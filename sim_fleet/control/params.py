"""Every number of the trot controller, named, with its unit and why it has its value.

Gains are given for a nominal 25 kg robot with 0.5 m legs under lunar gravity and scaled by
``TrotParams.scaled``: forces with the mass (and gravity), lengths with the leg length, times with
sqrt(leg length) (dynamic similarity: a pendulum's period goes with the square root of its length).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from sim_fleet.robots.info import RobotInfo
from sim_fleet.robots.spec import LUNAR_G

NOMINAL_MASS_KG = 25.0
NOMINAL_LEG_M = 0.5
NOMINAL_GRAVITY_MPS2 = LUNAR_G
"""The gains were tuned on the Moon; force limits and the contact threshold scale with the weight."""


@dataclass(frozen=True)
class TrotParams:
    """Controller parameters (nominal values are for 25 kg and 0.5 m legs; see ``scaled``)."""

    # -- gait
    period_s: float = 0.7  # one full trot cycle
    duty: float = 0.6  # stance share of the cycle: 20 % of it with all four feet down
    swing_height_m: float = 0.08  # apex of the swing foot above the lift-off → target line
    stand_s: float = 1.0  # stand still first: the robot settles from its spawn height
    ramp_s: float = 1.0  # then the speed ramps in over this long
    early_frac: float = 0.6  # a contact after this share of the swing ends it (uneven ground)
    # -- body PD (the stance QP's desired wrench)
    kp_lin: tuple[float, float, float] = (30.0, 30.0, 60.0)  # 1/s², times the mass
    kd_lin: tuple[float, float, float] = (8.0, 8.0, 12.0)  # 1/s, times the mass
    kp_rot: float = 80.0  # 1/s², times the inertia
    kd_rot: float = 12.0  # 1/s, times the inertia
    pos_err_max_m: float = 0.05  # the xy reference position never leads the base by more
    tilt_gain: float = 0.8  # body pitch / roll = tilt_gain × the terrain plane's
    height_m: float | None = None  # base height above the plane; None: the robot's stand height
    rise_frac: float = 0.5  # rise from the spawn height to the stand height in this share of stand_s
    # -- stance forces (OSQP)
    mu: float = 0.5  # friction the QP assumes (inscribed pyramid): the field draws the ground from 0.4-0.9, so
    # some ground is below it and feet slide there (the slips the detector is scored on); 0.4 cannot climb 20°
    f_min_n: float = 1.0  # a stance foot keeps pressing: its contact estimate stays on
    f_max_n: float = 150.0  # per foot: caps what the QP may ask of one leg
    # -- swing feet
    kp_swing: float = 700.0  # N/m, Cartesian impedance of a swing foot
    kd_swing: float = 20.0  # N·s/m
    k_capture: float = 0.15  # s, foot placement gain on the velocity error (Raibert)
    retarget_until_frac: float = 0.9  # the foothold follows the body until this share of the swing,
    # then stays put: a target moving during touchdown makes the foot scuff
    probe_speed_mps: float = 0.3  # a late foot keeps moving down at this speed until it touches
    # -- navigation
    yaw_gain: float = 1.0  # 1/s, heading error -> yaw rate
    yaw_rate_max: float = 0.4  # rad/s
    yaw_lead_max_rad: float = 0.3  # the yaw reference never leads the body by more (no wind-up)
    waypoint_tol_m: float = 0.3  # a waypoint within this is reached
    slow_down_m: float = 0.3  # the speed falls linearly to 0 within this distance of the waypoint
    # -- state estimation
    contact_n: float = 3.0  # N, contact estimate threshold (nominal weight)
    plane_tau_s: float = 0.25  # low-pass of the terrain plane through the footholds

    def scaled(self, info: RobotInfo) -> TrotParams:
        """Parameters for robot ``info``: forces × mass ratio, lengths × leg ratio, times × sqrt."""
        km = info.mass_kg / NOMINAL_MASS_KG
        kl = info.leg_length_m / NOMINAL_LEG_M
        kg = info.gravity / NOMINAL_GRAVITY_MPS2
        return replace(
            self,
            period_s=self.period_s * math.sqrt(kl),
            swing_height_m=self.swing_height_m * kl,
            pos_err_max_m=self.pos_err_max_m * kl,
            f_min_n=self.f_min_n * km * kg,
            f_max_n=self.f_max_n * km * kg,
            kp_swing=self.kp_swing * km,
            kd_swing=self.kd_swing * km,
            contact_n=self.contact_n * km * kg,
            height_m=info.stand_height_m if self.height_m is None else self.height_m * kl,
        )
