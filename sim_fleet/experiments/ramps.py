"""``ramps`` (paper Fig. 3): the symmetric ramp walked end to end at 5°, 10°, 15° and 20°, four runs each,
each run on a fresh grid; per segment (flat, ascent, platform, descent) the layers' statistics, the
lateral-view layer profiles as figures, and the elevation RMSE against the truth per angle.

Segments come from the ramp's own landmarks (``terrains.planar``): ascent x ∈ [-4.5, -1.5], platform
[-1.5, 1.5], descent [1.5, 4.5], flat beyond; cells are those within 1 m of the route (y = 0), by their
centres. The grid is 0.4 m, the paper's resolution for its 0.0876 m RMSE.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from sim_fleet.evaluate import elevation_score
from sim_fleet.experiments.cells import Cells, grid_cells
from sim_fleet.experiments.options import ExperimentOptions, scout_job
from sim_fleet.experiments.output import Report, claim, fmt, mean_ci_n, write_outputs
from sim_fleet.experiments.runs import RunRecord, RunSpec, run_all
from sim_fleet.experiments.stats import nanmean, summarize, welch_greater
from sim_fleet.terrains.planar import RAMP_PLATFORM_M, RAMP_RUN_M
from sim_fleet.terrains.registry import make_terrain

NAME = "ramps"
RES_M = 0.4
"""The paper's grid for its ramp RMSE."""
CORRIDOR_HALF_M = 1.0
X_TOP = 0.5 * RAMP_PLATFORM_M
X_FOOT = X_TOP + RAMP_RUN_M
SEGMENTS: dict[str, tuple[float, float]] = {
    "flat": (-np.inf, np.inf),  # |x| > X_FOOT, see segment_of
    "ascent": (-X_FOOT, -X_TOP), "platform": (-X_TOP, X_TOP), "descent": (X_TOP, X_FOOT),
}
LAYERS = ("elevation", "cot", "giim", "giam")
PAPER = {"rmse_m": 0.0876, "res_m": 0.4}


@dataclass(frozen=True)
class Design:
    angles_deg: tuple[float, ...]
    runs_per_angle: int
    route: str
    duration_s: float

    @staticmethod
    def for_options(opts: ExperimentOptions) -> Design:
        runs = opts.count(tiny=2, quick=2, full=4)
        if opts.size == "tiny":
            return Design((10.0,), runs, "-4.9,0;6,0", 9.0)
        if opts.size == "quick":
            return Design((10.0, 20.0), runs, "direct", 80.0)
        return Design((5.0, 10.0, 15.0, 20.0), runs, "direct", 80.0)


def segment_of(x_m: np.ndarray) -> np.ndarray:
    """Segment name per cell centre x."""
    seg = np.full(x_m.shape, "flat", dtype=object)
    for name in ("ascent", "platform", "descent"):
        lo, hi = SEGMENTS[name]
        seg[(x_m >= lo) & (x_m < hi)] = name
    return seg


def plan(opts: ExperimentOptions, design: Design) -> list[RunSpec]:
    specs = []
    for angle in design.angles_deg:
        for k in range(design.runs_per_angle):
            job = scout_job(opts, f"ramp{angle:g}-run{k + 1}", terrain=f"ramp:{angle:g}", route_name=design.route,
                            duration_s=design.duration_s, seed=int(angle * 100) + k, res_m=RES_M)
            specs.append(RunSpec(job, meta={"angle_deg": angle, "run": k + 1}))
    return specs


def _segment_stats(cells: Cells) -> dict[str, dict[str, float]]:
    seg = segment_of(cells.x_m)
    out = {}
    for name in SEGMENTS:
        part = cells.select(seg == name)
        out[name] = {**{layer: part.mean(layer) for layer in LAYERS}, "slip_events": float(part.slip_events()),
                     "footholds": float(part.footholds()), "slip_rate": part.slip_rate(), "cells": float(part.x_m.size)}
    return out


def _profile(cells: Cells) -> dict[str, list[float]]:
    """Lateral view: per grid column (cell centre x), the mean of each layer over the corridor's cells."""
    xs = np.unique(cells.x_m)
    prof: dict[str, list[float]] = {"x_m": xs.tolist()}
    for layer in LAYERS:
        v = cells.values[layer]
        prof[layer] = [float(nanmean(v[cells.x_m == x])) if np.isfinite(v[cells.x_m == x]).any() else float("nan")
                       for x in xs]
    prof["slip_events"] = [float(np.nansum(cells.values["events"][cells.x_m == x])) for x in xs]
    return prof


def analyse_run(rec: RunRecord) -> dict[str, Any]:
    terrain = make_terrain(rec.spec.job.terrain)
    grid = rec.grid()
    cells = grid_cells(grid).where(lambda x, y: np.abs(y) <= CORRIDOR_HALF_M)
    score = elevation_score(grid, terrain)
    return {"rmse_m": score.rmse_m, "bias_m": score.bias_m, "cells": score.cells,
            "segments": _segment_stats(cells), "profile": _profile(cells),
            "slip_events_total": int(cells.slip_events())}


def run(opts: ExperimentOptions, design: Design | None = None) -> dict[str, Any]:
    design = design or Design.for_options(opts)
    outcome = run_all(plan(opts, design), opts, NAME)
    per_run = {rid: analyse_run(rec) for rid, rec in outcome.records.items()}
    by_angle: dict[str, Any] = {}
    for angle in design.angles_deg:
        at = [rid for rid, rec in outcome.records.items() if rec.spec.meta["angle_deg"] == angle]
        # a scout that fell did not walk the ramp: its run is reported, not averaged
        fell = [r for r in at if outcome.records[r].summary["fell"]]
        rids = [r for r in at if r not in fell]
        seg_summary = {
            seg: {metric: summarize([per_run[r]["segments"][seg][metric] for r in rids])
                  for metric in (*LAYERS, "slip_rate", "slip_events")}
            for seg in SEGMENTS}
        by_angle[f"{angle:g}"] = {"runs": rids, "seeds": [outcome.records[r].spec.job.seed for r in rids], "fell": fell,
                                  "rmse_m": summarize([per_run[r]["rmse_m"] for r in rids]),
                                  "segments": seg_summary, "claims": _claims(rids, per_run)}
    results = {"design": design.__dict__, "paper": PAPER, "res_m": RES_M, "per_run": per_run, "by_angle": by_angle}
    report = _report(opts, design, outcome.records, per_run, by_angle)
    return write_outputs(NAME, opts, outcome, results, report)


def _claims(rids: list[str], per_run: dict[str, Any]) -> dict[str, Any]:
    """Fig. 3's qualitative findings, per angle, over the runs (means compared; one-sided Welch p)."""
    def vals(seg: str, metric: str) -> list[float]:
        return [per_run[r]["segments"][seg][metric] for r in rids]

    def greater(a: list[float], b: list[float]) -> dict[str, Any]:
        ma, mb = nanmean(a) if a else np.nan, nanmean(b) if b else np.nan
        return {"holds": bool(ma > mb) if np.isfinite(ma) and np.isfinite(mb) else None,
                "a_mean": float(ma), "b_mean": float(mb), "p_one_sided": welch_greater(a, b)}

    return {
        "cot_ascent_above_platform": greater(vals("ascent", "cot"), vals("platform", "cot")),
        "cot_platform_above_descent": greater(vals("platform", "cot"), vals("descent", "cot")),
        "giim_ascent_above_descent": greater(vals("ascent", "giim"), vals("descent", "giim")),
        "giam_descent_above_ascent": greater(vals("descent", "giam"), vals("ascent", "giam")),
        "slip_rate_slopes_above_platform": greater(
            [float(nanmean([a, d])) for a, d in zip(vals("ascent", "slip_rate"), vals("descent", "slip_rate"),
                                                strict=True)], vals("platform", "slip_rate")),
    }


CLAIM_TEXT = {
    "cot_ascent_above_platform": "CoT: ascent above the platform",
    "cot_platform_above_descent": "CoT: platform above the descent",
    "giim_ascent_above_descent": "GIIM: ascent above the descent",
    "giam_descent_above_ascent": "GIAM: descent above the ascent",
    "slip_rate_slopes_above_platform": "slip rate: slopes above the platform",
}


def _plot_profiles(opts: ExperimentOptions, angle: float, records: dict[str, RunRecord],
                   per_run: dict[str, Any]) -> Any:
    rids = [r for r, rec in records.items() if rec.spec.meta["angle_deg"] == angle]
    panels = (("elevation", "elevation (m)"), ("slip_events", "slip events"), ("cot", "CoT (1)"),
              ("giim", "GIIM (rad)"), ("giam", "GIAM (m/s²)"))
    fig, axes = plt.subplots(len(panels), 1, figsize=(8.0, 10.0), sharex=True, constrained_layout=True)
    xs = np.linspace(-6.5, 6.5, 400)
    terrain = make_terrain(f"ramp:{angle:g}")
    for ax, (key, label) in zip(axes, panels, strict=True):
        for r in rids:
            p = per_run[r]["profile"]
            ax.plot(p["x_m"], p[key], marker=".", lw=0.8, label=r)
        if key == "elevation":
            ax.plot(xs, terrain.height_at(xs, np.zeros_like(xs)), color="k", lw=0.8, ls=":", label="truth")
        for xb in (-X_FOOT, -X_TOP, X_TOP, X_FOOT):
            ax.axvline(xb, color="grey", ls="--", lw=0.7)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, ncol=3)
    axes[-1].set_xlabel("x along the walk (m)")
    fig.suptitle(f"ramp {angle:g}°: lateral view of the layers (cells within {CORRIDOR_HALF_M:g} m of the route)")
    path = opts.out / f"ramps_profile_{angle:g}deg.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _plot_segments(opts: ExperimentOptions, by_angle: dict[str, Any]) -> Any:
    metrics = (("cot", "CoT (1)"), ("giim", "GIIM (rad)"), ("giam", "GIAM (m/s²)"), ("slip_rate", "slip rate"))
    fig, axes = plt.subplots(1, len(metrics), figsize=(15, 3.6), constrained_layout=True)
    angles = [float(a) for a in by_angle]
    for ax, (metric, label) in zip(axes, metrics, strict=True):
        for seg in SEGMENTS:
            m = [by_angle[a]["segments"][seg][metric]["mean"] for a in by_angle]
            s = [by_angle[a]["segments"][seg][metric]["sd"] for a in by_angle]
            ax.errorbar(angles, m, yerr=np.nan_to_num(s), marker="o", capsize=3, label=seg)
        ax.set_xlabel("ramp angle (deg)")
        ax.set_title(label)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    path = opts.out / "ramps_segments.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _report(opts: ExperimentOptions, design: Design, records: dict[str, RunRecord], per_run: dict[str, Any],
            by_angle: dict[str, Any]) -> Report:
    rep = Report(f"ramps (paper Fig. 3): {opts.size}, state estimate {opts.state_estimate}")
    rep.para(f"Runs per angle: {design.runs_per_angle}, at {', '.join(f'{a:g}°' for a in design.angles_deg)}, "
             f"route {design.route}, {design.duration_s:g} s at most, fresh grid per run, {RES_M:g} m cells. "
             "Segment statistics: mean of the cells' means within 1 m of the route, then the mean over runs "
             "with its 95 % t interval [lo, hi].")
    rep.heading("Elevation RMSE against the truth")
    rep.para("Runs whose scout fell are left out of every mean and claim, and listed with their RMSE.")
    rep.table(["angle", "RMSE (m), ours", "paper (0.4 m grid)", "fell (excluded)"],
              [[f"{a}°", mean_ci_n(v["rmse_m"], 3), PAPER["rmse_m"],
                "; ".join(f"{r} after {records[r].summary['distance_m']:.1f} m, RMSE {per_run[r]['rmse_m']:.3f} m"
                          for r in v["fell"]) or "-"] for a, v in by_angle.items()])
    rep.heading("Per-segment layer statistics")
    rows = []
    for a, v in by_angle.items():
        for seg in SEGMENTS:
            s = v["segments"][seg]
            rows.append([f"{a}°", seg, mean_ci_n(s["elevation"]), mean_ci_n(s["cot"]), mean_ci_n(s["giim"]),
                         mean_ci_n(s["giam"]), mean_ci_n(s["slip_rate"])])
    rep.table(["angle", "segment", "elevation (m)", "CoT", "GIIM (rad)", "GIAM (m/s²)", "slip rate"], rows)
    rep.heading("The paper's Fig. 3 findings")
    rows = []
    for a, v in by_angle.items():
        for key, text in CLAIM_TEXT.items():
            c = v["claims"][key]
            rows.append([f"{a}°", text, claim(c["holds"]), fmt(c["a_mean"]), fmt(c["b_mean"]), fmt(c["p_one_sided"])])
    rep.table(["angle", "claim", "ours", "mean (first)", "mean (second)", "one-sided p"], rows)
    rep.heading("Figures")
    rep.figure(_plot_segments(opts, by_angle), "segment means per angle")
    for angle in design.angles_deg:
        if any(rec.spec.meta["angle_deg"] == angle for rec in records.values()):
            rep.figure(_plot_profiles(opts, angle, records, per_run), f"lateral view at {angle:g} degrees")
    return rep
