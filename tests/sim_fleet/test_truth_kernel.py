"""The truth probe's compiled kernel (sim_fleet.truth_kernel) against its plain-Python reference: on the
same MuJoCo states both fill every field of every row bit for bit (a trot across a low-friction patch,
so stances, slips, chattering contacts and the causal label's edges all occur; a sliding ball)."""

from __future__ import annotations

from dataclasses import fields
from types import SimpleNamespace
from typing import cast

import mujoco
import numpy as np

from sim_fleet.robots.info import RobotInfo
from sim_fleet.scout import SimScout
from sim_fleet.terrains.base import FrictionPatch
from sim_fleet.terrains.registry import make_terrain
from sim_fleet.truth import TruthBatch, TruthProbe, concat, label_slips

PROBE_FIELDS = [f.name for f in fields(TruthBatch) if not f.name.startswith("base_")]
"""What the probe fills (the base pose is the scout's copy of the state, not the probe's)."""


def _assert_same(got: TruthBatch, want: TruthBatch) -> None:
    for name in PROBE_FIELDS:
        a, b = getattr(got, name), getattr(want, name)
        assert a.dtype == b.dtype and a.shape == b.shape, name
        assert np.array_equal(a, b, equal_nan=a.dtype.kind == "f"), name
        if a.dtype.kind == "f":
            assert np.array_equal(np.signbit(a), np.signbit(b)), name


def test_compiled_probe_equals_the_reference_on_a_slipping_trot() -> None:
    patch = FrictionPatch(-6.6, -1.0, -5.0, 1.0, mu=0.1)
    terrain = make_terrain("flat", patches=[patch])
    scout = SimScout(terrain=terrain, route=terrain.route("direct"))
    assert scout.truth_probe.compiled
    reference = TruthProbe(scout.model, scout.info, compiled=False)
    got: list[TruthBatch] = []
    want: list[TruthBatch] = []
    measure = scout.truth_probe.measure

    def both(data: mujoco.MjData, out: TruthBatch, k: int, t: float) -> None:
        measure(data, out, k, t)
        if k == 0:
            want.append(TruthBatch.empty(len(out)))
        reference.measure(data, want[-1], k, t)

    scout.truth_probe.measure = both  # type: ignore[method-assign]
    for _ in range(45):  # 9 s: the stand, then the trot onto the patch (a stance slides past 2 cm)
        got.append(scout.step_batch(0.2)[1])
    g, w = concat(got), concat(want)
    _assert_same(g, w)
    assert g.slip.any() and (~g.in_contact).any() and (g.normal_force > 0).any()
    assert label_slips(g.t, g.in_contact, g.cone_usage, g.slip_speed).any()


def test_compiled_probe_equals_the_reference_on_a_sliding_ball() -> None:
    """No contact at all in the first rows (the ball dropped from above), then sliding and hopping."""
    spec = mujoco.MjSpec()
    spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_PLANE, size=[5, 5, 0.1], friction=[0.1, 0.0, 0.0])
    body = spec.worldbody.add_body(name="ball", pos=[0.0, 0.0, 0.08])
    body.add_freejoint()
    body.add_geom(name="ball", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.05, 0, 0], mass=1.0,
                  friction=[0.1, 0.0, 0.0])
    model = spec.compile()
    data = mujoco.MjData(model)
    data.qvel[0] = 0.5
    ball = model.body("ball").id
    info = cast(RobotInfo, SimpleNamespace(foot_geoms=np.array([model.geom("ball").id] * 4),
                                           foot_bodies=np.array([ball] * 4), base_body=ball))
    fast, ref = TruthProbe(model, info), TruthProbe(model, info, compiled=False)
    n = 400
    got, want = TruthBatch.empty(n), TruthBatch.empty(n)
    for k in range(n):
        t = float(data.time)
        mujoco.mj_step(model, data)
        fast.measure(data, got, k, t)
        ref.measure(data, want, k, t)
    _assert_same(got, want)
    assert not got.in_contact[:5, 3].any() and got.in_contact[:, 3].any()
