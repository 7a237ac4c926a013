"""The static GIA margins of a robot's standing posture, and the postures that would give other margins:
the computation behind docs/RESULTS.md's comparison of our GIIM/GIAM with the paper's Table I.

Standing on level ground with the GIA straight down (|a| = g), the binding face of the stability
polyhedron is the one through the nearest support edge, at horizontal distance d from the CoM and the CoM
at height h above the contacts: GIIM = atan(d / h) and GIAM = g·sin(GIIM). A GIIM θ therefore needs
d / h = tan θ: at the robot's own foot spacing a CoM height of d / tan θ, at its own CoM height a foot
spacing of h·tan θ.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from agent.estimators.stability import gia_margins
from sim_fleet.world import build_world


def stand_margins(robot: str, gravity_mps2: float) -> dict[str, Any]:
    """The robot's stand posture (all four feet down, level ground): geometry and margins."""
    _, info = build_world(robot, gravity=gravity_mps2)
    contacts = info.foot_stand_b.copy()
    contacts[:, 2] -= info.foot_radius_m
    com = info.com_offset_b
    giim, giam = gia_margins(contacts, com, np.array([0.0, 0.0, -gravity_mps2]))
    h = float(com[2] - contacts[:, 2].mean())
    half_w = float(np.min(np.abs(contacts[:, 1] - com[1])))
    half_l = float(np.min(np.abs(contacts[:, 0] - com[0])))
    return {"robot": robot, "com_height_m": h, "half_width_m": half_w, "half_length_m": half_l,
            "giim_rad": giim, "giam_mps2": giam, "atan_half_width_over_height_rad": math.atan(half_w / h),
            "atan_half_length_over_height_rad": math.atan(half_l / h)}


def posture_for(giim_rad: float, stand: dict[str, Any]) -> dict[str, float]:
    """What the posture would have to be for a static GIIM of ``giim_rad``."""
    ratio = math.tan(giim_rad)
    return {"edge_over_height": ratio, "com_height_at_our_width_m": stand["half_width_m"] / ratio,
            "half_width_at_our_height_m": stand["com_height_m"] * ratio}
