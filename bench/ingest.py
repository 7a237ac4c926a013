"""Fusion ingest throughput, end to end through the router, against a bare Zenoh subscriber.

Phase 1: a FusionService (the router, in this process) ingests N deltas — 64 touched cells in each of
the five layers, spread over agents × tiles — that a separate (spawned) process publishes as fast as
Zenoh lets it (congestion control BLOCK, so nothing is lost at the source). The rate is N over the
time from the first delta received to the last one merged, and again up to the group commit that
persisted it (decode, validate, merge, persist). The server takes deltas from its subscriber's ring
channel (drops there are not counted by Zenoh: they would show as ``gaps``, and ``applied`` < N).

Phase 2, same run, same payloads: a bare zenoh-python router session in this process whose
subscriber callback only msgpack-decodes each payload: the ceiling a Python subscriber reaches.

Phase 3: the ingest thread's work alone (``Ingest.process`` on the same payloads, no Zenoh, no store).

Prints one JSON object: the end-to-end rate, the ingest thread's CPU time per delta (its own
per-thread clock, and the ingest's per-stage counters), the CPU time per delta of every other thread
of the server process (Zenoh's router and callback threads, the store thread), the bare subscriber's
rate and its ratio, and the server's counters. The machine may be shared: CPU time per delta is the
figure to compare between runs, wall rates only within one run; ``cpu_ratio_bare_to_fused`` (the bare
subscriber's process CPU per delta over the server's) is what the wall ratio would be on idle cores,
and holds when other work starves one phase of a run. ``--deltas`` sets N; ``--postgres`` puts the
server's store in a throwaway PostgreSQL cluster (deploy/postgres.py) instead of a SQLite file.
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
from benchkit import postgres_cluster

from fusion_server.service import FusionService
from fusion_server.settings import FusionSettings
from schemas import codec, keys
from schemas.cellstats import CellStats
from schemas.limits import SCHEMA_VERSION, STATS_LAYERS
from schemas.messages import SlipLayer, StatsLayer, TileDelta
from schemas.zenoh_config import zenoh_config_json

MISSION = "bench"
CELLS = 64
READY_TIMEOUT_S = 600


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


def cached_payloads(n: int, agents: int, tiles: int) -> list[tuple[str, bytes]]:
    """:func:`make_payloads`, kept in the temporary folder between the phases and processes of a run
    (encoding 30 k deltas through the models takes tens of seconds on a loaded machine)."""
    path = Path(tempfile.gettempdir()) / f"scoutmap-bench-ingest-v{SCHEMA_VERSION}-{n}-{agents}-{tiles}.msgpack"
    if path.exists():
        return [(k, p) for k, p in msgpack.unpackb(path.read_bytes(), raw=False)]
    payloads = make_payloads(n, agents, tiles)
    tmp = path.with_suffix(f".{os.getpid()}.tmp")
    tmp.write_bytes(msgpack.packb(payloads, use_bin_type=True))
    tmp.replace(path)
    return payloads


def publisher_main(endpoint: str, n: int, agents: int, tiles: int, ready: Any, go: Any, done: Any) -> None:
    """The separate publishing process: connect, wait until every key matches, then publish it all."""
    payloads = cached_payloads(n, agents, tiles)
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


def thread_cpu_s() -> dict[int, tuple[str, float]]:
    """CPU seconds (user + system) and name of every thread of this process, from /proc (Linux)."""
    out: dict[int, tuple[str, float]] = {}
    tick = os.sysconf("SC_CLK_TCK")
    for tid in os.listdir("/proc/self/task"):
        try:
            with open(f"/proc/self/task/{tid}/stat") as f:
                stat = f.read()
        except OSError:
            continue
        name = stat[stat.index("(") + 1:stat.rindex(")")]
        fields = stat[stat.rindex(")") + 2:].split()
        out[int(tid)] = (name, (int(fields[11]) + int(fields[12])) / tick)
    return out


def cpu_by_thread(before: dict[int, tuple[str, float]], after: dict[int, tuple[str, float]],
                  names: dict[int, str]) -> dict[str, float]:
    """CPU seconds spent between two snapshots, grouped by our thread names or the OS thread name."""
    spent: dict[str, float] = {}
    for tid, (os_name, cpu) in after.items():
        label = names.get(tid, os_name)
        spent[label] = spent.get(label, 0.0) + cpu - before.get(tid, (os_name, 0.0))[1]
    return {k: v for k, v in sorted(spent.items(), key=lambda kv: -kv[1]) if v > 0}


def bench_fusion(n: int, agents: int, tiles: int, db: Path | str) -> dict[str, Any]:
    endpoint = free_endpoint()
    settings = FusionSettings(listen=[endpoint], db=db, ingest_queue=max(65536, n + 1024),
                              resync_min_interval_s=5.0)
    with FusionService(settings) as service:
        counters = service.registry.counters
        proc, ready, go, _done = run_publisher(endpoint, n, agents, tiles)
        if not ready.wait(READY_TIMEOUT_S):
            raise RuntimeError("publisher never became ready")
        ours = {t.native_id: t.name for t in threading.enumerate() if t.native_id is not None}
        ingest_ident = service.ingest.thread_id
        ingest_clock = time.pthread_getcpuclockid(ingest_ident) if ingest_ident is not None else None
        ingest_cpu0 = time.clock_gettime(ingest_clock) if ingest_clock is not None else 0.0
        threads0 = thread_cpu_s()
        stage0 = {k: counters[k] for k in list(counters) if k.startswith("ingest_")}
        cpu0 = time.process_time()
        t0 = time.perf_counter()
        go.set()
        deadline = time.monotonic() + 300
        seen, stalled_at = -1, time.monotonic()
        while counters["deltas_received"] + counters["queue_dropped"] < n and time.monotonic() < deadline:
            time.sleep(0.005)  # this thread's polling is counted in the process's CPU: keep it rare
            if counters["deltas_received"] != seen:
                seen, stalled_at = counters["deltas_received"], time.monotonic()
            elif time.monotonic() - stalled_at > 5.0:  # the ring dropped some: they will never come
                break
        service.ingest.wait_idle(60)
        t_merged = time.perf_counter()
        service.flush(30)
        t_persisted = time.perf_counter()
        cpu = time.process_time() - cpu0
        ingest_cpu = time.clock_gettime(ingest_clock) - ingest_cpu0 if ingest_clock is not None else 0.0
        threads = cpu_by_thread(threads0, thread_cpu_s(), ours)
        proc.join(30)
        applied = counters["deltas_applied"]
        per = 1e6 / max(applied, 1)
        stages = {k[len("ingest_"):-len("_cpu_us")]: (counters[k] - stage0.get(k, 0)) / max(applied, 1)
                  for k in counters if k.startswith("ingest_") and k.endswith("_cpu_us")}
        return {
            "deltas": n, "applied": applied, "dropped": counters["queue_dropped"],
            "gaps": counters["deltas_gap"], "rejected": counters["rejected"],
            "slow_path": counters["deltas_slow_path"],
            "batches": counters["batches"], "mean_batch": applied / max(counters["batches"], 1),
            "store_commits": counters["store_commits"], "store_rows": counters["store_rows"],
            "fused_deltas_per_s": applied / (t_merged - t0),
            "fused_persisted_deltas_per_s": applied / (t_persisted - t0),
            "ingest_thread_cpu_us_per_delta": ingest_cpu * per,
            "ingest_stage_cpu_us_per_delta": {k: round(v, 2) for k, v in stages.items()},
            "server_process_cpu_us_per_delta": cpu * per,
            "server_thread_cpu_us_per_delta": {k: round(v * per, 2) for k, v in threads.items()},
            "seconds": t_persisted - t0,
        }


def bench_ingest_only(n: int, agents: int, tiles: int, batch: int = 2048) -> dict[str, Any]:
    """The ingest thread's work alone (decode, validate, merge; no Zenoh, no store) on one core."""
    from fusion_server.ingest import Ingest
    from fusion_server.registry import Registry

    payloads = cached_payloads(n, agents, tiles)
    settings = FusionSettings()
    ingest = Ingest(Registry(settings.res_m, settings.gia_support), settings)
    items = [("delta", key, payload) for key, payload in payloads]
    t0 = time.perf_counter()
    cpu0 = time.thread_time()
    for i in range(0, n, batch):
        ingest.process(items[i:i + batch])
    cpu = time.thread_time() - cpu0
    seconds = time.perf_counter() - t0
    return {"ingest_only_deltas_per_s": n / seconds, "ingest_only_cpu_us_per_delta": 1e6 * cpu / n,
            "ingest_only_batch": batch}


def bench_bare(n: int, agents: int, tiles: int) -> dict[str, Any]:
    endpoint = free_endpoint()
    conf = zenoh.Config.from_json5(zenoh_config_json("router", listen=[endpoint]))
    count = [0]
    undecodable = [0]
    last = [0.0]
    finished = threading.Event()

    def on_sample(sample: zenoh.Sample) -> None:
        try:
            msgpack.unpackb(sample.payload.to_bytes(), raw=False)
        except Exception:  # not one of ours (seen on a machine shared by many test runs): counted
            undecodable[0] += 1
            return
        count[0] += 1
        last[0] = time.perf_counter()
        if count[0] >= n:
            finished.set()

    with zenoh.open(conf) as session:
        sub = session.declare_subscriber(keys.all_deltas(), on_sample)
        proc, ready, go, done = run_publisher(endpoint, n, agents, tiles)
        if not ready.wait(READY_TIMEOUT_S):
            raise RuntimeError("publisher never became ready")
        cpu0 = time.process_time()
        t0 = time.perf_counter()
        go.set()
        if not finished.wait(120):
            done.wait(10)
            time.sleep(1.0)  # what is still on its way
        t1 = last[0] if count[0] else time.perf_counter()  # the last sample received, lost ones or not
        cpu = time.process_time() - cpu0
        proc.join(30)
        sub.undeclare()
    return {"received": count[0], "bare_subscriber_per_s": count[0] / (t1 - t0),
            "bare_complete": count[0] >= n, "bare_undecodable": undecodable[0],
            "bare_process_cpu_us_per_delta": 1e6 * cpu / max(count[0], 1)}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--deltas", type=int, default=30000)
    p.add_argument("--agents", type=int, default=4)
    p.add_argument("--tiles", type=int, default=16, help="tiles per agent")
    p.add_argument("--postgres", action="store_true", help="a throwaway PostgreSQL cluster as the store")
    args = p.parse_args(argv)
    cached_payloads(args.deltas, args.agents, args.tiles)
    cached_payloads(min(args.deltas, 20000), args.agents, args.tiles)
    cluster = postgres_cluster() if args.postgres else None
    try:
        with tempfile.TemporaryDirectory() as tmp:
            db = cluster.start() if cluster is not None else Path(tmp) / "bench.sqlite"
            fusion = bench_fusion(args.deltas, args.agents, args.tiles, db)
    finally:
        if cluster is not None:
            cluster.stop()
            cluster.remove()
    bare = bench_bare(args.deltas, args.agents, args.tiles)
    alone = bench_ingest_only(min(args.deltas, 20000), args.agents, args.tiles)
    result = {**fusion, **bare, **alone, "load_average_1min": os.getloadavg()[0],
              "store": "postgresql" if args.postgres else "sqlite",
              "ratio_fused_to_bare": fusion["fused_deltas_per_s"] / bare["bare_subscriber_per_s"],
              "cpu_ratio_bare_to_fused": bare["bare_process_cpu_us_per_delta"]
              / fusion["server_process_cpu_us_per_delta"],
              "target_deltas_per_s": 20000, "cells_per_layer": CELLS}
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
