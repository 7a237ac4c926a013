"""One simulated scout end to end, inside its own process: physics → frames → agent → (Zenoh).

The agent side gets only ``ProprioFrames``; the ground truth goes to ``truth.npz`` for evaluation and
never reaches the agent. Publishing uses the same :class:`agent.node.AgentNode` a real robot runs.
"""

from __future__ import annotations

import contextlib
import json
import time
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np

from agent.config import AgentConfig
from agent.kinematics import RobotModel
from agent.node import AgentNode
from agent.pipeline import ScoutPipeline
from agent.settings import AgentSettings
from agent.task_client import TaskingNode
from agent.tasking import TaskFollower
from sim_fleet.evaluate import DRIFT_XY_BUDGET, DRIFT_Z_BUDGET, DriftProfile, drift_profile
from sim_fleet.fleet.explorer import Explorer
from sim_fleet.fleet.job import ScoutJob
from sim_fleet.fleet.pacing import Pacer
from sim_fleet.plots import plot_drift
from sim_fleet.scout import SimScout
from sim_fleet.settings import SECURITY_JOB_FIELDS
from sim_fleet.terrains.friction import field_params
from sim_fleet.terrains.registry import make_terrain
from sim_fleet.truth import save_truth

DRIFT_EVERY = 10
"""Keep one frame in this many for the drift profile (50 Hz at 500 Hz control: a few MB a long run)."""


def open_node(job: ScoutJob, pipeline: ScoutPipeline, follower: TaskFollower | None = None) -> AgentNode:
    """An open node publishing ``pipeline``'s grid; the caller steps the pipeline and calls ``poll``. Its
    settings are the job's alone: the ``SCOUTMAP_*`` environment of ``sim-fleet`` is not a scout-agent's.
    With a ``follower`` (an exploring scout) it is a :class:`TaskingNode`: its statuses carry the task."""
    settings = AgentSettings.explicit(
        mission=job.mission, agent=job.agent, robot=job.robot, connect=list(job.connect),
        publish_period_s=job.publish_period_s, state_dir=Path(job.state_dir) if job.state_dir else None,
        res_m=job.res_m, gia_support=job.gia_support,
        **{name: getattr(job, name) for name in SECURITY_JOB_FIELDS},
    )
    if follower is not None:
        return TaskingNode(settings, pipeline, follower=follower).open()
    return AgentNode(settings, pipeline).open()


class ScoutRunner:
    """Steps a :class:`SimScout` in batches and feeds its frames to the agent pipeline."""

    def __init__(self, job: ScoutJob) -> None:
        self.job = job
        self.terrain = make_terrain(job.terrain, seed=job.seed, patches=job.patches,
                                    friction_field=field_params(job.friction_field))
        route = job.route or self.terrain.route(job.route_name)
        self.scout = SimScout(
            robot=job.robot, terrain=self.terrain, route=route, speed_mps=job.speed_mps,
            control_hz=job.control_hz, gravity=job.gravity_mps2, pose_noise=job.pose_noise_m, seed=job.seed,
            mission=job.mission, agent=job.agent, sensors=job.sensors, state_estimate=job.state_estimate,
        )
        self.epoch = time.time_ns()
        config = AgentConfig(mission=job.mission, agent=job.agent, epoch=self.epoch, robot=job.robot,
                             res_m=job.res_m, gia_support=job.gia_support, slip=job.slip, cot=job.cot, gia=job.gia)
        self.pipeline = ScoutPipeline(RobotModel.load(job.robot), config)
        self.truth: list[Any] = []
        self.detections: list[tuple[float, int]] = []
        """Slip onsets ``(t, foot)`` the agent detected (for evaluation against the truth)."""
        self._estimates: list[np.ndarray] = []
        """Every ``DRIFT_EVERY``-th frame's estimate (t, p, q, v) beside the truth of the same tick, for
        the drift profile (the frames themselves are not kept)."""
        self._recorder: Any = None
        self._node: AgentNode | None = None
        self.follower = TaskFollower() if job.explore else None
        self.explorer: Explorer | None = None
        self.pacer = Pacer(job.speedup)
        self._wall0 = time.perf_counter()
        self._sim_wall = 0.0

    # ---- context ------------------------------------------------------------------------------

    def __enter__(self) -> ScoutRunner:
        if self.job.record_dir:
            from agent.proprio_log import ProprioLogWriter

            path = Path(self.job.record_dir) / f"{self.job.agent}.proprio"
            path.parent.mkdir(parents=True, exist_ok=True)
            self._recorder = ProprioLogWriter(path)
        if self.job.publish:
            self._node = open_node(self.job, self.pipeline, self.follower)
        if self.follower is not None:
            node = self._node if isinstance(self._node, TaskingNode) else None
            self.explorer = Explorer(self.job, self.scout, self.pipeline.grid, node, self.follower)
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if self._recorder is not None:
            self._recorder.close()
        if self.explorer is not None:
            self.explorer.close()
        if self._node is not None:
            self._node.close()

    # ---- loop ---------------------------------------------------------------------------------

    @property
    def t(self) -> float:
        return float(self.scout.t)

    @property
    def distance_m(self) -> float:
        return float(self.scout.distance_m)

    @property
    def odometer_m(self) -> float:
        return float(self.scout.odometer_m)

    def progress_note(self) -> str:
        """A few words for the progress bar: an exploring scout's task state and tasks done."""
        if self.follower is None:
            return ""
        c = self.follower.counters()
        return f" {self.follower.state} ({c['tasks_reached']} reached)"

    @property
    def fallen(self) -> bool:
        return bool(self.scout.fallen)

    @property
    def finished(self) -> bool:
        """Out of time, fallen, or at the goal (when the job stops there; an exploring scout: when the
        server says the field is covered)."""
        if self.explorer is not None:
            return self.t >= self.job.duration_s or self.fallen or self.explorer.covered
        return (
            self.t >= self.job.duration_s
            or self.fallen
            or (self.job.stop_at_goal and bool(self.scout.reached_goal))
        )

    def step(self) -> None:
        """One batch: simulate, feed the pipeline (under the node's lock), record, publish."""
        t0 = time.perf_counter()
        frames, truth = self.scout.step_batch(self.job.batch_s)
        self._sim_wall += time.perf_counter() - t0
        # the node's queryable thread reads the grid: step under its lock
        with self._node.lock if self._node is not None else contextlib.nullcontext():
            report = self.pipeline.step(frames)
        rows, feet = np.nonzero(report.slip.onset)
        self.detections.extend((float(frames.t[r]), int(f)) for r, f in zip(rows, feet, strict=True))
        self.truth.append(truth)
        k = slice(None, None, DRIFT_EVERY)
        self._estimates.append(np.hstack([frames.t[k, None], frames.base_p[k], frames.base_q[k], frames.base_v[k],
                                          truth.base_p[k], truth.base_q[k], truth.base_v[k]]))
        if self._recorder is not None:
            self._recorder.write(frames)
        if self.explorer is not None:
            self.explorer.after_batch(frames, truth)
        if self._node is not None:
            self._node.poll(frames)
        self.pacer.wait(self.t)

    def finish(self) -> dict[str, Any]:
        """Flush, save the outputs, and return the summary."""
        if self._node is not None:
            self._node.shutdown()  # flushes the pipeline, publishes the rest, waits for the server
        else:
            self.pipeline.flush()
        wall = time.perf_counter() - self._wall0
        summary: dict[str, Any] = {
            "agent": self.job.agent,
            "robot": self.job.robot,
            "terrain": self.job.terrain,
            "route": self.job.route_name,
            "epoch": self.epoch,
            "sim_time_s": self.t,
            "distance_m": self.distance_m,
            "mean_speed_mps": self.distance_m / max(1e-9, self.t - self.scout.controller.p.stand_s),
            "fell": self.fallen,
            "reached_goal": bool(self.scout.reached_goal),
            "wall_s": wall,
            "real_time_factor": self.t / wall if wall > 0 else 0.0,
            "sim_real_time_factor": self.t / self._sim_wall if self._sim_wall > 0 else 0.0,
            "counters": self.pipeline.counters.as_dict(),
            "state_estimate": self.job.state_estimate,
            "sensors": self.job.sensors,
            "estimation": self.drift().summary(),
            "odometer_m": self.scout.odometer_m,
        }
        if self.explorer is not None:
            self.explorer.sample(self.t)
            summary["exploration"] = {**self.explorer.summary(), "paced_behind_s": self.pacer.behind_s}
        if self.job.out_dir:
            self._save(Path(self.job.out_dir) / self.job.agent, summary)
        return summary

    def drift(self) -> DriftProfile:
        """The frames' estimate against the truth over the run so far (every ``DRIFT_EVERY``-th tick)."""
        rows = np.concatenate(self._estimates)
        return drift_profile(rows[:, 1:4], rows[:, 4:8], rows[:, 8:11], rows[:, 11:14], rows[:, 14:18],
                             rows[:, 18:21])

    def _save(self, out: Path, summary: dict[str, Any]) -> None:
        out.mkdir(parents=True, exist_ok=True)
        drift = self.drift()
        plot_drift(drift.s_m, drift.e_xy_m, drift.e_z_m, drift.e_yaw_rad, out / "drift.png",
                   (DRIFT_XY_BUDGET, DRIFT_Z_BUDGET),
                   f"{self.job.agent}: {self.job.state_estimate} estimate, {self.job.sensors} sensors")
        self.pipeline.grid.save(out / "grid.npz")
        save_truth(out / "truth.npz", self.truth)
        (out / "detections.json").write_text(json.dumps(self.detections))
        (out / "summary.json").write_text(json.dumps(summary, indent=2, default=_plain))


def _plain(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    return str(value)
