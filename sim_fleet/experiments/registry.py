"""The experiments by name, and ``all`` (each in turn, in its own subfolder of DIR)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from sim_fleet.experiments.options import ExperimentOptions

EXPERIMENTS = ("ramps", "slopes", "lunar-routes", "drift", "transfer")
"""The experiments, in the order ``all`` runs them (module ``name`` with ``-`` as ``_``, each with
``run(opts)``)."""
CHOICES = (*EXPERIMENTS, "all")


def runner(name: str) -> Callable[[ExperimentOptions], dict[str, Any]]:
    if name not in EXPERIMENTS:
        raise ValueError(f"unknown experiment {name!r}: choose one of {', '.join(CHOICES)}")
    from sim_fleet.experiments import drift, lunar_routes, ramps, slopes, transfer  # heavy: only when run

    modules = {"ramps": ramps, "slopes": slopes, "lunar-routes": lunar_routes, "drift": drift,
               "transfer": transfer}
    fn: Callable[[ExperimentOptions], dict[str, Any]] = modules[name].run
    return fn


def run_experiment(name: str, opts: ExperimentOptions) -> dict[str, dict[str, Any]]:
    """Run ``name`` into ``opts.out`` (``all``: every experiment into ``opts.out/<name>``); the written
    results, by experiment."""
    if name != "all":
        opts.out.mkdir(parents=True, exist_ok=True)
        return {name: runner(name)(opts)}
    done = {}
    for each in EXPERIMENTS:
        sub = ExperimentOptions(out=Path(opts.out) / each, size=opts.size, seeds=opts.seeds, jobs=opts.jobs,
                                state_estimate=opts.state_estimate, progress=opts.progress,
                                run_missing=opts.run_missing, mapping_dir=opts.mapping_dir)
        sub.out.mkdir(parents=True, exist_ok=True)
        done[each] = runner(each)(sub)
    return done
