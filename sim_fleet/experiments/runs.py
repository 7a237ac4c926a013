"""The runs of an experiment: one spawned scout process per run, resumable, with progress bars.

Every run is a :class:`RunSpec` (a :class:`~sim_fleet.fleet.job.ScoutJob` and a run id); its outputs
land in ``DIR/runs/<run id>/``: what ``ScoutRunner`` writes (``grid.npz``, ``truth.npz``,
``summary.json``, ``detections.json``, ``drift.png``), one ``grid-<policy>.npz`` per extra GIA support
policy (the same frames through a second pipeline, so both policies see the very same walk),
``gia_samples.npz`` (every mapped GIA sample: t, x, y, GIIM, GIAM), ``drift.npz`` (the estimate's errors
against the distance walked) and, last, ``done.json``: the spec's fingerprint. A run whose ``done.json``
matches its spec is finished and never run again (resume); one whose spec changed, or that was cut
short, runs again from the start.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import multiprocessing as mp
import os
import queue
import sys
import time
import traceback
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from agent.grid import LocalGrid
from schemas.limits import GIA_SUPPORT_POLICIES, GiaSupport
from sim_fleet.experiments.options import ExperimentOptions
from sim_fleet.fleet.job import ScoutJob

RUNS_DIR = "runs"
DONE_FILE = "done.json"


@dataclass(frozen=True)
class RunSpec:
    """One scout run of an experiment: the job (its ``agent`` is the run id) and the GIA support policies
    mapped (the job's own first, then the others through extra pipelines)."""

    job: ScoutJob
    policies: tuple[GiaSupport, ...] = ()
    meta: dict[str, Any] = field(default_factory=dict)
    """What the analysis needs to know about the run (angle, seed, route, role, ...), saved with it."""

    @property
    def run_id(self) -> str:
        return self.job.agent

    def extra_policies(self) -> tuple[GiaSupport, ...]:
        return tuple(p for p in self.policies if p != self.job.gia_support)

    def fingerprint(self) -> str:
        """A digest of everything that decides the run's outcome (not where it is written)."""
        job = dataclasses.replace(self.job, out_dir=None, record_dir=None, state_dir=None)
        text = json.dumps({"job": _plain(dataclasses.asdict(job)), "policies": list(self.policies),
                           "meta": _plain(self.meta)}, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]


@dataclass
class RunRecord:
    """A finished run, read back from its folder."""

    spec: RunSpec
    folder: Path
    summary: dict[str, Any]

    def grid(self, policy: GiaSupport | None = None) -> LocalGrid:
        """The scout's own grid under ``policy`` (default: the job's)."""
        if policy is None or policy == self.spec.job.gia_support:
            return LocalGrid.load(self.folder / "grid.npz")
        return LocalGrid.load(self.folder / f"grid-{policy}.npz")

    def gia_samples(self) -> dict[str, np.ndarray]:
        with np.load(self.folder / "gia_samples.npz") as npz:
            return {k: npz[k] for k in npz.files}

    def drift(self) -> dict[str, np.ndarray]:
        with np.load(self.folder / "drift.npz") as npz:
            return {k: npz[k] for k in npz.files}


def run_folder(out: Path, run_id: str) -> Path:
    return Path(out) / RUNS_DIR / run_id


def is_done(out: Path, spec: RunSpec) -> bool:
    """Whether ``spec`` has finished in ``out`` with this very spec (resume skips it)."""
    done = run_folder(out, spec.run_id) / DONE_FILE
    if not done.exists():
        return False
    try:
        return bool(json.loads(done.read_text()).get("fingerprint") == spec.fingerprint())
    except (OSError, ValueError):
        return False


def _plain(value: Any) -> Any:
    """JSON-able copy (tuples to lists, pydantic models to dicts)."""
    if hasattr(value, "model_dump"):
        return _plain(value.model_dump())
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return _plain(dataclasses.asdict(value))
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


# ---- the child process ------------------------------------------------------------------------------


def run_one(spec: RunSpec, out: str, progress_q: Any = None) -> dict[str, Any]:
    """Body of one run's process: simulate, map under every policy, save, mark done. Errors come back
    as ``{"error": ...}`` so one failed run does not stop the others."""
    try:
        return _run_one(spec, Path(out), progress_q)
    except Exception as err:  # reported per run, the experiment goes on
        return {"agent": spec.run_id, "error": f"{type(err).__name__}: {err}", "traceback": traceback.format_exc()}


def _run_one(spec: RunSpec, out: Path, progress_q: Any) -> dict[str, Any]:
    from agent.kinematics import RobotModel
    from agent.pipeline import ScoutPipeline
    from sim_fleet.experiments.tee import TeePipeline
    from sim_fleet.fleet.runner import ScoutRunner

    folder = run_folder(out, spec.run_id)
    (folder / DONE_FILE).unlink(missing_ok=True)
    job = dataclasses.replace(spec.job, out_dir=str(out / RUNS_DIR), publish=False)
    with ScoutRunner(job) as runner:
        base = runner.pipeline
        robot = RobotModel.load(job.robot)
        extras = {p: ScoutPipeline(robot, base.config.model_copy(update={"gia_support": p}))
                  for p in spec.extra_policies()}
        tee = TeePipeline(base.robot, base.config, grid=base.grid, extras=extras)
        runner.pipeline = tee
        while not runner.finished:
            runner.step()
            _progress(progress_q, spec.run_id, t=runner.t, total=job.duration_s, done=False)
        summary = runner.finish()
        for policy, pipeline in extras.items():
            pipeline.grid.save(folder / f"grid-{policy}.npz")
        tee.save_gia_samples(folder / "gia_samples.npz")
        drift = runner.drift()
        np.savez_compressed(folder / "drift.npz", s_m=drift.s_m, e_xy_m=drift.e_xy_m, e_z_m=drift.e_z_m,
                            e_yaw_rad=drift.e_yaw_rad)
    summary["meta"] = _plain(spec.meta)
    summary["policies"] = list(spec.policies) or [job.gia_support]
    summary["counters_by_policy"] = {job.gia_support: summary["counters"],
                                     **{p: pl.counters.as_dict() for p, pl in extras.items()}}
    (folder / "summary.json").write_text(json.dumps(_plain(summary), indent=2, default=str))
    tmp = folder / (DONE_FILE + ".tmp")
    tmp.write_text(json.dumps({"fingerprint": spec.fingerprint(), "finished_unix_s": time.time()}))
    os.replace(tmp, folder / DONE_FILE)
    _progress(progress_q, spec.run_id, t=job.duration_s, total=job.duration_s, done=True)
    return summary


def _progress(progress_q: Any, run_id: str, **fields: Any) -> None:
    if progress_q is not None:
        with contextlib.suppress(queue.Full):
            progress_q.put_nowait({"run": run_id, **fields})


# ---- the parent -------------------------------------------------------------------------------------


@dataclass
class RunOutcome:
    """What :func:`run_all` did: the finished runs (read back), which ran now, which were resumed,
    which failed (run id → error)."""

    records: dict[str, RunRecord]
    ran: list[str]
    skipped: list[str]
    failed: dict[str, str]


def run_all(specs: Sequence[RunSpec], opts: ExperimentOptions, label: str = "runs") -> RunOutcome:
    """Run every spec not yet done in ``opts.out`` (at most ``opts.jobs`` processes at once; none with
    ``opts.run_missing`` False, the report of what has finished), then read every finished run back.
    Run ids must be unique."""
    ids = [s.run_id for s in specs]
    if len(set(ids)) != len(ids):
        raise ValueError(f"duplicate run ids in {ids}")
    for s in specs:
        for p in s.policies:
            if p not in GIA_SUPPORT_POLICIES:
                raise ValueError(f"run {s.run_id}: unknown GIA support policy {p!r}")
    out = Path(opts.out)
    (out / RUNS_DIR).mkdir(parents=True, exist_ok=True)
    todo = [s for s in specs if not is_done(out, s)]
    skipped = [s.run_id for s in specs if s not in todo]
    failed: dict[str, str] = {}
    if not opts.run_missing:
        failed = {s.run_id: "not yet run" for s in todo}
        todo = []
    if todo:
        failed = _run_pool(todo, out, opts.jobs, opts.progress, label, len(skipped), len(specs))
    records = {}
    for s in specs:
        if is_done(out, s):
            folder = run_folder(out, s.run_id)
            records[s.run_id] = RunRecord(s, folder, json.loads((folder / "summary.json").read_text()))
    return RunOutcome(records, [s.run_id for s in todo], skipped, failed)


def _run_pool(todo: Sequence[RunSpec], out: Path, jobs: int, show: bool, label: str, already: int,
              total: int) -> dict[str, str]:
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    ctx = mp.get_context("spawn")
    manager = ctx.Manager()
    progress_q = manager.Queue(maxsize=10_000)
    failed: dict[str, str] = {}
    columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn())
    lines = LineLog(label, total, already) if show and not sys.stdout.isatty() else None
    try:
        with ctx.Pool(processes=min(jobs, len(todo)), maxtasksperchild=1) as pool, \
                Progress(*columns, disable=not show or lines is not None) as bar:
            overall = bar.add_task(f"{label} (runs)", total=total, completed=already)
            pending = {s.run_id: pool.apply_async(run_one, (s, str(out), progress_q)) for s in todo}
            tasks: dict[str, Any] = {}
            finished: set[str] = set()
            while len(finished) < len(pending):
                with contextlib.suppress(queue.Empty):
                    msg = progress_q.get(timeout=0.2)
                    rid = msg["run"]
                    if rid not in tasks:
                        tasks[rid] = bar.add_task(f"  {rid} (sim s)", total=round(msg["total"]))
                    bar.update(tasks[rid], completed=round(msg["t"]))
                    if lines is not None:
                        lines.running(rid, float(msg["t"]), float(msg["total"]))
                for rid, res in pending.items():
                    if rid not in finished and res.ready():
                        finished.add(rid)
                        summary = res.get()
                        if "error" in summary:
                            failed[rid] = summary["error"]
                            print(f"run {rid} failed: {summary['error']}\n{summary.get('traceback', '')}")
                        bar.advance(overall)
                        if lines is not None:
                            lines.finished(rid, rid in failed)
                        if rid in tasks:
                            bar.remove_task(tasks.pop(rid))
    finally:
        manager.shutdown()
    return failed


class LineLog:
    """Progress as plain timestamped lines, for output that is not a terminal (a log file): a live bar
    there would print nothing until the end. One line per finished run, and one per running run at
    most every ``every_s`` seconds of wall time."""

    def __init__(self, label: str, total: int, already: int, every_s: float = 60.0,
                 out: Any = None) -> None:
        self.label, self.total, self.done, self.every_s = label, total, already, every_s
        self.out = out if out is not None else sys.stdout
        self.started: dict[str, float] = {}
        self.last_line: dict[str, float] = {}

    def _print(self, text: str) -> None:
        print(f"{time.strftime('%H:%M:%S')} {self.label}: {text}", file=self.out, flush=True)

    def running(self, run_id: str, t_s: float, total_s: float) -> None:
        now = time.monotonic()
        if run_id not in self.started:
            self.started[run_id] = self.last_line[run_id] = now
            self._print(f"{run_id} started ({self.done}/{self.total} runs done)")
        elif now - self.last_line[run_id] >= self.every_s:
            self.last_line[run_id] = now
            self._print(f"{run_id} at {t_s:.0f}/{total_s:.0f} sim s, {now - self.started[run_id]:.0f} s wall")

    def finished(self, run_id: str, failed: bool) -> None:
        self.done += 1
        wall = time.monotonic() - self.started.get(run_id, time.monotonic())
        self._print(f"{run_id} {'FAILED' if failed else 'finished'} after {wall:.0f} s wall "
                    f"({self.done}/{self.total} runs done)")
