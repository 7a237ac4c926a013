"""Accuracy of the agent's map against the simulator's ground truth (evaluation only: never fed back).

- Elevation: RMSE of the local grid's per-cell mean against the terrain height at the cell centres,
  over the cells the scout observed (the paper: 0.0876 m at a 0.4 m grid on its ramp).
- Slip: detected slip onsets (from replaying the recorded frames through a pipeline, in either
  detector mode) matched per foot against ground-truth slip intervals (notes/estimators.md §1).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from agent.config import AgentConfig, SlipConfig
from agent.grid import LocalGrid
from agent.kinematics import RobotModel
from agent.pipeline import ScoutPipeline
from agent.proprio_log import read_frames
from schemas.geometry import cell_center
from sim_fleet.terrains.base import Terrain

MATCH_TOLERANCE_S = 0.1
"""A detection within this time of a ground-truth slip interval of the same foot matches it."""


@dataclass(frozen=True)
class ElevationScore:
    rmse_m: float
    bias_m: float
    cells: int
    res_m: float


@dataclass(frozen=True)
class SlipScore:
    mode: str
    detected: int
    truth_events: int
    matched_detections: int
    caught_events: int

    @property
    def precision(self) -> float:
        return self.matched_detections / self.detected if self.detected else float("nan")

    @property
    def recall(self) -> float:
        return self.caught_events / self.truth_events if self.truth_events else float("nan")

    def as_dict(self) -> dict[str, float | int | str]:
        return {"mode": self.mode, "detected": self.detected, "truth_events": self.truth_events,
                "precision": self.precision, "recall": self.recall,
                "matched_detections": self.matched_detections, "caught_events": self.caught_events}


def elevation_score(grid: LocalGrid, terrain: Terrain) -> ElevationScore:
    """RMSE of the elevation layer's cell means against the true height at each observed cell's centre."""
    raster = grid.raster("elevation", "mean")
    known = np.isfinite(raster.data)
    if not known.any():
        return ElevationScore(float("nan"), float("nan"), 0, grid.res_m)
    rows, cols = np.nonzero(known)
    ix0, iy0 = (round(raster.origin[0] / raster.res), round(raster.origin[1] / raster.res))
    cx, cy = cell_center(ix0 + cols, iy0 + rows, raster.res)
    err = raster.data[rows, cols] - terrain.height_at(cx, cy)
    return ElevationScore(float(np.sqrt(np.mean(err**2))), float(np.mean(err)), int(err.size), raster.res)


def truth_slip_intervals(t: np.ndarray, slip: np.ndarray) -> list[tuple[int, float, float]]:
    """``(foot, t_start, t_end)`` of every run of ground-truth slip labels (N, 4)."""
    out: list[tuple[int, float, float]] = []
    for foot in range(slip.shape[1]):
        d = np.diff(np.concatenate(([0], slip[:, foot].astype(np.int8), [0])))
        for a, b in zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1), strict=True):
            out.append((foot, float(t[a]), float(t[b - 1])))
    return out


def match_slips(detections: list[tuple[float, int]], intervals: list[tuple[int, float, float]],
                mode: str, tolerance_s: float = MATCH_TOLERANCE_S) -> SlipScore:
    """Precision and recall of detected onsets ``(t, foot)`` against truth intervals."""
    matched = 0
    caught = np.zeros(len(intervals), dtype=bool)
    for t_det, foot in detections:
        hits = [i for i, (f, a, b) in enumerate(intervals)
                if f == foot and a - tolerance_s <= t_det <= b + tolerance_s]
        if hits:
            matched += 1
            caught[hits] = True
    return SlipScore(mode, len(detections), len(intervals), matched, int(caught.sum()))


def replay_detections(log_path: Path, robot: RobotModel, config: AgentConfig
                      ) -> tuple[list[tuple[float, int]], ScoutPipeline]:
    """Replay a recorded ProprioFrames log through a fresh pipeline; slip onsets ``(t, foot)``."""
    pipeline = ScoutPipeline(robot, config)
    detections: list[tuple[float, int]] = []
    for frames in read_frames(log_path):
        report = pipeline.step(frames)
        rows, feet = np.nonzero(report.slip.onset)
        detections.extend((float(frames.t[r]), int(f)) for r, f in zip(rows, feet, strict=True))
    pipeline.flush()
    return detections, pipeline


def slip_scores(log_path: Path, truth_path: Path, robot: RobotModel, base: AgentConfig
                ) -> dict[str, SlipScore]:
    """Both detector modes (``paper`` and ``displacement``) on the same recorded frames."""
    with np.load(truth_path) as truth:
        intervals = truth_slip_intervals(truth["t"], truth["slip"])
    scores = {}
    for mode in ("paper", "displacement"):
        config = base.model_copy(update={"slip": SlipConfig(**{**base.slip.model_dump(), "mode": mode})})
        detections, _ = replay_detections(log_path, robot, config)
        scores[mode] = match_slips(detections, intervals, mode)
    return scores
