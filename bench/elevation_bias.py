"""Where the map's elevation bias under the onboard estimator comes from, on recorded runs.

Replays each recorded run of a slip-tuning cache (``python -m sim_fleet.slip_tuning --cache DIR``
records them: the scout's proprio frames with the onboard estimate, and the simulator's truth) through
a fresh agent pipeline, and compares two numbers per run:

- the map's elevation bias: the mean, over the observed cells, of the cell's mean elevation minus the
  true height at its centre (``sim_fleet.evaluate.elevation_score``);
- the bias the estimate's pose error predicts: a foothold is placed at the estimated position, so its
  height error against the terrain *there* is ``e_z - grad h · e_xy`` (the estimate's height error,
  minus the terrain's rise over the estimate's horizontal error), averaged over the run's frames.

If the two agree, the bias is the estimator's, projected on the terrain: on a slope a horizontal error
along the fall line shows as a height error of ``tan(slope)`` times it. Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from sim_fleet import evaluate
from sim_fleet import slip_tuning as tuning
from sim_fleet.terrains.registry import make_terrain

GRADIENT_STEP_M = 0.05


def bias_of_run(cache: Path, run: tuning.SlipRun) -> dict[str, Any]:
    """One run: the map's elevation score and the bias its estimated poses predict."""
    pipeline, batches = tuning.replay(cache, run)
    t = np.concatenate([frames.t for frames in batches])
    est = np.concatenate([frames.base_p for frames in batches])
    with np.load(tuning.truth_path(cache, run)) as truth:
        true_p = np.stack([np.interp(t, truth["t"], truth["base_p"][:, k]) for k in range(3)], axis=1)
    err = est - true_p
    terrain = make_terrain(run.terrain, seed=run.seed)
    x, y, d = true_p[:, 0], true_p[:, 1], GRADIENT_STEP_M
    grad_x = (terrain.height_at(x + d, y) - terrain.height_at(x - d, y)) / (2 * d)
    grad_y = (terrain.height_at(x, y + d) - terrain.height_at(x, y - d)) / (2 * d)
    predicted = err[:, 2] - (grad_x * err[:, 0] + grad_y * err[:, 1])
    score = evaluate.elevation_score(pipeline.grid, terrain)
    return {"terrain": run.terrain, "seed": run.seed, "cells": score.cells, "res_m": score.res_m,
            "map_rmse_m": round(score.rmse_m, 4), "map_bias_m": round(score.bias_m, 4),
            "predicted_bias_m": round(float(predicted.mean()), 4), "mean_e_z_m": round(float(err[:, 2].mean()), 4),
            "final_e_xyz_m": [round(float(v), 3) for v in err[-1]]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cache", type=Path, required=True, help="a slip-tuning cache with recorded runs")
    args = ap.parse_args(argv)
    runs = tuning.recorded_runs(args.cache, tuning.RUNS)
    out = {"bench": "elevation_bias", "runs": {run.name: bias_of_run(args.cache, run) for run in runs}}
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
