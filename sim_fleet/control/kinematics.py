"""The robot's kinematics and leg dynamics at the state estimate, with pinocchio (never the simulator).

The controller needs, each tick, what the simulator used to hand it: the feet, their velocities and
Jacobians, the centre of mass and the swing legs' bias torques. A robot computes them from its model at
its *estimated* state, so this module does: pinocchio on the very URDF MuJoCo compiles (the robot spec
builds from ``agent.kinematics.urdf_path_of``), evaluated at the free-flyer configuration

    q = [p, quat (x, y, z, w), joints],   v = [world_R_baseᵀ v_world, ω_base, joint rates]

(pinocchio's free-flyer velocity is expressed in the base frame; the estimate's linear velocity is in
the mission frame). One pass of forward kinematics, the joint Jacobians, the CoM and one RNEA: ~10 µs.

The bias torques are RNEA's at the base acceleration that is zero *in the world frame*: pinocchio's
free-flyer acceleration is the derivative of the base-frame velocity, so "no acceleration" there would
mean a base whose velocity turns with it; the world-frame choice is the assumption a swing leg's
feed-forward should make (a base moving steadily) and is what MuJoCo's ``qfrc_bias`` means.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from agent.kinematics import urdf_path_of
from schemas.limits import FEET
from sim_fleet.control.state import BaseEstimate, SensorReadings
from sim_fleet.robots.spec import LEG_PARTS, ROBOTS

_BASE_JOINT = 1
"""Pinocchio's joint 0 is the universe; joint 1 the free flyer (the base)."""
_N_BASE_DOF = 6


@dataclass(frozen=True)
class LegKinematics:
    """One tick's kinematics at the estimate, world frame, legs FL, FR, RL, RR (arrays owned: a new
    value each tick)."""

    rot: np.ndarray  # (3, 3) world_R_base of the (normalised) estimate
    feet: np.ndarray  # (4, 3) foot centres (the foot frames)
    foot_v: np.ndarray  # (4, 3) foot centre velocities
    jac_leg: np.ndarray  # (4, 3, 3) foot position rows × the leg's hip, thigh, calf joints
    com: np.ndarray  # (3,) whole-body centre of mass
    bias_leg: np.ndarray  # (4, 3) N·m, gravity + Coriolis torques of each leg's joints


class WholeBodyKinematics:
    """Pinocchio model of robot ``robot`` under gravity ``gravity_mps2`` (m/s², downward)."""

    def __init__(self, robot: str, gravity_mps2: float) -> None:
        consts = ROBOTS[robot]
        model = pin.buildModelFromUrdf(str(urdf_path_of(robot)), pin.JointModelFreeFlyer())
        model.gravity.linear = np.array([0.0, 0.0, -gravity_mps2])
        self.model = model
        self.data = model.createData()
        self.joint_names: tuple[str, ...] = tuple(model.names[2:])
        """The 12 joints in pinocchio's order: the order of ``SensorReadings`` and of the torques."""
        self.leg_joint = np.array([[self.joint_names.index(consts.joint_name(f, p)) for p in LEG_PARTS]
                                   for f in FEET])
        """(4, 3) index, in the 12 joints, of each leg's hip, thigh and calf."""
        self.foot_frames = tuple(int(model.getFrameId(consts.foot_body(f), pin.BODY)) for f in FEET)
        if any(fid >= model.nframes for fid in self.foot_frames):
            raise ValueError(f"{robot}: foot frames {[consts.foot_body(f) for f in FEET]} not all in the URDF")
        self._leg_cols = _N_BASE_DOF + self.leg_joint
        self._leg_rows = (np.arange(4)[:, None, None], np.arange(3)[None, :, None], self._leg_cols[:, None, :])
        # the same (4, 3, 3) selection as flat indices into the (4, 3, nv) Jacobians: one take, no fancy indexing
        self._leg_flat = np.ravel_multi_index(np.broadcast_arrays(*self._leg_rows), (4, 3, model.nv))
        self._oMi, self._oMf = self.data.oMi, self.data.oMf  # proxies fetched once: each fetch costs
        self._q = pin.neutral(model)
        self._v = np.zeros(model.nv)
        self._a = np.zeros(model.nv)
        self._jac = np.zeros((4, 3, model.nv))

    def _configuration(self, est: BaseEstimate, sensors: SensorReadings) -> None:
        """Fill q and v (the estimate's quaternion normalised: pinocchio assumes a unit one)."""
        q, v = self._q, self._v
        quat = np.asarray(est.quat_xyzw, dtype=float)
        q[0:3] = est.pos_m
        q[3:7] = quat / math.sqrt(float(quat @ quat))
        q[7:] = sensors.q_rad
        v[3:6] = est.w_b_radps
        v[6:] = sensors.qd_radps

    def _world_steady_base(self) -> None:
        """Base acceleration of the bias: zero in the world frame, i.e. -ω × v in pinocchio's base-frame
        coordinates (module docstring). Scalar maths: numpy's cross costs tens of µs on 3-vectors."""
        wx, wy, wz = self._v[3:6].tolist()
        vx, vy, vz = self._v[0:3].tolist()
        a = self._a
        a[0] = wz * vy - wy * vz
        a[1] = wx * vz - wz * vx
        a[2] = wy * vx - wx * vy

    def evaluate(self, est: BaseEstimate, sensors: SensorReadings) -> LegKinematics:
        """Feet, foot velocities and Jacobians, CoM and leg bias torques at the estimate."""
        model, data, q, v = self.model, self.data, self._q, self._v
        self._configuration(est, sensors)
        pin.forwardKinematics(model, data, q)
        rot = self._oMi[_BASE_JOINT].rotation.copy()  # a view into pinocchio's data otherwise
        v[0:3] = rot.T @ est.vel_mps
        pin.computeJointJacobians(model, data)
        pin.updateFramePlacements(model, data)
        jac, o_m_f = self._jac, self._oMf
        lwa = pin.LOCAL_WORLD_ALIGNED
        feet = np.empty((4, 3))
        for i, fid in enumerate(self.foot_frames):
            jac[i] = pin.getFrameJacobian(model, data, fid, lwa)[0:3]
            feet[i] = o_m_f[fid].translation
        com = pin.centerOfMass(model, data, pin.KinematicLevel.POSITION, False).copy()
        self._world_steady_base()
        bias = pin.rnea(model, data, q, v, self._a)
        return LegKinematics(rot=rot, feet=feet, foot_v=jac @ v, jac_leg=jac.take(self._leg_flat), com=com,
                             bias_leg=bias[self._leg_cols])
