"""The scout's estimator pipeline: ProprioFrames batches in, LocalGrid observations out.

``ScoutPipeline(robot, config).step(frames)`` runs, per batch: batched leg kinematics (pinocchio), the
slip detector, the foothold tracker (elevation + slip counters), the GIA margins and the windowed CoT,
and adds their observations to :attr:`ScoutPipeline.grid` under docs/design.md's rules:

- contact metrics at the foot contact point, one observation per foothold — a stance as the slip
  detector bridges it, so a chattering contact flag is still one foothold — (elevation = mean of its
  non-slipping samples at their mean xy; ``footholds`` +1 and ``events`` += its slip onsets at the
  touchdown point), emitted when the foothold closes;
- body metrics at the CoM projection: GIIM/GIAM sampled on a fixed 20 Hz mission-time grid (the first
  frame at or after each tick), skipped while any stance foot slips or the support has fewer than
  ``gia.min_support`` points; CoT once per window.

Everything is vectorised over the batch; the only per-frame Python loop is the pinocchio calls inside
:meth:`agent.kinematics.RobotModel.evaluate`. The pipeline never sees ground truth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from agent.config import AgentConfig
from agent.estimators.cot import CotEstimator, CotWindows
from agent.estimators.elevation import Footholds, FootholdTracker, contact_points_world
from agent.estimators.reference_velocity import OtherFeetVelocity
from agent.estimators.slip import SlipDetector, SlipOutput
from agent.estimators.stability import SupportTracker, cross3, gia_margins
from agent.grid import LocalGrid
from agent.kinematics import RobotModel, quat_to_rot
from schemas.messages import ProprioFrames

FloatArray = npt.NDArray[np.float64]


class PipelineError(ValueError):
    """Frames that do not fit this pipeline's robot (joint order, robot name, gravity)."""


@dataclass(frozen=True)
class GiaSamples:
    """Mapped GIA samples of one batch (each array (K,))."""

    t_s: FloatArray
    x_m: FloatArray  # CoM projection
    y_m: FloatArray
    giim_rad: FloatArray
    giam_mps2: FloatArray

    @staticmethod
    def empty() -> GiaSamples:
        e = np.empty(0)
        return GiaSamples(e, e, e, e, e)


@dataclass(frozen=True)
class StepReport:
    """What one :meth:`ScoutPipeline.step` observed (for diagnostics and validation against truth)."""

    slip: SlipOutput
    footholds: Footholds
    gia: GiaSamples
    cot: CotWindows
    contact_p_w_m: FloatArray  # (N, 4, 3) contact points in the mission frame
    com_w_m: FloatArray  # (N, 3)


@dataclass
class PipelineCounters:
    """Running totals for the agent status."""

    frames: int = 0
    batches: int = 0
    footholds: int = 0
    slip_events: int = 0
    elevation_obs: int = 0
    body_samples: int = 0
    body_skipped_slip: int = 0
    body_skipped_support: int = 0
    cot_windows: int = 0

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


@dataclass
class _History:
    """Recent mission-frame CoM velocities for the backward difference of the CoM acceleration."""

    t_s: FloatArray = field(default_factory=lambda: np.empty(0))
    v_mps: FloatArray = field(default_factory=lambda: np.empty((0, 3)))


class ScoutPipeline:
    """One scout's estimators feeding its own :class:`LocalGrid` (``.grid``)."""

    def __init__(
        self, robot: RobotModel, config: AgentConfig | None = None, grid: LocalGrid | None = None
    ) -> None:
        self.robot = robot
        self.config = config or AgentConfig(robot=robot.name)
        cfg = self.config
        self.grid = grid or LocalGrid(cfg.mission, cfg.agent, cfg.epoch, cfg.res_m, cfg.gia_support)
        self.slip = SlipDetector(cfg.slip)
        self.slip_velocity = OtherFeetVelocity(
            cfg.slip.touchdown_blank_s, cfg.slip.reference_hold_s, cfg.slip.reference_settle_s, cfg.slip.contact_gap_s
        )
        self.footholds = FootholdTracker()
        self.support = SupportTracker(cfg.gia_support)
        self.cot = CotEstimator(robot.mass_kg, cfg.cot)
        self.counters = PipelineCounters()
        self._hist = _History()
        self._last_tick: int | None = None
        self.t_s: float | None = None
        """Mission time of the newest frame seen."""
        self.pose: tuple[FloatArray, FloatArray] | None = None
        """Newest base pose ``(p, q_xyzw)`` in the mission frame."""
        self.twist: tuple[FloatArray, FloatArray] | None = None
        """Newest ``(v_world, w_base)``."""

    # ---- input checks ---------------------------------------------------------------------------

    def _check(self, frames: ProprioFrames) -> None:
        if tuple(frames.joints) != self.robot.joint_names:
            raise PipelineError(
                f"joint order {frames.joints} differs from {self.robot.name}'s {self.robot.joint_names}"
            )
        if frames.robot != self.robot.name:
            raise PipelineError(f"frames of robot {frames.robot!r} given to a {self.robot.name!r} pipeline")
        if not frames.gravity > 0:
            raise PipelineError(f"gravity must be > 0 m/s², got {frames.gravity}")
        if self.t_s is not None and float(frames.t[0]) < self.t_s:
            raise PipelineError(f"batch starts at t={frames.t[0]} before the previous batch's end {self.t_s}")

    # ---- the step -------------------------------------------------------------------------------

    def step(self, frames: ProprioFrames) -> StepReport:
        """Process one batch of frames and add its observations to the grid."""
        self._check(frames)
        cfg = self.config
        t = frames.t
        t_last = float(t[-1])
        kin = self.robot.evaluate(frames.q, frames.qd)
        world_R_base = quat_to_rot(frames.base_q)
        w_base_b = frames.base_w if cfg.slip.omega_source == "base_w" else frames.imu_gyro
        contact = frames.contact.astype(bool)

        if cfg.slip.velocity_source == "other_feet":  # per foot, a velocity that foot never updated
            v_ref_b = self.slip_velocity.update(
                t, contact, kin.foot_p_base_m, kin.foot_v_base_mps, kin.foot_w_base_rps, self.robot.foot_radius_m,
                w_base_b, world_R_base, frames.imu_acc, frames.gravity, frames.base_v,
            )
        else:
            v_ref_b = np.einsum("nji,nj->ni", world_R_base, frames.base_v)  # R^T v
        slip = self.slip.update(
            t, contact, kin.foot_p_base_m, kin.foot_v_base_mps, v_ref_b, w_base_b,
            frames.foot_p_des, frames.foot_v_des,
        )
        contact_p_w = contact_points_world(
            frames.base_p, world_R_base, kin.foot_p_base_m, self.robot.foot_radius_m
        )

        footholds = self.footholds.update(
            t, slip.stance, contact_p_w, slip.valid, slip.stance_start, slip.stance_end, slip.onset
        )
        self._map_footholds(footholds, t_last)

        com_w = frames.base_p + np.einsum("nij,nj->ni", world_R_base, kin.com_p_base_m)
        com_v_w = frames.base_v + np.einsum(
            "nij,nj->ni", world_R_base, cross3(frames.base_w, kin.com_p_base_m) + kin.com_v_base_mps
        )
        gia = self._gia(frames, world_R_base, contact, contact_p_w, slip.beta, com_w, com_v_w)
        if gia.t_s.size:
            self.grid.add_stats("giim", gia.x_m, gia.y_m, gia.giim_rad, t_last)
            self.grid.add_stats("giam", gia.x_m, gia.y_m, gia.giam_mps2, t_last)

        cot = self.cot.update(t, frames.tau, frames.qd, com_w, frames.gravity, frames.gait_period)
        if cot.cot.size:
            self.grid.add_stats("cot", cot.x_m, cot.y_m, cot.cot, t_last)

        c = self.counters
        c.frames += int(frames.n)
        c.batches += 1
        c.body_samples += int(gia.t_s.size)
        c.cot_windows += int(cot.cot.size)
        self.t_s = t_last
        self.pose = (frames.base_p[-1].copy(), frames.base_q[-1].copy())
        self.twist = (frames.base_v[-1].copy(), frames.base_w[-1].copy())
        return StepReport(slip, footholds, gia, cot, contact_p_w, com_w)

    def flush(self) -> Footholds:
        """Close open footholds (at shutdown) and map them; the grid then holds every observation."""
        fh = self.footholds.flush()
        self._map_footholds(fh, self.t_s if self.t_s is not None else 0.0)
        return fh

    # ---- parts ----------------------------------------------------------------------------------

    def _map_footholds(self, fh: Footholds, t_s: float) -> None:
        if fh.foot.size == 0:
            return
        self.grid.add_slip(fh.td_x_m, fh.td_y_m, np.ones(fh.foot.size, np.int64), fh.events, t_s)
        ok = fh.n_valid > 0
        if ok.any():
            self.grid.add_stats("elevation", fh.x_m[ok], fh.y_m[ok], fh.z_m[ok], t_s)
        self.counters.footholds += int(fh.foot.size)
        self.counters.slip_events += int(fh.events.sum())
        self.counters.elevation_obs += int(np.count_nonzero(ok))

    def _gia(
        self,
        frames: ProprioFrames,
        world_R_base: FloatArray,
        contact: npt.NDArray[np.bool_],
        contact_p_w: FloatArray,
        beta: npt.NDArray[np.bool_],
        com_w: FloatArray,
        com_v_w: FloatArray,
    ) -> GiaSamples:
        """GIA margins on the fixed mission-time grid; advances the support tracker over the batch."""
        gcfg = self.config.gia
        t = frames.t
        ticks = np.floor(t * gcfg.sample_hz).astype(np.int64)
        prev = np.concatenate([[ticks[0] - 1 if self._last_tick is None else self._last_tick], ticks[:-1]])
        sample_idx = np.flatnonzero(ticks != prev)
        self._last_tick = int(ticks[-1])
        window_s = frames.gait_period if frames.gait_period else gcfg.default_gait_period_s
        supports = self.support.supports(t, contact, contact_p_w, sample_idx, window_s)

        # CoM velocity history for the backward difference (kept across batches).
        hist_t = np.concatenate([self._hist.t_s, t])
        hist_v = np.vstack([self._hist.v_mps, com_v_w])
        keep = hist_t >= t[-1] - 2.0 * gcfg.acc_window_s
        self._hist = _History(hist_t[keep], hist_v[keep])

        g_vec = np.array([0.0, 0.0, -frames.gravity])
        rows: list[tuple[float, float, float, float, float]] = []
        for i, pts in zip(sample_idx.tolist(), supports, strict=True):
            if bool((beta[i] & contact[i]).any()):
                self.counters.body_skipped_slip += 1
                continue
            if len(pts) < gcfg.min_support:
                self.counters.body_skipped_support += 1
                continue
            if gcfg.acc_source == "imu":
                a_gia = -(world_R_base[i] @ frames.imu_acc[i])
            else:
                j = int(np.searchsorted(hist_t, t[i] - gcfg.acc_window_s, side="right")) - 1
                dt = t[i] - hist_t[j] if j >= 0 else 0.0
                if j < 0 or dt <= 0:
                    continue  # start of the stream: no CoM acceleration yet
                a_com = (com_v_w[i] - hist_v[j]) / dt
                a_gia = g_vec - a_com
            giim, giam = gia_margins(pts, com_w[i], a_gia)
            if not (math.isfinite(giim) and math.isfinite(giam)):
                continue
            rows.append((float(t[i]), float(com_w[i, 0]), float(com_w[i, 1]), giim, giam))
        if not rows:
            return GiaSamples.empty()
        cols = np.array(rows).T
        return GiaSamples(cols[0], cols[1], cols[2], cols[3], cols[4])
