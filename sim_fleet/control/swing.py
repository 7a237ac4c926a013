"""Swing feet: where each lands (Raibert placement on the terrain plane), how it gets there (a cycloid),
and the Cartesian impedance force that tracks it.

``cycloid(p0, p1, height, s, duration)`` gives the desired foot centre and velocity (world frame) at
normalised swing time s ∈ [0, 1]: a cycloid in xy (zero velocity at both ends) plus a height bump; past
s = 1 the foot keeps probing down (``probe_speed``). ``SwingLegs.command`` turns it into the force a
swing foot pushes with, and reports the desired feet in the base frame for the ProprioFrames.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from sim_fleet.control.gait import LegState, TrotSchedule
from sim_fleet.control.params import TrotParams
from sim_fleet.control.plane import PlaneEstimate
from sim_fleet.control.state import BodyState, Reference

TWO_PI = 2.0 * math.pi
NEUTRAL_STANCE_FRAC = 0.5
"""A foot lands where the hip will be half a stance later, so the stance is symmetric about the hip."""


Vec3 = tuple[float, float, float]


def cycloid_xyz(p0: Sequence[float], p1: Sequence[float], height: float, s: float, duration: float,
                late_s: float = 0.0, probe_speed: float = 0.3) -> tuple[Vec3, Vec3]:
    """:func:`cycloid` on plain floats (the swing legs' per-tick path: numpy's per-call cost on
    3-vectors is most of the work). The same IEEE operations in the same order as numpy's elementwise
    ones, so the same bits."""
    if s >= 1.0:
        v_z = -probe_speed if late_s > 0.0 else 0.0
        return (p1[0], p1[1], p1[2] - probe_speed * late_s), (0.0, 0.0, v_z)
    ang = TWO_PI * s
    c = s - math.sin(ang) / TWO_PI
    cd = (1.0 - math.cos(ang)) / duration
    dx, dy, dz = p1[0] - p0[0], p1[1] - p0[1], p1[2] - p0[2]
    p = (p0[0] + dx * c, p0[1] + dy * c, p0[2] + dz * c + 0.5 * height * (1.0 - math.cos(ang)))
    v = (dx * cd, dy * cd, dz * cd + height * math.pi * math.sin(ang) / duration)
    return p, v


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
    p, v = cycloid_xyz(np.asarray(p0, dtype=float).tolist(), np.asarray(p1, dtype=float).tolist(), height, s,
                       duration, late_s, probe_speed)
    return np.array(p), np.array(v)


class SwingLegs:
    """Footholds and impedance forces of the swinging legs (FL, FR, RL, RR), world frame."""

    def __init__(self, params: TrotParams, nominal_b: np.ndarray, foot_radius_m: float) -> None:
        self.p = params
        self.nominal_b = nominal_b  # (4, 3) foot centres at the stand posture, base frame
        self._nominal_xy: list[tuple[float, float]] = [(float(x), float(y)) for x, y, _ in nominal_b.tolist()]
        self.foot_radius_m = foot_radius_m
        self.targets = np.zeros((4, 3))  # current foothold of each leg (foot centre)
        self.p_des_b = np.full((4, 3), np.nan)  # desired foot centres, base frame
        self.v_des_b = np.full((4, 3), np.nan)  # desired foot velocities, base frame (NaN in stance)

    def _retarget(self, i: int, t_rem_s: float, pos: list[float], vel: list[float], ref: Reference,
                  gait: TrotSchedule, plane: PlaneEstimate, normal_z: float) -> None:
        """Raibert placement: the nominal point carried along by v_ref (and turned by the yaw rate) until
        touchdown plus half a stance, corrected by ``k_capture`` times the velocity error. (Plain floats:
        the expressions numpy evaluated elementwise, in the same order.)"""
        prm, v_ref = self.p, ref.v_ref.tolist()
        nom0, nom1 = self._nominal_xy[i]
        cy, sy = ref.cos_yaw, ref.sin_yaw
        nom_x = pos[0] + (cy * nom0 - sy * nom1)
        nom_y = pos[1] + (sy * nom0 + cy * nom1)
        lead_s = t_rem_s + NEUTRAL_STANCE_FRAC * gait.t_stance
        turn = ref.yaw_rate * lead_s  # the nominal point rotates with the body meanwhile
        rx, ry = nom_x - pos[0], nom_y - pos[1]
        tgt = self.targets[i]
        tx = nom_x + v_ref[0] * lead_s + prm.k_capture * (vel[0] - v_ref[0]) - turn * ry
        ty = nom_y + v_ref[1] * lead_s + prm.k_capture * (vel[1] - v_ref[1]) + turn * rx
        tgt[0] = tx
        tgt[1] = ty
        tgt[2] = plane.height(tx, ty) + self.foot_radius_m / normal_z

    def _desired_in_base(self, i: int, state: BodyState, w_b: list[float], pd: np.ndarray, vd: np.ndarray) -> None:
        """Desired foot position and velocity relative to the moving base, in the base frame."""
        rot_t = state.rot.T
        pb_a = rot_t @ (pd - state.pos)
        self.p_des_b[i] = pb_a
        vb = (rot_t @ (vd - state.vel)).tolist()
        pb = pb_a.tolist()
        self.v_des_b[i] = (vb[0] - (w_b[1] * pb[2] - w_b[2] * pb[1]), vb[1] - (w_b[2] * pb[0] - w_b[0] * pb[2]),
                           vb[2] - (w_b[0] * pb[1] - w_b[1] * pb[0]))

    def _swing(self, i: int, leg: LegState, state: BodyState, pos: list[float], vel: list[float],
               w_b: list[float], ref: Reference, gait: TrotSchedule, plane: PlaneEstimate,
               normal_z: float) -> np.ndarray:
        """Impedance force (3,) of swinging leg i toward its point of the cycloid."""
        prm, t = self.p, state.t_s
        s = gait.swing_fraction(i, t)
        t_rem_s = max(0.0, 1.0 - s) * gait.t_swing
        if s < prm.retarget_until_frac:
            self._retarget(i, t_rem_s, pos, vel, ref, gait, plane, normal_z)
        late_s = max(0.0, t - leg.t_lift - gait.t_swing)
        p, v = cycloid_xyz(leg.p_lift.tolist(), self.targets[i].tolist(), prm.swing_height_m, min(s, 1.0),
                           gait.t_swing, late_s, prm.probe_speed_mps)
        self._desired_in_base(i, state, w_b, np.array(p), np.array(v))
        f, fv = state.feet[i].tolist(), state.foot_v[i].tolist()
        kp, kd = prm.kp_swing, prm.kd_swing
        return np.array((kp * (p[0] - f[0]) + kd * (v[0] - fv[0]), kp * (p[1] - f[1]) + kd * (v[1] - fv[1]),
                         kp * (p[2] - f[2]) + kd * (v[2] - fv[2])))

    def command(self, state: BodyState, ref: Reference, gait: TrotSchedule, plane: PlaneEstimate,
                normal: np.ndarray, cmd: np.ndarray) -> np.ndarray:
        """Overwrite the swing legs' rows of ``cmd`` (4, 3) with their impedance forces; return the
        (4, 1) mask of those legs (they also get their bias forces). Stance legs keep their row and
        report the touchdown point as desired position, with no desired velocity."""
        swinging = np.zeros((4, 1))
        normal_z = float(normal[2])
        pos: list[float] | None = None  # the state as plain floats, made for the first swinging leg
        vel: list[float] = []
        w_b: list[float] = []
        for i, leg in enumerate(gait.legs):
            if not leg.swing:
                self.p_des_b[i] = state.rot.T @ (leg.p_touch - state.pos)
                self.v_des_b[i] = np.nan
                continue
            if pos is None:
                pos, vel, w_b = state.pos.tolist(), state.vel.tolist(), state.w_b.tolist()
            cmd[i] = self._swing(i, leg, state, pos, vel, w_b, ref, gait, plane, normal_z)
            swinging[i] = 1.0
        return swinging
