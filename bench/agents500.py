"""500 agents on one server: the fused map equals the offline merge of their grids, and how long the
server takes to settle.

A FusionService (the router, its store, in this process) and ``--agents`` AgentNodes, each with its
own Zenoh client session, spread over ``--procs`` spawned processes. Every agent maps its own random
patch of a shared field (neighbouring patches overlap, so tiles have many contributors): ``--rounds``
rounds of observations, each followed by a publish of its dirty tiles (and a status), ``--period-s``
apart, optionally losing ``--fault-drop`` of its deltas on purpose (the digests and resyncs heal it).
When every agent has published its last round, the processes send their grids here; the server is
then polled until its fused map equals their offline merge (n, footholds and events exactly, mean
and m2 to 1e-9 relative): ``settle_s`` is that moment after the last publish, an upper bound (the first
comparison can only happen once every grid has arrived: ``first_check_after_last_publish_s``). Then each agent shuts
down gracefully (its flush must find nothing missing).

With ``--router zenohd`` a real ``zenohd`` (deploy/zenohd.py; ``make zenohd``) is the router instead: the
agents and the server are all its clients (docs/design.md "Deployment"); the in-process zenoh-python
router stops accepting client sessions at about 310 on a 2-core machine (docs/PERFORMANCE.md).
``--zenohd-max-sessions`` and ``--zenohd-accept-pending`` set the router's
``transport/unicast/max_sessions`` and ``accept_pending`` (zenohd's defaults: 1000 and 100).

Prints one JSON object: agents, tiles, contributions, deltas, settle_s, the server's counters, the
time to connect every agent and to publish, whether the map matched, and (when it did not) which
contributions the server holds at an older seq than their agent published.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import multiprocessing as mp
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from benchkit import free_port

MISSION = "fleet"
FIELD_M = 120.0
PATCH_M = 12.0
CONNECT_TIMEOUT_S = 900.0


def feed(grid: Any, rng: np.random.Generator, center: np.ndarray, t: float, n: int) -> None:
    """Random observations in the agent's patch, every layer."""
    from schemas.limits import STATS_LAYERS

    x = center[0] + rng.uniform(-PATCH_M / 2, PATCH_M / 2, n)
    y = center[1] + rng.uniform(-PATCH_M / 2, PATCH_M / 2, n)
    for layer in STATS_LAYERS:
        grid.add_stats(layer, x, y, rng.normal(0.3, 0.1, n), t)
    grid.add_slip(x, y, rng.integers(0, 3, n), rng.integers(0, 2, n), t)


def worker_main(endpoint: str, names: list[str], rounds: int, period_s: float, obs: int, drop: float,
                seed: int, out: Any, stop: Any) -> None:
    """One process's agents (an error is reported, not raised, so the bench never waits in vain)."""
    try:
        run_worker(endpoint, names, rounds, period_s, obs, drop, seed, out, stop)
    except Exception as err:
        out.put({"error": f"{type(err).__name__}: {err}"})
        raise


def run_worker(endpoint: str, names: list[str], rounds: int, period_s: float, obs: int, drop: float,
               seed: int, out: Any, stop: Any) -> None:
    """Connect every agent, publish every round, send the grids, wait for ``stop``, shut down."""
    from agent.grid import LocalGrid
    from agent.node import AgentNode
    from agent.settings import AgentSettings

    rng = np.random.default_rng(seed)
    time.sleep(2.0 * (seed - 1))  # the processes connect one after the other
    t0 = time.monotonic()
    nodes, grids, centers = [], [], []
    for i, name in enumerate(names):
        grid = LocalGrid(MISSION, name, epoch=1)
        settings = AgentSettings(mission=MISSION, agent=name, connect=[endpoint], status_period_s=1.0,
                                 flush_timeout_s=60.0, fault_drop=drop, fault_seed=seed * 1000 + i)
        node = AgentNode(settings, grid)
        while True:  # hundreds of sessions opening at once on a loaded machine: some handshakes time out
            try:
                node.open()
                break
            except Exception:
                if time.monotonic() - t0 > CONNECT_TIMEOUT_S:
                    raise
                time.sleep(0.5 + rng.random())
        nodes.append(node)
        grids.append(grid)
        centers.append(rng.uniform(PATCH_M / 2, FIELD_M - PATCH_M / 2, 2))
    connected_s = time.monotonic() - t0
    t1 = time.monotonic()
    for r in range(rounds):
        start = time.monotonic()
        for node, grid, center in zip(nodes, grids, centers, strict=True):
            with node.lock:
                feed(grid, rng, center, float(r), obs)
            node.publish_deltas()
            node.publish_status()
        time.sleep(max(0.0, period_s - (time.monotonic() - start)))
    last_publish = time.monotonic()
    tiles = {grid.agent: {tile: grid.tile_data(*tile) for tile in grid.tiles()} for grid in grids}
    digests = {grid.agent: grid.digest() for grid in grids}
    deltas = sum(node.counters["deltas_published"] for node in nodes)
    out.put({"names": names, "tiles": tiles, "digests": digests, "connected_s": connected_s,
             "publish_s": last_publish - t1, "last_publish": last_publish, "deltas": deltas})
    stop.wait(600)
    missing = 0
    for node in nodes:
        missing += len(node.shutdown())
        node.close()
    out.put({"missing": missing})


def collect(out: Any, timeout_s: float = 1800.0) -> dict[str, Any]:
    """The next report of a worker; RuntimeError for a worker's error."""
    report: dict[str, Any] = out.get(timeout=timeout_s)
    if "error" in report:
        raise RuntimeError(f"an agent process failed: {report['error']}")
    return report


def fused_equals(service: Any, want: dict[tuple[int, int], Any]) -> bool:
    """Whether the server's fused map is the offline merge (the invariant of docs/design.md)."""
    with service.registry.lock:
        mm = service.registry.mission(MISSION)
        if mm is None or mm.tiles() != sorted(want):
            return False
        got = {tile: mm.fused_tile(*tile) for tile in want}
    for tile, w in want.items():
        g = got[tile]
        if g is None or not (np.array_equal(g.footholds, w.footholds) and np.array_equal(g.events, w.events)):
            return False
        for name, ws in w.stats.items():
            gs = g.stats[name]
            if not np.array_equal(gs.n, ws.n):
                return False
            known = ws.n > 0
            if not (np.allclose(gs.mean[known], ws.mean[known], rtol=1e-9, atol=1e-12)
                    and np.allclose(gs.m2[known], ws.m2[known], rtol=1e-9, atol=1e-12)):
                return False
    return True


def zenohd_router(folder: Path, endpoint: str, max_sessions: int | None,
                  accept_pending: int | None) -> Any:
    """A ``zenohd`` listening on ``endpoint``, started and stopped as a context manager. ``deploy/`` is a
    folder beside the packages, not an installed package."""
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
    from deploy.zenohd import ZenohdRouter

    unicast = {k: v for k, v in (("max_sessions", max_sessions), ("accept_pending", accept_pending))
               if v is not None}
    extra = {"transport": {"unicast": unicast}} if unicast else None
    return ZenohdRouter("zenohd", folder / "zenohd", [endpoint], config_extra=extra)


def lagging(service: Any, digests: dict[str, list[tuple[int, int, int]]], limit: int = 20) -> list[list[Any]]:
    """``[agent, tx, ty, applied seq, agent's seq]`` of the contributions the server holds at an older
    seq than the agent published (what an unsettled map lacks), at most ``limit``."""
    out: list[list[Any]] = []
    with service.registry.lock:
        mm = service.registry.mission(MISSION)
        for agent, digest in sorted(digests.items()):
            for tx, ty, seq in digest:
                applied = mm.applied_seq(agent, 1, tx, ty) if mm is not None else 0
                if applied < seq:
                    out.append([agent, int(tx), int(ty), applied, int(seq)])
    return out[:limit]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--agents", type=int, default=500)
    p.add_argument("--procs", type=int, default=10)
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--period-s", type=float, default=1.0)
    p.add_argument("--obs", type=int, default=40, help="observations per agent per round")
    p.add_argument("--fault-drop", type=float, default=0.0)
    p.add_argument("--settle-timeout-s", type=float, default=300.0)
    p.add_argument("--router", choices=("embedded", "zenohd"), default="embedded",
                   help="the server's in-process router, or a zenohd every session joins as a client")
    p.add_argument("--zenohd-max-sessions", type=int, default=None, help="zenohd transport/unicast/max_sessions")
    p.add_argument("--zenohd-accept-pending", type=int, default=None, help="zenohd transport/unicast/accept_pending")
    args = p.parse_args(argv)
    from tqdm import tqdm

    from fusion_server.fused_map import merged_tiles
    from fusion_server.service import FusionService
    from fusion_server.settings import FusionSettings

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    names = [f"scout-{i:03d}" for i in range(args.agents)]
    groups = [names[i::args.procs] for i in range(args.procs)]
    result: dict[str, Any] = {"agents": args.agents, "procs": args.procs, "rounds": args.rounds,
                              "period_s": args.period_s, "fault_drop": args.fault_drop, "router": args.router}
    with tempfile.TemporaryDirectory() as tmp, contextlib.ExitStack() as stack:
        if args.router == "zenohd":
            stack.enter_context(zenohd_router(Path(tmp), endpoint, args.zenohd_max_sessions,
                                              args.zenohd_accept_pending))
            settings = FusionSettings(connect=[endpoint], db=Path(tmp) / "fleet.sqlite")
        else:
            settings = FusionSettings(listen=[endpoint], db=Path(tmp) / "fleet.sqlite")
        with FusionService(settings) as service:
            ctx = mp.get_context("spawn")
            out, stop = ctx.Queue(), ctx.Event()
            procs = [ctx.Process(target=worker_main, args=(endpoint, group, args.rounds, args.period_s, args.obs,
                                                           args.fault_drop, seed + 1, out, stop), daemon=True)
                     for seed, group in enumerate(groups)]
            for proc in procs:
                proc.start()
            reports = [collect(out) for _ in tqdm(procs, desc="agents published", file=sys.stderr)]
            want = merged_tiles(r["tiles"][a] for r in reports for a in r["names"])
            last_publish = max(r["last_publish"] for r in reports)
            deadline = time.monotonic() + args.settle_timeout_s
            first_check_s = time.monotonic() - last_publish
            matched = fused_equals(service, want)
            while not matched and time.monotonic() < deadline:
                time.sleep(0.2)
                matched = fused_equals(service, want)
            settle_s = time.monotonic() - last_publish
            digests = {a: d for r in reports for a, d in r["digests"].items()}
            behind = lagging(service, digests)
            stop.set()
            missing = sum(collect(out)["missing"] for _ in procs)
            for proc in procs:
                proc.join(60)
            counters = dict(service.registry.counters)
            mm = service.registry.mission(MISSION)
            result.update({
                "matched_offline_merge": matched, "settle_s": round(settle_s, 2),
                "first_check_after_last_publish_s": round(first_check_s, 2),
                "tiles": len(want), "contributions": mm.contribution_count() if mm else 0,
                "deltas_published": sum(r["deltas"] for r in reports),
                "connect_s_max": round(max(r["connected_s"] for r in reports), 1),
                "publish_s_max": round(max(r["publish_s"] for r in reports), 1),
                "missing_after_flush": missing,
                "lagging_at_settle_end": behind,
                "server_counters": {k: v for k, v in counters.items()
                                    if k.startswith(("deltas_", "resync_", "status_", "queue_dropped"))},
                "load_average_1min": os.getloadavg()[0],
            })
    print(json.dumps(result, indent=2))
    return 0 if matched and not missing else 1


if __name__ == "__main__":
    sys.exit(main())
