"""``drift``: the map's error against the truth as a function of the sensor preset and of the distance
walked, and one scout against a team mapping the same ground.

- Presets: ``ideal``, ``nominal``, ``noisy`` on the ``direct`` route of each lunar seed. A cell's error is
  its elevation mean minus the true height at its centre; its distance is the arc length of the route
  point nearest to it (the scout walks the route once, so that is how far it had walked when it mapped
  the cell). Per 2 m of distance: the RMSE of the cells there, per run, then mean and 95 % CI over seeds.
  Beside it, the estimate's own drift (horizontal and height error against the distance walked).
- One versus a team: the single scout of the ``nominal`` preset walked the whole route; a team of two
  walks it from both ends to the middle (P_o → (0, 0) and P_g → (0, 0)), each half the distance. The
  team's grids are merged exactly (``merge_grids``, the fusion server's merge); both maps are scored on
  the cells both hold.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from agent.grid import merge_grids
from sim_fleet.experiments.cells import Cells, grid_cells, merged_bbox, route_position
from sim_fleet.experiments.options import ExperimentOptions, scout_job
from sim_fleet.experiments.output import Report, fmt, mean_ci, write_outputs
from sim_fleet.experiments.runs import RunRecord, RunSpec, run_all
from sim_fleet.experiments.stats import nanmean, summarize
from sim_fleet.terrains.base import Terrain
from sim_fleet.terrains.registry import make_terrain

NAME = "drift"
PRESETS = ("ideal", "nominal", "noisy")
TEAM_PRESET = "nominal"
MIDDLE = (0.0, 0.0)
BIN_M = 2.0


@dataclass(frozen=True)
class Design:
    terrain_seeds: tuple[int, ...]
    presets: tuple[str, ...]
    duration_s: float
    team_duration_s: float
    bin_m: float = BIN_M

    @staticmethod
    def for_options(opts: ExperimentOptions) -> Design:
        n = opts.count(tiny=1, quick=1, full=2)
        if opts.size == "tiny":
            return Design(tuple(range(n)), ("ideal", "nominal"), 6.0, 5.0, 0.5)
        if opts.size == "quick":
            return Design(tuple(range(n)), PRESETS, 60.0, 32.0)
        return Design(tuple(range(n)), PRESETS, 200.0, 100.0)


def team_routes(terrain: Terrain) -> dict[str, list[tuple[float, float]]]:
    """The two halves of ``direct``, each from its end to the middle."""
    start, goal = terrain.route("direct")[0], terrain.route("direct")[-1]
    return {"from-start": [start, MIDDLE], "from-goal": [goal, MIDDLE]}


def _route_text(points: list[tuple[float, float]]) -> str:
    return ";".join(f"{x:g},{y:g}" for x, y in points)


def plan(opts: ExperimentOptions, design: Design) -> list[RunSpec]:
    specs = []
    for seed in design.terrain_seeds:
        for preset in design.presets:
            job = scout_job(opts, f"drift-lunar{seed}-{preset}", terrain=f"lunar:{seed}", route_name="direct",
                            duration_s=design.duration_s, seed=2000 + 10 * seed, sensors=preset)
            specs.append(RunSpec(job, meta={"terrain_seed": seed, "preset": preset, "role": "single"}))
        terrain = make_terrain(f"lunar:{seed}")
        for k, (half, points) in enumerate(team_routes(terrain).items()):
            job = scout_job(opts, f"drift-lunar{seed}-team-{half}", terrain=f"lunar:{seed}",
                            route_name=_route_text(points), duration_s=design.team_duration_s,
                            seed=2000 + 10 * seed + 1 + k, sensors=TEAM_PRESET)
            specs.append(RunSpec(job, meta={"terrain_seed": seed, "preset": TEAM_PRESET, "role": "team", "half": half}))
    return specs


def cell_errors(cells: Cells, terrain: Terrain) -> np.ndarray:
    return cells.values["elevation"] - terrain.height_at(cells.x_m, cells.y_m)


def _rmse(err: np.ndarray) -> float:
    err = err[np.isfinite(err)]
    return float(np.sqrt(np.mean(err**2))) if err.size else float("nan")


def analyse_single(rec: RunRecord, terrain: Terrain, bin_m: float) -> dict[str, Any]:
    cells = grid_cells(rec.grid())
    err = cell_errors(cells, terrain)
    s, _ = route_position(terrain.route(rec.spec.job.route_name), cells.x_m, cells.y_m)
    edges = np.arange(0.0, float(s.max()) + bin_m, bin_m) if s.size else np.array([0.0, bin_m])
    bins = []
    for lo, hi in itertools.pairwise(edges):
        sel = (s >= lo) & (s < hi)
        bins.append({"s_lo_m": float(lo), "s_hi_m": float(hi), "cells": int(sel.sum()), "rmse_m": _rmse(err[sel])})
    d = rec.drift()
    est = rec.summary.get("estimation") or {}
    return {"rmse_m": _rmse(err), "bias_m": float(nanmean(err)) if err.size else float("nan"),
            "cells": int(err.size), "bins": bins, "distance_m": rec.summary["distance_m"], "fell": rec.summary["fell"],
            "e_xy_final_m": est.get("e_xy_final_m"), "e_z_final_m": est.get("e_z_final_m"),
            "pose_drift": {"s_m": d["s_m"][::20].tolist(), "e_xy_m": d["e_xy_m"][::20].tolist(),
                           "e_z_m": d["e_z_m"][::20].tolist()}}


def _key(cells: Cells) -> dict[tuple[int, int], int]:
    ix = np.floor(cells.x_m / cells.res_m).astype(np.int64)
    iy = np.floor(cells.y_m / cells.res_m).astype(np.int64)
    return {(int(a), int(b)): i for i, (a, b) in enumerate(zip(ix, iy, strict=True))}


def team_versus_one(single: RunRecord, team: list[RunRecord], terrain: Terrain) -> dict[str, Any]:
    """Elevation RMSE of the single scout's map and of the team's merged map on the cells both hold."""
    one = grid_cells(single.grid())
    grids = [r.grid() for r in team]
    box = merged_bbox(grids)
    if box is None or one.x_m.size == 0:
        return {"common_cells": 0, "single_rmse_m": float("nan"), "team_rmse_m": float("nan")}
    fused = grid_cells(merge_grids(grids), res_m=grids[0].res_m, bbox=box)
    ka, kb = _key(one), _key(fused)
    common = sorted(set(ka) & set(kb))
    ia = np.array([ka[k] for k in common], dtype=np.int64)
    ib = np.array([kb[k] for k in common], dtype=np.int64)
    e_one = cell_errors(one.select(ia), terrain) if ia.size else np.empty(0)
    e_team = cell_errors(fused.select(ib), terrain) if ib.size else np.empty(0)
    return {"common_cells": len(common), "single_rmse_m": _rmse(e_one), "team_rmse_m": _rmse(e_team),
            "single_cells": int(one.x_m.size), "team_cells": int(fused.x_m.size),
            "single_distance_m": single.summary["distance_m"],
            "team_max_distance_m": max(r.summary["distance_m"] for r in team)}


def run(opts: ExperimentOptions, design: Design | None = None) -> dict[str, Any]:
    design = design or Design.for_options(opts)
    outcome = run_all(plan(opts, design), opts, NAME)
    terrains = {seed: make_terrain(f"lunar:{seed}") for seed in design.terrain_seeds}
    singles = {rid: analyse_single(rec, terrains[rec.spec.meta["terrain_seed"]], design.bin_m)
               for rid, rec in outcome.records.items() if rec.spec.meta["role"] == "single"}
    by_preset: dict[str, Any] = {}
    for preset in design.presets:
        rids = [r for r in singles if outcome.records[r].spec.meta["preset"] == preset]
        n_bins = max((len(singles[r]["bins"]) for r in rids), default=0)
        bins = []
        for b in range(n_bins):
            vals = [singles[r]["bins"][b]["rmse_m"] for r in rids if b < len(singles[r]["bins"])]
            bins.append({"s_lo_m": b * design.bin_m, "s_hi_m": (b + 1) * design.bin_m, "rmse_m": summarize(vals)})
        by_preset[preset] = {"runs": rids, "rmse_m": summarize([singles[r]["rmse_m"] for r in rids]),
                             "e_xy_final_m": summarize([singles[r]["e_xy_final_m"] or np.nan for r in rids]),
                             "e_z_final_m": summarize([singles[r]["e_z_final_m"] or np.nan for r in rids]),
                             "bins": bins}
    team: dict[str, Any] = {}
    for seed in design.terrain_seeds:
        single = outcome.records.get(f"drift-lunar{seed}-{TEAM_PRESET}")
        members = [r for r in outcome.records.values() if r.spec.meta["role"] == "team"
                   and r.spec.meta["terrain_seed"] == seed]
        if single is not None and len(members) == 2:
            team[str(seed)] = team_versus_one(single, members, terrains[seed])
    team_summary = {k: summarize([v[k] for v in team.values()]) for k in ("single_rmse_m", "team_rmse_m")}
    results = {"design": design.__dict__, "singles": singles, "by_preset": by_preset, "team_vs_one": team,
               "team_summary": team_summary}
    return write_outputs(NAME, opts, outcome, results, _report(opts, design, singles, by_preset, team, team_summary))


def _plot_map_error(opts: ExperimentOptions, design: Design, by_preset: dict[str, Any]) -> Any:
    fig, ax = plt.subplots(figsize=(7, 4), constrained_layout=True)
    for preset, v in by_preset.items():
        mid = [0.5 * (b["s_lo_m"] + b["s_hi_m"]) for b in v["bins"]]
        m = [b["rmse_m"]["mean"] for b in v["bins"]]
        ax.plot(mid, m, marker="o", label=preset)
    ax.set_xlabel("distance walked when the cell was mapped (m)")
    ax.set_ylabel("elevation RMSE of the cells (m)")
    ax.set_title("map error against distance, per sensor preset")
    ax.grid(alpha=0.3)
    ax.legend()
    path = opts.out / "drift_map_error.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _plot_pose(opts: ExperimentOptions, singles: dict[str, Any], records_meta: dict[str, str]) -> Any:
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8), constrained_layout=True)
    colors = {"ideal": "tab:green", "nominal": "tab:blue", "noisy": "tab:red"}
    for rid, v in singles.items():
        p = v["pose_drift"]
        c = colors.get(records_meta[rid], "k")
        axes[0].plot(p["s_m"], p["e_xy_m"], color=c, lw=0.8, label=records_meta[rid])
        axes[1].plot(p["s_m"], p["e_z_m"], color=c, lw=0.8, label=records_meta[rid])
    for ax, label in zip(axes, ("horizontal error |e_xy| (m)", "height error e_z (m)"), strict=True):
        ax.set_xlabel("distance walked (m)")
        ax.set_title(label)
        ax.grid(alpha=0.3)
    handles, labels = axes[0].get_legend_handles_labels()
    uniq = dict(zip(labels, handles, strict=True))
    axes[0].legend(uniq.values(), uniq.keys(), fontsize=8)
    path = opts.out / "drift_pose.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _report(opts: ExperimentOptions, design: Design, singles: dict[str, Any], by_preset: dict[str, Any],
            team: dict[str, Any], team_summary: dict[str, Any]) -> Report:
    rep = Report(f"drift: map error against sensors and distance; one scout against a team ({opts.size}, "
                 f"state estimate {opts.state_estimate})")
    rep.para(f"Lunar seeds {', '.join(map(str, design.terrain_seeds))}, route direct, {design.duration_s:g} s "
             f"at most; the team: two scouts walking it from both ends to (0, 0), {design.team_duration_s:g} s each.")
    rep.heading("Per sensor preset")
    rep.table(["preset", "elevation RMSE (m)", "final |e_xy| (m)", "final e_z (m)", "runs"],
              [[p, mean_ci(v["rmse_m"]), mean_ci(v["e_xy_final_m"]), mean_ci(v["e_z_final_m"]), len(v["runs"])]
               for p, v in by_preset.items()])
    rep.heading("Map error against the distance walked")
    n_bins = max((len(v["bins"]) for v in by_preset.values()), default=0)
    rows = []
    for b in range(n_bins):
        row: list[Any] = [f"{b * design.bin_m:g}-{(b + 1) * design.bin_m:g}"]
        for v in by_preset.values():
            row.append(mean_ci(v["bins"][b]["rmse_m"]) if b < len(v["bins"]) else "-")
        rows.append(row)
    rep.table(["distance (m)", *[f"RMSE (m), {p}" for p in by_preset]], rows)
    rep.heading("One scout against a team of two on the same ground")
    rep.table(["seed", "common cells", "one scout RMSE (m)", "team RMSE (m)", "one scout walked (m)",
               "longest team walk (m)"],
              [[s, v["common_cells"], fmt(v["single_rmse_m"]), fmt(v["team_rmse_m"]),
                fmt(v.get("single_distance_m", float("nan"))), fmt(v.get("team_max_distance_m", float("nan")))]
               for s, v in team.items()])
    rep.para(f"Over seeds: one scout {mean_ci(team_summary['single_rmse_m'])} m, team "
             f"{mean_ci(team_summary['team_rmse_m'])} m.")
    rep.heading("Figures")
    rep.figure(_plot_map_error(opts, design, by_preset), "elevation RMSE against distance walked")
    meta = {rid: rid.rsplit("-", 1)[-1] for rid in singles}
    rep.figure(_plot_pose(opts, singles, meta), "the estimate's drift against distance walked")
    return rep
