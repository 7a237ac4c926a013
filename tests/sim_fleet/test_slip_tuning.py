"""The slip tuning tool (sim_fleet/slip_tuning.py): its offline detector is the agent's, its choice rule
and its slope test do what they say, and the tuned defaults re-score a tiny recorded case.

The tiny case is a real MuJoCo walk (laikago, nominal sensors, controller and frames on the onboard
estimate) from flat ground onto ``ramp:20``'s 20° run with μ 0.4 everywhere (below the stance QP's
belief of 0.5): 7 s of simulation in which the feet on the slope slide, scored against the 2 cm truth.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.config import AgentConfig, SlipConfig
from agent.kinematics import RobotModel
from agent.pipeline import ScoutPipeline
from schemas.messages import ProprioFrames
from sim_fleet import evaluate
from sim_fleet.evaluate import SlipScore
from sim_fleet.scout import SimScout
from sim_fleet.slip_tuning import (
    RUNS,
    DetectorInputs,
    ReplayCache,
    Scored,
    choose,
    footholds_vs_stances,
    grid_settings,
    poisson_rate_test,
    slope_test,
)
from sim_fleet.terrains.friction import FrictionFieldParams
from sim_fleet.terrains.planar import RAMP_FLAT_M, RAMP_HALF_LENGTH_M
from sim_fleet.terrains.registry import make_terrain
from sim_fleet.truth import Stances, TruthBatch, concat, truth_stances

START_X_M = -(RAMP_HALF_LENGTH_M - RAMP_FLAT_M) - 0.5  # half a metre before the ascending run


@pytest.fixture(scope="module")
def tiny_case() -> tuple[list[ProprioFrames], Stances, float]:
    terrain = make_terrain("ramp:20", friction_field=FrictionFieldParams(mu_min=0.4, mu_max=0.4))
    scout = SimScout(robot="laikago", terrain=terrain, route=[(START_X_M, 0.0), (0.0, 0.0)], seed=0,
                     sensors="nominal", state_estimate="ekf")
    frames: list[ProprioFrames] = []
    truth: list[TruthBatch] = []
    for _ in range(70):
        f, t = scout.step_batch(0.1)
        frames.append(f)
        truth.append(t)
    assert not scout.fallen
    tb = concat(truth)
    return frames, truth_stances(tb.t, tb.in_contact, tb.sole_speed), float(tb.t[-1] - tb.t[0])


@pytest.fixture(scope="module")
def robot() -> RobotModel:
    return RobotModel.load("laikago")


def _pipeline_onsets(frames: list[ProprioFrames], robot: RobotModel, cfg: SlipConfig) -> list[tuple[float, int]]:
    pipeline = ScoutPipeline(robot, AgentConfig(mission="m", agent="a", robot="laikago", slip=cfg))
    out: list[tuple[float, int]] = []
    for f in frames:
        rows, feet = np.nonzero(pipeline.step(f).slip.onset)
        out.extend((float(f.t[r]), int(k)) for r, k in zip(rows, feet, strict=True))
    return out


@pytest.mark.parametrize("cfg", [SlipConfig(), SlipConfig(mode="paper", eps_p_m=0.004, h_mps=0.1),
                                 SlipConfig(velocity_source="estimate", touchdown_blank_s=0.05)],
                         ids=["defaults", "paper", "estimate"])
def test_offline_detector_is_the_pipelines(tiny_case: tuple[list[ProprioFrames], Stances, float],
                                           robot: RobotModel, cfg: SlipConfig) -> None:
    frames, _, _ = tiny_case
    offline = ReplayCache(DetectorInputs.from_frames(frames, robot), batch_n=731)  # other batch sizes
    online = _pipeline_onsets(frames, robot, cfg)
    assert offline.detections(cfg) == online
    assert online  # the case has slips to detect


def test_inputs_round_trip_through_the_cache_file(tiny_case: tuple[list[ProprioFrames], Stances, float],
                                                  robot: RobotModel, tmp_path: object) -> None:
    frames, _, _ = tiny_case
    inputs = DetectorInputs.from_frames(frames[:10], robot)
    path = tmp_path / "inputs.npz"  # type: ignore[operator]
    inputs.save(path)
    back = DetectorInputs.load(path)
    assert len(back) == len(inputs) == sum(f.n for f in frames[:10])
    assert back.gravity_mps2 == inputs.gravity_mps2
    np.testing.assert_array_equal(back.foot_p_des_m, inputs.foot_p_des_m)  # NaN where none, kept


def test_tuned_defaults_rescore_the_tiny_case(tiny_case: tuple[list[ProprioFrames], Stances, float],
                                              robot: RobotModel) -> None:
    """The tuned defaults on a case no tuning run contains (another slope, μ, seed): most slides over
    2 cm caught, few detections on slides under it, and better precision than the untuned thresholds."""
    frames, stances, duration_s = tiny_case
    cache = ReplayCache(DetectorInputs.from_frames(frames, robot))
    assert stances.is_slip.sum() >= 8
    tuned = evaluate.match_slips(cache.detections(SlipConfig()), stances, "displacement", duration_s)
    old = evaluate.match_slips(cache.detections(SlipConfig(eps_p_m=0.0075, h_mps=0.05, eps_v_percentile=95.0,
                                                           touchdown_blank_s=0.02)),
                               stances, "displacement", duration_s)
    assert tuned.recall >= 0.6
    assert tuned.precision >= 0.8
    assert tuned.precision >= old.precision


def _scored(p: tuple[int, int], r: tuple[int, int], false_pm: float, eps: float) -> Scored:
    """A made-up score: precision p[0]/p[1], recall r[0]/r[1], ``false_pm`` false detections per minute
    on one minute of patch-free run."""
    cfg = SlipConfig(eps_p_m=eps)
    pooled = SlipScore("displacement", p[1], p[0], r[1], r[0], 600.0)
    pf = SlipScore("displacement", round(false_pm), 0, 0, 0, 60.0)
    return Scored(cfg, pooled, pf)


def test_choose_takes_the_best_recall_within_the_constraints() -> None:
    a = _scored((95, 100), (70, 100), 0.0, 0.01)
    b = _scored((94, 100), (85, 100), 0.0, 0.02)  # best recall within the constraints
    c = _scored((80, 100), (99, 100), 0.0, 0.03)  # precision too low
    d = _scored((99, 100), (95, 100), 3.0, 0.04)  # too many false detections on patch-free ground
    assert choose([a, b, c, d]).config.eps_p_m == 0.02
    # none qualifies: the best F1
    assert choose([c, d], min_precision=0.999).config.eps_p_m == 0.04


def test_grid_settings_cover_the_product() -> None:
    cfgs = grid_settings("paper", {"eps_p_m": (0.002, 0.004), "h_mps": (0.02, 0.05, 0.1)})
    assert len(cfgs) == 6 and {c.mode for c in cfgs} == {"paper"}
    assert {(c.eps_p_m, c.h_mps) for c in cfgs} == {(e, h) for e in (0.002, 0.004) for h in (0.02, 0.05, 0.1)}
    assert all(c.contact_gap_s == SlipConfig().contact_gap_s for c in cfgs)


def test_runs_tune_and_validate_on_disjoint_seeds() -> None:
    tuning = {r.seed for r in RUNS if r.role == "tuning"}
    validation = {r.seed for r in RUNS if r.role == "validation"}
    assert tuning and validation and not tuning & validation
    ramp20 = [r for r in RUNS if r.role == "validation" and r.terrain == "ramp:20" and r.patch_free]
    assert len({r.seed for r in ramp20}) >= 4
    assert any(r.patch_free for r in RUNS if r.role == "tuning")
    assert any(not r.patch_free for r in RUNS if r.role == "tuning")


def test_poisson_rate_test_known_values() -> None:
    # equal exposures, every event on side a: P(X >= n) = 0.5^n
    assert poisson_rate_test(10, 100.0, 0, 100.0) == pytest.approx(0.5**10)
    # no events: no evidence
    assert poisson_rate_test(0, 100.0, 0, 100.0) == 1.0
    # exposure a three times b's, 3 of 4 events on a: P(X >= 3 | n=4, p=0.75) = 4·0.75³·0.25 + 0.75⁴
    assert poisson_rate_test(3, 300.0, 1, 100.0) == pytest.approx(4 * 0.75**3 * 0.25 + 0.75**4)
    with pytest.raises(ValueError, match="exposures"):
        poisson_rate_test(1, 0.0, 1, 10.0)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 30), st.integers(0, 30), st.floats(1.0, 500.0), st.floats(1.0, 500.0))
def test_poisson_p_value_falls_as_side_a_gains_events(ka: int, kb: int, ea: float, eb: float) -> None:
    p = poisson_rate_test(ka, ea, kb, eb)
    assert 0.0 <= p <= 1.0
    assert poisson_rate_test(ka + 1, ea, kb, eb) <= p + 1e-12
    assert poisson_rate_test(ka, ea * 2.0, kb, eb) >= p - 1e-12  # the same events over more footholds


def test_slope_test_pools_runs_by_adding_counts() -> None:
    run = {"sloped_footholds": 100, "sloped_events": 6, "flat_footholds": 200, "flat_events": 0,
           "truth_sloped_stances": 100, "truth_sloped_events": 9, "truth_flat_stances": 200, "truth_flat_events": 1}
    one = slope_test([run])
    four = slope_test([run] * 4)
    assert four["pooled"]["sloped_events"] == 24 and four["map"]["events"] == 24
    assert four["map"]["sloped_rate"] == one["map"]["sloped_rate"] == pytest.approx(0.06)
    assert not one["map"]["enough_events"] and not one["map"]["passed"]  # 6 events: too few to claim
    assert four["map"]["passed"] and four["map"]["p_value"] == pytest.approx((1 / 3) ** 24)
    assert four["truth"]["passed"]
    assert math.isnan(slope_test([{**run, "flat_footholds": 0}])["map"]["p_value"])


def test_the_maps_footholds_are_the_true_stances(tiny_case: tuple[list[ProprioFrames], Stances, float],
                                                 robot: RobotModel) -> None:
    """On a sliding MuJoCo walk the nominal contact flag chatters; the map still counts one foothold per
    stance (the truth bridges gaps under 60 ms, the tracker under 0.1 s), not one per flag touchdown."""
    frames, stances, _ = tiny_case
    pipeline = ScoutPipeline(robot, AgentConfig(mission="m", agent="a", robot="laikago"))
    for f in frames:
        pipeline.step(f)
    pipeline.flush()
    contact = np.concatenate([f.contact for f in frames]).astype(bool)
    flag_touchdowns = int((contact[1:] & ~contact[:-1]).sum())
    footholds = pipeline.counters.footholds
    assert flag_touchdowns > 5 * len(stances)  # the chatter this guards against is there (416 for 46)
    # 41 footholds for 46 stances here: a loss of 60-100 ms ends the truth's stance, not the tracker's
    assert abs(footholds - len(stances)) <= 0.15 * len(stances)


def test_footholds_vs_stances_pools_counts_and_rates() -> None:
    mapped = {"a": {"footholds": 10, "events": 2, "truth_stances": 12, "truth_events": 3, "other": 5},
              "b": {"footholds": 30, "events": 6, "truth_stances": 28, "truth_events": 7, "other": 1}}
    out = footholds_vs_stances(mapped)
    assert out["pooled"] == {"footholds": 40, "events": 8, "truth_stances": 40, "truth_events": 10,
                             "map_rate": 0.2, "true_rate": 0.25}
    assert out["per_run"]["a"]["true_rate"] == pytest.approx(0.25) and "other" not in out["per_run"]["a"]
    assert math.isnan(footholds_vs_stances({"c": {**mapped["a"], "footholds": 0}})["pooled"]["map_rate"])
