"""ScoutPipeline end to end on synthetic trots: every layer of the grid gets its observations."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from stance_reference import stances

from agent.config import AgentConfig, SlipConfig
from agent.kinematics import RobotModel
from agent.pipeline import PipelineError, ScoutPipeline
from agent.synthetic import InjectedSlip, SyntheticTrace, TrotSpec, trot_trace
from schemas.limits import FEET, STATS_LAYERS
from schemas.messages import ProprioFrames


@pytest.fixture(scope="module")
def robot() -> RobotModel:
    return RobotModel.load("laikago")


@pytest.fixture(scope="module")
def trace(robot: RobotModel) -> SyntheticTrace:
    return trot_trace(robot, TrotSpec(duration_s=4.0))


def run(robot: RobotModel, trace: SyntheticTrace, **cfg: object) -> ScoutPipeline:
    pipe = ScoutPipeline(robot, AgentConfig(mission="m1", agent="scout-1", epoch=7, **cfg))  # type: ignore[arg-type]
    for fr in trace.frames:
        pipe.step(fr)
    return pipe


def test_fills_every_layer(robot: RobotModel, trace: SyntheticTrace) -> None:
    pipe = run(robot, trace)
    c = pipe.counters
    assert c.frames == trace.t_s.size and c.batches == len(trace.frames)
    assert c.footholds > 20 and c.elevation_obs == c.footholds and c.slip_events == 0
    assert c.cot_windows == 2  # 0.8 m of travel in 0.3 m windows
    # 20 Hz of mission time, minus the first tick (no CoM acceleration yet)
    assert c.body_samples == pytest.approx(4.0 * 20, abs=2)
    deltas = pipe.grid.take_deltas()
    assert deltas and all(d.mission == "m1" and d.epoch == 7 and d.gia_support == "stride" for d in deltas)
    present = set().union(*(d.layers for d in deltas))
    assert present == set(STATS_LAYERS)
    assert any(d.slip is not None for d in deltas)
    elev = pipe.grid.raster("elevation", "mean").data
    np.testing.assert_allclose(elev[np.isfinite(elev)], 0.0, atol=1e-9)
    giim = pipe.grid.raster("giim", "mean").data
    giim = giim[np.isfinite(giim)]
    assert giim.size and np.all((giim > 0.2) & (giim < 0.4))  # near the standing 0.311 rad
    cot = pipe.grid.raster("cot", "mean").data
    assert np.all((cot[np.isfinite(cot)] > 0.1) & (cot[np.isfinite(cot)] < 5.0))
    assert pipe.t_s == pytest.approx(trace.t_s[-1])
    assert pipe.pose is not None and pipe.twist is not None


def test_flush_maps_the_open_footholds(robot: RobotModel, trace: SyntheticTrace) -> None:
    pipe = run(robot, trace)
    before = pipe.counters.footholds
    fh = pipe.flush()
    assert fh.foot.size == int(stances(trace.t_s, trace.contact, SlipConfig().contact_gap_s)[1].sum())
    assert pipe.counters.footholds == before + fh.foot.size


def test_gia_rate_is_mission_time(robot: RobotModel) -> None:
    slow = trot_trace(robot, TrotSpec(duration_s=2.0, rate_hz=250.0))
    fast = trot_trace(robot, TrotSpec(duration_s=2.0, rate_hz=1000.0, batch_s=0.05))
    a, b = run(robot, slow).counters.body_samples, run(robot, fast).counters.body_samples
    assert a == pytest.approx(40, abs=2) and b == pytest.approx(40, abs=2)


def test_stance_policy_maps_four_contact_phases_only(robot: RobotModel, trace: SyntheticTrace) -> None:
    stride = run(robot, trace).counters
    stance = run(robot, trace, gia_support="stance").counters
    assert 0 < stance.body_samples < stride.body_samples  # 4 feet down ~2 × 0.1 s per 0.7 s cycle
    assert stance.body_skipped_support > stance.body_samples


def test_slips_counted_and_guard_body_samples(robot: RobotModel) -> None:
    slips = (
        InjectedSlip("FL", 2.85, 0.2, (0.0, 0.06, 0.0)),
        InjectedSlip("RL", 2.55, 0.1, (-0.05, 0.0, 0.0)),
    )
    pipe = run(robot, trot_trace(robot, TrotSpec(duration_s=4.0, slips=slips)))
    assert pipe.counters.slip_events == 2
    assert pipe.counters.body_skipped_slip >= 2
    slip_cells = [d.slip for d in pipe.grid.take_deltas() if d.slip is not None]
    assert sum(int(s.events.sum()) for s in slip_cells) == 2


def test_rejects_foreign_frames(robot: RobotModel, trace: SyntheticTrace) -> None:
    pipe = ScoutPipeline(robot, AgentConfig(epoch=1))
    fr = trace.frames[0]
    with pytest.raises(PipelineError):
        pipe.step(fr.model_copy(update={"joints": list(reversed(fr.joints))}))
    with pytest.raises(PipelineError):
        pipe.step(fr.model_copy(update={"robot": "a1"}))
    pipe.step(trace.frames[1])
    with pytest.raises(PipelineError):  # time going backwards between batches
        pipe.step(trace.frames[0])


def test_heading_and_offset_start(robot: RobotModel) -> None:
    spec = TrotSpec(duration_s=2.0, heading_rad=2.5, start_xy_m=(-8.0, -8.0))
    pipe = run(robot, trot_trace(robot, spec))
    bounds = pipe.grid.bounds()
    assert bounds is not None and bounds[0] < -8.0 < bounds[2]
    spec2 = replace(spec, start_xy_m=(3.0, 4.0))
    assert run(robot, trot_trace(robot, spec2)).counters.footholds == pipe.counters.footholds


# ---- the slip detector's reference velocity (SlipConfig.velocity_source) -------------------------------

# FL slides sideways at 10 cm/s on average (2 cm in 0.2 s) while only FL and RR are down (2.87-3.15 s).
SLIDE = InjectedSlip("FL", 2.9, 0.2, (0.0, 0.02, 0.0))


@pytest.fixture(scope="module")
def sliding(robot: RobotModel) -> SyntheticTrace:
    return trot_trace(robot, TrotSpec(duration_s=3.5, slips=(SLIDE,)))


def dragged_by_the_slider(trace: SyntheticTrace) -> list[ProprioFrames]:
    """The frames with a naive leg-odometry KF's base_v: the mean of the two stance feet's odometry, so
    half of the slider's world velocity is taken off the base velocity while it slides."""
    slider_v_w = np.where(trace.slipping[:, FEET.index("FL"), None], trace.extra["foot_v_w"][:, 0], 0.0)
    out, a = [], 0
    for fr in trace.frames:
        out.append(fr.model_copy(update={"base_v": fr.base_v - 0.5 * slider_v_w[a:a + fr.n]}))
        a += fr.n
    return out


def onset_feet(robot: RobotModel, frames: list[ProprioFrames], source: str) -> list[str]:
    pipe = ScoutPipeline(robot, AgentConfig(mission="synthetic", agent="scout-1", epoch=1,
                                            slip=SlipConfig(velocity_source=source)))  # type: ignore[arg-type]
    onsets = np.concatenate([pipe.step(fr).slip.onset for fr in frames])
    return sorted(FEET[f] for f in np.nonzero(onsets)[1])


def test_other_feet_reference_flags_only_the_slider(robot: RobotModel, sliding: SyntheticTrace) -> None:
    assert onset_feet(robot, sliding.frames, "other_feet") == ["FL"]
    assert onset_feet(robot, dragged_by_the_slider(sliding), "other_feet") == ["FL"]  # base_v is not used


def test_estimate_reference_is_fooled_by_a_dragged_estimate(robot: RobotModel, sliding: SyntheticTrace) -> None:
    assert onset_feet(robot, sliding.frames, "estimate") == ["FL"]  # an estimate that ignores the slider
    # The dragged estimate splits the slide between the two feet: each sees 1 cm of it, reached only as the
    # slide slows down; the slip is missed (or, with other numbers, RR flagged as well).
    assert onset_feet(robot, dragged_by_the_slider(sliding), "estimate") != ["FL"]
