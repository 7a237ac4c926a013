"""One simulated scout: a MuJoCo world (robot + terrain), the trot controller, ProprioFrames + truth.

    scout = SimScout(robot="laikago", terrain=make_terrain("lunar:3"), route=terrain.route("via-a"))
    frames, truth = scout.step_batch(0.1)        # ProprioFrames (schemas) and TruthBatch (sim only)
    result = scout.run(120.0, on_frames=agent.step)

Per control tick: ``mj_step1`` (kinematics of the current state); ``_sense`` (the sensor readings,
taken from ``MjData``); ``_estimate`` (the base state estimate); the controller (torques from the
estimate and the readings alone, never ``MjData``); then ``mj_step2`` (forces, accelerometer, touch
sensors, then integration), the acceleration-stage values and the ground truth of the same state;
with control_hz below 1/timestep the remaining physics steps of the tick hold the torques.
``sensors`` names the sensor preset (``sim_fleet.sensors``: ``ideal`` reads the truth, ``nominal`` and
``noisy`` add noise, biases, quantisation and contact hysteresis); ``state_estimate`` picks the base
state: ``"ekf"``, the onboard estimator (``agent.state_estimation``, its compiled per-tick path
``StateEstimator.step_tick``, loaded when the scout is made) fed by the readings alone and started at
the scout's known start pose, or ``"truth"``, the simulator's (the oracle, for comparison).

Frames (docs/design.md "ProprioFrames"): joints in pinocchio's order; ``q``, ``qd``, ``contact``,
``imu_acc``, ``imu_gyro`` exactly the sensor readings of the tick (so an estimator re-run on the frames
sees what the onboard one saw): ``contact`` the contact model on the touch sensor's force and
``imu_acc`` the accelerometer's specific force (≈ +g·z at rest), both as of the last physics step
(MuJoCo computes them with the accelerations); ``tau`` the torque sensing of the applied torques;
``base_*`` the state estimate
(with ``"truth"``: the simulator's pose), plus optional noise on the position only (the controller
keeps the clean estimate): white Gaussian noise of std ``pose_noise`` (m) and a random-walk drift of
``pose_drift`` (m/√s), both from ``numpy.random.default_rng(seed)``; ``foot_p_des`` / ``foot_v_des``
from the controller (base frame; a stance foot has its touchdown point as desired position and no
desired velocity: NaN).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import mujoco
import numpy as np

from agent.kinematics import RobotModel
from agent.state_estimation.config import EstimatorConfig
from agent.state_estimation.estimator import StateEstimator
from schemas.limits import FEET
from schemas.messages import ProprioFrames
from sim_fleet.control.params import NOMINAL_GRAVITY_MPS2, NOMINAL_MASS_KG, TrotParams
from sim_fleet.control.state import STATE_ESTIMATES, BaseEstimate, SensorReadings, StateEstimate
from sim_fleet.control.trot import TrotController
from sim_fleet.robots.spec import LUNAR_G
from sim_fleet.sensors.presets import SensorPresetName, sensor_preset
from sim_fleet.sensors.suite import SensorSuite
from sim_fleet.truth import TruthBatch, TruthProbe
from sim_fleet.world import build_world

if TYPE_CHECKING:
    from sim_fleet.terrains.base import Terrain

FALL_TILT_DEG = 60.0
SENSOR_STREAM = 1
"""Spawn key of the sensors' random stream (the pose-noise stream is the seed's own): a preset's noise
never shifts the pose noise of the same seed."""


@dataclass(frozen=True)
class SimResult:
    """Outcome of ``SimScout.run``."""

    distance_m: float  # progress along the route (xy)
    mean_speed_mps: float  # distance / (sim time after the initial stand)
    fell: bool
    reached_goal: bool
    sim_time_s: float
    wall_s: float
    real_time_factor: float
    odometer_m: float  # xy path length of the base


def _route_progress(route: np.ndarray, cum: np.ndarray, p: np.ndarray, seg_max: int) -> float:
    """Arc length (m) of p's projection on the route polyline, over segments 0..seg_max."""
    best_d, best_s = math.inf, 0.0
    for i in range(min(seg_max, len(route) - 2) + 1):
        a, b = route[i], route[i + 1]
        ab = b - a
        ll = float(ab @ ab)
        u = 0.0 if ll == 0.0 else min(1.0, max(0.0, float((p - a) @ ab) / ll))
        q = a + u * ab
        d = float(np.hypot(*(p - q)))
        if d < best_d:
            best_d, best_s = d, float(cum[i] + u * math.sqrt(ll))
    return best_s


class SimScout:
    """A simulated quadruped scout walking a route over a terrain."""

    def __init__(
        self,
        robot: str = "laikago",
        terrain: Terrain | None = None,
        route: Sequence[tuple[float, float]] | None = None,
        speed_mps: float = 0.2,
        control_hz: int = 500,
        gravity: float = LUNAR_G,
        pose_noise: float = 0.0,
        seed: int = 0,
        mission: str = "demo",
        agent: str = "scout-1",
        pose_drift: float = 0.0,
        params: TrotParams | None = None,
        friction: float = 0.8,
        state_estimate: StateEstimate = "truth",
        sensors: SensorPresetName = "ideal",
        estimator: EstimatorConfig | None = None,
    ) -> None:
        if state_estimate not in STATE_ESTIMATES:
            raise ValueError(f"state_estimate must be one of {STATE_ESTIMATES}, got {state_estimate!r}")
        self.state_estimate = state_estimate
        self.robot = robot
        self.terrain = terrain
        if route is None:
            route = terrain.route("direct") if terrain is not None else [(0.0, 0.0), (14.0, 0.0)]
        self.route = [(float(x), float(y)) for x, y in route]
        self.mission, self.agent = mission, agent
        self.gravity = gravity
        self.model, self.info = build_world(robot, terrain, gravity, friction)
        self.data = mujoco.MjData(self.model)
        dt = float(self.model.opt.timestep)
        self.substeps = max(1, round(1.0 / (control_hz * dt)))
        self.control_dt = self.substeps * dt
        self._place_robot()
        mujoco.mj_forward(self.model, self.data)
        self.controller = TrotController(self.info, self.route, speed_mps, params, self.control_dt)
        self.truth_probe = TruthProbe(self.model, self.info)
        self.rng = np.random.default_rng(seed)
        self.pose_noise = float(pose_noise)
        self.pose_drift = float(pose_drift)
        self._drift = np.zeros(3)
        self.joint_names = list(self.controller.joint_names)  # pinocchio's order: the frames' columns
        self.sensors = self._make_sensors(sensors, seed)
        self.estimator = self._make_estimator(estimator) if state_estimate == "ekf" else None
        info = self.info
        self._q_perm, self._act_perm = self._permutations()
        self._qpos_adr = self._q_perm + 7  # qpos of each joint in pinocchio's order
        self._dof_adr = self._q_perm + 6  # qvel of each joint in pinocchio's order
        self._acc_adr = info.sensor_adr["imu_acc"]
        self._gyro_adr = info.sensor_adr["imu_gyro"]
        self._touch_adr = info.sensor_adr["FL_touch"]
        self._fallen = False
        self._route_np = np.asarray(self.route, dtype=float)
        seg = np.hypot(*np.diff(self._route_np, axis=0).T) if len(self.route) > 1 else np.zeros(0)
        self._route_cum = np.concatenate(([0.0], np.cumsum(seg)))  # arc length at each waypoint
        self.route_length_m = float(self._route_cum[-1])
        self._progress = 0.0
        self._progress_done = 0.0  # progress on the routes walked before the current one (set_route)
        self._odometer = 0.0
        self._last_xy = self.data.qpos[0:2].copy()
        self._start_t = float(self.data.time)

    # -- setup --------------------------------------------------------------------------------------
    def _permutations(self) -> tuple[np.ndarray, np.ndarray]:
        """MuJoCo joint index and actuator of each joint in pinocchio's order (the frames' columns)."""
        mj_names = list(self.info.joint_names)
        q_perm = np.array([mj_names.index(n) for n in self.joint_names])
        act_of_joint = {self.model.joint(int(self.model.actuator_trnid[a, 0])).name: a
                        for a in range(self.model.nu)}
        return q_perm, np.array([act_of_joint[n] for n in self.joint_names])

    def _make_sensors(self, preset: SensorPresetName, seed: int) -> SensorSuite:
        """The preset's models, their contact forces scaled to this robot's weight like the controller's."""
        weight_ratio = self.info.mass_kg * self.gravity / (NOMINAL_MASS_KG * NOMINAL_GRAVITY_MPS2)
        rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(SENSOR_STREAM,)))
        return SensorSuite(sensor_preset(preset).scaled(weight_ratio), self.control_dt, rng)

    def _make_estimator(self, config: EstimatorConfig | None) -> StateEstimator:
        """The onboard estimator, started at the pose the scout is placed at (a robot knows its start
        pose in the mission frame; everything after comes from its sensors)."""
        qpos = self.data.qpos
        StateEstimator.prepare()  # the compiled filter loaded before the first tick, not during the run
        return StateEstimator(RobotModel.load(self.robot), config, start_p=qpos[0:3].copy(),
                              start_q=qpos[[4, 5, 6, 3]])

    def _place_robot(self) -> None:
        info, d = self.info, self.data
        if self.terrain is not None:
            x, y, yaw = self.terrain.start_pose(self.route)
        else:
            (x, y), yaw = self.route[0], 0.0
            if len(self.route) > 1:
                yaw = math.atan2(self.route[1][1] - y, self.route[1][0] - x)
        c, s = math.cos(yaw), math.sin(yaw)
        feet = info.foot_stand_b
        fx = x + c * feet[:, 0] - s * feet[:, 1]
        fy = y + s * feet[:, 0] + c * feet[:, 1]
        ground = 0.0
        if self.terrain is not None:
            ground = float(np.max(self.terrain.height_at(fx, fy)))
        d.qpos[0:3] = (x, y, ground - float(feet[:, 2].min()) + info.foot_radius_m + 0.005)
        d.qpos[3:7] = (math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw))
        d.qpos[7:] = info.stand_q
        d.qvel[:] = 0.0

    def set_route(self, route: Sequence[tuple[float, float]]) -> None:
        """Walk ``route`` from now on (an exploring scout's new task): the controller joins it past its
        point nearest the estimated base; :attr:`distance_m` keeps the progress made on earlier routes.
        An empty route stops the scout where it is (it trots in place)."""
        here = self.controller.nav.last_xy if self.controller.nav is not None else self.data.qpos[0:2]
        pts = [(float(x), float(y)) for x, y in route] or [(float(here[0]), float(here[1]))]
        self._progress_done += self._progress
        self._progress = 0.0
        self.route = pts
        self._route_np = np.asarray(pts, dtype=float)
        seg = np.hypot(*np.diff(self._route_np, axis=0).T) if len(pts) > 1 else np.zeros(0)
        self._route_cum = np.concatenate(([0.0], np.cumsum(seg)))
        self.route_length_m = float(self._route_cum[-1])
        self.controller.set_route(pts)

    # -- state --------------------------------------------------------------------------------------
    @property
    def t(self) -> float:
        return float(self.data.time)

    @property
    def fallen(self) -> bool:
        return self._fallen

    @property
    def reached_goal(self) -> bool:
        return bool(self.controller.reached_goal)

    @property
    def distance_m(self) -> float:
        return self._progress_done + self._progress

    @property
    def odometer_m(self) -> float:
        return self._odometer

    # -- the robot's side of a tick: sensing and state estimation -------------------------------------
    def _sense(self) -> SensorReadings:
        """The sensor readings of this tick: the sensor models on the true joints, the IMU sensors and
        the touch sensors' forces (the last two as of the last physics step). Arrays are fresh: the
        controller may keep nothing that aliases ``MjData``."""
        d, sdata, suite = self.data, self.data.sensordata, self.sensors
        a0, g0, c0 = self._acc_adr, self._gyro_adr, self._touch_adr
        if g0 == a0 + 3:  # the per-tick path: one addition for both IMU sensors (MuJoCo lists them so)
            imu = suite.imu.read_tick(sdata[a0:a0 + 6])
            acc, gyro = imu[0:3], imu[3:6]
        else:
            acc_b, gyro_b = suite.imu.read(sdata[None, a0:a0 + 3], sdata[None, g0:g0 + 3])
            acc, gyro = acc_b[0], gyro_b[0]
        q, qd = suite.encoders.read_tick(d.qpos[self._qpos_adr], d.qvel[self._dof_adr])
        contact = suite.contact.read_tick(sdata[c0:c0 + 4])
        return SensorReadings(t_s=float(d.time), q_rad=q, qd_radps=qd, contact=contact, imu_acc_mps2=acc,
                              imu_gyro_radps=gyro)

    def _estimate(self, sensors: SensorReadings) -> BaseEstimate:
        """The base state estimate of this tick: the onboard estimator's from ``sensors`` alone, or with
        ``"truth"`` the simulator's, in the frames' conventions (quaternion (x, y, z, w), mission-frame
        velocity, base-frame angular velocity)."""
        if self.estimator is None:
            qpos, qvel = self.data.qpos, self.data.qvel
            return BaseEstimate(pos_m=qpos[0:3].copy(), quat_xyzw=qpos[[4, 5, 6, 3]],
                                vel_mps=qvel[0:3].copy(), w_b_radps=qvel[3:6].copy())
        e = self.estimator.step_tick(sensors.t_s, sensors.q_rad, sensors.qd_radps, sensors.imu_acc_mps2,
                                     sensors.imu_gyro_radps, sensors.contact, self.gravity)  # the compiled tick
        return BaseEstimate(pos_m=e.base_p, quat_xyzw=e.base_q, vel_mps=e.base_v, w_b_radps=e.base_w)

    # -- stepping -----------------------------------------------------------------------------------
    def step_batch(self, duration_s: float = 0.1) -> tuple[ProprioFrames, TruthBatch]:
        """Simulate ``duration_s`` (rounded to whole control ticks, at least one)."""
        n = max(1, round(duration_s / self.control_dt))
        m, d, ctrl, probe = self.model, self.data, self.controller, self.truth_probe
        tb = TruthBatch.empty(n)
        t_arr = tb.t
        q = np.empty((n, 12))
        qd = np.empty((n, 12))
        acc = np.empty((n, 3))
        gyro = np.empty((n, 3))
        contact = np.empty((n, 4), dtype=np.uint8)
        p_des = np.empty((n, 4, 3))
        v_des = np.empty((n, 4, 3))
        est_p = np.empty((n, 3))
        est_q = np.empty((n, 4))
        est_v = np.empty((n, 3))
        est_w = np.empty((n, 3))
        qpos, qvel, dctrl, act_force = d.qpos, d.qvel, d.ctrl, d.actuator_force
        ap = self._act_perm
        base = np.empty((n, 13))  # the true base state of each tick, qpos[0:7] then qvel[0:6] (split below)
        act = np.empty((n, len(act_force)))  # the applied torques, actuator order (permuted below)
        for k in range(n):
            mujoco.mj_step1(m, d)
            sensors = self._sense()
            est = self._estimate(sensors)
            dctrl[ap] = ctrl.compute(est, sensors)
            t = sensors.t_s
            q[k] = sensors.q_rad
            qd[k] = sensors.qd_radps
            contact[k] = sensors.contact
            acc[k] = sensors.imu_acc_mps2
            gyro[k] = sensors.imu_gyro_radps
            est_p[k] = est.pos_m
            est_q[k] = est.quat_xyzw
            est_v[k] = est.vel_mps
            est_w[k] = est.w_b_radps
            row = base[k]
            row[0:7] = qpos[0:7]
            row[7:13] = qvel[0:6]
            p_des[k] = ctrl.foot_p_des_b
            v_des[k] = ctrl.foot_v_des_b
            mujoco.mj_step2(m, d)
            act[k] = act_force
            probe.measure(d, tb, k, t)
            for _ in range(self.substeps - 1):
                mujoco.mj_step(m, d)
        tb.base_p[:] = base[:, 0:3]
        tb.base_q[:] = base[:, [4, 5, 6, 3]]
        tb.base_v[:] = base[:, 7:10]
        tb.base_w[:] = base[:, 10:13]
        tau = act[:, ap]  # pinocchio's joint order
        self._update_status(tb)
        frames = ProprioFrames(
            mission=self.mission, agent=self.agent, robot=self.robot, n=n, joints=self.joint_names,
            feet=list(FEET), gravity=self.gravity, gait_period=ctrl.gait_period, t=t_arr.copy(),
            q=q, qd=qd, tau=self.sensors.torques.read(tau), imu_acc=acc, imu_gyro=gyro,
            base_p=self._noisy_position(est_p),
            base_q=est_q, base_v=est_v, base_w=est_w, contact=contact, foot_p_des=p_des, foot_v_des=v_des,
        )
        return frames, tb

    def _noisy_position(self, est_p: np.ndarray) -> np.ndarray:
        """The frames' base position: the estimate plus white noise and a random-walk drift (the
        controller keeps the clean estimate)."""
        base_p = est_p.copy()
        if self.pose_noise > 0.0 or self.pose_drift > 0.0:
            n = len(est_p)
            steps = self.rng.normal(0.0, self.pose_drift * math.sqrt(self.control_dt), (n, 3))
            drift = self._drift + np.cumsum(steps, axis=0)
            self._drift = drift[-1].copy()
            base_p += drift + self.rng.normal(0.0, self.pose_noise, (n, 3))
        return base_p

    def _update_status(self, tb: TruthBatch) -> None:
        d = self.data
        rot = d.xmat[self.info.base_body]
        if rot[8] < math.cos(math.radians(FALL_TILT_DEG)) or bool(tb.trunk_contact.any()):
            self._fallen = True
        xy = d.qpos[0:2].copy()
        self._odometer += float(np.hypot(*(xy - self._last_xy)))
        self._last_xy = xy
        seg = max(0, self.controller.wp_index - 1)
        self._progress = max(self._progress,
                             _route_progress(self._route_np, self._route_cum, xy, seg))

    def run(
        self,
        duration_s: float,
        on_frames: Callable[[ProprioFrames], Any] | None = None,
        progress: bool = False,
        stop_at_goal: bool = True,
        batch_s: float = 0.1,
        on_truth: Callable[[TruthBatch], Any] | None = None,
    ) -> SimResult:
        """Walk until ``duration_s`` of simulated time, a fall, or the goal (``stop_at_goal``)."""
        wall0 = time.perf_counter()
        t_run0 = self.t
        t_end = self.t + duration_s
        bar: Any = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=round(duration_s, 1), unit="sim s", desc=self.agent)
        while self.t < t_end - 1e-9:
            t0 = self.t
            frames, truth = self.step_batch(min(batch_s, t_end - self.t))
            if on_frames is not None:
                on_frames(frames)
            if on_truth is not None:
                on_truth(truth)
            if bar is not None:
                bar.update(round(self.t - t0, 3))
            if self._fallen or (stop_at_goal and self.reached_goal):
                break
        if bar is not None:
            bar.close()
        wall = time.perf_counter() - wall0
        walk_t = max(1e-9, self.t - self._start_t - self.controller.p.stand_s)
        return SimResult(
            distance_m=self._progress, mean_speed_mps=self._progress / walk_t, fell=self._fallen,
            reached_goal=self.reached_goal, sim_time_s=self.t - self._start_t, wall_s=wall,
            real_time_factor=(self.t - t_run0) / wall if wall > 0 else 0.0,
            odometer_m=self._odometer,
        )
