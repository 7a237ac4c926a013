"""One scout's world: its robot spec with a terrain (or a flat plane) in the worldbody, compiled.

The only module that joins ``robots`` and ``terrains``: each of those stays ignorant of the other.
"""

from __future__ import annotations

import mujoco

from sim_fleet.robots.info import RobotInfo
from sim_fleet.robots.spec import LUNAR_G, make_robot_spec
from sim_fleet.terrains.base import Terrain
from sim_fleet.terrains.mjspec import ROLLING_FRICTION, TORSIONAL_FRICTION, add_terrain_to_spec

NOSLIP_ITERATIONS = 10
"""Iterations of MuJoCo's noslip post-solver (``opt.noslip_iterations``; MuJoCo's default 0 is off).

Why: MuJoCo's contacts are soft in the tangential direction too, so a loaded stance foot that static
friction should hold creeps instead: 3.7 mm a stance (median) on ``lunar:7`` and 2.3 mm on flat ground
(laikago, 500 Hz, the material point's slide of ``sim_fleet.truth``), which leg odometry cannot tell
from body motion (0.56 m of xy drift in 60 s on ``lunar:7``). The noslip pass re-solves the friction
rows without the softness, inside the same friction cone: the creep halves (1.4 mm on ``lunar:7``, 1.25
mm on flat ground, with 10 iterations as with 30), while a foot beyond the cone still slides (on a
μ = 0.1 patch the median slide stays 41-42 mm a stance). Cost: within the noise of a loaded machine
(436 vs 444 µs a step). Measured 2026-12-17, docs/estimation.md "Contact physics"."""
CONTACT_SOLREF = (0.01, 1.0)
"""Every geom's contact ``solref`` (time constant s, damping ratio); MuJoCo's default is (0.02, 1).

Why: with the default spring a walking laikago's feet sink 1.2 mm into the ground (0.5 mm standing) and
rise back out at up to 4 cm/s in the 50-100 ms after a touchdown: a foot moving while the estimator
holds it still, a 3.6 mm/s downward bias of the legs' base velocity on flat ground (the height drift).
With 10 ms the feet sink 0.42 mm walking (0.17 mm standing) and the flat-ground bias is 0.02 mm/s; the
creep halves again (median 0.68 mm a stance on flat ground). 5 ms (0.09 mm, 0.06 mm/s) was stiffer
than needed and made the harder touchdowns slide on μ 0.9 ground (3 slips over 2 cm on ``ramp:20``'s
slope where ``tests/sim_fleet/test_slip_physics.py`` allows 1)."""


def add_flat_ground(spec: mujoco.MjSpec, friction: float = 0.8) -> None:
    """A plain plane at z = 0 (used when no terrain object is given)."""
    spec.worldbody.add_geom(name="ground", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[50, 50, 0.1],
                            friction=[friction, TORSIONAL_FRICTION, ROLLING_FRICTION])


def make_world_spec(
    name: str = "laikago",
    terrain: Terrain | None = None,
    gravity: float = LUNAR_G,
    friction: float = 0.8,
) -> mujoco.MjSpec:
    """Robot + terrain in one spec (the terrain's geoms go into the robot spec's worldbody).

    ``friction`` is the feet's μ and the ground's where the terrain has no friction field; with a field
    the ground tiles' contact priority makes each contact take the tile's μ (``terrains.mjspec``)."""
    spec = make_robot_spec(name, gravity=gravity, foot_friction=friction)
    spec.option.noslip_iterations = NOSLIP_ITERATIONS
    if terrain is None:
        add_flat_ground(spec, friction)
    else:
        add_terrain_to_spec(terrain, spec, friction=friction)
    for geom in spec.geoms:  # priority picks one geom's parameters per contact: every geom gets them
        geom.solref = list(CONTACT_SOLREF)
    return spec


def build_world(
    name: str = "laikago",
    terrain: Terrain | None = None,
    gravity: float = LUNAR_G,
    friction: float = 0.8,
) -> tuple[mujoco.MjModel, RobotInfo]:
    """Compile robot + terrain; return the model and its ``RobotInfo``."""
    model = make_world_spec(name, terrain, gravity, friction).compile()
    return model, RobotInfo.from_model(model, name)
