"""REST latency of a real ``fusion-server`` process: rasters, cell, paths/evaluate and the planner.

The map: ``--side`` × ``--side`` tiles (31 × 31 = 992 × 992 cells, 984 k cells at 0.25 m, every layer
of every cell known, two agents' contributions per tile) written to a fresh store, which the server
loads at start. Then a client process (spawned; its own GIL) runs 8 threads, each with its own HTTP
connection, that together send ``--requests`` requests of each kind, and the latency of each is kept:

- ``raster_json``, ``raster_npy``, ``raster_png``: 400 × 400 cells of ``elevation`` at a random place;
- ``cell``: one random point; ``evaluate``: a random 20-point polyline of ~70 m, width 0.5 m;
- ``plan``: corner to corner of the whole map (the planning grid ~1 M cells), one client, 3 runs.

Prints one JSON object: p50 / p99 / max (ms) and requests/s per kind, the server's resident memory
(empty, after loading the map, after every fused tile was read) and the known cells. ``--postgres``
puts the store in a throwaway PostgreSQL cluster (deploy/postgres.py) instead of a fresh SQLite file.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np
from benchkit import postgres_cluster, rss_bytes, start_server, stop_server

from fusion_server.fused_map import ContributionSnapshot
from fusion_server.store import MissionRow, PendingWrites, open_store
from schemas.cellstats import CellStats
from schemas.geometry import CELLS_PER_TILE, TILE_CELLS
from schemas.limits import STATS_LAYERS
from schemas.tile import TileData

MISSION = "bench"
RES_M = 0.25
AGENTS = ("scout-0", "scout-1")
RASTER_CELLS = 400
CLIENTS = 8


def full_tile(rng: np.random.Generator) -> TileData:
    """A tile with every cell known in every layer (random but valid statistics)."""
    stats = {}
    for name in STATS_LAYERS:
        n = rng.integers(1, 20, CELLS_PER_TILE)
        mean = rng.normal(0.5, 0.2, CELLS_PER_TILE)
        spread = rng.random(CELLS_PER_TILE)
        stats[name] = CellStats(n=n, mean=mean, m2=spread * n, min=mean - spread, max=mean + spread)
    footholds = rng.integers(1, 9, CELLS_PER_TILE)
    return TileData(stats, footholds, rng.integers(0, 2, CELLS_PER_TILE) * (footholds > 4))


def build_store(db: Path | str, side: int, seed: int = 0) -> int:
    """Write the map (two agents' contributions to each of ``side`` × ``side`` tiles) into the store
    ``db`` names (a SQLite file or a PostgreSQL URL); known cells."""
    rng = np.random.default_rng(seed)
    with open_store(db) as store:
        store.write(PendingWrites([MissionRow(MISSION, RES_M, "stride")], [], [], []))
        for ty in range(side):
            rows = []
            for tx in range(side):
                for agent in AGENTS:
                    snap = ContributionSnapshot(agent, 1, tx, ty, 1, 1.0, full_tile(rng))
                    rows.append((MISSION, snap, RES_M, "stride"))
            store.write(PendingWrites([], rows, [], []))  # type: ignore[arg-type]
    return side * side * CELLS_PER_TILE


def request_of(kind: str, rng: np.random.Generator, extent_m: float) -> tuple[str, str, Any]:
    """``(method, path, params or body)`` of one request of ``kind`` at a random place."""
    path = f"/api/v1/missions/{MISSION}"
    if kind.startswith("raster_"):
        size_m = RASTER_CELLS * RES_M
        x0, y0 = (float(v) for v in RES_M * rng.integers(0, int((extent_m - size_m) / RES_M), 2))
        bbox = f"{x0},{y0},{x0 + size_m - RES_M / 2},{y0 + size_m - RES_M / 2}"
        return "GET", f"{path}/layers/elevation", {"bbox": bbox, "format": kind[len("raster_"):]}
    if kind == "cell":
        x, y = (float(v) for v in rng.uniform(0, extent_m, 2))
        return "GET", f"{path}/cell", {"x": x, "y": y}
    if kind == "evaluate":
        steps = rng.uniform(-1.0, 6.0, (20, 2))  # ~70 m in all
        span = np.cumsum(steps, axis=0)
        start = rng.uniform(1.0 - span.min(axis=0), extent_m - 1.0 - span.max(axis=0))
        points = start + span
        return "POST", f"{path}/paths/evaluate", {"points": points.tolist(), "width": 0.5}
    if kind == "plan":
        return "POST", f"{path}/paths/plan", {"start": [0.5, 0.5], "goal": [extent_m - 0.5, extent_m - 0.5],
                                              "margin": 0.5}
    raise ValueError(kind)


def client_main(base: str, kind: str, total: int, clients: int, extent_m: float, out: Any) -> None:
    """The client process: ``clients`` threads, ``total`` requests of ``kind`` in all; latencies (s)."""
    latencies: list[float] = []
    errors: list[str] = []
    lock = threading.Lock()
    retried: list[str] = []
    todo = iter(range(total))

    def send(client: httpx.Client, method: str, path: str, args: Any) -> httpx.Response:
        """One request, its body read; sent once more (counted in ``retried``) when the connection
        broke before any answer: a kept-alive connection the server closed as the request went out,
        seen under heavy load. The latency then covers both attempts."""
        for attempt in range(2):
            try:
                r = client.get(path, params=args) if method == "GET" else client.post(path, json=args)
                _ = r.content
                return r
            except (httpx.ReadError, httpx.RemoteProtocolError) as err:
                if attempt:
                    raise
                with lock:
                    retried.append(f"{type(err).__name__}: {err}")
        raise AssertionError("unreachable")

    def worker(seed: int) -> None:
        rng = np.random.default_rng(seed)
        with httpx.Client(base_url=base, timeout=300.0) as client:
            while True:
                with lock:
                    if next(todo, None) is None:
                        return
                method, path, args = request_of(kind, rng, extent_m)
                t0 = time.perf_counter()
                try:
                    r = send(client, method, path, args)
                except httpx.HTTPError as err:
                    with lock:
                        errors.append(f"{type(err).__name__}: {err}")
                    continue
                dt = time.perf_counter() - t0
                with lock:
                    latencies.append(dt)
                    if r.status_code != 200:
                        errors.append(f"{r.status_code}: {r.text[:200]}")

    t0 = time.perf_counter()
    threads = [threading.Thread(target=worker, args=(seed,)) for seed in range(clients)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    out.put({"latencies": latencies, "errors": errors, "retried": retried, "seconds": time.perf_counter() - t0})


def run_kind(base: str, kind: str, total: int, clients: int, extent_m: float) -> dict[str, Any]:
    ctx = mp.get_context("spawn")
    out = ctx.Queue()
    proc = ctx.Process(target=client_main, args=(base, kind, total, clients, extent_m, out), daemon=True)
    proc.start()
    got = out.get(timeout=3600)
    proc.join(60)
    ms = np.asarray(got["latencies"]) * 1e3
    if got["errors"]:
        raise RuntimeError(f"{kind}: {len(got['errors'])} failed requests, first: {got['errors'][0]}")
    return {"requests": len(ms), "clients": clients, "p50_ms": round(float(np.percentile(ms, 50)), 2),
            "p99_ms": round(float(np.percentile(ms, 99)), 2), "max_ms": round(float(ms.max()), 2),
            "requests_per_s": round(len(ms) / got["seconds"], 2), "retried": len(got["retried"])}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--side", type=int, default=31, help="tiles per side of the map")
    p.add_argument("--requests", type=int, default=200, help="requests of each kind (8 clients)")
    p.add_argument("--plans", type=int, default=3)
    p.add_argument("--postgres", action="store_true", help="a throwaway PostgreSQL cluster as the store")
    args = p.parse_args(argv)
    from tqdm import tqdm

    extent_m = args.side * TILE_CELLS * RES_M
    result: dict[str, Any] = {"map_tiles": args.side ** 2, "map_cells": args.side ** 2 * CELLS_PER_TILE}
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        os.chmod(tmp, 0o755)
        proc, _base, _ = start_server(str(tmp / "empty.sqlite"), tmp)
        result["server_rss_empty_mb"] = round(rss_bytes(proc.pid) / 2**20, 1)
        stop_server(proc)
        cluster = postgres_cluster() if args.postgres else None
        db = cluster.start() if cluster is not None else str(tmp / "rest.sqlite")
        result["store"] = "postgresql" if cluster is not None else "sqlite"
        t0 = time.perf_counter()
        build_store(db, args.side)
        result["build_store_s"] = round(time.perf_counter() - t0, 1)
        t0 = time.perf_counter()
        proc, base, _ = start_server(db, tmp)
        result["server_start_s"] = round(time.perf_counter() - t0, 1)
        try:
            loaded = rss_bytes(proc.pid)
            result["server_rss_loaded_mb"] = round(loaded / 2**20, 1)
            kinds = ["raster_json", "raster_npy", "raster_png", "cell", "evaluate", "plan"]
            for kind in tqdm(kinds, desc="rest", file=sys.stderr):
                if kind == "plan":
                    result[kind] = run_kind(base, kind, args.plans, 1, extent_m)
                else:
                    result[kind] = run_kind(base, kind, args.requests, CLIENTS, extent_m)
            full = httpx.get(f"{base}/api/v1/missions/{MISSION}/layers/elevation", params={"format": "npy"},
                             timeout=600)  # every fused tile built and cached
            full.raise_for_status()
            read = rss_bytes(proc.pid)
            result["server_rss_after_reads_mb"] = round(read / 2**20, 1)
            cells = result["map_cells"]
            result["server_bytes_per_known_cell_loaded"] = round(
                (loaded - result["server_rss_empty_mb"] * 2**20) / cells, 1)
            result["server_bytes_per_known_cell_with_fused_cache"] = round(
                (read - result["server_rss_empty_mb"] * 2**20) / cells, 1)
        finally:
            stop_server(proc)
            if cluster is not None:
                cluster.stop()
                cluster.remove()
    result["contributions_per_tile"] = len(AGENTS)
    result["load_average_1min"] = os.getloadavg()[0]
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
