"""``sim-fleet bench``: the simulated-scout acceptance figures, measured, printed and saved as JSON.

Sections (``--only`` picks some):

- ``flat``: Laikago 60 s on flat lunar ground (speed, upright);
- ``ramps``: ``ramp:5/10/15/20`` up the ramp, over the platform and down (speed, upright);
- ``a1``: the same controller on A1, 60 s flat;
- ``lunar``: ``lunar:0..9`` × routes ``direct``, ``via-a``, ``via-b``: upright to the goal;
- ``fleet``: 4 scouts together on lunar terrain at 500 Hz: real-time factor of each;
- ``accuracy``: elevation RMSE on ``ramp:15`` at 0.4 m, slip detection in both detector modes against
  the ground-truth slip events (stances sliding more than 2 cm), per run and pooled over the validation
  runs, with Wilson intervals;
- ``estimation``: the onboard estimate against the truth on lunar runs, under ``nominal`` and ``ideal``
  sensors: final and worst errors, velocity RMS, and whether the drift budgets held.

The walking sections, ``fleet`` and ``estimation`` run the scouts on their own sensors and estimator
(``--state-estimate``/``--sensors``, defaults those of ``sim-fleet run``); ``accuracy`` keeps the
oracle (truth pose, ideal sensors) its detector thresholds were tuned on, until they are re-tuned under
the estimator.
"""

from __future__ import annotations

import dataclasses
import json
import os
import platform
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rich.console import Console
from rich.table import Table

from agent.config import SLIP_PAPER_MODE
from sim_fleet.control.params import TrotParams
from sim_fleet.fleet.job import ScoutJob
from sim_fleet.fleet.pool import run_fleet
from sim_fleet.report import table_console
from sim_fleet.settings import BENCH_SECTIONS
from sim_fleet.terrains.base import FrictionPatch

if TYPE_CHECKING:
    from agent.kinematics import RobotModel
    from sim_fleet.evaluate import SlipScore

WALK_S = 60.0
"""Walking time (s) of the flat, ramp and A1 runs, after the controller's initial stand."""
LUNAR_ROUTES = ("direct", "via-a", "via-b")
SLIP_PATCH = FrictionPatch(-1.5, -1.0, 1.5, 1.0, mu=0.1)
"""Low-friction patch across the flat route (x from -1.5 to 1.5 m), for the slip-detection figures."""
SLIP_CASES: tuple[dict[str, Any], ...] = (
    # Tuning. A slip that matters needs tangential force: a μ 0.3 patch over the ascending 10° run
    # (tan 10° = 0.18; the stance QP assumes μ 0.5, so the feet ask for more than the patch gives).
    # A patch with μ below tan α across a whole run is impassable (every foot on it at once: the
    # scout slides and falls within 2 s, for ramp:10 at μ 0.12-0.25 and ramp:15 at μ 0.2-0.35).
    {"name": "ramp10-up-mu030", "role": "tuning", "terrain": "ramp:10", "route": "-6,0;6,0",
     "patch": FrictionPatch(-4.2, -1.0, -1.8, 1.0, mu=0.3), "duration_s": 32.0},
    {"name": "lunar3-direct", "role": "tuning (false positives, no patch)", "terrain": "lunar:3",
     "route": "direct", "patch": None, "duration_s": 60.0},
    # Validation: other slope direction, other angle, a strip with μ below tan α (only one pair of feet
    # on it at a time, so the scout gets across), flat ground, and a second lunar field.
    {"name": "ramp10-down-mu030", "role": "validation", "terrain": "ramp:10", "route": "0,0;6,0",
     "patch": FrictionPatch(1.8, -1.0, 4.2, 1.0, mu=0.3), "duration_s": 25.0},
    {"name": "ramp15-up-strip-mu020", "role": "validation", "terrain": "ramp:15", "route": "-6,0;6,0",
     "patch": FrictionPatch(-3.4, -1.0, -3.0, 1.0, mu=0.2), "duration_s": 32.0},
    {"name": "ramp10-down-strip-mu012", "role": "validation", "terrain": "ramp:10", "route": "0,0;6,0",
     "patch": FrictionPatch(2.8, -1.0, 3.2, 1.0, mu=0.12), "duration_s": 22.0},
    {"name": "flat-mu010", "role": "validation", "terrain": "flat", "route": "direct", "patch": SLIP_PATCH,
     "duration_s": 50.0},
    {"name": "lunar5-direct", "role": "validation (no patch)", "terrain": "lunar:5", "route": "direct",
     "patch": None, "duration_s": 60.0},
)
"""Slip-detection runs of ``run_accuracy`` (laikago, 0.2 m/s, 500 Hz; ``--quick``: the first and
``flat-mu010``, 30 s each). The detector's defaults (agent.config.SlipConfig) were chosen on the tuning
runs only (a grid over ε_p, h, percentile, window, touchdown blank and contact gap: best F1 on
``ramp10-up-mu030`` with at most 1 false onset per minute on ``lunar3-direct``); the others validate."""
SLIP_QUICK = ("ramp10-up-mu030", "flat-mu010")
SLIP_MODE_OVERRIDES: dict[str, dict[str, Any]] = {"paper": dict(SLIP_PAPER_MODE), "displacement": {}}
"""SlipConfig fields changed per detector mode: the paper mode's own tuned thresholds
(``agent.config.SLIP_PAPER_MODE``); everything else is the defaults."""
SLIP_ACCEPT_RECALL = 0.5
SLIP_ACCEPT_PRECISION = 0.5
"""Issue acceptance: flag at least half of the slip events with precision >= 0.5 (pooled validation)."""
SLIP_POOL_MIN_EVENTS = 100
"""The pooled validation figures mean something from this many slip events on (docs/design.md)."""


ESTIMATION_SENSORS = ("nominal", "ideal")
"""The sensor presets the ``estimation`` section compares (the noise's share against the rest)."""
ORACLE = {"state_estimate": "truth", "sensors": "ideal"}
"""The job fields of a run on the simulator's pose (``accuracy``, until its thresholds are re-tuned)."""


def _job(name: str, out: Path, **kw: Any) -> ScoutJob:
    return ScoutJob(agent=name, out_dir=str(out), **kw)


def _estimation_jobs(out: Path, quick: bool, state_estimate: str) -> list[ScoutJob]:
    seeds = range(1) if quick else range(10)
    return [_job(f"est-lunar{s}-{preset}", out, terrain=f"lunar:{s}", route_name="direct",
                 duration_s=30.0 if quick else 200.0, sensors=preset, state_estimate=state_estimate)
            for s in seeds for preset in ESTIMATION_SENSORS]


def _estimation_row(s: dict[str, Any]) -> dict[str, Any]:
    return {"agent": s["agent"], "terrain": s["terrain"], "sensors": s["sensors"], "fell": s["fell"],
            **s["estimation"]}


def _walk_jobs(out: Path, quick: bool) -> dict[str, list[ScoutJob]]:
    dur = (20.0 if quick else WALK_S) + TrotParams().stand_s
    ramps = (15,) if quick else (5, 10, 15, 20)
    seeds = range(2) if quick else range(10)
    routes = ("direct",) if quick else LUNAR_ROUTES
    return {
        "flat": [_job("flat-laikago", out, terrain="flat", route_name="direct", duration_s=dur,
                      stop_at_goal=False)],
        "ramps": [_job(f"ramp{a}", out, terrain=f"ramp:{a}", route_name="direct", duration_s=dur + 5.0)
                  for a in ramps],
        "a1": [_job("flat-a1", out, robot="a1", terrain="flat", route_name="direct", duration_s=dur,
                    stop_at_goal=False)],
        "lunar": [_job(f"lunar{s}-{r}", out, terrain=f"lunar:{s}", route_name=r, duration_s=60.0 if quick else 200.0)
                  for s in seeds for r in routes],
    }


def _fleet_jobs(out: Path, quick: bool) -> list[ScoutJob]:
    routes = ("direct", "via-a", "via-b", "direct")
    return [_job(f"fleet-{i + 1}", out, terrain="lunar:7", route_name=r, duration_s=20.0 if quick else 60.0,
                 control_hz=500, seed=i) for i, r in enumerate(routes)]


def _with(jobs: list[ScoutJob], fields: dict[str, Any]) -> list[ScoutJob]:
    """``jobs`` with ``fields`` set (the sensing and estimation a section runs on)."""
    return [dataclasses.replace(job, **fields) for job in jobs]


def _routes(jobs: list[ScoutJob]) -> list[ScoutJob]:
    from sim_fleet.terrains.registry import make_terrain

    for job in jobs:
        if not job.route:
            job.route = make_terrain(job.terrain, patches=job.patches).route(job.route_name)
    return jobs


def _walk_row(s: dict[str, Any]) -> dict[str, Any]:
    keys = ("agent", "robot", "terrain", "route", "sim_time_s", "distance_m", "mean_speed_mps", "fell",
            "reached_goal", "real_time_factor")
    return {k: s[k] for k in keys}


def _slip_case(case: dict[str, Any], job: ScoutJob, summary: dict[str, Any], rec: Path,
               robot: RobotModel) -> tuple[dict[str, Any], dict[str, SlipScore]]:
    """One slip case's figures (the run, its stances and slip events, both detector modes' scores) and
    the scores themselves, for pooling."""
    from agent.config import AgentConfig
    from sim_fleet import evaluate

    truth_path = Path(job.out_dir or "") / job.agent / "truth.npz"
    stances, _ = evaluate.stances_from_truth_file(truth_path)
    scores = evaluate.slip_scores(rec / f"{job.agent}.proprio", truth_path, robot,
                                  AgentConfig(mission="bench", agent=job.agent, robot="laikago"),
                                  SLIP_MODE_OVERRIDES)
    patch = case["patch"]
    row = {
        "role": case["role"], "terrain": case["terrain"], "route": case["route"],
        "patch": [patch.xmin, patch.ymin, patch.xmax, patch.ymax, patch.mu] if patch else None,
        "sim_time_s": summary["sim_time_s"], "distance_m": summary["distance_m"], "fell": summary["fell"],
        "stances": len(stances), "slip_events": int(stances.is_slip.sum()),
        **{mode: score.as_dict() for mode, score in scores.items()},
    }
    return row, scores


def _pooled(cases: list[dict[str, Any]], scores: list[dict[str, SlipScore]]) -> dict[str, Any]:
    """Both modes' scores pooled over the validation cases (counts added), with the issue's acceptance:
    recall and precision at least 0.5, over at least ``SLIP_POOL_MIN_EVENTS`` slip events."""
    from sim_fleet import evaluate

    chosen = [sc for case, sc in zip(cases, scores, strict=True) if case["role"].startswith("validation")]
    out: dict[str, Any] = {"cases": sum(case["role"].startswith("validation") for case in cases)}
    for mode in evaluate.DETECTOR_MODES:
        p = evaluate.pool(sc[mode] for sc in chosen)
        out[mode] = {**p.as_dict(), "enough_events": p.slip_events >= SLIP_POOL_MIN_EVENTS,
                     "accepted": bool(p.recall >= SLIP_ACCEPT_RECALL and p.precision >= SLIP_ACCEPT_PRECISION)}
    return out


def run_accuracy(out: Path, quick: bool) -> dict[str, Any]:
    """Elevation RMSE on ramp:15 at 0.4 m; slip precision / recall of both detector modes on
    ``SLIP_CASES`` against the slip events of ``sim_fleet.truth`` (printed as a table too)."""
    from agent.config import SlipConfig
    from agent.grid import LocalGrid
    from agent.kinematics import RobotModel
    from sim_fleet import evaluate, truth
    from sim_fleet.terrains.registry import make_terrain

    rec = out / "records"
    ramp = _job("acc-ramp15", out, terrain="ramp:15", route_name="direct", duration_s=70.0, res_m=0.4, **ORACLE)
    cases = [c for c in SLIP_CASES if not quick or c["name"] in SLIP_QUICK]
    jobs = [_job(f"acc-{c['name']}", out, terrain=c["terrain"], route_name=c["route"],
                 duration_s=30.0 if quick else c["duration_s"], patches=(c["patch"],) if c["patch"] else (),
                 record_dir=str(rec), stop_at_goal=False, **ORACLE) for c in cases]
    summaries = run_fleet(_routes([ramp, *jobs]), progress=True, workers=2)
    grid = LocalGrid.load(Path(ramp.out_dir or "") / ramp.agent / "grid.npz")
    elev = evaluate.elevation_score(grid, make_terrain("ramp:15"))
    robot = RobotModel.load("laikago")
    measured = [_slip_case(case, job, summary, rec, robot)
                for case, job, summary in zip(cases, jobs, summaries[1:], strict=True)]
    slip_cases = {case["name"]: row for case, (row, _) in zip(cases, measured, strict=True)}
    pooled = _pooled(cases, [sc for _, sc in measured])
    result = {
        "elevation_ramp15": {"rmse_m": elev.rmse_m, "bias_m": elev.bias_m, "cells": elev.cells, "res_m": elev.res_m},
        "slip": {
            "detector": {mode: SlipConfig(**{**over, "mode": mode}).model_dump()
                         for mode, over in SLIP_MODE_OVERRIDES.items()},
            "events": {"stance_gap_s": truth.STANCE_GAP_S, "slide_m": truth.SLIP_SLIDE_M,
                       "match_tolerance_s": evaluate.MATCH_TOLERANCE_S,
                       "definition": "sim_fleet/truth.py and sim_fleet/evaluate.py module docstrings"},
            "cases": slip_cases,
            "validation_pooled": pooled,
        },
    }
    _print_slip_table(slip_cases, pooled)
    return result


def _fmt_ci(value: float, ci: list[float]) -> str:
    return f"{value:.2f} [{ci[0]:.2f}, {ci[1]:.2f}]"


def _print_slip_table(cases: dict[str, Any], pooled: dict[str, Any]) -> None:
    """Precision / recall (95 % Wilson intervals) of both modes per slip case and pooled over the
    validation cases; ``ok``: the issue's acceptance (recall >= 0.5, precision >= 0.5) on the pool."""
    table = Table(title="slip detection vs ground-truth slip events (stances sliding > 2 cm)")
    for col in ("case", "role", "fell", "mode", "stances", "events", "det", "precision", "recall", "false/min",
                "ok"):
        table.add_column(col)
    rows = [(name, c["role"].split(" ")[0], str(c["fell"]), str(c["stances"]), c) for name, c in cases.items()]
    rows.append(("validation pooled", f"{pooled['cases']} runs", "-", "-", pooled))
    for name, role, fell, stances, c in rows:
        for mode in ("paper", "displacement"):
            s = c[mode]
            ok = "-" if "accepted" not in s else f"{s['accepted']}" + ("" if s["enough_events"] else " (< 100 ev)")
            table.add_row(name, role, fell, mode, stances, str(s["slip_events"]), str(s["detected"]),
                          _fmt_ci(s["precision"], s["precision_ci95"]), _fmt_ci(s["recall"], s["recall_ci95"]),
                          f"{s['false_per_min']:.1f}", ok)
    Console(width=160).print(table)


def main(quick: bool = False, only: list[str] | None = None, out: Path = Path("runs/bench"),
         state_estimate: str = "ekf", sensors: str = "nominal") -> int:
    """Run the wanted sections, print their tables and write ``out/bench.json``."""
    console = table_console()
    out.mkdir(parents=True, exist_ok=True)
    wanted = set(only or BENCH_SECTIONS)
    result: dict[str, Any] = {
        "date": time.strftime("%Y-%m-%d"), "machine": f"{platform.node()} {platform.processor() or platform.machine()}",
        "cpus": os.cpu_count(), "quick": quick, "state_estimate": state_estimate, "sensors": sensors,
    }
    walk = _walk_jobs(out, quick)
    onboard = {"state_estimate": state_estimate, "sensors": sensors}
    for section in ("flat", "ramps", "a1", "lunar"):
        if section in wanted:
            console.rule(section)
            summaries = run_fleet(_routes(_with(walk[section], onboard)), progress=True, workers=2)
            result[section] = [_walk_row(s) for s in summaries]
    if "fleet" in wanted:
        console.rule("fleet: 4 scouts together, 500 Hz, lunar:7")
        summaries = run_fleet(_routes(_with(_fleet_jobs(out, quick), onboard)), progress=True)
        result["fleet"] = [_walk_row(s) for s in summaries]
    if "estimation" in wanted:
        console.rule("estimation: the onboard estimate against the truth")
        summaries = run_fleet(_routes(_estimation_jobs(out, quick, state_estimate)), progress=True, workers=2)
        result["estimation"] = [_estimation_row(s) for s in summaries]
    if "accuracy" in wanted:
        console.rule("accuracy")
        result["accuracy"] = run_accuracy(out, quick)
    print_bench(result, console)
    (out / "bench.json").write_text(json.dumps(result, indent=2))
    print(json.dumps(result))
    return 0


def print_bench(result: dict[str, Any], console: Console) -> None:
    """One table per walking section; the accuracy figures as JSON."""
    for section in ("flat", "ramps", "a1", "lunar", "fleet"):
        rows = result.get(section)
        if not rows:
            continue
        table = Table(title=section)
        for col in ("agent", "terrain", "route", "sim s", "dist m", "speed m/s", "fell", "goal", "RTF"):
            table.add_column(col)
        for r in rows:
            table.add_row(r["agent"], r["terrain"], r["route"], f"{r['sim_time_s']:.1f}", f"{r['distance_m']:.2f}",
                          f"{r['mean_speed_mps']:.3f}", str(r["fell"]), str(r["reached_goal"]),
                          f"{r['real_time_factor']:.2f}")
        console.print(table)
    if "accuracy" in result:
        console.print_json(json.dumps(result["accuracy"]))
    if result.get("estimation"):
        table = Table(title="estimation (onboard estimate against the truth)")
        for col in ("agent", "sensors", "path m", "e_xy final m", "e_xy max m", "e_z final m", "yaw rad",
                    "v RMS m/s", "xy budget", "z budget"):
            table.add_column(col)
        for r in result["estimation"]:
            table.add_row(r["agent"], r["sensors"], f"{r['path_m']:.2f}", f"{r['e_xy_final_m']:.3f}",
                          f"{r['e_xy_max_m']:.3f}", f"{r['e_z_final_m']:+.3f}", f"{r['e_yaw_final_rad']:+.4f}",
                          f"{r['v_rms_error_mps']:.4f}", "held" if r["xy_within_budget"] else "exceeded",
                          "held" if r["z_within_budget"] else "exceeded")
        console.print(table)
