"""Waypoint-following trot for the simulated scouts (robot-agnostic).

One ``TrotController.compute(data)`` per control tick, called between ``mj_step1`` and ``mj_step2``
(kinematics of the current state are fresh; the contact estimate is the touch sensors' value of the
previous step). It writes ``data.ctrl`` and exposes the desired foot positions / velocities in the base
frame (NaN where undefined) for the ProprioFrames.

- gait: trot (``gait.TrotSchedule``), 1 s stand first, speed ramped in over 1 s;
- swing: cycloid (``swing.cycloid``) tracked by Cartesian impedance through the leg Jacobian
  (``mj_jacBody`` of the foot body) plus the leg's bias forces;
- stance: single-rigid-body force QP (``balance_qp.BalanceQP``), τ = -Jᵀ f;
- references: heading toward the next waypoint, velocity and height projected on the terrain plane
  estimated from the last touchdowns (``gait.PlaneEstimate``), pitch / roll a fraction of the plane's.

All gains are given for a nominal 25 kg robot with 0.5 m legs and scaled by ``TrotParams.scaled``:
forces with the mass, lengths with the leg length, times with sqrt(leg length).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import mujoco
import numpy as np

from sim_fleet.balance_qp import BalanceQP
from sim_fleet.gait import PlaneEstimate, TrotSchedule
from sim_fleet.robot import RobotInfo
from sim_fleet.swing import cycloid

NOMINAL_MASS_KG = 25.0
NOMINAL_LEG_M = 0.5


@dataclass(frozen=True)
class TrotParams:
    """Controller parameters (nominal values are for 25 kg and 0.5 m legs; see ``scaled``)."""

    period_s: float = 0.7
    duty: float = 0.6
    swing_height_m: float = 0.08
    stand_s: float = 1.0
    ramp_s: float = 1.0
    kp_lin: tuple[float, float, float] = (30.0, 30.0, 60.0)  # 1/s², times the mass
    kd_lin: tuple[float, float, float] = (8.0, 8.0, 12.0)  # 1/s, times the mass
    kp_rot: float = 80.0  # 1/s², times the inertia
    kd_rot: float = 12.0  # 1/s, times the inertia
    pos_err_max_m: float = 0.05  # the xy reference position never leads the base by more
    mu: float = 0.5
    f_min_n: float = 1.0
    f_max_n: float = 150.0
    kp_swing: float = 700.0  # N/m
    kd_swing: float = 20.0  # N·s/m
    k_capture: float = 0.15  # s, foot placement gain on the velocity error
    tilt_gain: float = 0.8  # body pitch / roll = tilt_gain × the terrain plane's
    height_m: float | None = None  # base height above the plane; None: the robot's stand height
    yaw_gain: float = 1.0  # 1/s, heading error -> yaw rate
    yaw_rate_max: float = 0.4  # rad/s
    waypoint_tol_m: float = 0.3
    contact_n: float = 3.0  # N, contact estimate threshold (nominal weight)
    plane_tau_s: float = 0.25
    early_frac: float = 0.6

    def scaled(self, info: RobotInfo) -> TrotParams:
        """Parameters for robot ``info``: forces × mass ratio, lengths × leg ratio, times × sqrt."""
        km = info.mass_kg / NOMINAL_MASS_KG
        kl = info.leg_length_m / NOMINAL_LEG_M
        kg = info.gravity / 1.62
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


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def _quat_zyx(yaw: float, pitch: float, roll: float) -> np.ndarray:
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    return np.array([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                     cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy])


class TrotController:
    """Trot along ``route`` (list of (x, y), world) at ``speed_mps`` (horizontal)."""

    def __init__(
        self,
        model: mujoco.MjModel,
        info: RobotInfo,
        route: list[tuple[float, float]],
        speed_mps: float = 0.2,
        params: TrotParams | None = None,
    ) -> None:
        self.model = model
        self.info = info
        self.p = (params or TrotParams()).scaled(info)
        self.route = [np.asarray(w, dtype=float) for w in route]
        self.speed = speed_mps
        self.mass = info.mass_kg
        self.g = info.gravity
        p = self.p
        self.kp_lin = self.mass * np.asarray(p.kp_lin)
        self.kd_lin = self.mass * np.asarray(p.kd_lin)
        self.qp = BalanceQP(mu=p.mu, f_min=p.f_min_n, f_max=p.f_max_n)
        self.gait = TrotSchedule(p.period_s, p.duty, p.early_frac)
        self.nv = model.nv
        self._jac = np.zeros((4, 3, model.nv))
        self._leg_idx = (np.arange(4)[:, None, None], np.arange(3)[None, :, None],
                         info.dof_adr[:, None, :])
        self._bias_idx = info.dof_adr
        self._act = info.act_ids.ravel()
        self._tau_max = info.tau_max.copy()
        self._tau_min = -info.tau_max
        self._touch = info.sensor_adr["FL_touch"]
        self._nominal_b = info.foot_stand_b.copy()
        self.foot_p_des_b = np.full((4, 3), np.nan)
        self.foot_v_des_b = np.full((4, 3), np.nan)
        self.contact = np.zeros(4, dtype=bool)
        self.forces = np.zeros((4, 3))
        self.tau = np.zeros((4, 3))
        self.reached_goal = False
        self.wp_index = 0
        self._started = False
        self.plane: PlaneEstimate | None = None
        self._swing_targets = np.zeros((4, 3))
        self._t_last: float | None = None

    @property
    def gait_period(self) -> float:
        return self.p.period_s

    # -- initialisation ---------------------------------------------------------------------------
    def _init(self, data: mujoco.MjData) -> None:
        info = self.info
        feet = data.xpos[info.foot_bodies].copy()
        contacts = feet.copy()
        contacts[:, 2] -= info.foot_radius_m
        self.plane = PlaneEstimate(contacts, self.p.plane_tau_s)
        self.t0 = float(data.time)
        rot = data.xmat[info.base_body].reshape(3, 3)
        self.yaw_ref = math.atan2(rot[1, 0], rot[0, 0])
        self.p_ref = data.qpos[0:3].copy()
        self.z0 = float(data.qpos[2])
        for i, leg in enumerate(self.gait.legs):
            leg.p_touch = feet[i].copy()
        self._started = True

    # -- per tick ---------------------------------------------------------------------------------
    def compute(self, data: mujoco.MjData) -> None:
        if not self._started:
            self._init(data)
        m, info, prm = self.model, self.info, self.p
        plane = self.plane
        assert plane is not None
        t = float(data.time)
        dt = m.opt.timestep if self._t_last is None else max(t - self._t_last, 1e-6)
        self._t_last = t
        qpos, qvel = data.qpos, data.qvel
        pos = qpos[0:3]
        rot = data.xmat[info.base_body].reshape(3, 3)
        vel = qvel[0:3]
        w_b = qvel[3:6]
        omega = rot @ w_b
        feet = data.xpos[info.foot_bodies]
        jac = self._jac
        for i in range(4):
            mujoco.mj_jacBody(m, data, jac[i], None, int(info.foot_bodies[i]))
        foot_v = jac @ qvel
        contact = data.sensordata[self._touch:self._touch + 4] > prm.contact_n
        self.contact = contact
        gait = self.gait

        # -- gait state ---------------------------------------------------------------------------
        t_run = t - self.t0
        if not gait.running and t_run >= prm.stand_s and not self.reached_goal:
            gait.start(t, feet)
        for i in gait.update(t, feet, contact):
            cp = feet[i].copy()
            cp[2] -= info.foot_radius_m
            plane.touchdown(i, cp)
        plane.step(dt)
        normal = plane.normal()

        # -- navigation ---------------------------------------------------------------------------
        yaw = math.atan2(rot[1, 0], rot[0, 0])
        speed = 0.0
        yaw_rate = 0.0
        if gait.running:
            ramp = min(1.0, (t_run - prm.stand_s) / prm.ramp_s)
            goal = self.route[self.wp_index]
            d = goal - pos[0:2]
            dist = math.hypot(d[0], d[1])
            while dist < prm.waypoint_tol_m and self.wp_index < len(self.route) - 1:
                self.wp_index += 1
                d = self.route[self.wp_index] - pos[0:2]
                dist = math.hypot(d[0], d[1])
            if dist < prm.waypoint_tol_m and self.wp_index == len(self.route) - 1:
                self.reached_goal = True
            if not self.reached_goal:
                err = _wrap(math.atan2(d[1], d[0]) - self.yaw_ref)
                yaw_rate = max(-prm.yaw_rate_max, min(prm.yaw_rate_max, prm.yaw_gain * err))
                speed = self.speed * ramp * max(0.0, math.cos(err)) * min(1.0, dist / 0.3)
        self.yaw_ref += yaw_rate * dt
        self.yaw_ref = yaw + max(-0.3, min(0.3, _wrap(self.yaw_ref - yaw)))
        cy, sy = math.cos(self.yaw_ref), math.sin(self.yaw_ref)
        a, b, _ = plane.coef
        slope_f = a * cy + b * sy
        slope_l = -a * sy + b * cy
        v_ref = np.array([speed * cy, speed * sy, speed * slope_f])
        p_ref = self.p_ref
        p_ref[0:2] += v_ref[0:2] * dt
        e = p_ref[0:2] - pos[0:2]
        en = math.hypot(e[0], e[1])
        if en > prm.pos_err_max_m:
            p_ref[0:2] = pos[0:2] + e * (prm.pos_err_max_m / en)
        h = prm.height_m if prm.height_m is not None else info.stand_height_m
        z_target = plane.height(pos[0], pos[1]) + h / normal[2]
        if t_run < prm.stand_s:  # rise smoothly from the spawn height
            z_target = self.z0 + (z_target - self.z0) * min(1.0, t_run / (0.5 * prm.stand_s))
        p_ref[2] = z_target

        # -- body wrench --------------------------------------------------------------------------
        force = self.kp_lin * (p_ref - pos) + self.kd_lin * (v_ref - vel)
        force[2] += self.mass * self.g
        q_des = _quat_zyx(self.yaw_ref, -prm.tilt_gain * math.atan(slope_f),
                          prm.tilt_gain * math.atan(slope_l))
        err_b = np.zeros(3)
        mujoco.mju_subQuat(err_b, q_des, qpos[3:7])
        inertia_w = rot @ info.inertia_b @ rot.T
        acc_rot = prm.kp_rot * (rot @ err_b) + prm.kd_rot * (np.array([0.0, 0.0, yaw_rate]) - omega)
        torque = inertia_w @ acc_rot
        wrench = np.concatenate((force, torque))

        # -- stance forces ------------------------------------------------------------------------
        stance = tuple(not leg.swing for leg in gait.legs)
        com = data.subtree_com[info.base_body]
        r = feet - com
        r -= info.foot_radius_m * normal
        f = self.qp.solve(r, wrench, stance, normal)
        self.forces = f

        # -- swing legs ---------------------------------------------------------------------------
        cmd = -f
        bias_mask = np.zeros((4, 1))
        p_des = self.foot_p_des_b
        v_des = self.foot_v_des_b
        v_xy = vel[0:2]
        for i, leg in enumerate(gait.legs):
            if not leg.swing:
                p_des[i] = rot.T @ (leg.p_touch - pos)
                v_des[i] = np.nan
                continue
            s = (t - leg.t_lift) / gait.t_swing
            nom = self._nominal_b[i]
            nom_xy = pos[0:2] + np.array([cy * nom[0] - sy * nom[1], sy * nom[0] + cy * nom[1]])
            t_rem = max(0.0, 1.0 - s) * gait.t_swing
            tgt = self._swing_targets[i]
            if s < 0.9:
                # yaw rate: the nominal point rotates with the body during the remaining time
                turn = yaw_rate * (t_rem + 0.5 * gait.t_stance)
                rx, ry = nom_xy[0] - pos[0], nom_xy[1] - pos[1]
                tgt[0] = (nom_xy[0] + v_ref[0] * (t_rem + 0.5 * gait.t_stance)
                          + prm.k_capture * (v_xy[0] - v_ref[0]) - turn * ry)
                tgt[1] = (nom_xy[1] + v_ref[1] * (t_rem + 0.5 * gait.t_stance)
                          + prm.k_capture * (v_xy[1] - v_ref[1]) + turn * rx)
                tgt[2] = plane.height(tgt[0], tgt[1]) + info.foot_radius_m / normal[2]
            late = max(0.0, t - leg.t_lift - gait.t_swing)
            pd, vd = cycloid(leg.p_lift, tgt, prm.swing_height_m, min(s, 1.0), gait.t_swing, late)
            cmd[i] = prm.kp_swing * (pd - feet[i]) + prm.kd_swing * (vd - foot_v[i])
            bias_mask[i] = 1.0
            pb = rot.T @ (pd - pos)
            p_des[i] = pb
            vb = rot.T @ (vd - vel)
            v_des[i, 0] = vb[0] - (w_b[1] * pb[2] - w_b[2] * pb[1])
            v_des[i, 1] = vb[1] - (w_b[2] * pb[0] - w_b[0] * pb[2])
            v_des[i, 2] = vb[2] - (w_b[0] * pb[1] - w_b[1] * pb[0])

        # -- joint torques ------------------------------------------------------------------------
        jl = jac[self._leg_idx]  # (4, 3, 3): foot rows x leg dofs
        tau = (jl.transpose(0, 2, 1) @ cmd[:, :, None])[:, :, 0]
        tau += bias_mask * data.qfrc_bias[self._bias_idx]
        np.minimum(tau, self._tau_max, out=tau)
        np.maximum(tau, self._tau_min, out=tau)
        self.tau = tau
        data.ctrl[self._act] = tau.ravel()
