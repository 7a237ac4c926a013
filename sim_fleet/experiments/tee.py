"""A scout pipeline that also feeds the same frames to other pipelines (other GIA support policies) and
keeps every mapped GIA sample, so one simulated walk yields a grid per policy and the margins' samples."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np

from agent.config import AgentConfig
from agent.estimators.elevation import Footholds
from agent.grid import LocalGrid
from agent.kinematics import RobotModel
from agent.pipeline import ScoutPipeline, StepReport
from schemas.limits import GiaSupport
from schemas.messages import ProprioFrames


class TeePipeline(ScoutPipeline):
    """``ScoutPipeline`` whose ``step`` and ``flush`` also run ``extras`` on the very same frames."""

    def __init__(self, robot: RobotModel, config: AgentConfig, grid: LocalGrid | None = None,
                 extras: Mapping[GiaSupport, ScoutPipeline] | None = None) -> None:
        super().__init__(robot, config, grid)
        self.extras = dict(extras or {})
        self._gia_rows: list[np.ndarray] = []

    def step(self, frames: ProprioFrames) -> StepReport:
        for pipeline in self.extras.values():
            pipeline.step(frames)
        report = super().step(frames)
        g = report.gia
        if g.t_s.size:
            self._gia_rows.append(np.column_stack([g.t_s, g.x_m, g.y_m, g.giim_rad, g.giam_mps2]))
        return report

    def flush(self) -> Footholds:
        for pipeline in self.extras.values():
            pipeline.flush()
        return super().flush()

    def save_gia_samples(self, path: Path) -> None:
        """Every GIA sample this pipeline mapped (its own policy): t_s, x_m, y_m, giim_rad, giam_mps2."""
        rows = np.concatenate(self._gia_rows) if self._gia_rows else np.empty((0, 5))
        np.savez_compressed(path, t_s=rows[:, 0], x_m=rows[:, 1], y_m=rows[:, 2], giim_rad=rows[:, 3],
                            giam_mps2=rows[:, 4])
