"""Simulated scouts: walking, determinism, frames on the wire, slip ground truth, smoke over robots."""

from __future__ import annotations

import math

import numpy as np
import pytest

from schemas.codec import decode, encode
from schemas.messages import ProprioFrames
from sim_fleet.robots.spec import ROBOTS
from sim_fleet.scout import SimScout
from sim_fleet.terrains.base import FrictionPatch
from sim_fleet.terrains.registry import TERRAINS, make_terrain
from sim_fleet.truth import TruthBatch, concat, label_slips, slip_events, truth_stances


@pytest.fixture(scope="module")
def flat_walk() -> tuple[SimScout, list[ProprioFrames], list[TruthBatch]]:
    terrain = make_terrain("flat")
    scout = SimScout(robot="laikago", terrain=terrain, route=terrain.route("direct"))
    frames: list[ProprioFrames] = []
    truth: list[TruthBatch] = []
    scout.run(6.0, on_frames=frames.append, on_truth=truth.append)
    return scout, frames, truth


def test_walks_forward_upright_on_flat_lunar_ground(flat_walk) -> None:
    scout, _, truth = flat_walk
    assert scout.t == pytest.approx(6.0, abs=0.01)
    assert not scout.fallen
    assert scout.distance_m >= 0.5
    b = concat(truth)
    assert b.base_p[-1, 0] - b.base_p[0, 0] >= 0.5
    assert np.abs(b.base_p[:, 1]).max() < 0.05
    assert not b.trunk_contact.any()


def test_frames_content(flat_walk) -> None:
    scout, frames, truth = flat_walk
    f = frames[-1]
    assert f.n == 50 and f.robot == "laikago" and f.gravity == pytest.approx(1.62)
    assert f.joints == scout.joint_names and len(f.joints) == 12
    assert f.gait_period == pytest.approx(0.7)
    np.testing.assert_allclose(np.diff(f.t), 0.002, atol=1e-9)
    np.testing.assert_allclose(f.t, truth[-1].t)
    np.testing.assert_allclose(np.linalg.norm(f.base_q, axis=1), 1.0, atol=1e-9)
    # standing (first frames): accelerometer ≈ +g along base z
    f0 = frames[5]
    np.testing.assert_allclose(f0.imu_acc.mean(axis=0), [0.0, 0.0, 1.62], atol=0.1)
    assert (f0.contact == 1).all()
    # trotting: diagonal pairs, swing feet have desired velocities, stance feet NaN
    c = np.concatenate([fr.contact for fr in frames[30:]])
    assert (c.sum(axis=1) >= 2).mean() > 0.95
    v = np.concatenate([fr.foot_v_des for fr in frames[30:]])
    swing = np.isfinite(v[:, :, 0])
    assert swing.any() and (~swing).any()
    assert np.isfinite(np.concatenate([fr.foot_p_des for fr in frames])).all()
    # joint order is pinocchio's: q columns follow f.joints
    assert f.joints[0].endswith("_hip_joint")


def test_frames_round_trip_through_codec(flat_walk) -> None:
    _, frames, _ = flat_walk
    f = frames[-1]
    back = decode(encode(f))
    assert isinstance(back, ProprioFrames)
    for name in ("t", "q", "qd", "tau", "imu_acc", "base_q", "contact"):
        np.testing.assert_array_equal(getattr(back, name), getattr(f, name))
    np.testing.assert_array_equal(back.foot_v_des, f.foot_v_des)  # NaN-equal


def test_same_seed_same_trajectory() -> None:
    terrain = make_terrain("flat")
    runs = []
    for _ in range(2):
        scout = SimScout(terrain=terrain, route=terrain.route("direct"), seed=3, pose_noise=0.01,
                         pose_drift=0.01)
        frames = [scout.step_batch(0.5)[0] for _ in range(4)]
        runs.append(frames)
    for a, b in zip(*runs, strict=True):
        for name in ("q", "qd", "tau", "base_p", "imu_acc", "contact"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name))


def test_low_friction_patch_gives_slip_labels() -> None:
    """On a μ 0.1 patch stances slide past the 2 cm of a slip event (the truth's definition); on the
    μ 0.8 ground around it none does, and the causal per-sample labels see the patch too."""
    patch = FrictionPatch(-6.6, -1.0, -5.0, 1.0, mu=0.1)
    terrain = make_terrain("flat", patches=[patch])
    scout = SimScout(terrain=terrain, route=terrain.route("direct"))
    truth: list[TruthBatch] = []
    scout.run(8.0, on_truth=truth.append)
    b = concat(truth)
    stances = truth_stances(b.t, b.in_contact, b.sole_speed)
    first = np.searchsorted(b.t, stances.t_start_s)
    starts_on_patch = patch.contains(b.contact_p[first, stances.foot, 0], b.contact_p[first, stances.foot, 1])
    assert (stances.is_slip & starts_on_patch).sum() >= 4
    assert not (stances.is_slip & ~starts_on_patch).any()  # no slip on the μ 0.8 ground
    on_patch = patch.contains(b.contact_p[:, :, 0], b.contact_p[:, :, 1])
    assert b.slip[on_patch].any()  # the causal labels see it too
    fn = b.normal_force[b.in_contact]
    assert fn.min() > 1.0 and np.isfinite(b.contact_p[b.in_contact]).all()


def test_label_slips_rules() -> None:
    t = np.arange(100) * 0.002
    inc = np.zeros((100, 4), dtype=bool)
    inc[10:90] = True  # one stance of 160 ms
    usage = np.zeros((100, 4))
    speed = np.zeros((100, 4))
    speed[30:45, 0] = 0.1  # 30 ms: a slip
    speed[50:55, 1] = 0.1  # 10 ms: too short
    speed[10:25, 2] = 0.1  # in the first 20 ms: only its tail after 20 ms (10 ms) remains: too short
    usage[60:80, 3] = 0.99  # 40 ms of a saturated cone: a slip
    lab = label_slips(t, inc, usage, speed)
    assert lab[30:45, 0].all() and lab[:, 0].sum() == 15
    assert not lab[:, 1].any() and not lab[:, 2].any()
    assert lab[60:80, 3].all()
    assert slip_events(lab).sum() == 2


SMOKE_SPECS = {"flat": "flat", "ramp": "ramp:10", "lunar": "lunar:0"}
"""One spec per registered terrain kind (``test_smoke_covers_every_terrain_kind`` keeps it complete)."""
SMOKE_PATCH_HALF_M = 0.6
"""A μ 0.3 patch this far around the start, under all four feet: patch boxes are built and stood on."""


def test_smoke_covers_every_terrain_kind() -> None:
    assert set(SMOKE_SPECS) == set(TERRAINS)


@pytest.mark.parametrize("robot", sorted(ROBOTS))
@pytest.mark.parametrize("kind", sorted(SMOKE_SPECS))
def test_smoke_robots_terrains(robot: str, kind: str) -> None:
    """Every robot on every terrain kind: builds, stands, starts trotting, nothing NaN, upright."""
    x0, y0 = make_terrain(SMOKE_SPECS[kind]).route("direct")[0]
    h = SMOKE_PATCH_HALF_M
    terrain = make_terrain(SMOKE_SPECS[kind], patches=[FrictionPatch(x0 - h, y0 - h, x0 + h, y0 + h, mu=0.3)])
    scout = SimScout(robot=robot, terrain=terrain, route=terrain.route("direct"))
    frames, truth = scout.step_batch(1.5)  # 1 s stand, then the first swings
    assert frames.n == 750
    for name in ("q", "qd", "tau", "imu_acc", "imu_gyro", "base_p", "base_v", "base_w"):
        assert np.isfinite(getattr(frames, name)).all(), name
    assert np.isnan(frames.foot_v_des[-1]).any() and np.isfinite(frames.foot_v_des[-1]).any()  # a swing leg
    assert np.isfinite(frames.foot_p_des).all()
    assert not np.isnan(scout.data.qpos).any()
    assert not scout.fallen and not truth.trunk_contact.any()
    assert math.isfinite(scout.distance_m)
