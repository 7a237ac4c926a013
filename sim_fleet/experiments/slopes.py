"""``slopes`` (paper Fig. 4): CoT, GIIM, GIAM and the slip rate against the signed slope, −20° … +20°.

A positive angle is walked uphill: from the flat approach up the ramp's ascending run onto the platform
(``ramp:<α>``, route (-6, 0) → (-0.75, 0)). A negative angle is the same ramp walked the other way:
downhill, from the platform down its descending run onto the flat (route (0.75, 0) → (6, 0)). 0° walks
the ascent's route on ``ramp:0`` (flat ground, same geometry). The metrics are over the **sloped cells**:
centres on the run (x within 0.25 m of its ends excluded: the transitions) and within 1 m of the route;
per run the mean of the cells' means (slip: events / footholds), per angle mean ± sd over the runs, and
fourth-degree polynomial fits over every run's value with R².
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from sim_fleet.experiments.cells import grid_cells
from sim_fleet.experiments.options import ExperimentOptions, scout_job
from sim_fleet.experiments.output import Report, claim, fmt, mean_ci_n, write_outputs
from sim_fleet.experiments.runs import RunRecord, RunSpec, run_all
from sim_fleet.experiments.stats import fit_minimum, nanmean, polyfit, summarize, welch_greater
from sim_fleet.terrains.planar import RAMP_PLATFORM_M, RAMP_RUN_M

NAME = "slopes"
FIT_DEGREE = 4
X_TOP = 0.5 * RAMP_PLATFORM_M
X_FOOT = X_TOP + RAMP_RUN_M
INSET_M = 0.25
CORRIDOR_HALF_M = 1.0
UP_ROUTE = "-6,0;-0.75,0"
DOWN_ROUTE = "0.75,0;6,0"
METRICS = (("cot", "CoT (1)"), ("giim", "GIIM (rad)"), ("giam", "GIAM (m/s²)"), ("slip_rate", "slip rate"))
MODERATE_DEG = (5.0, 10.0)
"""The "moderate slopes" of the paper's GIIM claim."""


@dataclass(frozen=True)
class Design:
    angles_deg: tuple[float, ...]
    runs_per_angle: int
    duration_s: float
    up_route: str = UP_ROUTE
    down_route: str = DOWN_ROUTE

    @staticmethod
    def for_options(opts: ExperimentOptions) -> Design:
        runs = opts.count(tiny=1, quick=2, full=4)
        if opts.size == "tiny":  # start 0.3 m before the run: a few seconds reach the sloped cells
            return Design((-20.0, -10.0, 0.0, 10.0, 20.0), runs, 7.0, "-4.8,0;-0.75,0", "1.2,0;6,0")
        if opts.size == "quick":
            return Design((-20.0, -10.0, 0.0, 10.0, 20.0), runs, 40.0)
        return Design(tuple(float(a) for a in range(-20, 25, 5)), runs, 40.0)


def sloped_x(angle_deg: float) -> tuple[float, float]:
    """x range of the sloped cells of a run at ``angle_deg`` (the run walked, transitions excluded)."""
    if angle_deg < 0:
        return X_TOP + INSET_M, X_FOOT - INSET_M
    return -X_FOOT + INSET_M, -X_TOP - INSET_M


def plan(opts: ExperimentOptions, design: Design) -> list[RunSpec]:
    specs = []
    for angle in design.angles_deg:
        for k in range(design.runs_per_angle):
            route = design.down_route if angle < 0 else design.up_route
            rid = f"slope{'m' if angle < 0 else 'p'}{abs(angle):g}-run{k + 1}"
            job = scout_job(opts, rid, terrain=f"ramp:{abs(angle):g}", route_name=route,
                            duration_s=design.duration_s, seed=5000 + int(angle * 100) + k)
            specs.append(RunSpec(job, meta={"angle_deg": angle, "run": k + 1,
                                            "direction": "down" if angle < 0 else "up"}))
    return specs


def analyse_run(rec: RunRecord) -> dict[str, Any]:
    angle = float(rec.spec.meta["angle_deg"])
    lo, hi = sloped_x(angle)
    cells = grid_cells(rec.grid()).where(lambda x, y: (x >= lo) & (x <= hi) & (np.abs(y) <= CORRIDOR_HALF_M))
    return {"angle_deg": angle, "cells": int(cells.x_m.size), "cot": cells.mean("cot"), "giim": cells.mean("giim"),
            "giam": cells.mean("giam"), "slip_rate": cells.slip_rate(), "slip_events": cells.slip_events(),
            "footholds": cells.footholds()}


def run(opts: ExperimentOptions, design: Design | None = None) -> dict[str, Any]:
    design = design or Design.for_options(opts)
    outcome = run_all(plan(opts, design), opts, NAME)
    every = {rid: {**analyse_run(rec), "fell": bool(rec.summary["fell"])} for rid, rec in outcome.records.items()}
    # a scout that fell did not traverse the slope: its run is reported, not averaged
    per_run = {rid: v for rid, v in every.items() if not v["fell"]}
    by_angle = {}
    for angle in design.angles_deg:
        rids = [r for r, v in per_run.items() if v["angle_deg"] == angle]
        by_angle[f"{angle:g}"] = {"runs": rids, "seeds": [outcome.records[r].spec.job.seed for r in rids],
                                  "fell": [r for r, v in every.items() if v["angle_deg"] == angle and v["fell"]],
                                  **{m: summarize([per_run[r][m] for r in rids]) for m, _ in METRICS}}
    fits: dict[str, Any] = {}
    for m, _ in METRICS:
        xs = [v["angle_deg"] for v in per_run.values()]
        ys = [v[m] for v in per_run.values()]
        try:
            fits[m] = polyfit(xs, ys, FIT_DEGREE)
        except ValueError as err:
            fits[m] = {"degree": FIT_DEGREE, "coefficients": None, "r2": None, "error": str(err)}
    claims = test_claims(per_run, fits, design)
    results = {"design": design.__dict__, "per_run": every, "by_angle": by_angle, "fits": fits, "claims": claims,
               "excluded_fallen": sorted(set(every) - set(per_run))}
    return write_outputs(NAME, opts, outcome, results, _report(opts, design, by_angle, fits, claims, per_run,
                                                               {r: v for r, v in every.items() if v["fell"]}))


def _values(per_run: dict[str, Any], metric: str, angles: tuple[float, ...]) -> list[float]:
    return [v[metric] for v in per_run.values() if v["angle_deg"] in angles]


def test_claims(per_run: dict[str, Any], fits: dict[str, Any], design: Design) -> dict[str, Any]:
    """The paper's four claims on Fig. 4, each with the numbers it was decided on. "Holds" needs the
    means in the claimed order; the one-sided Welch p-values say how sure that order is."""
    lo, hi = min(design.angles_deg), max(design.angles_deg)
    ends = (lo, hi)
    out: dict[str, Any] = {}
    cot0 = _values(per_run, "cot", (0.0,))
    sides = {}
    for end in ends:
        v = _values(per_run, "cot", (end,))
        sides[f"{end:g}"] = {"mean": float(nanmean(v)) if v else np.nan, "p_above_0": welch_greater(v, cot0)}
    cot0_mean = float(nanmean(cot0)) if cot0 else np.nan
    out["cot_ends_above_flat"] = {
        "text": f"CoT at {lo:g}° and {hi:g}° above CoT at 0°", "cot_0": cot0_mean, "ends": sides,
        "holds": _all_defined([s["mean"] > cot0_mean for s in sides.values()],
                              [cot0_mean, *[s["mean"] for s in sides.values()]])}
    margins = {}
    for m in ("giim", "giam"):
        at0 = _values(per_run, m, (0.0,))
        at_end = _values(per_run, m, ends)
        m0 = float(nanmean(at0)) if at0 else np.nan
        me = float(nanmean(at_end)) if at_end else np.nan
        margins[m] = {"at_0": m0, "at_ends": me, "p_below": welch_greater(at0, at_end),
                      "holds": bool(me < m0) if np.isfinite(m0) and np.isfinite(me) else None}
    out["margins_lower_at_large_slope"] = {
        "text": f"GIIM and GIAM at |slope| = {hi:g}° below their values at 0°", **margins,
        "holds": _all_defined([margins[m]["holds"] for m in margins], [margins[m]["at_0"] for m in margins])}
    pairs = {}
    for a in MODERATE_DEG:
        up, down = _values(per_run, "giim", (a,)), _values(per_run, "giim", (-a,))
        if up and down:
            pairs[f"{a:g}"] = {"uphill": float(nanmean(up)), "downhill": float(nanmean(down)),
                               "p_up_above_down": welch_greater(up, down)}
    out["giim_uphill_above_downhill"] = {
        "text": "GIIM uphill above GIIM downhill at moderate slopes (5°, 10°)", "pairs": pairs,
        "holds": _all_defined([p["uphill"] > p["downhill"] for p in pairs.values()], [1.0] if pairs else [])}
    coef = fits["cot"].get("coefficients")
    means = {a: float(nanmean(_values(per_run, "cot", (a,)))) for a in design.angles_deg
             if _values(per_run, "cot", (a,))}
    best_mean = min(means, key=lambda a: means[a] if np.isfinite(means[a]) else np.inf) if means else np.nan
    x_min = fit_minimum(coef, lo, hi) if coef else np.nan
    out["cot_minimum_small_negative"] = {
        "text": "CoT lowest at a small negative (downhill) slope, between -10° and 0°",
        "fit_argmin_deg": x_min, "lowest_mean_at_deg": best_mean,
        "holds": bool(-12.5 <= x_min < 0.0) if np.isfinite(x_min) else None}
    return out


def _all_defined(flags: list[Any], numbers: list[Any]) -> bool | None:
    if not flags or any(f is None for f in flags) or not all(np.isfinite(n) for n in numbers):
        return None
    return bool(all(flags))


def _plot(opts: ExperimentOptions, by_angle: dict[str, Any], fits: dict[str, Any], per_run: dict[str, Any]) -> Any:
    fig, axes = plt.subplots(1, len(METRICS), figsize=(16, 3.8), constrained_layout=True)
    angles = np.array([float(a) for a in by_angle])
    style = {"cot": ("tab:red", "^"), "giim": ("tab:blue", "o"), "giam": ("tab:green", "s"), "slip_rate": ("k", "d")}
    xs = np.linspace(angles.min(), angles.max(), 200)
    for ax, (m, label) in zip(axes, METRICS, strict=True):
        color, marker = style[m]
        pts = [(v["angle_deg"], v[m]) for v in per_run.values()]
        ax.plot([p[0] for p in pts], [p[1] for p in pts], ls="", marker=marker, color=color, alpha=0.3, ms=4)
        mean = [by_angle[a][m]["mean"] for a in by_angle]
        sd = [by_angle[a][m]["sd"] for a in by_angle]
        ax.errorbar(angles, mean, yerr=np.nan_to_num(sd), ls="", marker=marker, color=color, capsize=3,
                    label="mean ± sd")
        coef = fits[m].get("coefficients")
        if coef:
            ax.plot(xs, np.polyval(coef, xs), color=color, lw=1, label=f"4th-degree fit, R² {fits[m]['r2']:.2f}")
        ax.set_xlabel("slope (deg; + uphill, − downhill)")
        ax.set_title(label)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    path = opts.out / "slopes.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _report(opts: ExperimentOptions, design: Design, by_angle: dict[str, Any], fits: dict[str, Any],
            claims: dict[str, Any], per_run: dict[str, Any], fallen: dict[str, Any]) -> Report:
    rep = Report(f"slopes (paper Fig. 4): {opts.size}, state estimate {opts.state_estimate}")
    rep.para(f"Runs per angle: {design.runs_per_angle}, at {', '.join(f'{a:g}°' for a in design.angles_deg)}; "
             "+ uphill, − downhill (the ramp walked the other way); metrics over the sloped cells, mean over runs "
             "with its 95 % t interval [lo, hi].")
    rep.para("Runs whose scout fell are left out of the means, fits and claims (they did not traverse the "
             "slope) and listed in the last column with their values.")
    rep.table(["slope", *[label for _, label in METRICS], "cells per run", "fell (excluded)"],
              [[f"{a}°", *[mean_ci_n(v[m]) for m, _ in METRICS],
                fmt(float(np.mean([per_run[r]["cells"] for r in v["runs"]])) if v["runs"] else float("nan")),
                "; ".join(f"{r}: CoT {fmt(fallen[r]['cot'])}, GIIM {fmt(fallen[r]['giim'])}" for r in v["fell"]) or "-"]
               for a, v in by_angle.items()])
    rep.heading("Fourth-degree fits")
    rep.table(["metric", "coefficients (highest power first)", "R²", "points"],
              [[label, ", ".join(f"{c:.3g}" for c in fits[m]["coefficients"]) if fits[m].get("coefficients") else
                fits[m].get("error", "-"), fmt(fits[m].get("r2") if fits[m].get("r2") is not None else float("nan")),
                fits[m].get("n", 0)] for m, label in METRICS])
    rep.heading("The paper's claims")
    c = claims
    ends = ", ".join(f"{k}°: {fmt(v['mean'])} (p {fmt(v['p_above_0'])})"
                     for k, v in c["cot_ends_above_flat"]["ends"].items())
    m = c["margins_lower_at_large_slope"]
    pairs = "; ".join(f"{k}°: up {fmt(v['uphill'])} vs down {fmt(v['downhill'])} (p {fmt(v['p_up_above_down'])})"
                      for k, v in c["giim_uphill_above_downhill"]["pairs"].items())
    rep.table(["claim", "ours", "numbers"], [
        [c["cot_ends_above_flat"]["text"], claim(c["cot_ends_above_flat"]["holds"]),
         f"0°: {fmt(c['cot_ends_above_flat']['cot_0'])}; {ends}"],
        [m["text"], claim(m["holds"]),
         "; ".join(f"{k}: 0° {fmt(m[k]['at_0'])} vs ends {fmt(m[k]['at_ends'])} (p {fmt(m[k]['p_below'])})"
                   for k in ("giim", "giam"))],
        [c["giim_uphill_above_downhill"]["text"], claim(c["giim_uphill_above_downhill"]["holds"]), pairs or "-"],
        [c["cot_minimum_small_negative"]["text"], claim(c["cot_minimum_small_negative"]["holds"]),
         f"fit minimum at {fmt(c['cot_minimum_small_negative']['fit_argmin_deg'])}°, lowest mean at "
         f"{fmt(c['cot_minimum_small_negative']['lowest_mean_at_deg'])}°"],
    ])
    rep.figure(_plot(opts, by_angle, fits, per_run), "metrics against the slope with fourth-degree fits")
    return rep
