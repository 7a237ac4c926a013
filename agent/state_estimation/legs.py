"""What each leg says about the base, per frame: the contact point relative to the base and the base
velocity implied by a foot at rest, both in the mission frame.

The foot of the example-robot-data quadrupeds is a sphere of radius r whose centre is the foot frame.
In stance the sphere **rolls**: the foot's *material* point at the contact is at rest, the geometric
contact point (one radius below the centre along the ground normal, the world z here) advances over the
ground at ``ω_foot × r·ẑ``. So, with ``x = foot_b(q)``, ``ẋ = J(q)·qd`` (leg-only) and ω the base rate:

    contact - p          = R·x - r·ẑ
    v (foot material 0)  = ω_foot,w × r·ẑ - R·(ẋ + ω × x),   ω_foot,w = R·(ω + ω_leg)
    d(contact)/dt        = ω_foot,w × r·ẑ

The ``point`` model takes the foot frame itself as a fixed contact (r = 0, no rolling): over a stride
the shank turns by ~0.2 rad, so a 2.65 cm sphere rolls ~5 mm per 8 cm step, a drift of several % of the
distance. All maths is elementwise over the batch (same bits whatever the batch size).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from agent.estimators.stability import cross3
from agent.kinematics import KinematicsBatch, RobotModel
from agent.state_estimation.attitude import rotate

FloatArray = npt.NDArray[np.float64]
FootModel = Literal["rolling", "point"]


@dataclass(frozen=True)
class FootKinematics:
    """Leg-only foot kinematics of N frames in the base frame (base at identity and at rest), (N, 4, 3)."""

    foot_p_base_m: FloatArray  # foot frame = sphere centre
    foot_v_base_mps: FloatArray  # J(q)·qd
    foot_w_base_rps: FloatArray  # the foot link's angular velocity


def foot_kinematics(robot: RobotModel, q_joints: FloatArray, qd_joints: FloatArray) -> FootKinematics:
    """The feet only, per frame: ``forwardKinematics(q, v)`` then the four foot frames.

    The same pinocchio quantities as :meth:`RobotModel.evaluate` (bit for bit) without the centre of
    mass and the other frames' placements, which the estimator does not need: about 25 % cheaper, and
    the kinematics is a third of the estimator's time.
    """
    n = len(q_joints)
    model, data = robot.model, robot.data
    q_all = np.zeros((n, model.nq))
    q_all[:, 6] = 1.0  # identity quaternion, pinocchio order (x, y, z, w)
    q_all[:, 7:] = q_joints
    v_all = np.zeros((n, model.nv))
    v_all[:, 6:] = qd_joints
    p, v, w = np.empty((n, 4, 3)), np.empty((n, 4, 3)), np.empty((n, 4, 3))
    fk, placement, velocity, lwa = (
        pin.forwardKinematics, pin.updateFramePlacement, pin.getFrameVelocity, pin.LOCAL_WORLD_ALIGNED,
    )
    fids = robot.foot_frame_ids
    for i in range(n):
        fk(model, data, q_all[i], v_all[i])
        for j, fid in enumerate(fids):
            p[i, j] = placement(model, data, fid).translation
            motion = velocity(model, data, fid, lwa)
            v[i, j] = motion.linear
            w[i, j] = motion.angular
    return FootKinematics(p, v, w)


@dataclass(frozen=True)
class LegMeasurements:
    """Per frame and foot (N, 4, 3), mission frame."""

    rel_p_w_m: FloatArray  # contact point minus base position
    base_v_w_mps: FloatArray  # base velocity if the foot material at the contact is at rest
    contact_v_w_mps: FloatArray  # rolling advance of the contact point over the ground (0 for ``point``)
    foot_w_w_rps: FloatArray  # the foot link's angular velocity (for the ground-normal correction)


def leg_measurements(
    kin: FootKinematics | KinematicsBatch,
    world_R_base: FloatArray,
    omega_b_rps: FloatArray,
    foot_radius_m: FloatArray,
    model: FootModel = "rolling",
) -> LegMeasurements:
    """The leg measurements of N frames (see the module docstring)."""
    x = kin.foot_p_base_m
    w = omega_b_rps[:, None, :]
    # One rotation of every base-frame vector at once (the per-call cost matters for 1-frame batches).
    stacked = np.concatenate([x, kin.foot_v_base_mps + cross3(w, x), w + kin.foot_w_base_rps], axis=1)
    rotated = rotate(world_R_base, stacked)
    rel, centre_rel_v_w, w_foot = rotated[:, 0:4], rotated[:, 4:8], rotated[:, 8:12]
    if model == "point":
        return LegMeasurements(rel, -centre_rel_v_w, np.zeros_like(rel), w_foot)
    r = foot_radius_m[None, :]
    rel[..., 2] -= r
    roll = np.zeros_like(rel)
    roll[..., 0] = r * w_foot[..., 1]  # ω × ẑ = (ω_y, -ω_x, 0)
    roll[..., 1] = -r * w_foot[..., 0]
    return LegMeasurements(rel, roll - centre_rel_v_w, roll, w_foot)


__all__ = ["FootKinematics", "FootModel", "LegMeasurements", "foot_kinematics", "leg_measurements"]
