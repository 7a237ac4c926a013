"""``transfer``: does a team's fused map predict what a fresh scout then experiences on a route?

1. Mapping: a team maps the ground of the candidate routes by **fixed routes** (or, with
   ``--mapping-dir DIR``, the team is that of an exploration folder, ``sim-fleet explore --out DIR``; see
   docs/RESULTS.md): one scout per candidate walks a lane offset :data:`LANE_OFFSET_M` to the side of it,
   so no mapping scout treads the fresh scouts' footholds. Their grids are merged exactly
   (``merge_grids``, the fusion server's merge): the fused map.
2. Prediction: each candidate (direct, via-a, via-b) is cut into :data:`SEGMENT_M` pieces of arc length;
   a piece's predicted CoT, GIIM, GIAM (means of the cells' means) and slip rate (events / footholds)
   come from the fused map's cells within :data:`CORRIDOR_M` of it; the routes are ranked by the
   predicted whole-corridor values.
3. Experience: fresh scouts walk the candidates themselves (the ``lunar-routes`` runs of the same seeds:
   the same specs, so a folder of those runs is reused as is), and the same pieces are read from each
   fresh scout's own grid.

Reported: per metric the correlation (Pearson, Spearman) of predicted against experienced over every
piece of every route and seed, and the rank agreement of the routes (Kendall's τ per seed, share of seeds
where the predicted best route was the experienced best).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from agent.grid import LocalGrid, merge_grids
from sim_fleet.experiments import lunar_routes
from sim_fleet.experiments.cells import Cells, grid_cells, merged_bbox, route_length, route_position
from sim_fleet.experiments.options import ExperimentOptions, scout_job
from sim_fleet.experiments.output import Report, fmt, write_outputs
from sim_fleet.experiments.runs import RunRecord, RunSpec, run_all
from sim_fleet.experiments.stats import correlation, kendall_tau, summarize
from sim_fleet.terrains.registry import make_terrain

NAME = "transfer"
LANE_OFFSET_M = 0.3
"""Lateral offset of a mapping lane from its candidate (left of the walking direction); within the 1 m
of level ground around every landmark, so a lane starts on level ground too."""
SEGMENT_M = 2.0
CORRIDOR_M = 0.75
METRICS = (("cot", "CoT", True), ("slip_rate", "slip rate", True), ("giim", "GIIM (rad)", False),
           ("giam", "GIAM (m/s²)", False))
"""(key, label, lower is better)."""
MAPPING = "fixed-routes"
EXPLORED = "explored"
"""``--mapping-dir DIR``: the team's grids are those of an exploration folder (``sim-fleet explore``)."""


@dataclass(frozen=True)
class Design:
    terrain_seeds: tuple[int, ...]
    routes: tuple[str, ...]
    duration_s: float
    segment_m: float = SEGMENT_M

    @staticmethod
    def for_options(opts: ExperimentOptions) -> Design:
        n = opts.count(tiny=1, quick=1, full=2)
        if opts.size == "tiny":
            return Design(tuple(range(n)), ("direct", "via-a"), 6.0, 0.5)
        if opts.size == "quick":
            return Design(tuple(range(n)), lunar_routes.ROUTES, 45.0)
        return Design(tuple(range(n)), lunar_routes.ROUTES, 200.0)

    def fresh(self) -> lunar_routes.Design:
        return lunar_routes.Design(self.terrain_seeds, self.routes, self.duration_s)


def offset_route(points: list[tuple[float, float]], offset_m: float) -> list[tuple[float, float]]:
    """The polyline moved ``offset_m`` to its left (vertices along the mean of the adjacent normals)."""
    pts = np.asarray(points, dtype=np.float64)
    d = np.diff(pts, axis=0)
    n = np.column_stack([-d[:, 1], d[:, 0]]) / np.linalg.norm(d, axis=1, keepdims=True)
    normals = np.vstack([n[:1], n[:-1] + n[1:], n[-1:]])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    moved = pts + offset_m * normals
    return [(float(x), float(y)) for x, y in moved]


def mapping_id(seed: int, route: str) -> str:
    return f"map{seed}-{route}"


def plan(opts: ExperimentOptions, design: Design, with_mapping: bool = True) -> list[RunSpec]:
    """The fresh scouts' runs (lunar-routes' specs) and, unless the team's grids come from elsewhere,
    the mapping lanes."""
    specs = lunar_routes.plan(opts, design.fresh())
    for seed in design.terrain_seeds if with_mapping else ():
        terrain = make_terrain(f"lunar:{seed}")
        for i, route in enumerate(design.routes):
            lane = offset_route(terrain.route(route), LANE_OFFSET_M)
            job = scout_job(opts, mapping_id(seed, route), terrain=f"lunar:{seed}",
                            route_name=";".join(f"{x:.3f},{y:.3f}" for x, y in lane),
                            duration_s=design.duration_s, seed=3000 + 10 * seed + i)
            specs.append(RunSpec(job, meta={"terrain_seed": seed, "route": route, "role": "mapping"}))
    return specs


def piece_values(cells: Cells, route: list[tuple[float, float]], segment_m: float) -> list[dict[str, float]]:
    """Per piece of the route: the metrics of the cells within the corridor whose nearest route point
    lies in that piece."""
    s, d = route_position(route, cells.x_m, cells.y_m)
    n = max(1, math.ceil(route_length(route) / segment_m))
    out = []
    for k in range(n):
        part = cells.select((d <= CORRIDOR_M) & (s >= k * segment_m) & (s < (k + 1) * segment_m))
        out.append({"cot": part.mean("cot"), "giim": part.mean("giim"), "giam": part.mean("giam"),
                    "slip_rate": part.slip_rate(), "cells": float(part.x_m.size)})
    return out


def corridor_values(cells: Cells, route: list[tuple[float, float]]) -> dict[str, float]:
    _, d = route_position(route, cells.x_m, cells.y_m)
    part = cells.select(d <= CORRIDOR_M)
    return {"cot": part.mean("cot"), "giim": part.mean("giim"), "giam": part.mean("giam"),
            "slip_rate": part.slip_rate(), "cells": float(part.x_m.size)}


def team_grids(seed: int, design: Design, records: dict[str, RunRecord]) -> list[LocalGrid]:
    """The mapping lanes' own grids of one seed."""
    return [records[mapping_id(seed, r)].grid() for r in design.routes if mapping_id(seed, r) in records]


def mapping_folder(folder: Path) -> tuple[int, list[LocalGrid]]:
    """A team's grids from a run folder (``sim-fleet explore --out DIR`` or ``sim-fleet run --out DIR``:
    ``DIR/<agent>/grid.npz``) and the lunar seed of its terrain (``DIR/run_summary.json``)."""
    summary = Path(folder) / "run_summary.json"
    if not summary.exists():
        raise ValueError(f"--mapping-dir {folder}: no run_summary.json (not a sim-fleet run or explore folder)")
    terrain = str(json.loads(summary.read_text()).get("terrain", ""))
    name, _, arg = terrain.partition(":")
    if name != "lunar" or not arg.isdigit():
        raise ValueError(f"--mapping-dir {folder}: terrain {terrain!r} is not lunar:<seed>")
    grids = [LocalGrid.load(p) for p in sorted(Path(folder).glob("*/grid.npz"))]
    if not grids:
        raise ValueError(f"--mapping-dir {folder}: no */grid.npz")
    return int(arg), grids


def mapping_team(folder: Path) -> list[dict[str, Any]]:
    """The mapping team's scouts as their run summary lists them (agent, mission seconds, distance, fell):
    what the explored map stands on (an empty list when the summary has none)."""
    scouts = json.loads((Path(folder) / "run_summary.json").read_text()).get("scouts", [])
    return [{"agent": str(s.get("agent")), "sim_time_s": float(s.get("sim_time_s", float("nan"))),
             "distance_m": float(s.get("distance_m", float("nan"))), "fell": bool(s.get("fell", False))}
            for s in scouts]


def analyse_seed(seed: int, design: Design, records: dict[str, RunRecord], grids: list[LocalGrid]) -> dict[str, Any]:
    terrain = make_terrain(f"lunar:{seed}")
    box = merged_bbox(grids)
    if box is None:
        return {"mapping_runs": len(grids), "routes": {}}
    fused = grid_cells(merge_grids(grids), res_m=grids[0].res_m, bbox=box)
    routes = {}
    for route in design.routes:
        fresh = records.get(lunar_routes.run_id(seed, route))
        if fresh is None:
            continue
        points = terrain.route(route)
        own = grid_cells(fresh.grid())
        routes[route] = {
            "predicted": corridor_values(fused, points), "experienced": corridor_values(own, points),
            "pieces_predicted": piece_values(fused, points, design.segment_m),
            "pieces_experienced": piece_values(own, points, design.segment_m),
            "fresh_distance_m": fresh.summary["distance_m"], "fresh_fell": fresh.summary["fell"]}
    return {"mapping_runs": len(grids), "fused_cells": int(fused.x_m.size), "routes": routes}


def run(opts: ExperimentOptions, design: Design | None = None) -> dict[str, Any]:
    design = design or Design.for_options(opts)
    mapping = MAPPING
    team: list[dict[str, Any]] = []
    if opts.mapping_dir is not None:  # the team's map from an exploration (or any run) folder
        seed, explored = mapping_folder(opts.mapping_dir)
        design = Design((seed,), design.routes, design.duration_s, design.segment_m)
        mapping = f"{EXPLORED} ({opts.mapping_dir})"
        team = mapping_team(opts.mapping_dir)
    outcome = run_all(plan(opts, design, with_mapping=opts.mapping_dir is None), opts, NAME)
    seeds = {str(s): analyse_seed(s, design, outcome.records,
                                  explored if opts.mapping_dir is not None else team_grids(s, design, outcome.records))
             for s in design.terrain_seeds}
    corr, agreement = {}, {}
    for key, _, lower_better in METRICS:
        pred, exp = [], []
        taus, best_same = [], []
        for v in seeds.values():
            for r in v["routes"].values():
                pred += [p[key] for p in r["pieces_predicted"]]
                exp += [p[key] for p in r["pieces_experienced"]]
            names = list(v["routes"])
            pr = [v["routes"][n]["predicted"][key] for n in names]
            ex = [v["routes"][n]["experienced"][key] for n in names]
            if len(names) >= 2 and all(np.isfinite(pr)) and all(np.isfinite(ex)):
                taus.append(kendall_tau(pr, ex))
                pick = np.argmin if lower_better else np.argmax
                best_same.append(float(pick(pr) == pick(ex)))
        corr[key] = correlation(pred, exp)
        agreement[key] = {"kendall_tau": summarize(taus), "best_route_agrees": summarize(best_same),
                          "seeds": len(taus)}
    results = {"design": design.__dict__, "mapping": mapping, "lane_offset_m": LANE_OFFSET_M,
               "corridor_m": CORRIDOR_M, "seeds": seeds, "correlation": corr, "rank_agreement": agreement,
               "mapping_team": team}
    return write_outputs(NAME, opts, outcome, results, _report(opts, design, seeds, corr, agreement, mapping, team))


def _plot(opts: ExperimentOptions, seeds: dict[str, Any]) -> Any:
    fig, axes = plt.subplots(1, len(METRICS), figsize=(16, 3.8), constrained_layout=True)
    for ax, (key, label, _) in zip(axes, METRICS, strict=True):
        for seed, v in seeds.items():
            for route, r in v["routes"].items():
                p = [x[key] for x in r["pieces_predicted"]]
                e = [x[key] for x in r["pieces_experienced"]]
                ax.plot(p, e, ls="", marker="o", ms=3, alpha=0.7, label=f"lunar:{seed} {route}")
        lims = ax.get_xlim()
        ax.plot(lims, lims, color="grey", lw=0.7, ls="--")
        ax.set_xlabel(f"predicted by the fused map: {label}")
        ax.set_ylabel("experienced by the fresh scout")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=6)
    path = opts.out / "transfer_pieces.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _report(opts: ExperimentOptions, design: Design, seeds: dict[str, Any], corr: dict[str, Any],
            agreement: dict[str, Any], mapping: str, team: list[dict[str, Any]] | None = None) -> Report:
    rep = Report(f"transfer: the fused map against fresh scouts ({opts.size}, state estimate {opts.state_estimate})")
    how = (f"fixed routes (one scout per candidate on a lane {LANE_OFFSET_M:g} m to its left)"
           if mapping == MAPPING
           else f"exploration: the merged grids of the team in `{mapping.removeprefix(EXPLORED).strip().strip('()')}`")
    rep.para(f"Mapping by {how}; fresh scouts walk {', '.join(design.routes)} on lunar seeds "
             f"{', '.join(map(str, design.terrain_seeds))}; pieces of {design.segment_m:g} m, corridor "
             f"{CORRIDOR_M:g} m.")
    if team:
        rep.heading("The mapping team")
        rep.table(["scout", "mission time (s)", "walked (m)", "fell"],
                  [[t["agent"], fmt(t["sim_time_s"]), fmt(t["distance_m"]), fmt(t["fell"])] for t in team])
    rep.heading("Predicted against experienced, per piece of route")
    rep.table(["metric", "pieces", "Pearson r", "Spearman ρ", "Spearman p"],
              [[label, corr[k]["n"], fmt(corr[k]["pearson_r"]), fmt(corr[k]["spearman_rho"]),
                fmt(corr[k]["spearman_p"])] for k, label, _ in METRICS])
    rep.heading("Route ranking: predicted against experienced")
    rep.table(["metric", "Kendall τ (mean over seeds)", "best route agrees (share of seeds)", "seeds"],
              [[label, fmt(agreement[k]["kendall_tau"]["mean"]), fmt(agreement[k]["best_route_agrees"]["mean"]),
                agreement[k]["seeds"]] for k, label, _ in METRICS])
    rows = []
    for seed, v in seeds.items():
        for route, r in v["routes"].items():
            pairs = [f"{fmt(r['predicted'][k])} / {fmt(r['experienced'][k])}" for k, _, _ in METRICS]
            rows.append([seed, route, *pairs])
    rep.table(["seed", "route", *[f"{label} predicted / experienced" for _, label, _ in METRICS]], rows)
    rep.heading("Figures")
    rep.figure(_plot(opts, seeds), "predicted against experienced per piece")
    return rep
