"""An experiment's outputs: ``DIR/results.json`` (every number, with its runs and seeds) and
``DIR/report.md`` (tables with the paper's values beside ours, the claims, the figures); the figures
themselves are PNGs in ``DIR`` that the report names. Writing checks that every figure it names exists."""

from __future__ import annotations

import json
import math
import os
import re
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sim_fleet.experiments.options import ExperimentOptions
from sim_fleet.experiments.runs import RunOutcome

FIGURE_RE = re.compile(r"!\[[^\]]*\]\(([^)]+)\)")
"""A markdown image: its target is a figure file relative to the report."""


@dataclass
class Report:
    """The markdown report, built section by section."""

    title: str
    lines: list[str] = field(default_factory=list)

    def para(self, text: str) -> None:
        self.lines += [text, ""]

    def heading(self, text: str, level: int = 2) -> None:
        self.lines += ["#" * level + " " + text, ""]

    def table(self, header: Sequence[str], rows: Sequence[Sequence[Any]]) -> None:
        """A markdown table; a ``|`` inside a cell (``|a|``, ``|slope|``) is escaped so it does not split
        the cell."""
        self.lines.append("| " + " | ".join(_cell(h) for h in header) + " |")
        self.lines.append("|" + "---|" * len(header))
        for row in rows:
            self.lines.append("| " + " | ".join(_cell(fmt(v)) for v in row) + " |")
        self.lines.append("")

    def figure(self, path: Path, caption: str) -> None:
        self.lines += [f"![{caption}]({Path(path).name})", ""]

    def text(self) -> str:
        return "\n".join([f"# {self.title}", "", *self.lines])


def _cell(text: str) -> str:
    return text.replace("|", "\\|")


def fmt(value: Any, digits: int = 3) -> str:
    """A table cell: floats to ``digits`` significant places, NaN as ``-``."""
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        if not math.isfinite(value):
            return "-"
        return f"{value:.{digits}g}" if abs(value) < 1e4 else f"{value:.0f}"
    return str(value)


def mean_sd(s: dict[str, Any], digits: int = 3) -> str:
    """``mean ± sd (n)`` of a :func:`~sim_fleet.experiments.stats.summarize` result."""
    if not s["n"]:
        return "-"
    sd = "" if not math.isfinite(s["sd"]) else f" ± {s['sd']:.{digits}g}"
    return f"{s['mean']:.{digits}g}{sd} (n={s['n']})"


def mean_ci(s: dict[str, Any], digits: int = 3) -> str:
    """``mean [lo, hi]`` (95 % CI) of a summary."""
    if not s["n"]:
        return "-"
    lo, hi = s["ci95"]
    ci = f" [{lo:.{digits}g}, {hi:.{digits}g}]" if math.isfinite(lo) else ""
    return f"{s['mean']:.{digits}g}{ci}"


def mean_ci_n(s: dict[str, Any], digits: int = 3) -> str:
    """``mean [lo, hi] (n=N)``: the 95 % t interval over runs, and how many runs it stands on (one run:
    no interval). The issue asks for intervals; the sd stays in results.json."""
    if not s["n"]:
        return "-"
    return f"{mean_ci(s, digits)} (n={s['n']})"


def claim(holds: bool | None) -> str:
    return "holds" if holds else ("not testable" if holds is None else "does not hold")


def runs_section(outcome: RunOutcome) -> dict[str, Any]:
    """results.json's ``runs``: every run with its meta (angle, seed, route, ...), seed and outcome."""
    runs = {}
    for rid, rec in outcome.records.items():
        s = rec.summary
        runs[rid] = {"meta": s.get("meta", {}), "seed": rec.spec.job.seed, "terrain": rec.spec.job.terrain,
                     "route": rec.spec.job.route_name, "sensors": rec.spec.job.sensors,
                     "state_estimate": rec.spec.job.state_estimate, "sim_time_s": s["sim_time_s"],
                     "distance_m": s["distance_m"], "fell": s["fell"], "reached_goal": s["reached_goal"],
                     "wall_s": s["wall_s"], "counters": s.get("counters_by_policy", s["counters"]),
                     "estimation": s.get("estimation")}
    return runs


def write_outputs(name: str, opts: ExperimentOptions, outcome: RunOutcome, results: dict[str, Any],
                  report: Report) -> dict[str, Any]:
    """Write results.json and report.md into ``opts.out``; ValueError when the report names a figure
    that is not there."""
    out = Path(opts.out)
    missing = [f for f in FIGURE_RE.findall(report.text()) if not (out / f).exists()]
    if missing:
        raise ValueError(f"report of {name} names figures that were not written: {missing}")
    doc = {
        "experiment": name, "size": opts.size, "state_estimate": opts.state_estimate, "seeds": opts.seeds,
        "written_unix_s": time.time(), "runs": runs_section(outcome), "failed_runs": outcome.failed,
        "ran_now": outcome.ran, "resumed": outcome.skipped, "results": results,
    }
    _atomic(out / "results.json", json.dumps(_finite(doc), indent=1, default=str))
    _atomic(out / "report.md", report.text() + "\n")
    return doc


def _finite(value: Any) -> Any:
    """NaN and infinities as null (strict JSON)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    return value


def _atomic(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)
