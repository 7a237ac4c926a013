"""Benchmark: where a simulated scout's control tick goes, in CPU µs per tick (robust to other load).

Prints one JSON object. One scout (laikago, ``--terrain``, its ``direct`` route, ``--sensors`` and
``--state-estimate`` as ``sim-fleet run``) walks ``--duration-s`` of mission time after a 2 s warm-up,
pinned to one core; each tick's phases are timed with ``time.process_time``: ``mj_step1``, the sensor
models (``sense``), the state estimate (``estimate``), the controller (``control``), ``mj_step2`` and
the remaining physics steps of the tick (``physics_rest``) and the truth probe (``truth``, evaluation
only, but it runs in the scout's loop). Each phase's figure is the median over the windows of 1 s of
mission time (a busy machine shows as a few slow windows, which the median leaves out). Then as many
windows of the real loop, ``SimScout.step_batch(1.0)`` (the phases plus the frames' and the truth's
rows): ``step_batch_cpu_us_per_tick``, the median. The frames' pipeline (mapping, slip) is not part of
it: see ``bench/agent_frames.py``.

    python bench/scout_tick.py [--terrain lunar:7] [--duration-s 10] [--state-estimate ekf]
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchkit import pin_one_core

PHASES = ("step1", "sense", "estimate", "control", "physics_rest", "truth")


def main() -> None:
    import mujoco

    from sim_fleet.scout import SimScout
    from sim_fleet.terrains.registry import make_terrain
    from sim_fleet.truth import TruthBatch

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--terrain", default="lunar:7")
    parser.add_argument("--duration-s", type=float, default=10.0)
    parser.add_argument("--sensors", default="nominal")
    parser.add_argument("--state-estimate", default="ekf")
    args = parser.parse_args()
    one_core = pin_one_core()

    terrain = make_terrain(args.terrain)
    scout = SimScout(terrain=terrain, route=terrain.route("direct"), state_estimate=args.state_estimate,
                     sensors=args.sensors)
    scout.step_batch(2.0)  # the stand and the first steps; the estimator's compiled code loaded
    m, d, ctrl, ap, probe = scout.model, scout.data, scout.controller, scout._act_perm, scout.truth_probe
    per_window = round(1.0 / scout.control_dt)
    windows = max(1, round(args.duration_s))
    sums: dict[str, list[float]] = {k: [] for k in PHASES}
    clock = time.process_time
    for _ in range(windows):
        acc = dict.fromkeys(PHASES, 0.0)
        tb = TruthBatch.empty(per_window)
        for k in range(per_window):
            t0 = clock()
            mujoco.mj_step1(m, d)
            t1 = clock()
            sensors = scout._sense()
            t2 = clock()
            est = scout._estimate(sensors)
            t3 = clock()
            d.ctrl[ap] = ctrl.compute(est, sensors)
            t4 = clock()
            mujoco.mj_step2(m, d)
            for _ in range(scout.substeps - 1):
                mujoco.mj_step(m, d)
            t5 = clock()
            probe.measure(d, tb, k, sensors.t_s)
            t6 = clock()
            acc["step1"] += t1 - t0
            acc["sense"] += t2 - t1
            acc["estimate"] += t3 - t2
            acc["control"] += t4 - t3
            acc["physics_rest"] += t5 - t4
            acc["truth"] += t6 - t5
        for k in PHASES:
            sums[k].append(1e6 * acc[k] / per_window)
    med = {k: round(statistics.median(v), 1) for k, v in sums.items()}
    total = sum(med.values())
    loop: list[float] = []
    for _ in range(windows):
        t0 = clock()
        scout.step_batch(1.0)
        loop.append(1e6 * (clock() - t0) / per_window)
    loop_med = statistics.median(loop)
    print(json.dumps({
        "terrain": args.terrain,
        "sensors": args.sensors,
        "state_estimate": args.state_estimate,
        "control_hz": round(1.0 / scout.control_dt),
        "windows_s": windows,
        "cpu_us_per_tick": med,
        "cpu_us_per_tick_total": round(total, 1),
        "cpu_real_time_factor_one_core": round(1e6 * scout.control_dt / total, 3),
        "step_batch_cpu_us_per_tick": round(loop_med, 1),
        "step_batch_cpu_real_time_factor_one_core": round(1e6 * scout.control_dt / loop_med, 3),
        "fell": scout.fallen,
        "one_core": one_core,
        "python": platform.python_version(),
    }, indent=2))


if __name__ == "__main__":
    main()
