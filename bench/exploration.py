"""Exploration planner: coverage of kinematic scouts, the planner's step time, a task query's cost.

Phase 1 (coverage): ``fusion_server.exploration.kinematic`` scouts (0.2 m/s, mapping 0.5 m around the
feet, re-planned every second) on the 20 × 20 m lunar field for 300 s, from several landing places: the
share of 2 m blocks known at the end, the mission time to 80 %, metres walked, and the planner step's
wall time (median and max). The acceptance asks 4 scouts for ≥ 80 % in ≤ 240 m.

Phase 2 (a task query): the map of the "centre" run at 150 s is fed as TileDeltas into a Registry with 4
online scouts; ``Exploration.task`` (what the Zenoh queryable and the REST route run: map read, planner
step, ``paths.plan``) is timed with a changed status before every call, so each call re-plans.

    python bench/exploration.py [--repeats 20]
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from fusion_server.exploration.kinematic import explore
from fusion_server.exploration.service import Exploration
from fusion_server.registry import Registry
from schemas.geometry import cell_of_position, flat_index, tile_of_cell
from schemas.messages import AgentStatus, Pose, StatsLayer, TileDelta, Twist

STARTS = {
    "centre": [(-1.0, -1.0), (1.0, -1.0), (-1.0, 1.0), (1.0, 1.0)],
    "corner": [(-9.0, -9.0), (-8.0, -9.0), (-9.0, -8.0), (-8.0, -8.0)],
    "edge": [(-6.0, -9.5), (-2.0, -9.5), (2.0, -9.5), (6.0, -9.5)],
    "one-scout": [(0.0, 0.0)],
}


def coverage_phase() -> dict[str, dict[str, float | None]]:
    out: dict[str, dict[str, float | None]] = {}
    for name, starts in tqdm(STARTS.items(), desc="coverage runs", file=sys.stderr):
        run = explore(starts, duration_s=300.0)
        out[name] = {
            "scouts": len(starts), "covered_pct": round(100 * run.covered, 1),
            "time_to_80pct_s": run.time_to(0.8), "walked_m": round(run.walked_m, 1),
            "step_ms_median": round(1e3 * statistics.median(run.step_s), 2),
            "step_ms_max": round(1e3 * max(run.step_s), 2),
        }
    return out


def _registry_of_known(known_xy: np.ndarray, res_m: float) -> Registry:
    """A registry whose mission ``bench`` has elevation at the given cell centres (one agent)."""
    registry = Registry(res_m)
    ix, iy = cell_of_position(known_xy[:, 0], known_xy[:, 1], res_m)
    cells = sorted(set(zip(ix.tolist(), iy.tolist(), strict=True)))
    by_tile: dict[tuple[int, int], list[int]] = {}
    for cx, cy in cells:
        tx, ty = (int(v) for v in tile_of_cell(cx, cy))
        by_tile.setdefault((tx, ty), []).append(int(flat_index(cx, cy)))
    with registry.lock:
        mm = registry.create_mission("bench", res_m)
        for (tx, ty), ks in by_tile.items():
            k = np.array(sorted(set(ks)), "<u2")
            n = len(k)
            layer = StatsLayer(k=k, n=np.ones(n, "<u4"), mean=np.zeros(n, "<f8"), m2=np.zeros(n, "<f8"),
                               min=np.zeros(n, "<f4"), max=np.zeros(n, "<f4"))
            mm.apply_delta(TileDelta(mission="bench", agent="scout-1", epoch=1, tile=(tx, ty), res=res_m, seq=1,
                                     t=1.0, layers={"elevation": layer}))
        mm.finish_batch()
    return registry


def query_phase(repeats: int) -> dict[str, float]:
    res_m = 0.25
    run = explore(STARTS["centre"], duration_s=150.0, res_m=res_m)
    xy = run.known_centres(res_m)
    registry = _registry_of_known(xy, res_m)
    exploration = Exploration(registry, (-10.0, -10.0, 10.0, 10.0))
    times = []
    for i in tqdm(range(repeats), desc="task queries", file=sys.stderr):
        with registry.lock:
            mm = registry.missions["bench"]
            for j, (x, y) in enumerate(STARTS["centre"]):
                agent = f"scout-{j + 1}"
                mm.agent(agent).observe_status(AgentStatus(
                    mission="bench", agent=agent, epoch=1, t=float(i + 1), robot="laikago",
                    pose=Pose(p=(x, y, 0.4), q=(0, 0, 0, 1)), twist=Twist(v=(0, 0, 0), w=(0, 0, 0))),
                    time.time(), 0.5, 1.0)
                mm.agent(agent).online = True
        t0 = time.perf_counter()
        task = exploration.task("bench", "scout-1")
        times.append(time.perf_counter() - t0)
        assert task.target is not None
    return {"map_covered_pct": round(100 * run.covered, 1), "task_ms_median": round(1e3 * statistics.median(times), 2),
            "task_ms_max": round(1e3 * max(times), 2), "repeats": repeats}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=20, help="timed task queries")
    args = parser.parse_args()
    result = {"machine": platform.platform(), "python": platform.python_version(),
              "coverage_300s": coverage_phase(), "task_query": query_phase(args.repeats)}
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
