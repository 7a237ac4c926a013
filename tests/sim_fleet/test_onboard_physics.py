"""Static friction holds a stance foot: with the world's noslip pass (``sim_fleet.world``) a loaded foot
on flat ground creeps less than with MuJoCo's soft friction alone (the creep that leg odometry cannot tell
from body motion), and the world carries the option. A real MuJoCo world and controller, 4 s per run.
The world's stiffer contact spring (``CONTACT_SOLREF``) is on every geom (the contact's parameters are
the higher-priority geom's)."""

from __future__ import annotations

import numpy as np

from sim_fleet.scout import SimScout
from sim_fleet.truth import concat, truth_stances
from sim_fleet.world import CONTACT_SOLREF, NOSLIP_ITERATIONS

WALK_S = 4.0
STAND_S = 1.2  # stances starting before this belong to the initial stand and its first step


def _median_creep_m(noslip_iterations: int | None) -> float:
    """Median slide (m) of the walking stances on flat ground; ``None`` keeps the world's setting."""
    scout = SimScout(robot="laikago", terrain=None, route=[(0.0, 0.0), (5.0, 0.0)], seed=2)
    if noslip_iterations is not None:
        scout.model.opt.noslip_iterations = noslip_iterations
    truth = concat([scout.step_batch(0.1)[1] for _ in range(round(WALK_S / 0.1))])
    assert not scout.fallen
    stances = truth_stances(truth.t, truth.in_contact, truth.sole_speed)
    walking = stances.t_start_s >= STAND_S
    assert walking.sum() >= 10
    return float(np.median(stances.slide_m[walking]))


def test_the_world_holds_stance_feet_with_the_noslip_pass() -> None:
    assert NOSLIP_ITERATIONS > 0
    model = SimScout(terrain=None).model
    assert model.opt.noslip_iterations == NOSLIP_ITERATIONS
    assert np.array_equal(model.geom_solref, np.tile(CONTACT_SOLREF, (model.ngeom, 1)))
    held, soft = _median_creep_m(None), _median_creep_m(0)
    assert held < 2e-3, held
    assert held < 0.75 * soft, (held, soft)
