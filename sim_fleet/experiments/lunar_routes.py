"""``lunar-routes`` (paper Table I, Fig. 5): the three routes (direct, via-a, via-b) on several lunar
terrain seeds; every metric from each scout's **own** grid (never a fused map), so a route's figures are
the same with or without the other scouts; both GIA support policies (``stride``, ``stance``) from one
walk (the same frames through a second pipeline); 95 % confidence intervals over the seeds; the route
ranking per metric and how stable it is across seeds (Kendall's W, share of seeds with the modal order);
the map figures.

Table I's metrics, read from the grid: total slip = the slip layer's event count over every cell (it
equals the pipeline's ``slip_events`` counter: checked per run); overall CoT, average GIIM and GIAM = the
mean of the cells' means. The paper's trajectories 1-3 are set beside direct, via-a and via-b in that
order (its figure does not say which is which; the mapping is an assumption).

The GIA consistency check: every mapped sample satisfies GIAM = |a_GIA|·sin(GIIM) (the minimising face is
the same for both), so GIAM / sin(GIIM) is the GIA's magnitude, ≈ g on average; the same ratio of the
paper's averages tells what |a_GIA| its pairs imply.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from agent.grid import LocalGrid
from schemas.limits import GIA_SUPPORT_POLICIES, GiaSupport
from sim_fleet.evaluate import elevation_score
from sim_fleet.experiments.cells import grid_cells
from sim_fleet.experiments.options import ExperimentOptions, scout_job
from sim_fleet.experiments.output import Report, fmt, mean_ci, write_outputs
from sim_fleet.experiments.posture import posture_for, stand_margins
from sim_fleet.experiments.runs import RunRecord, RunSpec, run_all
from sim_fleet.experiments.stats import kendall_w, ranks_ascending, summarize
from sim_fleet.plots import plot_layers, render_terrain_png
from sim_fleet.terrains.registry import make_terrain

NAME = "lunar-routes"
ROUTES = ("direct", "via-a", "via-b")
POLICIES: tuple[GiaSupport, ...] = ("stride", "stance")
METRICS = (("slip_total", "total slippage", True), ("cot", "overall CoT", True),
           ("giim", "avg. GIIM (rad)", False), ("giam", "avg. GIAM (m/s²)", False))
"""(key, Table I row, lower is better)."""
PAPER = {"slip_total": (21, 13, 15), "cot": (1.35, 1.12, 1.28), "giim": (0.59, 0.67, 0.71),
         "giam": (0.92, 0.71, 0.78)}
"""Table I, trajectories 1, 2, 3."""
LUNAR_G = 1.62
ROBOT = "laikago"
"""The scouts' robot (``sim-fleet run``'s default), whose stand posture the consistency check uses."""
MIN_GIIM_RAD = 0.02
"""Samples with a smaller margin are left out of GIAM / sin(GIIM) (the ratio is ill-conditioned there)."""


@dataclass(frozen=True)
class Design:
    terrain_seeds: tuple[int, ...]
    routes: tuple[str, ...]
    duration_s: float
    policies: tuple[GiaSupport, ...] = POLICIES
    walks_whole_routes: bool = False
    """``duration_s`` gives every route time to be walked to its goal (the full design; the tiny and quick
    ones cut the walks short): a scout that then ended short of its goal without falling (stuck in a
    crater) did not walk the route either, and is not averaged."""

    @staticmethod
    def for_options(opts: ExperimentOptions) -> Design:
        n = opts.count(tiny=1, quick=2, full=5)
        if opts.size == "tiny":
            return Design(tuple(range(n)), ("direct", "via-a"), 6.0)
        if opts.size == "quick":
            return Design(tuple(range(n)), ROUTES, 45.0)
        return Design(tuple(range(n)), ROUTES, 200.0, walks_whole_routes=True)


def walked_route(run: dict[str, Any], design: Design) -> bool:
    """Whether a run counts as a walk of its route: no fall, and the goal reached where the design allows it."""
    return not run["fell"] and (run["reached_goal"] or not design.walks_whole_routes)


def run_id(seed: int, route: str) -> str:
    return f"lunar{seed}-{route}"


def plan(opts: ExperimentOptions, design: Design) -> list[RunSpec]:
    specs = []
    for seed in design.terrain_seeds:
        for route in design.routes:
            # the scout's seed depends on its own terrain and route only: removing a route changes nothing
            job = scout_job(opts, run_id(seed, route), terrain=f"lunar:{seed}", route_name=route,
                            duration_s=design.duration_s, seed=1000 * seed + ROUTES.index(route)
                            if route in ROUTES else 1000 * seed + 99, gia_support=design.policies[0])
            specs.append(RunSpec(job, policies=design.policies, meta={"terrain_seed": seed, "route": route}))
    return specs


def grid_metrics(grid: LocalGrid) -> dict[str, float]:
    """Table I's metrics of one scout's own grid."""
    cells = grid_cells(grid)
    return {"slip_total": float(cells.slip_events()), "cot": cells.mean("cot"), "giim": cells.mean("giim"),
            "giam": cells.mean("giam"), "footholds": float(cells.footholds()), "cells": float(cells.x_m.size)}


def gia_consistency(samples: dict[str, np.ndarray]) -> dict[str, float]:
    """|a_GIA| implied by each sample, GIAM / sin(GIIM) (positive margins above ``MIN_GIIM_RAD``)."""
    giim, giam = samples["giim_rad"], samples["giam_mps2"]
    ok = np.isfinite(giim) & np.isfinite(giam) & (giim > MIN_GIIM_RAD)
    ratio = giam[ok] / np.sin(giim[ok])
    if not ratio.size:
        return {"samples": 0, "a_median_mps2": math.nan, "a_p5_mps2": math.nan, "a_p95_mps2": math.nan,
                "giim_mean_rad": math.nan, "giam_mean_mps2": math.nan}
    return {"samples": int(ratio.size), "a_median_mps2": float(np.median(ratio)),
            "a_p5_mps2": float(np.percentile(ratio, 5)), "a_p95_mps2": float(np.percentile(ratio, 95)),
            "giim_mean_rad": float(np.mean(giim[ok])), "giam_mean_mps2": float(np.mean(giam[ok])),
            "mean_sin_giim": float(np.mean(np.sin(giim[ok])))}


def analyse_run(rec: RunRecord) -> dict[str, Any]:
    by_policy = {}
    for policy in rec.spec.policies:
        grid = rec.grid(policy)
        m = grid_metrics(grid)
        counter = rec.summary["counters_by_policy"][policy]["slip_events"]
        by_policy[policy] = {**m, "slip_counter": counter, "slip_total_matches_counter": m["slip_total"] == counter}
    terrain = make_terrain(rec.spec.job.terrain)
    score = elevation_score(rec.grid(), terrain)
    return {"terrain_seed": rec.spec.meta["terrain_seed"], "route": rec.spec.meta["route"], "policies": by_policy,
            "elevation_rmse_m": score.rmse_m, "distance_m": rec.summary["distance_m"],
            "reached_goal": rec.summary["reached_goal"], "fell": rec.summary["fell"],
            "gia_samples": gia_consistency(rec.gia_samples()), "estimation": rec.summary.get("estimation")}


def ranking(per_run: dict[str, Any], design: Design, policy: GiaSupport) -> dict[str, Any]:
    """Per metric: each seed's order of the routes (best first), the modal order and its share, Kendall's W."""
    out = {}
    routes = list(design.routes)
    for key, _, lower_better in METRICS:
        orders, rank_rows = [], []
        for seed in design.terrain_seeds:
            runs = [per_run.get(run_id(seed, r), {}) for r in routes]
            vals = [v.get("policies", {}).get(policy, {}).get(key, math.nan) for v in runs]
            if not all(np.isfinite(vals)) or not all(runs):
                continue
            score = vals if lower_better else [-v for v in vals]
            score = [x if walked_route(v, design) else math.inf  # a fall (or a stuck scout) ranks last
                     for v, x in zip(runs, score, strict=True)]
            ranks = ranks_ascending(score)
            rank_rows.append(ranks)
            orders.append(", ".join(r for _, r in sorted(zip(ranks, routes, strict=True))))
        modal, count = Counter(orders).most_common(1)[0] if orders else ("-", 0)
        share = count / len(orders) if orders else math.nan
        out[key] = {"orders_by_seed": orders, "modal_order": modal, "modal_share": share,
                    "kendall_w": kendall_w(np.array(rank_rows)) if len(rank_rows) >= 2 else math.nan,
                    "seeds": len(orders)}
    return out


def run(opts: ExperimentOptions, design: Design | None = None) -> dict[str, Any]:
    design = design or Design.for_options(opts)
    for p in design.policies:
        if p not in GIA_SUPPORT_POLICIES:
            raise ValueError(f"unknown GIA support policy {p!r}")
    outcome = run_all(plan(opts, design), opts, NAME)
    per_run = {rid: analyse_run(rec) for rid, rec in outcome.records.items()}
    table: dict[str, Any] = {}
    rankings: dict[str, Any] = {}
    for policy in design.policies:
        table[policy] = {}
        for route in design.routes:
            every = [v for v in per_run.values() if v["route"] == route]
            rows = [v for v in every if walked_route(v, design)]  # the others did not walk it: not averaged
            table[policy][route] = {key: summarize([v["policies"][policy][key] for v in rows]) for key, _, _ in METRICS}
            table[policy][route]["seeds"] = [v["terrain_seed"] for v in rows]
            table[policy][route]["fell_seeds"] = [v["terrain_seed"] for v in every if v["fell"]]
            table[policy][route]["stuck_seeds"] = [v["terrain_seed"] for v in every
                                                   if not v["fell"] and not walked_route(v, design)]
    for policy in design.policies:
        rankings[policy] = ranking(per_run, design, policy)
    consistency = _consistency(per_run)
    results = {"design": design.__dict__, "paper": PAPER, "per_run": per_run, "table": table, "ranking": rankings,
               "gia_consistency": consistency,
               "slip_totals_match_counters": all(p["slip_total_matches_counter"] for v in per_run.values()
                                                 for p in v["policies"].values())}
    return write_outputs(NAME, opts, outcome, results, _report(opts, design, outcome.records, table, rankings,
                                                               consistency, per_run))


def _consistency(per_run: dict[str, Any]) -> dict[str, Any]:
    ours = [v["gia_samples"] for v in per_run.values() if v["gia_samples"]["samples"]]
    stand = stand_margins(ROBOT, LUNAR_G)
    paper = {}
    for i in range(3):
        giim, giam = PAPER["giim"][i], PAPER["giam"][i]
        # GIAM / sin(GIIM): the GIA magnitude a single consistent pair implies. Averages: sin is concave,
        # so mean(|a| sin θ) <= |a| sin(mean θ); over θ in [0, π/2] with that mean, mean(sin θ) is at
        # least mean(θ)/(π/2) (all samples at 0 or π/2): the smallest GIAM average any spread allows.
        paper[f"trajectory {i + 1}"] = {
            "giim_rad": giim, "giam_mps2": giam, "implied_a_mps2": giam / math.sin(giim),
            "giam_if_a_is_g": LUNAR_G * math.sin(giim), "giam_floor_any_spread": LUNAR_G * giim / (math.pi / 2),
            "support_edge_over_com_height": math.tan(giim), "posture": posture_for(giim, stand)}
    return {"ours_per_run": {"median_implied_a_mps2": summarize([o["a_median_mps2"] for o in ours]),
                             "giim_mean_rad": summarize([o["giim_mean_rad"] for o in ours]),
                             "giam_mean_mps2": summarize([o["giam_mean_mps2"] for o in ours])},
            "mean_sin_over_sin_mean": summarize([o["mean_sin_giim"] / math.sin(o["giim_mean_rad"]) for o in ours]),
            "stand": stand, "paper": paper, "lunar_g_mps2": LUNAR_G}


def _plot_metrics(opts: ExperimentOptions, design: Design, table: dict[str, Any]) -> Any:
    fig, axes = plt.subplots(1, len(METRICS), figsize=(16, 3.8), constrained_layout=True)
    x = np.arange(len(design.routes))
    width = 0.8 / (len(design.policies) + 1)
    for ax, (key, label, _) in zip(axes, METRICS, strict=True):
        for j, policy in enumerate(design.policies):
            m = [table[policy][r][key]["mean"] for r in design.routes]
            ci = [table[policy][r][key]["ci95"] for r in design.routes]
            err = np.array([[mm - c[0] if np.isfinite(c[0]) else 0, c[1] - mm if np.isfinite(c[1]) else 0]
                            for mm, c in zip(m, ci, strict=True)]).T
            ax.bar(x + j * width, m, width, yerr=err, capsize=3, label=f"ours, {policy}")
        ax.bar(x + len(design.policies) * width, [PAPER[key][ROUTES.index(r)] if r in ROUTES else np.nan
                                                  for r in design.routes], width, color="grey", label="paper")
        ax.set_xticks(x + width, design.routes)
        ax.set_title(label)
        ax.grid(alpha=0.3, axis="y")
    axes[0].legend(fontsize=7)
    path = opts.out / "lunar_routes_metrics.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _report(opts: ExperimentOptions, design: Design, records: dict[str, RunRecord], table: dict[str, Any],
            rankings: dict[str, Any], consistency: dict[str, Any], per_run: dict[str, Any]) -> Report:
    rep = Report(f"lunar-routes (paper Table I, Fig. 5): {opts.size}, state estimate {opts.state_estimate}")
    rep.para(f"Routes {', '.join(design.routes)} on lunar seeds {', '.join(map(str, design.terrain_seeds))}, "
             f"{design.duration_s:g} s at most each; metrics from each scout's own grid, mean and 95 % CI over seeds. "
             "A run whose scout fell, or (full design) stopped short of its goal without falling, is not "
             "averaged (its seed is listed) and ranks last on every metric.")
    for policy in design.policies:
        rep.heading(f"Table I, GIA support `{policy}`")
        header = ["metric", *[f"{r} (ours)" for r in design.routes], *[f"paper traj. {i + 1}" for i in range(3)]]
        rows = [[label, *[mean_ci(table[policy][r][key]) for r in design.routes], *PAPER[key]]
                for key, label, _ in METRICS]
        rows.append(["falls (seeds; not averaged)", *[", ".join(map(str, table[policy][r]["fell_seeds"])) or "-"
                                                      for r in design.routes], 0, 0, 0])
        rows.append(["stuck short of the goal (seeds; not averaged)",
                     *[", ".join(map(str, table[policy][r]["stuck_seeds"])) or "-" for r in design.routes], 0, 0, 0])
        rep.table(header, rows)
        rep.table(["metric", "modal order (best first)", "share of seeds", "Kendall's W", "seeds"],
                  [[label, rankings[policy][key]["modal_order"], fmt(rankings[policy][key]["modal_share"]),
                    fmt(rankings[policy][key]["kendall_w"]), rankings[policy][key]["seeds"]]
                   for key, label, _ in METRICS])
    rep.heading("Runs")
    rep.table(["run", "distance (m)", "goal", "fell", "elevation RMSE (m)", "slip = counter"],
              [[r, fmt(v["distance_m"]), v["reached_goal"], v["fell"], fmt(v["elevation_rmse_m"]),
                all(p["slip_total_matches_counter"] for p in v["policies"].values())] for r, v in per_run.items()])
    rep.heading("GIIM and GIAM: are the pairs physically consistent?")
    o = consistency["ours_per_run"]
    rep.para(f"Ours: per sample GIAM / sin(GIIM) = |a_GIA|; median over samples, mean over runs: "
             f"{mean_ci(o['median_implied_a_mps2'])} m/s² (lunar g = {LUNAR_G}); run means GIIM "
             f"{mean_ci(o['giim_mean_rad'])} rad, GIAM {mean_ci(o['giam_mean_mps2'])} m/s².")
    st = consistency["stand"]
    rep.para(f"{st['robot']} standing, four feet down, level ground: CoM {st['com_height_m']:.3f} m above the "
             f"contacts, nearest edge {st['half_width_m']:.3f} m to the side ({st['half_length_m']:.3f} m fore/aft): "
             f"static GIIM {st['giim_rad']:.3f} rad = atan(d/h), GIAM {st['giam_mps2']:.3f} m/s² = g·sin GIIM. "
             f"Samples: mean sin GIIM / sin mean GIIM = {mean_ci(consistency['mean_sin_over_sin_mean'])}.")
    rep.table(["paper", "GIIM", "GIAM", "GIAM/sin GIIM (m/s²)", "GIAM if |a| = g", "lowest GIAM any spread allows",
               "edge distance / CoM height", "CoM height at our width (m)", "half width at our height (m)"],
              [[k, v["giim_rad"], v["giam_mps2"], fmt(v["implied_a_mps2"]), fmt(v["giam_if_a_is_g"]),
                fmt(v["giam_floor_any_spread"]), fmt(v["support_edge_over_com_height"]),
                fmt(v["posture"]["com_height_at_our_width_m"]), fmt(v["posture"]["half_width_at_our_height_m"])]
               for k, v in consistency["paper"].items()])
    rep.heading("Figures")
    rep.figure(_plot_metrics(opts, design, table), "Table I metrics per route, both policies, with the paper's")
    seed = design.terrain_seeds[0]
    terrain = make_terrain(f"lunar:{seed}")
    path = opts.out / f"lunar{seed}_terrain.png"
    render_terrain_png(terrain, path)
    rep.figure(path, f"lunar:{seed} terrain and routes")
    for route in design.routes:
        rec = records.get(run_id(seed, route))
        if rec is None:
            continue
        grid = rec.grid()
        if grid.bounds() is None:
            continue
        png = opts.out / f"lunar{seed}_{route}_layers.png"
        plot_layers([grid], png, f"lunar:{seed}, {route}: the scout's own grid",
                    routes={route: terrain.route(route)})
        rep.figure(png, f"layers of {route} on lunar:{seed}")
    return rep
