"""The process pool: simulated scouts, one process each (spawn start method), and their summaries.

A scout process owns its MuJoCo world, the agent pipeline fed with its frames, and optionally the
Zenoh node that publishes the local grid. Separate worlds per process scale better on few cores than
one shared world (docs/simulation.md), and Zenoh sessions do not survive ``fork``.

Outputs under ``out_dir/<agent>/``: ``grid.npz`` (the local grid), ``truth.npz`` (ground truth: base
poses, contact points, slip labels), ``detections.json`` (slip events the agent detected) and
``summary.json``; ``out_dir/terrain_truth.{npy,json}`` once per run.
"""

from __future__ import annotations

import contextlib
import json
import multiprocessing as mp
import queue
import time
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

from sim_fleet.fleet.job import ScoutJob


def _progress(progress_q: Any, agent: str, **fields: Any) -> None:
    if progress_q is not None:
        with contextlib.suppress(queue.Full):
            progress_q.put_nowait({"agent": agent, **fields})


def run_scout(job: ScoutJob, progress_q: Any = None) -> dict[str, Any]:
    """Body of one scout process: simulate, estimate, map (and publish); returns the run summary."""
    from sim_fleet.fleet.runner import ScoutRunner  # heavy imports stay in the child

    with ScoutRunner(job) as runner:
        while not runner.finished:
            runner.step()
            distance = runner.odometer_m if job.explore else runner.distance_m
            _progress(progress_q, job.agent, t=runner.t, distance=distance, fallen=runner.fallen, done=False,
                      extra=runner.progress_note())
        summary = runner.finish()
    _progress(progress_q, job.agent, t=summary["sim_time_s"],
              distance=summary["odometer_m"] if job.explore else summary["distance_m"],
              fallen=summary["fell"], done=True)
    return summary


def run_fleet(jobs: Sequence[ScoutJob], progress: bool = True, workers: int | None = None) -> list[dict[str, Any]]:
    """Run every job in its own spawned process (at most ``workers`` at once, default all); show one
    progress bar per scout; return the summaries in job order."""
    ctx = mp.get_context("spawn")
    manager = ctx.Manager()
    try:
        progress_q = manager.Queue(maxsize=10_000)
        started = time.perf_counter()
        # leaving the block early (Ctrl-C, a scout's error) terminates the scouts: no stray processes
        with ctx.Pool(processes=workers or len(jobs), maxtasksperchild=1) as pool:
            pending = [pool.apply_async(run_scout, (job, progress_q)) for job in jobs]
            _watch(jobs, pending, progress_q, progress)
            summaries = [p.get() for p in pending]
    finally:
        manager.shutdown()
    for s in summaries:
        s["fleet_wall_s"] = time.perf_counter() - started
    return summaries


def _watch(jobs: Sequence[ScoutJob], pending: list[Any], progress_q: Any, show: bool) -> None:
    """Drain progress messages until every scout is done (rich progress bars when ``show``)."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    columns = (TextColumn("{task.description}"), BarColumn(), TextColumn("{task.fields[info]}"),
               TimeElapsedColumn())
    with Progress(*columns, disable=not show, transient=False) as bar:
        tasks = {job.agent: bar.add_task(f"{job.agent} {job.route_name}", total=job.duration_s, info="")
                 for job in jobs}
        while not all(p.ready() for p in pending):
            try:
                msg = progress_q.get(timeout=0.2)
            except queue.Empty:
                continue
            info = f"{msg['distance']:.1f} m" + (" FELL" if msg.get("fallen") else "") + msg.get("extra", "")
            bar.update(tasks[msg["agent"]], completed=msg["t"], info=info)
            if msg.get("done"):
                bar.update(tasks[msg["agent"]], completed=bar.tasks[tasks[msg["agent"]]].total)


def write_summary(out_dir: Path, summaries: list[dict[str, Any]], extra: dict[str, Any]) -> Path:
    """The run summary JSON (``out_dir/run_summary.json``)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "run_summary.json"
    path.write_text(json.dumps({**extra, "scouts": summaries}, indent=2, default=_json_default))
    return path


def _json_default(value: Any) -> Any:
    if hasattr(value, "__dataclass_fields__"):
        return asdict(value)
    if hasattr(value, "tolist"):
        return value.tolist()
    return str(value)
