"""Slip-detector tuning and scoring against the 2 cm ground truth, under the onboard estimator.

``python -m sim_fleet.slip_tuning --cache DIR [--quick] [--jobs 2] [--rerecord]``

Why a tool of its own: the detector (:mod:`agent.estimators.slip` and its reference velocity) is pure
numpy and sees only what the agent sees, so its thresholds can be swept offline on recorded frames, at a
few tenths of a second per run and setting, instead of re-simulating per threshold. The tool therefore

1. **records** each run of :data:`RUNS` once (a real MuJoCo scout on its own sensors and estimator,
   ``--sensors nominal --state-estimate ekf``) into ``DIR/<run>/``: the run folder (``truth.npz``: the
   slip events, stances sliding more than 2 cm) and the ProprioFrames log; ``DIR/<run>/inputs.npz`` then
   holds the detector's inputs, the leg kinematics evaluated once (:class:`DetectorInputs`);
2. **sweeps** each detector mode over :data:`SWEEP` on the *tuning* runs only and picks the setting by
   :func:`choose` (precision and false-detection constraints, then recall);
3. **scores** both modes' chosen settings on the *validation* runs (disjoint seeds), pooled by adding
   counts, with Wilson intervals and false detections per minute on the patch-free runs;
4. **tests** on the patch-free ``ramp:20`` validation runs (4 seeds) whether the mapped slip rate of the
   sloped cells exceeds that of the flat cells (:func:`poisson_rate_test`, one-sided, conditional).

The detector's defaults (``agent.config.SlipConfig``) are what step 2 chose for the default mode; the
figures are in docs/estimation.md ("Slip detection"). The truth is used for scoring only.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import math
import sys
import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from agent.config import AgentConfig, SlipConfig
from agent.estimators.reference_velocity import OtherFeetVelocity
from agent.estimators.slip import SlipDetector
from agent.kinematics import RobotModel, quat_to_rot
from agent.proprio_log import read_frames
from schemas.geometry import cell_center
from schemas.messages import ProprioFrames
from sim_fleet import evaluate
from sim_fleet.evaluate import SlipScore
from sim_fleet.terrains.base import FrictionPatch
from sim_fleet.truth import Stances

FloatArray = npt.NDArray[np.float64]
Role = Literal["tuning", "validation"]
ROBOT = "laikago"
SENSING = {"sensors": "nominal", "state_estimate": "ekf"}
"""The runs are recorded on the scouts' own sensors and estimator (the agent's view of a real robot)."""


@dataclass(frozen=True)
class SlipRun:
    """One recorded run: terrain, route, optional low-μ patch, seed (sensors, noise; the lunar field),
    simulated duration, and whether it tunes or validates."""

    name: str
    role: Role
    terrain: str
    route: str
    seed: int
    duration_s: float
    patch: FrictionPatch | None = None

    @property
    def patch_free(self) -> bool:
        """No patch: the slips come from the friction field and the slopes alone."""
        return self.patch is None

    def key(self) -> dict[str, Any]:
        """What defines the recording (a cached run with another key is recorded again)."""
        d = dataclasses.asdict(self)
        d["patch"] = dataclasses.asdict(self.patch) if self.patch else None
        return {**d, **SENSING, "robot": ROBOT}


RUNS: tuple[SlipRun, ...] = (
    # Tuning: seeds 10-13. Slopes with and without patches (μ below what the stance QP assumes, 0.5),
    # flat ground with a μ 0.1 patch, a lunar field for false detections.
    SlipRun("t-ramp10-up-mu030", "tuning", "ramp:10", "-6,0;6,0", 10, 32.0, FrictionPatch(-4.2, -1.0, -1.8, 1.0, 0.3)),
    SlipRun("t-ramp15-direct", "tuning", "ramp:15", "direct", 11, 40.0),
    SlipRun("t-flat-mu010", "tuning", "flat", "direct", 12, 40.0, FrictionPatch(-1.5, -1.0, 1.5, 1.0, 0.1)),
    SlipRun("t-lunar1-direct", "tuning", "lunar:1", "direct", 13, 40.0),
    # Validation: seeds 0-7. Patch-free ramp:20 over four seeds (also the slope-versus-flat test), the
    # other slope direction and angles with patches and strips, flat ground, two more lunar fields.
    *(SlipRun(f"v-ramp20-direct-s{s}", "validation", "ramp:20", "direct", s, 40.0) for s in range(4)),
    SlipRun("v-ramp10-down-mu030", "validation", "ramp:10", "0,0;6,0", 4, 25.0,
            FrictionPatch(1.8, -1.0, 4.2, 1.0, 0.3)),
    SlipRun("v-ramp15-up-strip-mu020", "validation", "ramp:15", "-6,0;6,0", 5, 32.0,
            FrictionPatch(-3.4, -1.0, -3.0, 1.0, 0.2)),
    SlipRun("v-flat-mu010", "validation", "flat", "direct", 6, 40.0, FrictionPatch(-1.5, -1.0, 1.5, 1.0, 0.1)),
    SlipRun("v-lunar5-direct", "validation", "lunar:5", "direct", 7, 40.0),
)
"""The recorded runs (laikago, 0.2 m/s, 500 Hz, friction field on). Tuning and validation seeds are
disjoint; ``ramp`` and ``flat`` have one friction field whatever the seed (it varies the sensor noise),
the lunar terrains have their own fields and heights."""
QUICK_RUNS = ("t-ramp10-up-mu030", "t-lunar1-direct", "v-ramp20-direct-s0", "v-flat-mu010")
"""``--quick``: one patch and one patch-free run of each role."""
SLOPE_TEST_TERRAIN = "ramp:20"

SWEEP: dict[str, dict[str, tuple[Any, ...]]] = {
    "displacement": {"eps_p_m": (0.01, 0.0125, 0.015, 0.0175), "h_mps": (0.1,), "eps_v_percentile": (90.0, 95.0),
                     "touchdown_blank_s": (0.02, 0.05)},
    "paper": {"eps_p_m": (0.004, 0.006, 0.008, 0.01), "h_mps": (0.1,), "eps_v_percentile": (90.0, 95.0),
              "touchdown_blank_s": (0.02,)},
}
"""The grid each mode is swept over on the tuning runs (every other SlipConfig field at its default). It
is small because the machine it was run on was shared (2 cores, a load of 20-45); it was placed from a
full sweep of an earlier recording (ε_p 7.5-25 mm, h 0.02-0.1 m/s, percentiles 90-98, blanks 20/50 ms:
h 0.1 and ε_p 15 mm chosen) and a look at these tuning runs (ε_p 7.5 mm: many false detections)."""
PREVIOUS: dict[str, dict[str, Any]] = {
    "displacement": {"mode": "displacement", "eps_p_m": 0.0075, "h_mps": 0.05, "eps_v_percentile": 95.0,
                     "touchdown_blank_s": 0.02},
    "paper": {"mode": "paper", "eps_p_m": 0.002, "h_mps": 0.05, "eps_v_percentile": 95.0, "touchdown_blank_s": 0.02},
}
"""The settings before this tuning (chosen on the oracle's pose), scored on the same validation runs."""
TUNE_MIN_PRECISION = 0.93
""":func:`choose` keeps settings whose pooled tuning precision reaches this (the acceptance asks 0.9 on
the validation pool; the margin is for the tuning-to-validation gap)."""
TUNE_MAX_FALSE_PER_MIN = 0.5
"""... and whose false detections per minute on the patch-free tuning runs stay at or below this (the
acceptance: at most 1 on the patch-free validation runs)."""
ACCEPT_PRECISION, ACCEPT_RECALL, ACCEPT_FALSE_PER_MIN = 0.9, 0.8, 1.0
"""Issue acceptance on the validation pool (default mode; false detections on the patch-free runs)."""
POOL_MIN_EVENTS = 100
"""Pooled figures mean something from this many slip events on (docs/design.md)."""
SLOPE_TEST_MIN_EVENTS = 20
SLOPE_TEST_ALPHA = 0.05
SLOPED_MIN_DEG = 15.0
FLAT_MAX_DEG = 2.0
"""A map cell is *sloped* when the terrain's slope at its centre and four corners is at least 15°, *flat*
when at most 2° (cells across a break of ``ramp:20`` are neither)."""


# ---- detector inputs --------------------------------------------------------------------------------


@dataclass(frozen=True)
class DetectorInputs:
    """What the slip detector reads of a run, per frame (N): exactly the agent's view (frames and leg
    kinematics at the frames' joint readings), no truth."""

    t_s: FloatArray  # (N,)
    contact: npt.NDArray[np.bool_]  # (N, 4)
    foot_p_base_m: FloatArray  # (N, 4, 3)
    foot_v_base_mps: FloatArray  # (N, 4, 3)
    foot_w_base_rps: FloatArray  # (N, 4, 3)
    base_w_rps: FloatArray  # (N, 3) base frame, the estimate's
    imu_gyro_rps: FloatArray  # (N, 3)
    imu_acc_mps2: FloatArray  # (N, 3)
    world_R_base: FloatArray  # (N, 3, 3) from the estimate's attitude
    base_v_mps: FloatArray  # (N, 3) mission frame, the estimate's
    foot_p_des_m: FloatArray  # (N, 4, 3), NaN where the controller names none
    foot_v_des_mps: FloatArray  # (N, 4, 3)
    foot_radius_m: FloatArray  # (4,)
    gravity_mps2: float

    @staticmethod
    def from_frames(frames: Sequence[ProprioFrames] | Iterator[ProprioFrames], robot: RobotModel) -> DetectorInputs:
        """Evaluate the leg kinematics once over every batch of frames (the costly part of a replay)."""
        parts: dict[str, list[np.ndarray]] = {k: [] for k in _ARRAYS}
        gravity = math.nan
        for f in frames:
            kin = robot.evaluate(f.q, f.qd)
            gravity = float(f.gravity)
            for k, v in (("t_s", f.t), ("contact", f.contact.astype(bool)), ("foot_p_base_m", kin.foot_p_base_m),
                         ("foot_v_base_mps", kin.foot_v_base_mps), ("foot_w_base_rps", kin.foot_w_base_rps),
                         ("base_w_rps", f.base_w), ("imu_gyro_rps", f.imu_gyro), ("imu_acc_mps2", f.imu_acc),
                         ("world_R_base", quat_to_rot(f.base_q)), ("base_v_mps", f.base_v),
                         ("foot_p_des_m", f.foot_p_des), ("foot_v_des_mps", f.foot_v_des)):
                parts[k].append(np.asarray(v))
        if not parts["t_s"]:
            raise ValueError("no frames")
        arrays = {k: np.concatenate(v) for k, v in parts.items()}
        return DetectorInputs(**arrays, foot_radius_m=np.asarray(robot.foot_radius_m, np.float64),
                              gravity_mps2=gravity)

    def __len__(self) -> int:
        return int(self.t_s.size)

    def save(self, path: Path) -> None:
        np.savez_compressed(path, **{k: getattr(self, k) for k in (*_ARRAYS, "foot_radius_m")},
                            gravity_mps2=np.float64(self.gravity_mps2))

    @staticmethod
    def load(path: Path) -> DetectorInputs:
        with np.load(path) as z:
            return DetectorInputs(**{k: z[k] for k in (*_ARRAYS, "foot_radius_m")},
                                  gravity_mps2=float(z["gravity_mps2"]))


_ARRAYS = ("t_s", "contact", "foot_p_base_m", "foot_v_base_mps", "foot_w_base_rps", "base_w_rps", "imu_gyro_rps",
           "imu_acc_mps2", "world_R_base", "base_v_mps", "foot_p_des_m", "foot_v_des_mps")


def _reference_key(cfg: SlipConfig) -> tuple[Any, ...]:
    return (cfg.velocity_source, cfg.omega_source, cfg.touchdown_blank_s, cfg.reference_hold_s,
            cfg.reference_settle_s, cfg.contact_gap_s)


class ReplayCache:
    """One run's inputs and its reference velocities, which depend on a few SlipConfig fields only
    (:func:`_reference_key`): computed once per distinct value, reused by every ε/h setting."""

    def __init__(self, inputs: DetectorInputs, batch_n: int = 1000) -> None:
        self.inputs = inputs
        self.batch_n = batch_n
        self._refs: dict[tuple[Any, ...], FloatArray] = {}

    def _slices(self) -> Iterator[slice]:
        n = len(self.inputs)
        for a in range(0, n, self.batch_n):
            yield slice(a, min(a + self.batch_n, n))

    def omega(self, cfg: SlipConfig) -> FloatArray:
        return self.inputs.base_w_rps if cfg.omega_source == "base_w" else self.inputs.imu_gyro_rps

    def reference(self, cfg: SlipConfig) -> FloatArray:
        """The base velocity of the non-slip prediction, as the pipeline computes it: per foot and
        base frame (N, 4, 3) for ``other_feet``, the estimate in the base frame (N, 3) otherwise."""
        key = _reference_key(cfg)
        if key not in self._refs:
            x = self.inputs
            if cfg.velocity_source == "other_feet":
                ref = OtherFeetVelocity(cfg.touchdown_blank_s, cfg.reference_hold_s, cfg.reference_settle_s,
                                        cfg.contact_gap_s)
                w = self.omega(cfg)
                self._refs[key] = np.concatenate([
                    ref.update(x.t_s[s], x.contact[s], x.foot_p_base_m[s], x.foot_v_base_mps[s], x.foot_w_base_rps[s],
                               x.foot_radius_m, w[s], x.world_R_base[s], x.imu_acc_mps2[s], x.gravity_mps2,
                               x.base_v_mps[s])
                    for s in self._slices()])
            else:
                self._refs[key] = np.einsum("nji,nj->ni", x.world_R_base, x.base_v_mps)
        return self._refs[key]

    def detections(self, cfg: SlipConfig) -> list[tuple[float, int]]:
        """Slip onsets ``(t, foot)`` of the detector with ``cfg`` over the whole run: the same as a
        pipeline replay of the run's frames (tests/sim_fleet/test_slip_tuning.py checks it)."""
        x = self.inputs
        det = SlipDetector(cfg)
        v_ref, w = self.reference(cfg), self.omega(cfg)
        out: list[tuple[float, int]] = []
        for s in self._slices():
            onset = det.update(x.t_s[s], x.contact[s], x.foot_p_base_m[s], x.foot_v_base_mps[s], v_ref[s], w[s],
                               x.foot_p_des_m[s], x.foot_v_des_mps[s]).onset
            rows, feet = np.nonzero(onset)
            t = x.t_s[s]
            out.extend((float(t[r]), int(f)) for r, f in zip(rows, feet, strict=True))
        return out


# ---- recording ---------------------------------------------------------------------------------------


def run_dir(cache: Path, run: SlipRun) -> Path:
    return cache / run.name


def _agent(run: SlipRun) -> str:
    return f"slip-{run.name}"


def truth_path(cache: Path, run: SlipRun) -> Path:
    return run_dir(cache, run) / _agent(run) / "truth.npz"


def _recorded(cache: Path, run: SlipRun) -> bool:
    meta = run_dir(cache, run) / "meta.json"
    if not (meta.exists() and (run_dir(cache, run) / "inputs.npz").exists() and truth_path(cache, run).exists()):
        return False
    return bool(json.loads(meta.read_text()).get("key") == json.loads(json.dumps(run.key())))


def _finish(cache: Path, run: SlipRun, robot: RobotModel) -> bool:
    """Extract the inputs of a run whose simulation finished (its run folder's summary, truth and log
    exist) and write its meta; False if it has not finished."""
    d = run_dir(cache, run)
    summary_path = d / _agent(run) / "summary.json"
    log = d / "rec" / f"{_agent(run)}.proprio"
    if not (summary_path.exists() and truth_path(cache, run).exists() and log.exists()):
        return False
    s = json.loads(summary_path.read_text())
    DetectorInputs.from_frames(read_frames(log), robot).save(d / "inputs.npz")
    keep = ("sim_time_s", "distance_m", "mean_speed_mps", "fell", "real_time_factor")
    (d / "meta.json").write_text(json.dumps({"key": run.key(), "summary": {k: s.get(k) for k in keep}}, indent=1))
    return True


def record(cache: Path, runs: Sequence[SlipRun], jobs: int, rerecord: bool = False) -> None:
    """Simulate every run not yet in the cache (or all with ``rerecord``), then extract its inputs (a run
    simulated earlier whose extraction did not happen, e.g. an interrupted recording, is only extracted)."""
    from sim_fleet.fleet.job import ScoutJob
    from sim_fleet.fleet.pool import run_fleet
    from sim_fleet.terrains.registry import make_terrain

    robot = RobotModel.load(ROBOT)
    todo = [r for r in runs if rerecord or not (_recorded(cache, r) or _finish(cache, r, robot))]
    if not todo:
        return
    scout_jobs = []
    for r in todo:
        d = run_dir(cache, r)
        d.mkdir(parents=True, exist_ok=True)
        (d / "meta.json").unlink(missing_ok=True)
        patches = (r.patch,) if r.patch else ()
        terrain = make_terrain(r.terrain, seed=r.seed, patches=patches)
        scout_jobs.append(ScoutJob(
            agent=_agent(r), robot=ROBOT, terrain=r.terrain, route=terrain.route(r.route), route_name=r.route,
            duration_s=r.duration_s, seed=r.seed, patches=patches, out_dir=str(d), record_dir=str(d / "rec"),
            stop_at_goal=False, **SENSING,  # type: ignore[arg-type]
        ))
    run_fleet(scout_jobs, progress=True, workers=jobs)
    for r in todo:
        if not _finish(cache, r, robot):
            raise RuntimeError(f"run {r.name} left no summary, truth or log in {run_dir(cache, r)}")


def recorded_runs(cache: Path, runs: Sequence[SlipRun]) -> list[SlipRun]:
    """The runs already in the cache (finishing the extraction of any whose simulation is done)."""
    robot = RobotModel.load(ROBOT)
    return [r for r in runs if _recorded(cache, r) or _finish(cache, r, robot)]


FALL_MARGIN_S = 2.0
"""A run whose scout fell is scored only up to this long before its end (the fall itself slides feet and
trunk: not what the detector is for)."""


@dataclass(frozen=True)
class RunData:
    """A recorded run ready to score: its replay cache, the stances (truth) of the scored span and the
    span's length; detections after ``cutoff_s`` (or, per foot, near a stance cut by it) are not scored."""

    run: SlipRun
    replay: ReplayCache
    stances: Stances
    duration_s: float
    foot_limit_s: FloatArray  # (4,) latest scored detection time per foot
    summary: dict[str, Any]

    def detections(self, config: SlipConfig) -> list[tuple[float, int]]:
        return [(t, f) for t, f in self.replay.detections(config) if t <= self.foot_limit_s[f]]

    def score(self, config: SlipConfig) -> SlipScore:
        return evaluate.match_slips(self.detections(config), self.stances, config.mode, self.duration_s)


def scored_span(stances: Stances, t0_s: float, t1_s: float, fell: bool,
                tolerance_s: float = evaluate.MATCH_TOLERANCE_S) -> tuple[Stances, float, FloatArray]:
    """The stances, duration and per-foot detection limits of the scored span: the whole run, or, if the
    scout fell, up to ``FALL_MARGIN_S`` before the end; a stance ending after that is dropped, and so are
    the foot's detections from ``tolerance_s`` before its start on (they could only match it)."""
    if not fell:
        return stances, t1_s - t0_s, np.full(4, math.inf)
    cutoff = t1_s - FALL_MARGIN_S
    keep = stances.t_end_s <= cutoff
    limit = np.full(4, cutoff)
    for foot, start in zip(stances.foot[~keep], stances.t_start_s[~keep], strict=True):
        limit[foot] = min(limit[foot], start - tolerance_s)
    kept = Stances(stances.foot[keep], stances.t_start_s[keep], stances.t_end_s[keep], stances.slide_m[keep])
    return kept, max(cutoff - t0_s, 0.0), limit


def load_run(cache: Path, run: SlipRun) -> RunData:
    """A recorded run, cut before a fall (:func:`scored_span`)."""
    stances, _ = evaluate.stances_from_truth_file(truth_path(cache, run))
    meta = json.loads((run_dir(cache, run) / "meta.json").read_text())
    inputs = DetectorInputs.load(run_dir(cache, run) / "inputs.npz")
    kept, duration_s, limit = scored_span(stances, float(inputs.t_s[0]), float(inputs.t_s[-1]),
                                          bool(meta["summary"].get("fell")))
    return RunData(run, ReplayCache(inputs), kept, duration_s, limit, meta["summary"])


# ---- sweep and choice -------------------------------------------------------------------------------


def grid_settings(mode: str, grid: Mapping[str, Sequence[Any]], base: SlipConfig | None = None) -> list[SlipConfig]:
    """Every combination of ``grid`` on ``base`` (default SlipConfig), in mode ``mode``."""
    base_d = (base or SlipConfig()).model_dump()
    names = sorted(grid)
    return [SlipConfig(**{**base_d, **dict(zip(names, combo, strict=True)), "mode": mode})
            for combo in itertools.product(*(grid[n] for n in names))]


@dataclass(frozen=True)
class Scored:
    """One setting's scores on a set of runs: pooled over all of them and over the patch-free ones."""

    config: SlipConfig
    pooled: SlipScore
    patch_free: SlipScore

    @property
    def f1(self) -> float:
        p, r = self.pooled.precision, self.pooled.recall
        return 2 * p * r / (p + r) if p + r > 0 else 0.0


def score(config: SlipConfig, runs: Sequence[RunData]) -> Scored:
    """``config`` on every run, pooled by adding counts."""
    per_run = [(d.run, d.score(config)) for d in runs]
    return Scored(config, evaluate.pool(s for _, s in per_run),
                  evaluate.pool(s for r, s in per_run if r.patch_free))


def choose(results: Sequence[Scored], min_precision: float = TUNE_MIN_PRECISION,
           max_false_per_min: float = TUNE_MAX_FALSE_PER_MIN) -> Scored:
    """The setting to adopt: among those with pooled precision ≥ ``min_precision`` and at most
    ``max_false_per_min`` false detections per minute on the patch-free runs, the highest recall (then
    precision, then the fewest false detections); if none qualifies, the best F1. Why recall first under
    constraints: the map needs the slips it can trust (precision) and then as many as possible."""
    if not results:
        raise ValueError("choose needs at least one scored setting")

    def fpm(s: Scored) -> float:
        v = s.patch_free.false_per_min
        return 0.0 if math.isnan(v) else v

    ok = [s for s in results if s.pooled.precision >= min_precision and fpm(s) <= max_false_per_min]
    if ok:
        return max(ok, key=lambda s: (s.pooled.recall, s.pooled.precision, -fpm(s)))
    return max(results, key=lambda s: (s.f1, -fpm(s)))


# ---- slope versus flat ------------------------------------------------------------------------------


def poisson_rate_test(events_a: int, exposure_a: float, events_b: int, exposure_b: float) -> float:
    """One-sided p-value of H0 "rate a ≤ rate b" for Poisson counts over exposures (here footholds): the
    exact conditional test, given the total n the count of a is Binomial(n, E_a / (E_a + E_b)) at equal
    rates; p = P(X ≥ events_a)."""
    if exposure_a <= 0 or exposure_b <= 0:
        raise ValueError(f"exposures must be positive, got {exposure_a}, {exposure_b}")
    if events_a < 0 or events_b < 0:
        raise ValueError(f"event counts must be >= 0, got {events_a}, {events_b}")
    from scipy.stats import binomtest

    n = events_a + events_b
    if n == 0:
        return 1.0
    return float(binomtest(events_a, n, exposure_a / (exposure_a + exposure_b), alternative="greater").pvalue)


def _cell_classes(terrain: Any, ix: np.ndarray, iy: np.ndarray, res_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(sloped, flat) masks of cells (ix, iy): the terrain's slope at the centre and the four corners."""
    cx, cy = cell_center(ix, iy, res_m)
    slopes = []
    for dx, dy in ((0.0, 0.0), (-0.5, -0.5), (-0.5, 0.5), (0.5, -0.5), (0.5, 0.5)):
        gx, gy = terrain.gradient_at(cx + dx * res_m, cy + dy * res_m)
        slopes.append(np.degrees(np.arctan(np.hypot(gx, gy))))
    s = np.stack(slopes)
    return s.min(axis=0) >= SLOPED_MIN_DEG, s.max(axis=0) <= FLAT_MAX_DEG


def replay(cache: Path, run: SlipRun, config: SlipConfig | None = None, until_s: float = math.inf
           ) -> tuple[Any, list[ProprioFrames]]:
    """A recorded run's frame batches (those starting by ``until_s``) stepped through a fresh agent
    pipeline with ``config`` (the defaults without), flushed; the pipeline and those batches."""
    from agent.pipeline import ScoutPipeline

    agent = _agent(run)
    slip = config if config is not None else SlipConfig()
    pipeline = ScoutPipeline(RobotModel.load(ROBOT), AgentConfig(mission="replay", agent=agent, robot=ROBOT, slip=slip))
    stepped: list[ProprioFrames] = []
    for frames in read_frames(run_dir(cache, run) / "rec" / f"{agent}.proprio"):
        if float(frames.t[0]) > until_s:
            break
        pipeline.step(frames)
        stepped.append(frames)
    pipeline.flush()
    return pipeline, stepped


def slope_counts(cache: Path, data: RunData, config: SlipConfig) -> dict[str, int]:
    """The run's frames (up to the scored span's end) replayed through a fresh agent pipeline with
    ``config``; the footholds and slip events its map holds in all, in the sloped and in the flat cells
    (cells at the agent's estimated positions, classes by the true terrain); and, as a cross-check, the
    truth's stances and slip events in all and in both classes, by each stance's mean true contact point."""
    from sim_fleet.terrains.registry import make_terrain

    run = data.run
    pipeline, _ = replay(cache, run, config, float(data.foot_limit_s.max()))
    terrain = make_terrain(run.terrain, seed=run.seed)
    fh = pipeline.grid.raster("slip", "footholds")
    ev = pipeline.grid.raster("slip", "events")
    rows, cols = np.nonzero(np.isfinite(fh.data) & (fh.data > 0))
    ix0, iy0 = round(fh.origin[0] / fh.res), round(fh.origin[1] / fh.res)
    sloped, flat = _cell_classes(terrain, ix0 + cols, iy0 + rows, fh.res)
    f, e = fh.data[rows, cols], np.nan_to_num(ev.data[rows, cols])
    out = {"footholds": int(f.sum()), "events": int(e.sum()),
           "sloped_footholds": int(f[sloped].sum()), "sloped_events": int(e[sloped].sum()),
           "flat_footholds": int(f[flat].sum()), "flat_events": int(e[flat].sum())}
    with np.load(truth_path(cache, run)) as tr:
        t, cp = tr["t"], tr["contact_p"]
    st = data.stances
    xy = np.full((len(st), 2), np.nan)
    for i, (foot, a, b) in enumerate(zip(st.foot, st.t_start_s, st.t_end_s, strict=True)):
        sel = (t >= a) & (t <= b) & np.isfinite(cp[:, foot, 0])
        if sel.any():
            xy[i] = cp[sel, foot, :2].mean(axis=0)
    good = np.isfinite(xy).all(axis=1)
    t_sl, t_fl = np.zeros(len(st), bool), np.zeros(len(st), bool)
    if good.any():
        k = np.floor(xy[good] / fh.res).astype(np.int64)
        t_sl[good], t_fl[good] = _cell_classes(terrain, k[:, 0], k[:, 1], fh.res)
    slip = st.is_slip
    out.update({"truth_stances": len(st), "truth_events": int(slip.sum()),
                "truth_sloped_stances": int(t_sl.sum()), "truth_sloped_events": int((slip & t_sl).sum()),
                "truth_flat_stances": int(t_fl.sum()), "truth_flat_events": int((slip & t_fl).sum())})
    return out


def slope_test(counts: Sequence[Mapping[str, int]]) -> dict[str, Any]:
    """Pool the runs' counts (added) and test sloped > flat, for the map and for the truth."""
    tot = {k: int(sum(c[k] for c in counts)) for k in counts[0]} if counts else {}
    out: dict[str, Any] = {"runs": len(counts), "pooled": tot}
    for label, (es, fs, ef, ff) in {
        "map": ("sloped_events", "sloped_footholds", "flat_events", "flat_footholds"),
        "truth": ("truth_sloped_events", "truth_sloped_stances", "truth_flat_events", "truth_flat_stances"),
    }.items():
        if not tot or tot[fs] <= 0 or tot[ff] <= 0:
            out[label] = {"p_value": math.nan, "passed": False}
            continue
        p = poisson_rate_test(tot[es], tot[fs], tot[ef], tot[ff])
        enough = tot[es] + tot[ef] >= SLOPE_TEST_MIN_EVENTS
        out[label] = {"sloped_rate": tot[es] / tot[fs], "flat_rate": tot[ef] / tot[ff], "events": tot[es] + tot[ef],
                      "p_value": p, "enough_events": enough, "passed": bool(enough and p < SLOPE_TEST_ALPHA)}
    return out


# ---- the whole procedure ----------------------------------------------------------------------------


def _settings_dict(cfg: SlipConfig, grid: Mapping[str, Sequence[Any]]) -> dict[str, Any]:
    return {"mode": cfg.mode, **{k: getattr(cfg, k) for k in sorted(grid)}}


def _score_of(d: Mapping[str, Any]) -> SlipScore:
    return SlipScore(d["mode"], d["detected"], d["matched_detections"], d["slip_events"], d["caught_events"],
                     d["duration_s"])


def _load_memo(path: Path, key: Mapping[str, Any]) -> dict[str, Scored]:
    """Scores of settings swept earlier on the same tuning runs (the sweep is the costly part)."""
    if not path.exists():
        return {}
    saved = json.loads(path.read_text())
    if saved.get("key") != json.loads(json.dumps(key)):
        return {}
    return {name: Scored(SlipConfig(**v["config"]), _score_of(v["pooled"]), _score_of(v["patch_free"]))
            for name, v in saved["scores"].items()}


def _save_memo(path: Path, key: Mapping[str, Any], memo: Mapping[str, Scored]) -> None:
    scores = {name: {"config": s.config.model_dump(), "pooled": s.pooled.as_dict(),
                     "patch_free": s.patch_free.as_dict()} for name, s in memo.items()}
    path.write_text(json.dumps({"key": key, "scores": scores}, default=float))


def tune_and_score(cache: Path, runs: Sequence[SlipRun], sweep: Mapping[str, Mapping[str, Sequence[Any]]] = SWEEP,
                   progress: bool = True) -> dict[str, Any]:
    """Sweep each mode on the tuning runs, choose, score the choice on the validation runs."""
    from rich.progress import Progress

    loaded = [load_run(cache, r) for r in runs]
    tuning = [d for d in loaded if d.run.role == "tuning"]
    validation = [d for d in loaded if d.run.role == "validation"]
    result: dict[str, Any] = {
        "runs": {d.run.name: {**d.run.key(), **d.summary, "scored_s": d.duration_s, "stances": len(d.stances),
                              "slip_events": int(d.stances.is_slip.sum())} for d in loaded},
        "definition": {"slide_m": 0.02, "stance_gap_s": 0.06, "match_tolerance_s": evaluate.MATCH_TOLERANCE_S},
        "choice": {"min_precision": TUNE_MIN_PRECISION, "max_false_per_min_patch_free": TUNE_MAX_FALSE_PER_MIN},
        "modes": {},
    }
    default_mode = SlipConfig().mode
    with Progress(disable=not progress) as bar:
        for mode, grid in sweep.items():
            settings = grid_settings(mode, grid)
            task = bar.add_task(f"sweep {mode}", total=len(settings))
            t0 = time.perf_counter()
            memo_path = cache / f"sweep-{mode}.json"
            memo_key = {"tuning": [d.run.key() for d in tuning], "base": SlipConfig().model_dump()}
            memo = _load_memo(memo_path, memo_key)
            scored = []
            for cfg in settings:
                name = json.dumps(_settings_dict(cfg, grid), sort_keys=True)
                if name not in memo:
                    memo[name] = score(cfg, tuning)
                scored.append(memo[name])
                bar.advance(task)
            _save_memo(memo_path, memo_key, memo)
            best = choose(scored)
            val = score(best.config, validation)
            per_run = {d.run.name: d.score(best.config).as_dict() for d in validation}
            before = score(SlipConfig(**{**SlipConfig().model_dump(), **PREVIOUS[mode]}), validation)
            result["modes"][mode] = {
                "swept": len(settings), "sweep_wall_s": time.perf_counter() - t0,
                "chosen": _settings_dict(best.config, grid),
                "tuning": {"pooled": best.pooled.as_dict(), "patch_free": best.patch_free.as_dict()},
                "validation": {"pooled": val.pooled.as_dict(), "patch_free": val.patch_free.as_dict(),
                               "per_run": per_run},
                "previous_settings": PREVIOUS[mode],
                "previous_validation": {"pooled": before.pooled.as_dict(), "patch_free": before.patch_free.as_dict()},
                "top_tuning": [{**_settings_dict(s.config, grid), "precision": s.pooled.precision,
                                "recall": s.pooled.recall, "false_per_min_patch_free": s.patch_free.false_per_min}
                               for s in sorted(scored, key=lambda s: -s.f1)[:5]],
            }
            v = val.pooled
            result["modes"][mode]["accepted"] = bool(
                v.precision >= ACCEPT_PRECISION and v.recall >= ACCEPT_RECALL
                and not val.patch_free.false_per_min > ACCEPT_FALSE_PER_MIN)
            result["modes"][mode]["enough_events"] = v.slip_events >= POOL_MIN_EVENTS
    default_cfg = SlipConfig(**{**SlipConfig().model_dump(), **result["modes"][default_mode]["chosen"]})
    mapped = {d.run.name: slope_counts(cache, d, default_cfg) for d in validation}
    result["footholds_vs_stances"] = footholds_vs_stances(mapped)
    slope_runs = [d for d in validation if d.run.terrain == SLOPE_TEST_TERRAIN and d.run.patch_free]
    if slope_runs:
        counts = [mapped[d.run.name] for d in slope_runs]
        result["slope_vs_flat"] = {"terrain": SLOPE_TEST_TERRAIN, "seeds": [d.run.seed for d in slope_runs],
                                   "mode": default_mode, "per_run": counts, **slope_test(counts)}
    return result


def footholds_vs_stances(mapped: Mapping[str, Mapping[str, int]]) -> dict[str, Any]:
    """The slip layer's counts against the truth's, per run and pooled: footholds against stances, and
    the rate a planner reads (events over footholds) against the true share of slipping stances."""
    keys = ("footholds", "events", "truth_stances", "truth_events")
    pooled = {k: int(sum(c[k] for c in mapped.values())) for k in keys}

    def rates(c: Mapping[str, int]) -> dict[str, float]:
        return {"map_rate": c["events"] / c["footholds"] if c["footholds"] else math.nan,
                "true_rate": c["truth_events"] / c["truth_stances"] if c["truth_stances"] else math.nan}

    return {"per_run": {name: {**{k: c[k] for k in keys}, **rates(c)} for name, c in mapped.items()},
            "pooled": {**pooled, **rates(pooled)}}


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sim_fleet.slip_tuning", description=__doc__.splitlines()[0])
    ap.add_argument("--cache", type=Path, required=True, help="folder for the recorded runs (outside the repo)")
    ap.add_argument("--quick", action="store_true", help=f"only {', '.join(QUICK_RUNS)}")
    ap.add_argument("--jobs", type=int, default=2, help="runs simulated at once")
    ap.add_argument("--rerecord", action="store_true", help="simulate every run again (after a physics change)")
    ap.add_argument("--record-only", action="store_true")
    ap.add_argument("--recorded-only", action="store_true",
                    help="simulate nothing: tune and score on the runs already in the cache")
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    runs = [r for r in RUNS if not args.quick or r.name in QUICK_RUNS]
    args.cache.mkdir(parents=True, exist_ok=True)
    if args.recorded_only:
        runs = recorded_runs(args.cache, runs)
    else:
        record(args.cache, runs, args.jobs, args.rerecord)
    if args.record_only:
        return 0
    result = tune_and_score(args.cache, runs, progress=not args.no_progress)
    result["date"] = time.strftime("%Y-%m-%d")
    text = json.dumps(result, indent=1, default=float)
    (args.cache / ("results-quick.json" if args.quick else "results.json")).write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
