"""Freshness: from the lift-off that closes a foothold in a scout to its cell visible over REST.

A real scout pipeline (Laikago, synthetic trot at 0.2 m/s, 500 Hz frames in 0.1 s batches) is fed in
real time: each batch is stepped when the wall clock reaches its last frame, as a robot's batcher would
hand it over. Its AgentNode publishes at the default period (``--publish-period-s``, 0.5 s) to a
``fusion-server`` process (real router, store and REST). For every foothold the pipeline closes, the
wall time of its lift-off (the mission time it closed at, on the paced clock) and the footholds count
its touchdown cell then has in the scout's own grid go to a poller process (spawned), which reads the
slip footholds raster around the pending cells (one request) every ``--poll-s`` until the server's
count has caught up in each. The freshness is
that moment minus the lift-off: it includes the stance's end (a foothold closes ``contact_gap_s``,
0.1 s, after the foot's last contact, since a contact loss shorter than that is bridged), the batching
(≤ 0.1 s), the wait for the next publish, the transport, the ingest and the poll period (the
resolution).

Prints one JSON object: p50 / p95 / max (ms) over every foothold, and their number.
"""

from __future__ import annotations

import argparse
import io
import json
import multiprocessing as mp
import os
import queue
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np
from benchkit import percentiles_ms, start_server, stop_server

from schemas.geometry import cell_of_position, flat_index, tile_of_cell
from schemas.limits import DEFAULT_RES_M

MISSION = "fresh"
AGENT = "scout-1"
RES_M = DEFAULT_RES_M
PUBLISH_PERIOD_S = 0.5
"""The scout's default (``AgentSettings.publish_period_s``; the agent is imported in ``main`` only, so
that the spawned poller starts without pinocchio)."""


def footholds_seen(client: httpx.Client, pending: list[tuple[float, float, float, int]], res_m: float
                   ) -> list[int] | None:
    """The server's footholds count in each pending foothold's cell: one raster request around them
    all (``slip``, ``stat=footholds``, npy), None while the mission is unknown."""
    xs = [x for _, x, _, _ in pending]
    ys = [y for _, _, y, _ in pending]
    bbox = f"{min(xs) - res_m},{min(ys) - res_m},{max(xs) + res_m},{max(ys) + res_m}"
    r = client.get(f"/api/v1/missions/{MISSION}/layers/slip", params={"bbox": bbox, "stat": "footholds",
                                                                       "format": "npy"})
    if r.status_code == 404:
        return None
    r.raise_for_status()
    data = np.load(io.BytesIO(r.content))
    x0, y0 = (float(v) for v in r.headers["X-Raster-Origin"].split(","))
    ix0, iy0 = round(x0 / res_m), round(y0 / res_m)
    out = []
    for x, y in zip(xs, ys, strict=True):
        ix, iy = (int(v) for v in cell_of_position(x, y, res_m))
        value = data[iy - iy0, ix - ix0]
        out.append(int(value) if np.isfinite(value) else 0)
    return out


def poller_main(base: str, todo: Any, results: Any, poll_s: float, give_up_s: float, res_m: float,
                ready: Any) -> None:
    """Poll the pending footholds' cells until the server's count reaches the scout's; a ``None`` item
    ends the run once nothing is pending (or ``give_up_s`` passed for what is)."""
    ready.set()
    pending: list[tuple[float, float, float, int]] = []
    latencies: list[float] = []
    lost = 0
    ending = False
    with httpx.Client(base_url=base, timeout=30.0) as client:
        while True:
            while True:
                try:
                    item = todo.get_nowait()
                except queue.Empty:
                    break
                if item is None:
                    ending = True
                else:
                    pending.append(item)
            now = time.monotonic()
            if pending:
                counts = footholds_seen(client, pending, res_m)
                seen = time.monotonic()
                still = []
                for j, (lift_s, x, y, target) in enumerate(pending):
                    if counts is not None and counts[j] >= target:
                        latencies.append(seen - lift_s)
                    elif now - lift_s > give_up_s:
                        lost += 1
                    else:
                        still.append((lift_s, x, y, target))
                pending = still
            if ending and not pending:
                break
            time.sleep(max(0.0, poll_s - (time.monotonic() - now)))
    results.put({"latencies": latencies, "lost": lost})


def registry_counters(base: str) -> dict[str, float]:
    """The server's registry counters (``/metrics``: ``scoutmap_registry_events_total``)."""
    out = {}
    for line in httpx.get(f"{base}/metrics", timeout=30).text.splitlines():
        if line.startswith("scoutmap_registry_events_total{"):
            name = line.split('counter="')[1].split('"')[0]
            out[name] = float(line.rsplit(" ", 1)[1])
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration-s", type=float, default=30.0, help="mission time of the trot")
    p.add_argument("--publish-period-s", type=float, default=PUBLISH_PERIOD_S)
    p.add_argument("--poll-s", type=float, default=0.02)
    p.add_argument("--db", default=None, help="store for the server (default: a fresh SQLite file)")
    args = p.parse_args(argv)
    from tqdm import tqdm

    from agent.kinematics import RobotModel
    from agent.node import AgentNode
    from agent.pipeline import ScoutPipeline
    from agent.settings import AgentSettings
    from agent.synthetic import TrotSpec, trot_frames

    assert AgentSettings.model_fields["publish_period_s"].default == PUBLISH_PERIOD_S

    robot = RobotModel.load("laikago")
    batches = trot_frames(robot, TrotSpec(duration_s=args.duration_s, mission=MISSION, agent=AGENT))
    t0 = float(batches[0].t[0])
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        server, base, endpoint = start_server(args.db or str(tmp / "fresh.sqlite"), tmp)
        ctx = mp.get_context("spawn")
        todo, results, ready = ctx.Queue(), ctx.Queue(), ctx.Event()
        poller = ctx.Process(target=poller_main, args=(base, todo, results, args.poll_s, 30.0, RES_M, ready),
                             daemon=True)
        poller.start()
        try:
            if not ready.wait(300):
                raise RuntimeError("the poller did not start")
            settings = AgentSettings(mission=MISSION, agent=AGENT, robot="laikago", connect=[endpoint],
                                     publish_period_s=args.publish_period_s)
            pipeline = ScoutPipeline(robot, settings.agent_config())
            gap_s = pipeline.config.slip.contact_gap_s  # a foothold closes this long after its lift-off
            footholds = 0
            with AgentNode(settings, pipeline) as node:
                wall0 = time.monotonic() + 1.0  # mission time t0 happens a second from now
                for frames in tqdm(batches, desc="trot", file=sys.stderr):
                    due = wall0 + float(frames.t[-1]) - t0
                    while (wait := due - time.monotonic()) > 0:
                        time.sleep(min(wait, 0.01))
                        node.tick()
                    with node.lock:
                        report = pipeline.step(frames)
                        fh = report.footholds
                        items = []
                        for x, y, t_s in zip(fh.td_x_m.tolist(), fh.td_y_m.tolist(), fh.t_s.tolist(), strict=True):
                            ix, iy = cell_of_position(x, y, settings.res_m)
                            tx, ty = tile_of_cell(ix, iy)
                            tile = pipeline.grid.tile_data(int(tx), int(ty))
                            target = int(tile.footholds[int(flat_index(ix, iy))]) if tile is not None else 1
                            items.append((wall0 + t_s - gap_s - t0, x, y, target))  # the last contact
                    node.poll(frames)
                    for item in items:
                        todo.put(item)
                    footholds += len(items)
                node.shutdown(timeout_s=10.0)
            todo.put(None)
            got = results.get(timeout=120)
            counters = registry_counters(base)
            poller.join(30)
        finally:
            stop_server(server)
    result: dict[str, Any] = {
        "footholds": footholds, "measured": len(got["latencies"]), "lost": got["lost"],
        **percentiles_ms(got["latencies"], 50, 95, 99),
        "max_ms": round(1e3 * max(got["latencies"], default=float("nan")), 2),
        "mean_ms": round(1e3 * float(np.mean(got["latencies"])), 2) if got["latencies"] else None,
        "publish_period_s": args.publish_period_s, "poll_s": args.poll_s, "batch_s": 0.1,
        "goal_p95_ms": 1000, "load_average_1min": os.getloadavg()[0],
        "server_counters": {k: v for k, v in counters.items() if k.startswith(("deltas_", "resync_", "status_"))},
    }
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
