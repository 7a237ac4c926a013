"""Fusion replicas on one PostgreSQL and the same router, across processes: two ``fusion-server``
processes, three lossy ``scout-agent`` processes (30 % of deltas dropped, duplicates, reordering); one
replica is SIGKILLed mid-run and restarted. The restarted one first proves it loaded from PostgreSQL
and healed what it missed, then every replica (each told apart by its Zenoh id) serves the offline
merge of the agents' grids and answers the same committed seqs, and PostgreSQL holds that map too."""

from __future__ import annotations

import math
import signal
from pathlib import Path

import pytest
from fusion_fleet import (
    ProprioFeeder,
    applied_by_replier,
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
from schemas.messages import ProprioFrames

pytestmark = pytest.mark.slow

MISSION = "replicas"
ROUTES = {
    "scout-1": ((-1.5, 0.1), 0.0),
    "scout-2": ((0.4, -1.5), math.pi / 2),
    "scout-3": ((1.2, 1.2), 0.75 * math.pi),
}
FAULTS = ("--fault-drop", "0.3", "--fault-duplicate", "0.1", "--fault-reorder", "0.1")


@pytest.fixture(scope="module")
def batches() -> dict[str, list[ProprioFrames]]:
    return trot_batches(MISSION, ROUTES, duration_s=8.0)


def test_replicas_with_one_killed_and_restarted_serve_the_offline_merge(
        pg_url: str, batches: dict[str, list[ProprioFrames]], tmp_path: Path) -> None:
    with zenoh_router() as router:
        a = start_replica(router, pg_url, tmp_path / "a.log")
        b = start_replica(router, pg_url, tmp_path / "b.log")
        replicas = [a, b]
        agents = {agent: start_agent(router, MISSION, agent, tmp_path / agent, "--state-dir", str(tmp_path / "state"),
                                     "--flush-timeout", "40", *FAULTS, "--fault-seed", str(i))
                  for i, agent in enumerate(ROUTES)}
        try:
            with ProprioFeeder(router, MISSION, list(ROUTES)) as feeder:
                feeder.wait_ready()
                feeder.feed(batches, 0.0, 0.35)
                assert wait_for(lambda: stored_agents(pg_url, MISSION) == set(ROUTES), 60.0, every_s=0.2)
                killed_pid = b.pid
                b.proc.send_signal(signal.SIGKILL)
                assert b.proc.wait(10) == -signal.SIGKILL
                applied_before = a.counter("deltas_applied")
                feeder.feed(batches, 0.35, 0.65)  # reaches replica a only
                assert wait_for(lambda: a.counter("deltas_applied") > applied_before, 60.0, every_s=0.2)
                b = start_replica(router, pg_url, tmp_path / "b.log", http_port=b.http_port)
                replicas = [a, b]
                assert b.pid != killed_pid
                assert b.counter("store_restored") > 0  # it loaded what was committed while it was away
                feeder.feed(batches, 0.65, 1.0)
                outputs = {agent: finish(proc) for agent, proc in agents.items()}
            for agent, out in outputs.items():
                assert "missing_on_server=0" in out, f"{agent}: {out[-2000:]}"
            grids = {agent: LocalGrid.load(tmp_path / agent / "grid.npz") for agent in ROUTES}
            want = merge_grids(grids.values())
            assert len(want) >= 4  # the routes cross tile borders

            # The losses were real: a healed what the agents' faults dropped (30 %). Most of it through
            # the statuses' digests, not seq gaps: a replica sees only 30-40 deltas here, a few per
            # tile, so a dropped delta is often its tile's last and no later one shows the gap
            # (deltas_gap was 0 in one run of four).
            assert a.counter("resync_applied") > 0
            assert b.counter("deltas_applied") > 0 and b.counter("resync_applied") > 0  # b took part after restart
            assert wait_for(lambda: every_replica_serves(router, MISSION, want, 2), 30.0, every_s=0.5), {
                replier: len(tiles) for replier, tiles in fused_by_replier(router, MISSION).items()}
            maps = fused_by_replier(router, MISSION)
            assert len(maps) == 2
            for tiles in maps.values():
                assert_tiles_equal(tiles, want)
            for agent, grid in grids.items():
                answers = applied_by_replier(router, MISSION, agent)
                assert len(answers) == 2
                for applied in answers.values():
                    assert sorted((tx, ty, seq) for e, tx, ty, seq in applied if e == grid.epoch) == grid.digest()
            for replica in replicas:
                assert replica.stop() == 0, replica.log.read_text()[-2000:]
            assert_tiles_equal(fused_from_store(pg_url, MISSION), want)
        finally:
            for proc in agents.values():
                if proc.poll() is None:
                    proc.kill()
                    proc.wait(10)
            for replica in replicas:
                replica.kill()
