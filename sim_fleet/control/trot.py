"""Waypoint-following trot for the simulated scouts (robot-agnostic): the parts, wired per tick.

One ``TrotController.compute(estimate, sensors)`` per control tick returns the 12 joint torques (in the
sensors' joint order, pinocchio's). The controller sees what a robot's controller sees: the state
estimate (``BaseEstimate``) and the sensor readings (``SensorReadings``); it never reads the simulator.
Feet, foot Jacobians, the CoM and the swing legs' bias torques come from pinocchio at the estimate
(``kinematics.WholeBodyKinematics``). It exposes the desired foot positions / velocities in the base
frame (NaN where undefined) for the ProprioFrames, computed from those estimated quantities only.

- gait (``gait.TrotSchedule``): 1 s stand first, then trot; speed ramped in over 1 s;
- navigation (``navigation.Navigator``): heading toward the next waypoint, velocity and height projected
  on the terrain plane estimated from the last touchdowns (``plane.PlaneEstimate``);
- body wrench (``wrench.BodyWrench``): PD on the base pose, pitch / roll a fraction of the plane's;
- stance (``stance.BalanceQP``): single-rigid-body force QP, τ = -Jᵀ f;
- swing (``swing.SwingLegs``): cycloid tracked by Cartesian impedance through the leg Jacobian plus
  the leg's bias torques.

All numbers are in ``params.TrotParams`` (nominal 25 kg, 0.5 m legs; scaled per robot).
"""

from __future__ import annotations

import math

import numpy as np

from sim_fleet.control.gait import TrotSchedule
from sim_fleet.control.kinematics import LegKinematics, WholeBodyKinematics
from sim_fleet.control.navigation import Navigator
from sim_fleet.control.params import TrotParams
from sim_fleet.control.plane import PlaneEstimate
from sim_fleet.control.stance import BalanceQP
from sim_fleet.control.state import BaseEstimate, BodyState, SensorReadings
from sim_fleet.control.swing import SwingLegs
from sim_fleet.control.wrench import BodyWrench
from sim_fleet.robots.info import RobotInfo
from sim_fleet.robots.spec import TIMESTEP_S

DT_MIN_S = 1e-6
"""Guard for two ticks at the same time (a reset): the filters never divide by zero."""


class TrotController:
    """Trot along ``route`` (list of (x, y), world) at ``speed_mps`` (horizontal).

    ``info`` gives the robot's static numbers (mass, inertia, stand posture, torque limits);
    ``control_dt_s`` is the tick period assumed on the first tick (later ones use the clock).
    """

    def __init__(
        self,
        info: RobotInfo,
        route: list[tuple[float, float]],
        speed_mps: float = 0.2,
        params: TrotParams | None = None,
        control_dt_s: float = TIMESTEP_S,
    ) -> None:
        self.info = info
        self.p = (params or TrotParams()).scaled(info)
        self.route = [np.asarray(w, dtype=float) for w in route]
        self.speed = speed_mps
        self.control_dt_s = control_dt_s
        p = self.p
        self.kinematics = WholeBodyKinematics(info.name, info.gravity)
        self.wrench = BodyWrench(p, info.mass_kg, info.gravity, info.inertia_b)
        self.qp = BalanceQP(mu=p.mu, f_min=p.f_min_n, f_max=p.f_max_n)
        self.gait = TrotSchedule(p.period_s, p.duty, p.early_frac)
        self.swing = SwingLegs(p, info.foot_stand_b.copy(), info.foot_radius_m)
        self._tau_max = info.tau_max.copy()
        self._tau_min = -info.tau_max
        self._joint_of_leg = self.kinematics.leg_joint.ravel()  # (leg, part) -> index in the 12 joints
        self.contact = np.zeros(4, dtype=bool)
        self.forces = np.zeros((4, 3))
        self.tau = np.zeros((4, 3))
        self.nav: Navigator | None = None
        self.plane: PlaneEstimate | None = None
        self._t0 = 0.0
        self._t_last: float | None = None

    @property
    def joint_names(self) -> tuple[str, ...]:
        """Order of the joints in ``SensorReadings`` and in the returned torques (pinocchio's)."""
        return self.kinematics.joint_names

    @property
    def gait_period(self) -> float:
        """s, the trot cycle of this robot (the frames carry it for the CoT window)."""
        return self.p.period_s

    @property
    def foot_p_des_b(self) -> np.ndarray:
        """(4, 3) desired foot centres, base frame (a stance foot: its touchdown point)."""
        return self.swing.p_des_b

    @property
    def foot_v_des_b(self) -> np.ndarray:
        """(4, 3) desired foot velocities relative to the base, base frame (NaN in stance)."""
        return self.swing.v_des_b

    @property
    def reached_goal(self) -> bool:
        """Within ``waypoint_tol_m`` of the last waypoint (the scout stops there)."""
        return self.nav is not None and self.nav.reached_goal

    @property
    def wp_index(self) -> int:
        """Index of the waypoint being walked to."""
        return 0 if self.nav is None else self.nav.wp_index

    def set_route(self, route: list[tuple[float, float]]) -> None:
        """Walk ``route`` from now on (an exploring scout's new task; ``navigation.Navigator.set_route``):
        joined past its point nearest the base, the gait and the references carry on."""
        self.route = [np.asarray(w, dtype=float) for w in route]
        if self.nav is not None:
            self.nav.set_route(self.route)

    def _start(self, state: BodyState) -> tuple[Navigator, PlaneEstimate]:
        """First tick: the plane through the feet, the references at the current (estimated) pose."""
        info = self.info
        contacts = state.feet.copy()
        contacts[:, 2] -= info.foot_radius_m
        self.plane = PlaneEstimate(contacts, self.p.plane_tau_s)
        height_m = self.p.height_m if self.p.height_m is not None else info.stand_height_m
        self.nav = Navigator(self.route, self.speed, self.p, height_m, state.pos, state.yaw_rad)
        for i, leg in enumerate(self.gait.legs):
            leg.p_touch = state.feet[i].copy()
        return self.nav, self.plane

    def _body_state(self, est: BaseEstimate, sensors: SensorReadings, kin: LegKinematics) -> BodyState:
        """The state the controller acts on: the estimate, the sensors and the kinematics at the estimate."""
        t = float(sensors.t_s)
        if self._t_last is None:
            self._t0 = t
        dt = self.control_dt_s if self._t_last is None else max(t - self._t_last, DT_MIN_S)
        self._t_last = t
        rot, qx = kin.rot, est.quat_xyzw
        w_b = np.asarray(est.w_b_radps, dtype=float)
        return BodyState(
            t_s=t, dt_s=dt, t_run_s=t - self._t0, pos=np.asarray(est.pos_m, dtype=float),
            quat=np.array([qx[3], qx[0], qx[1], qx[2]], dtype=float), rot=rot,
            vel=np.asarray(est.vel_mps, dtype=float), w_b=w_b, omega=rot @ w_b,
            yaw_rad=math.atan2(rot[1, 0], rot[0, 0]), feet=kin.feet, foot_v=kin.foot_v,
            contact=np.asarray(sensors.contact, dtype=bool),
        )

    def _update_gait(self, state: BodyState, plane: PlaneEstimate) -> None:
        """Start trotting after the stand (unless at the goal); touchdowns refit the plane."""
        gait = self.gait
        if not gait.running and state.t_run_s >= self.p.stand_s and not self.reached_goal:
            gait.start(state.t_s, state.feet)
        for i in gait.update(state.t_s, state.feet, state.contact):
            cp = state.feet[i].copy()
            cp[2] -= self.info.foot_radius_m
            plane.touchdown(i, cp)
        plane.step(state.dt_s)

    def _stance_forces(self, state: BodyState, com: np.ndarray, wrench: np.ndarray,
                       normal: np.ndarray) -> np.ndarray:
        """Ground forces (4, 3) on the stance feet that best produce ``wrench`` about the CoM."""
        stance = tuple(not leg.swing for leg in self.gait.legs)
        r = state.feet - com
        r -= self.info.foot_radius_m * normal  # to the contact points
        return self.qp.solve(r, wrench, stance, normal)

    def _torques(self, kin: LegKinematics, cmd: np.ndarray, swinging: np.ndarray) -> np.ndarray:
        """Foot forces to joint torques (Jᵀ, plus the bias torques of the swing legs), clipped; returned
        in the sensors' joint order."""
        tau = (kin.jac_leg.transpose(0, 2, 1) @ cmd[:, :, None])[:, :, 0]
        tau += swinging * kin.bias_leg
        np.minimum(tau, self._tau_max, out=tau)
        np.maximum(tau, self._tau_min, out=tau)
        self.tau = tau
        out = np.empty(12)
        out[self._joint_of_leg] = tau.ravel()
        return out

    def compute(self, estimate: BaseEstimate, sensors: SensorReadings) -> np.ndarray:
        """One control tick: the 12 joint torques (N·m, ``joint_names`` order; see the module docstring)."""
        kin = self.kinematics.evaluate(estimate, sensors)
        state = self._body_state(estimate, sensors, kin)
        nav, plane = self._start(state) if self.nav is None or self.plane is None else (self.nav, self.plane)
        self.contact = state.contact
        self._update_gait(state, plane)
        normal = plane.normal()
        ref = nav.update(state, self.gait.running, plane, normal)
        wrench = self.wrench.compute(state, ref)
        self.forces = self._stance_forces(state, kin.com, wrench, normal)
        cmd = -self.forces  # a stance foot pushes the ground with -f
        swinging = self.swing.command(state, ref, self.gait, plane, normal, cmd)
        return self._torques(kin, cmd, swinging)
