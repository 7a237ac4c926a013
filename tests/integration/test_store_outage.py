"""PostgreSQL stopped and started again mid-run, across processes: two ``fusion-server`` replicas on one
throwaway cluster, two lossy ``scout-agent`` processes. While the database is down both replicas
report it (``store_errors``, ``store_ok`` 0, contributions held in memory) and keep merging; once it is
back they write what they held. Every replica then serves the offline merge of the agents' grids and
PostgreSQL holds it too: no delta was lost."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from fusion_fleet import (
    ProprioFeeder,
    assert_tiles_equal,
    every_replica_serves,
    finish,
    fused_by_replier,
    fused_from_store,
    start_agent,
    start_replica,
    stored_agents,
    trot_batches,
    zenoh_router,
)
from polling import wait_for

from agent.grid import LocalGrid, merge_grids
from deploy.postgres import PostgresCluster
from schemas.messages import ProprioFrames

pytestmark = pytest.mark.slow

MISSION = "outage"
ROUTES = {
    "scout-1": ((-1.5, 0.1), 0.0),
    "scout-2": ((0.4, -1.5), math.pi / 2),
}


@pytest.fixture(scope="module")
def batches() -> dict[str, list[ProprioFrames]]:
    return trot_batches(MISSION, ROUTES, duration_s=8.0)


def test_postgres_stopped_and_restarted_mid_run_loses_nothing(
        own_pg_cluster: PostgresCluster, batches: dict[str, list[ProprioFrames]], tmp_path: Path) -> None:
    url = own_pg_cluster.dsn
    with zenoh_router() as router:
        replicas = [start_replica(router, url, tmp_path / f"{name}.log") for name in ("a", "b")]
        agents = {agent: start_agent(router, MISSION, agent, tmp_path / agent, "--flush-timeout", "60",
                                     "--fault-drop", "0.3", "--fault-seed", str(i))
                  for i, agent in enumerate(ROUTES)}
        try:
            with ProprioFeeder(router, MISSION, list(ROUTES)) as feeder:
                feeder.wait_ready()
                feeder.feed(batches, 0.0, 0.3)
                assert wait_for(lambda: stored_agents(url, MISSION) == set(ROUTES), 60.0, every_s=0.2)
                own_pg_cluster.stop("fast")
                assert not own_pg_cluster.is_running()
                feeder.feed(batches, 0.3, 0.6)  # merged in memory only
                for replica in replicas:
                    assert wait_for(lambda r=replica: r.counter("store_retries") > 0, 60.0, every_s=0.3)
                    levels = replica.metrics()
                    assert levels["store_errors"] > 0 and levels["store_ok"] == 0
                    assert levels["store_pending_rows"] > 0  # what the failed commits hold, kept in memory
                    assert "group commit failed" in replica.log.read_text()
                maps = fused_by_replier(router, MISSION)  # both keep serving from memory meanwhile
                assert len(maps) == 2 and all(maps.values())
                own_pg_cluster.start()
                for replica in replicas:
                    assert wait_for(lambda r=replica: r.counter("store_recoveries") > 0, 60.0, every_s=0.3)
                    assert wait_for(lambda r=replica: r.metrics().get("store_ok") == 1, 30.0, every_s=0.3)
                feeder.feed(batches, 0.6, 1.0)
                outputs = {agent: finish(proc) for agent, proc in agents.items()}
            for agent, out in outputs.items():
                assert "missing_on_server=0" in out, f"{agent}: {out[-2000:]}"
            want = merge_grids(LocalGrid.load(tmp_path / agent / "grid.npz") for agent in ROUTES)
            assert len(want) >= 3
            assert wait_for(lambda: every_replica_serves(router, MISSION, want, 2), 30.0, every_s=0.5), {
                replier: len(tiles) for replier, tiles in fused_by_replier(router, MISSION).items()}
            for tiles in fused_by_replier(router, MISSION).values():
                assert_tiles_equal(tiles, want)
            for replica in replicas:
                assert replica.stop() == 0, replica.log.read_text()[-2000:]
            assert_tiles_equal(fused_from_store(url, MISSION), want)
        finally:
            for proc in agents.values():
                if proc.poll() is None:
                    proc.kill()
                    proc.wait(10)
            for replica in replicas:
                replica.kill()
