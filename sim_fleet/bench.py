"""``sim-fleet bench``: the simulated-scout acceptance figures, measured, printed and saved as JSON.

Sections (``--only`` picks some):

- ``flat``: Laikago 60 s on flat lunar ground (speed, upright);
- ``ramps``: ``ramp:5/10/15/20`` up the ramp, over the platform and down (speed, upright);
- ``a1``: the same controller on A1, 60 s flat;
- ``lunar``: ``lunar:0..9`` × routes ``direct``, ``via-a``, ``via-b``: upright to the goal;
- ``fleet``: 4 scouts together on lunar terrain at 500 Hz: real-time factor of each;
- ``accuracy``: elevation RMSE on ``ramp:15`` at 0.4 m, slip detection across a low-friction patch in
  both detector modes, against ground truth.
"""

from __future__ import annotations

import json
import os
import platform
import time
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.table import Table

from sim_fleet.fleet import ScoutJob, run_fleet
from sim_fleet.terrain import FrictionPatch

WALK_S = 60.0
STAND_S = 1.0
LUNAR_ROUTES = ("direct", "via-a", "via-b")
SLIP_PATCH = FrictionPatch(-1.5, -1.0, 1.5, 1.0, mu=0.1)
"""Low-friction patch across the flat route (x from -1.5 to 1.5 m), for the slip-detection figures."""


def _job(name: str, out: Path, **kw: Any) -> ScoutJob:
    return ScoutJob(agent=name, out_dir=str(out), **kw)


def _walk_jobs(out: Path, quick: bool) -> dict[str, list[ScoutJob]]:
    dur = (20.0 if quick else WALK_S) + STAND_S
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


def _routes(jobs: list[ScoutJob]) -> list[ScoutJob]:
    from sim_fleet.terrain import make_terrain

    for job in jobs:
        if not job.route:
            job.route = make_terrain(job.terrain, patches=job.patches).route(job.route_name)
    return jobs


def _walk_row(s: dict[str, Any]) -> dict[str, Any]:
    keys = ("agent", "robot", "terrain", "route", "sim_time_s", "distance_m", "mean_speed_mps", "fell",
            "reached_goal", "real_time_factor")
    return {k: s[k] for k in keys}


def run_accuracy(out: Path, quick: bool) -> dict[str, Any]:
    """Elevation RMSE on ramp:15 at 0.4 m; slip precision/recall across a low-friction patch."""
    from agent.config import AgentConfig
    from agent.grid import LocalGrid
    from agent.kinematics import RobotModel
    from sim_fleet.evaluate import elevation_score, slip_scores
    from sim_fleet.terrain import make_terrain

    rec = out / "records"
    ramp = _job("acc-ramp15", out, terrain="ramp:15", route_name="direct", duration_s=70.0, res_m=0.4)
    slip = _job("acc-slip", out, terrain="flat", route_name="direct", duration_s=30.0 if quick else 50.0,
                patches=(SLIP_PATCH,), record_dir=str(rec), stop_at_goal=False)
    run_fleet(_routes([ramp, slip]), progress=True)
    grid = LocalGrid.load(Path(ramp.out_dir or "") / ramp.agent / "grid.npz")
    elev = elevation_score(grid, make_terrain("ramp:15"))
    robot = RobotModel.load("laikago")
    scores = slip_scores(rec / f"{slip.agent}.proprio", Path(slip.out_dir or "") / slip.agent / "truth.npz",
                         robot, AgentConfig(mission="bench", agent=slip.agent, robot="laikago"))
    return {
        "elevation_ramp15": {"rmse_m": elev.rmse_m, "bias_m": elev.bias_m, "cells": elev.cells, "res_m": elev.res_m},
        "slip_patch": {mode: score.as_dict() for mode, score in scores.items()},
        "slip_patch_geometry": [SLIP_PATCH.xmin, SLIP_PATCH.ymin, SLIP_PATCH.xmax, SLIP_PATCH.ymax, SLIP_PATCH.mu],
    }


def main(quick: bool = False, only: list[str] | None = None, out: Path = Path("runs/bench")) -> int:
    console = Console()
    out.mkdir(parents=True, exist_ok=True)
    wanted = set(only or ("flat", "ramps", "a1", "lunar", "fleet", "accuracy"))
    result: dict[str, Any] = {
        "date": time.strftime("%Y-%m-%d"), "machine": f"{platform.node()} {platform.processor() or platform.machine()}",
        "cpus": os.cpu_count(), "quick": quick,
    }
    walk = _walk_jobs(out, quick)
    for section in ("flat", "ramps", "a1", "lunar"):
        if section in wanted:
            console.rule(section)
            summaries = run_fleet(_routes(walk[section]), progress=True, workers=2)
            result[section] = [_walk_row(s) for s in summaries]
    if "fleet" in wanted:
        console.rule("fleet: 4 scouts together, 500 Hz, lunar:7")
        summaries = run_fleet(_routes(_fleet_jobs(out, quick)), progress=True)
        result["fleet"] = [_walk_row(s) for s in summaries]
    if "accuracy" in wanted:
        console.rule("accuracy")
        result["accuracy"] = run_accuracy(out, quick)
    print_bench(result, console)
    (out / "bench.json").write_text(json.dumps(result, indent=2))
    print(json.dumps(result))
    return 0


def print_bench(result: dict[str, Any], console: Console) -> None:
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
