"""Benchmark: StateEstimator frames per second on one core, and its accuracy on a synthetic trot.

Prints one JSON object. The trace is a synthetic laikago trot whose stance feet roll (2-4 feet in
stance, 0.2 m/s, 500 Hz frames in 0.1 s batches) with the `nominal` IMU noise of docs/design.md, so the
attitude filter, the gate and the Kalman update do real work on every tick. The estimator is run
``--repeats`` times over the trace (fresh estimator each time) and the best run is reported, three
ways: the batches through the compiled filter (the default), the same frames one at a time through
``step_tick`` (a scout's closed loop: ``tick_fps``), and the batches through the numpy reference
filter (``compiled=False``); each also as CPU µs per frame (``time.process_time``: less sensitive to
other processes than the wall-clock rates). The leg kinematics alone (``foot_kinematics``, which
the estimator calls once per batch) is timed on the same frames, so the filter's own cost is visible.
Accuracy is reported for the rolling-foot filter, the point-foot filter and the plain leg odometry.

    python bench/estimator.py [--robot laikago] [--seconds 20] [--repeats 3]
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchkit import pin_one_core

from agent.kinematics import RobotModel
from agent.state_estimation import EstimatorConfig, StateEstimator, leg_odometry, tick
from agent.state_estimation.legs import foot_kinematics
from agent.synthetic import ImuNoise, TrotSpec, rolling_trot_trace, with_imu_noise

TARGET_FPS = 10_000


def _errors(p: np.ndarray, v: np.ndarray, p_true: np.ndarray, v_true: np.ndarray) -> dict[str, float]:
    distance = float(np.linalg.norm(p_true[-1, :2] - p_true[0, :2]))
    end = float(np.linalg.norm(p[-1] - p_true[-1]))
    return {
        "final_position_error_m": round(end, 5),
        "final_position_error_pct_of_distance": round(100.0 * end / distance, 3),
        "velocity_rms_error_mps": round(float(np.sqrt(((v[50:] - v_true[50:]) ** 2).sum(axis=1).mean())), 5),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robot", default="laikago")
    parser.add_argument("--seconds", type=float, default=20.0, help="mission time of the synthetic trace")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--seed", type=int, default=1, help="seed of the IMU noise")
    args = parser.parse_args()
    one_core = pin_one_core()

    robot = RobotModel.load(args.robot)
    trace = rolling_trot_trace(robot, TrotSpec(duration_s=args.seconds))
    frames = with_imu_noise(trace.frames, ImuNoise(), seed=args.seed)
    n = trace.t_s.size
    p_true = np.concatenate([f.base_p for f in trace.frames])
    v_true = np.concatenate([f.base_v for f in trace.frames])

    warm_s = tick.warm()  # numba's cache (or the compile), not part of the rate
    best = batch_cpu = float("inf")
    p = v = np.empty(0)
    rejected = 0
    for _ in range(args.repeats):
        est = StateEstimator(robot)
        t0, c0 = time.perf_counter(), time.process_time()
        outs = [est.step(f) for f in frames]
        best = min(best, time.perf_counter() - t0)
        batch_cpu = min(batch_cpu, time.process_time() - c0)
        p = np.concatenate([o.base_p for o in outs])
        v = np.concatenate([o.base_v for o in outs])
        rejected = int(sum(int(o.rejected.sum()) for o in outs))

    rows = [(float(f.t[i]), f.q[i], f.qd[i], f.imu_acc[i], f.imu_gyro[i], f.contact[i].astype(bool), float(f.gravity))
            for f in frames for i in range(f.n)]
    tick_best = tick_cpu = float("inf")
    p_tick = np.empty(0)
    for _ in range(args.repeats):
        est = StateEstimator(robot, start_p=frames[0].base_p[0], start_q=frames[0].base_q[0])
        t0, c0 = time.perf_counter(), time.process_time()
        tick_outs = [est.step_tick(*row) for row in rows]
        tick_best = min(tick_best, time.perf_counter() - t0)
        tick_cpu = min(tick_cpu, time.process_time() - c0)
        p_tick = np.array([o.base_p for o in tick_outs])

    ref_best = ref_cpu = float("inf")
    p_ref = np.empty(0)
    for _ in range(args.repeats):
        est = StateEstimator(robot, compiled=False)
        t0, c0 = time.perf_counter(), time.process_time()
        ref_outs = [est.step(f) for f in frames]
        ref_best = min(ref_best, time.perf_counter() - t0)
        ref_cpu = min(ref_cpu, time.process_time() - c0)
        p_ref = np.concatenate([o.base_p for o in ref_outs])

    kin_best = float("inf")
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        for f in frames:
            foot_kinematics(robot, f.q, f.qd)
        kin_best = min(kin_best, time.perf_counter() - t0)

    point_est = StateEstimator(robot, EstimatorConfig(foot_model="point"))
    point = [point_est.step(f) for f in frames]
    odo = leg_odometry(robot, frames)
    fps = n / best
    print(json.dumps({
        "robot": robot.name,
        "frames": n,
        "rate_hz": trace.spec.rate_hz,
        "batch_frames": int(frames[0].n),
        "estimator_fps": round(fps),
        "kinematics_only_fps": round(n / kin_best),
        "filter_only_fps": round(n / max(best - kin_best, 1e-9)),
        "cpu_us_per_frame": round(1e6 * batch_cpu / n, 1),
        "tick_fps": round(n / tick_best),
        "tick_cpu_us_per_frame": round(1e6 * tick_cpu / n, 1),
        "numpy_reference_fps": round(n / ref_best),
        "numpy_reference_cpu_us_per_frame": round(1e6 * ref_cpu / n, 1),
        "tick_equals_batch": bool(np.array_equal(p_tick, p)),
        "max_abs_diff_to_numpy_reference_m": float(np.abs(p - p_ref).max()),
        "warm_s": round(warm_s, 3),
        "target_fps": TARGET_FPS,
        "meets_target": fps >= TARGET_FPS and n / tick_best >= TARGET_FPS,
        "one_core": one_core,
        "rejected_foot_ticks": rejected,
        "accuracy": {
            "rolling_kf": _errors(p, v, p_true, v_true),
            "point_kf": _errors(np.concatenate([o.base_p for o in point]),
                                np.concatenate([o.base_v for o in point]), p_true, v_true),
            "leg_odometry": _errors(odo.base_p, odo.base_v, p_true, v_true),
        },
        "python": platform.python_version(),
    }, indent=2))


if __name__ == "__main__":
    main()
