"""Group-commit throughput of the store engines: SQLite (a WAL file) against PostgreSQL (a throwaway
local cluster, ``deploy/postgres.py``; skipped when its server is not installed).

Each engine gets the same ``--commits`` group commits of ``--rows`` contributions each (every
contribution a TileState blob with ``--cells`` known cells in each stats layer and footholds, distinct
``(agent, epoch, tile)`` per commit, so every row is an insert), then the same commits again with the
same seqs (every upsert a no-op: what replicas writing the same rows cost). Prints one JSON object:
per engine, rows per second, blob MiB per second and ms per commit, for both passes. PostgreSQL runs
with ``fsync=off`` (a test cluster), SQLite with ``synchronous=NORMAL`` as the server does: compare
the engines' CPU-side cost, not their durability.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # deploy/ is a folder, not an installed package
from deploy.postgres import PostgresCluster, PostgresUnavailable, find_bin_dir
from fusion_server.fused_map import ContributionSnapshot
from fusion_server.store import MissionRow, PendingWrites, StoreBackend, open_store, state_blob
from schemas.cellstats import CellStats
from schemas.limits import STATS_LAYERS, GiaSupport
from schemas.tile import TileData

MISSION = "bench"
RES_M = 0.25


def tile_data(rng: np.random.Generator, cells: int) -> TileData:
    data = TileData()
    k = np.sort(rng.choice(1024, cells, replace=False))
    for name in STATS_LAYERS:
        mean = rng.normal(size=cells)
        data.stats[name].put(k, CellStats(n=rng.integers(1, 9, cells), mean=mean, m2=rng.random(cells),
                                          min=mean - 1.0, max=mean + 1.0))
    data.footholds[k] = 1
    return data


def commits_of(rng: np.random.Generator, commits: int, rows: int, cells: int) -> list[PendingWrites]:
    out = []
    for c in range(commits):
        contribs: list[tuple[str, ContributionSnapshot, float, GiaSupport]] = []
        for r in range(rows):
            snap = ContributionSnapshot(f"scout-{r % 8}", c + 1, r // 8, 0, 1, 1.0, tile_data(rng, cells))
            snap.blob, snap.data = state_blob(MISSION, snap, RES_M, "stride"), None
            contribs.append((MISSION, snap, RES_M, "stride"))
        out.append(PendingWrites([MissionRow(MISSION, RES_M, "stride")], contribs, [], []))
    return out


def timed_pass(store: StoreBackend, batches: list[PendingWrites], label: str) -> dict[str, float]:
    rows = sum(len(b.contributions) for b in batches)
    mib = sum(len(s.blob or b"") for b in batches for _, s, _, _ in b.contributions) / 2**20
    t0 = time.perf_counter()
    for batch in tqdm(batches, desc=label, unit="commit", file=sys.stderr, leave=False):
        store.write(batch)
    seconds = time.perf_counter() - t0
    return {"rows_per_s": round(rows / seconds, 1), "mib_per_s": round(mib / seconds, 2),
            "ms_per_commit": round(1e3 * seconds / len(batches), 2)}


def measure(db: str | Path, batches: list[PendingWrites], label: str) -> dict[str, Any]:
    with open_store(db) as store:
        return {"insert": timed_pass(store, batches, f"{label} insert"),
                "same_seq_again": timed_pass(store, batches, f"{label} again")}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--commits", type=int, default=40)
    parser.add_argument("--rows", type=int, default=64, help="contributions per group commit")
    parser.add_argument("--cells", type=int, default=256, help="known cells per layer and contribution")
    args = parser.parse_args()
    batches = commits_of(np.random.default_rng(0), args.commits, args.rows, args.cells)
    blob_kib = sum(len(s.blob or b"") for _, s, _, _ in batches[0].contributions) / len(batches[0].contributions) / 1024
    result: dict[str, Any] = {
        "bench": "store", "machine": f"{platform.machine()} {platform.system()}", "commits": args.commits,
        "rows_per_commit": args.rows, "cells_per_layer": args.cells, "blob_kib": round(blob_kib, 1)}
    with tempfile.TemporaryDirectory() as tmp:
        result["sqlite"] = measure(Path(tmp) / "bench.sqlite", batches, "sqlite")
    try:
        find_bin_dir()
    except PostgresUnavailable as err:
        result["postgres"] = {"skipped": str(err)}
    else:
        with PostgresCluster.temporary() as cluster:
            result["postgres"] = measure(cluster.dsn, batches, "postgres")
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
