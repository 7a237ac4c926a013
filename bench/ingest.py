"""Fusion ingest throughput, end to end through the router, against a bare Zenoh subscriber.

Phase 1: a FusionService (the router, in this process) ingests N deltas — 64 touched cells in each of
the five layers, spread over agents × tiles — that a separate (spawned) process publishes as fast as
Zenoh lets it (congestion control BLOCK, so nothing is lost at the source). The rate is N over the
time from the first delta received to the last one merged, and again up to the group commit that
persisted it (decode, validate, merge, persist).

Phase 2, same run, same payloads: a bare zenoh-python router session in this process whose
subscriber callback only msgpack-decodes each payload: the ceiling a Python subscriber reaches.

Prints one JSON object: both rates, their ratio, and the server's counters. ``--deltas`` sets N.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import socket
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import zenoh

from fusion_server.service import FusionService
from fusion_server.settings import FusionSettings
from schemas import codec, keys
from schemas.cellstats import CellStats
from schemas.limits import STATS_LAYERS
from schemas.messages import SlipLayer, StatsLayer, TileDelta
from schemas.zenoh_config import zenoh_config_json

MISSION = "bench"
CELLS = 64


def free_endpoint() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def make_payloads(n: int, agents: int, tiles: int, seed: int = 0) -> list[tuple[str, bytes]]:
    """``n`` encoded deltas, round-robin over (agent, tile), seq 1, 2, ... per tile."""
    rng = np.random.default_rng(seed)
    out: list[tuple[str, bytes]] = []
    seqs: dict[tuple[int, int], int] = {}
    side = int(np.ceil(np.sqrt(tiles)))
    for i in range(n):
        a, t = i % agents, (i // agents) % tiles
        seq = seqs[(a, t)] = seqs.get((a, t), 0) + 1
        k = np.sort(rng.choice(1024, CELLS, replace=False))
        layers = {}
        for name in STATS_LAYERS:
            cnt = rng.integers(1, 4, CELLS)
            mean = rng.normal(size=CELLS)
            stats = CellStats(n=cnt, mean=mean, m2=rng.random(CELLS), min=mean - 1, max=mean + 1)
            layers[name] = StatsLayer.from_cellstats(k, stats)
        slip = SlipLayer(k=k.astype("<u2"), footholds=rng.integers(1, 3, CELLS).astype("<u4"),
                         events=rng.integers(0, 2, CELLS).astype("<u4"))
        tile = (t % side - side // 2, t // side - side // 2)
        d = TileDelta(mission=MISSION, agent=f"scout-{a}", epoch=1, tile=tile, res=0.25, seq=seq,
                      t=float(i), layers=layers, slip=slip)
        out.append((keys.delta(MISSION, d.agent, *tile), codec.encode(d)))
    return out


def publisher_main(endpoint: str, n: int, agents: int, tiles: int, ready: Any, go: Any, done: Any) -> None:
    """The separate publishing process: connect, wait until every key matches, then publish it all."""
    payloads = make_payloads(n, agents, tiles)
    conf = zenoh.Config.from_json5(zenoh_config_json("client", connect=[endpoint]))
    with zenoh.open(conf) as session:
        pubs = {key: session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
                for key in {k for k, _ in payloads}}
        deadline = time.monotonic() + 20
        while (not all(p.matching_status.matching for p in pubs.values())  # type: ignore[attr-defined]
               and time.monotonic() < deadline):
            time.sleep(0.01)
        ready.set()
        go.wait(60)
        for key, payload in payloads:
            pubs[key].put(payload)
        time.sleep(0.5)  # let the last samples leave before the session closes
        done.set()


def run_publisher(endpoint: str, n: int, agents: int, tiles: int) -> tuple[Any, Any, Any, Any]:
    ctx = mp.get_context("spawn")
    ready, go, done = ctx.Event(), ctx.Event(), ctx.Event()
    proc = ctx.Process(target=publisher_main, args=(endpoint, n, agents, tiles, ready, go, done), daemon=True)
    proc.start()
    return proc, ready, go, done


def bench_fusion(n: int, agents: int, tiles: int, db: Path) -> dict[str, Any]:
    endpoint = free_endpoint()
    settings = FusionSettings(listen=[endpoint], db=db, ingest_queue=max(65536, n + 1024),
                              resync_min_interval_s=5.0)
    with FusionService(settings) as service:
        counters = service.registry.counters
        proc, ready, go, _done = run_publisher(endpoint, n, agents, tiles)
        if not ready.wait(120):
            raise RuntimeError("publisher never became ready")
        first: list[float] = []
        service.registry.add_listener(lambda _e: first.append(time.perf_counter()) if not first else None)
        cpu0 = time.process_time()
        t0 = time.perf_counter()
        go.set()
        deadline = time.monotonic() + 300
        while counters["deltas_received"] + counters["queue_dropped"] < n and time.monotonic() < deadline:
            time.sleep(0.002)
        service.ingest.wait_idle(60)
        t_merged = time.perf_counter()
        service.flush(30)
        t_persisted = time.perf_counter()
        cpu = time.process_time() - cpu0
        proc.join(30)
        applied = counters["deltas_applied"]
        return {
            "deltas": n, "applied": applied, "dropped": counters["queue_dropped"],
            "gaps": counters["deltas_gap"], "rejected": counters["rejected"],
            "batches": counters["batches"], "store_commits": counters["store_commits"],
            "store_rows": counters["store_rows"],
            "fused_deltas_per_s": applied / (t_merged - t0),
            "fused_persisted_deltas_per_s": applied / (t_persisted - t0),
            "server_cpu_s_per_delta_us": 1e6 * cpu / max(applied, 1),
            "seconds": t_persisted - t0,
        }


def bench_ingest_only(n: int, agents: int, tiles: int, batch: int = 2048) -> dict[str, Any]:
    """The ingest thread's work alone (decode, validate, merge; no Zenoh, no store) on one core."""
    from fusion_server.ingest import Ingest
    from fusion_server.registry import Registry

    payloads = make_payloads(n, agents, tiles)
    settings = FusionSettings()
    ingest = Ingest(Registry(settings.res, settings.gia_support), settings)
    items = [("delta", key, payload) for key, payload in payloads]
    t0 = time.perf_counter()
    for i in range(0, n, batch):
        ingest.process(items[i:i + batch])
    seconds = time.perf_counter() - t0
    return {"ingest_only_deltas_per_s": n / seconds, "ingest_only_us_per_delta": 1e6 * seconds / n}


def bench_bare(n: int, agents: int, tiles: int) -> dict[str, Any]:
    endpoint = free_endpoint()
    conf = zenoh.Config.from_json5(zenoh_config_json("router", listen=[endpoint]))
    count = [0]
    finished = threading.Event()
    stamps: list[float] = []

    def on_sample(sample: zenoh.Sample) -> None:
        msgpack.unpackb(sample.payload.to_bytes(), raw=False)
        count[0] += 1
        if count[0] == 1:
            stamps.append(time.perf_counter())
        if count[0] >= n:
            stamps.append(time.perf_counter())
            finished.set()

    with zenoh.open(conf) as session:
        sub = session.declare_subscriber(keys.all_deltas(), on_sample)
        proc, ready, go, done = run_publisher(endpoint, n, agents, tiles)
        if not ready.wait(120):
            raise RuntimeError("publisher never became ready")
        t0 = time.perf_counter()
        go.set()
        finished.wait(120) or done.wait(10)
        t1 = stamps[-1] if finished.is_set() else time.perf_counter()
        proc.join(30)
        sub.undeclare()
    return {"received": count[0], "bare_subscriber_per_s": count[0] / (t1 - t0)}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--deltas", type=int, default=30000)
    p.add_argument("--agents", type=int, default=4)
    p.add_argument("--tiles", type=int, default=16, help="tiles per agent")
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        fusion = bench_fusion(args.deltas, args.agents, args.tiles, Path(tmp) / "bench.sqlite")
    bare = bench_bare(args.deltas, args.agents, args.tiles)
    alone = bench_ingest_only(min(args.deltas, 20000), args.agents, args.tiles)
    result = {**fusion, **bare, **alone, "load_average_1min": os.getloadavg()[0],
              "ratio_fused_to_bare": fusion["fused_deltas_per_s"] / bare["bare_subscriber_per_s"],
              "target_deltas_per_s": 20000, "cells_per_layer": CELLS}
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
