"""The fusion service on its store, in-process with real parts (SQLite file, PostgreSQL, Zenoh routers):
a failing store is reported (log, counters, gauges), the map keeps serving from memory and nothing is
lost when the store comes back; ``fused/applied`` answers what the store holds; a replica picks up
what another committed to PostgreSQL."""

from __future__ import annotations

import contextlib
import logging
import os
import sqlite3
import subprocess
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from polling import wait_for

from deploy.postgres import free_port
from fusion_server.service import FusionService
from fusion_server.settings import FusionSettings
from fusion_server.store import open_store
from schemas import codec, keys
from schemas.messages import TileDelta
from schemas.testing import assert_tile_close


def offer(service: FusionService, deltas: list[TileDelta]) -> None:
    for d in deltas:
        assert service.ingest.offer("delta", keys.delta(d.mission, d.agent, *d.tile), codec.encode(d))


def fused(service: FusionService, mission: str = "m1") -> dict[tuple[int, int], Any]:
    with service.registry.lock:
        mm = service.registry.missions[mission]
        return {tile: mm.fused_tile(*tile) for tile in mm.tiles()}


def committed(service: FusionService, agent: str, mission: str = "m1") -> list[tuple[int, int, int, int]]:
    with service.registry.lock:
        return service.committed_applied(service.registry.missions[mission], agent)


@contextlib.contextmanager
def locked(db: Path) -> Iterator[None]:
    """Another connection holds the SQLite write lock: every commit of the service fails (busy)."""
    conn = sqlite3.connect(db, timeout=0.1, isolation_level=None)
    try:
        conn.execute("BEGIN EXCLUSIVE")
        yield
        conn.execute("ROLLBACK")
    finally:
        conn.close()


def test_a_failing_store_keeps_serving_and_recovers_without_loss(
        tmp_path: Path, free_endpoint: str, builder: Callable[..., Any], caplog: pytest.LogCaptureFixture) -> None:
    db = tmp_path / "fusion.sqlite"
    settings = FusionSettings(db=db, listen=[free_endpoint], commit_interval_s=0.05, store_retry_max_s=0.3)
    b = builder("scout-1")
    with FusionService(settings) as service:
        b.stats(0, 0, "elevation", 1.0)
        offer(service, b.deltas())
        assert service.flush(10.0)
        assert committed(service, "scout-1") == [(1, 0, 0, 1)]
        counters = service.registry.counters
        with locked(db), caplog.at_level(logging.ERROR, logger="fusion_server.service"):
            b.stats(1, 0, "elevation", 2.0).stats(100, 0, "cot", 0.5)  # seq 2 of tile (0,0), a new tile
            offer(service, b.deltas())
            assert wait_for(lambda: counters["store_errors"] >= 2, 20.0)  # failed, and failed its retry
            assert counters["store_retries"] >= 1
            levels = service.gauges()
            assert levels["store_ok"] == 0 and levels["store_failures"] >= 2 and levels["store_pending_rows"] == 2
            assert any("group commit failed" in r.getMessage() and "kept in memory" in r.getMessage()
                       for r in caplog.records)
            # the map keeps serving from memory; applied still says what the store holds
            assert len(fused(service)) == 2
            assert committed(service, "scout-1") == [(1, 0, 0, 1)]
        assert wait_for(lambda: counters["store_recoveries"] >= 1, 20.0)
        assert service.gauges()["store_ok"] == 1 and service.gauges()["store_pending_rows"] == 0
        assert committed(service, "scout-1") == [(1, 0, 0, 2), (1, 3, 0, 1)]
        want = fused(service)
    with open_store(db) as store:  # what the failed commits held reached the file
        assert sorted((s.tx, s.ty, s.seq) for s in store.contributions("m1")) == [(0, 0, 2), (3, 0, 1)]
    again = FusionService(settings)
    assert again.rebuild() == 2
    got = fused(again)
    for tile, data in want.items():
        assert_tile_close(got[tile], data, where=str(tile))


def test_a_replica_picks_up_what_another_committed(pg_url: str, free_endpoint: str,
                                                   builder: Callable[..., Any]) -> None:
    """Two services on one PostgreSQL, not on the same routers: only the pickup can tell B what A merged."""
    first = FusionSettings(db=pg_url, listen=[free_endpoint], commit_interval_s=0.05, store_poll_s=0.1)
    second = first.model_copy(update={"listen": [f"tcp/127.0.0.1:{free_port()}"]})
    a_b = builder("scout-1")
    with FusionService(first) as a, FusionService(second) as b:
        a_b.stats(0, 0, "elevation", 1.0).stats(40, 0, "giam", 0.25, n=3, m2=0.5)
        offer(a, a_b.deltas())
        a_b.stats(0, 0, "elevation", 3.0, n=2, m2=0.1)
        offer(a, a_b.deltas())
        assert a.flush(10.0)
        assert wait_for(lambda: b.registry.counters["store_pickup_applied"] >= 2, 20.0)
        assert b.registry.mission("m1") is not None
        assert wait_for(lambda: committed(b, "scout-1") == committed(a, "scout-1") == [(1, 0, 0, 2), (1, 1, 0, 1)])
        want, got = fused(a), fused(b)
        assert sorted(got) == sorted(want)
        for tile, data in want.items():
            assert_tile_close(got[tile], data, where=str(tile))
        assert a.registry.counters["store_pickup_rows"] == 0  # its own rows are not picked up again
        # the admin calls reach the same database from either replica
        assert b.store is not None and a.store is not None
        a.store.save_task_override("m1", "scout-1", 2.0, 3.0, 1.0)
        assert b.store.task_overrides("m1") == {"scout-1": (2.0, 3.0)}
        assert a.store.planner_lock("m1") and not b.store.planner_lock("m1")
        a.delete_mission_rows("m1")
        assert b.store.missions() == [] and b.store.task_overrides("m1") == {}
        assert committed(a, "scout-1") == []  # fused/applied no longer claims what the store dropped


def test_an_unreachable_database_fails_the_start_without_showing_the_password() -> None:
    """``fusion-server --db postgresql://…`` with nothing listening: exit code 3, a message naming the
    store, the password masked."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("SCOUTMAP_")}
    done = subprocess.run(
        [str(Path(sys.executable).parent / "fusion-server"), "--db", f"postgresql://u:s3cret@127.0.0.1:{free_port()}/x",
         "--http", f"127.0.0.1:{free_port()}", "--listen", f"tcp/127.0.0.1:{free_port()}"],
        capture_output=True, text=True, timeout=120, env=env)
    assert done.returncode == 3
    assert "store open failed (postgresql://u:***@127.0.0.1:" in done.stderr
    assert "s3cret" not in done.stderr + done.stdout
