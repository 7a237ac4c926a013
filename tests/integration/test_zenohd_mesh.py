"""ScoutMap over two meshed ``zenohd`` routers (docker-compose.yml's mesh): scouts on the edge router,
two fusion replicas on the core router, joined as Zenoh clients through ``--connect``, both on one
PostgreSQL database (``pg_url``, tests/support/pg_fixture.py).

Both replicas ingest every delta and each ends with exactly the offline merge of the scouts' grids; a
partition (the core router down for 30 s while the scouts publish, then back on the same port) heals with
nothing lost, and so does a restart of the scouts' own router. tests/support/zenohd_fixture.py holds the
scenario, reused with ``--auth`` by the security suite.
"""

from __future__ import annotations

from collections.abc import Iterator
from functools import partial
from pathlib import Path

import pytest
import zenoh
from fusion_kit import (
    MESH_MISSION,
    agent_process,
    assert_every_replica_holds,
    finish_agent,
    holds_agents,
    offline_merge,
    shared_trot_logs,
    stop_all,
)
from polling import wait_for
from zenohd_fixture import Mesh, meshed_routers, run_partition, start_replicas

from schemas.zenoh_config import zenoh_config_json

MISSION = MESH_MISSION


@pytest.fixture
def mesh(tmp_path: Path) -> Iterator[Mesh]:
    with meshed_routers(tmp_path / "routers") as routers:
        yield routers


@pytest.fixture(scope="module")
def logs() -> dict[str, Path]:
    """12 s of trot per scout: still publishing when the partition starts a few seconds in."""
    return shared_trot_logs(12.0, ("scout-1", "scout-2"))


def delivered(sender: zenoh.Session, receiver: zenoh.Session, key: str) -> bool:
    """True once a put by ``sender`` reaches a subscriber of ``receiver`` (declarations propagate
    asynchronously through both routers, so it puts again until one arrives)."""
    got: list[bytes] = []
    sub = receiver.declare_subscriber(key, lambda sample: got.append(sample.payload.to_bytes()))
    pub = sender.declare_publisher(key)

    def arrived() -> bool:
        pub.put(b"x")
        return bool(got)

    try:
        return wait_for(arrived, 10.0, every_s=0.1)
    finally:
        pub.undeclare()
        sub.undeclare()


def test_a_sample_crosses_the_mesh_both_ways(mesh: Mesh) -> None:
    """A client of one router receives what a client of the other publishes, in both directions."""
    def conf(endpoint: str) -> zenoh.Config:
        return zenoh.Config.from_json5(zenoh_config_json("client", connect=[endpoint]))

    with zenoh.open(conf(mesh.fusion_endpoint)) as core, zenoh.open(conf(mesh.scouts_endpoint)) as edge:
        assert delivered(edge, core, "scoutmap-test/edge-to-core")
        assert delivered(core, edge, "scoutmap-test/core-to-edge")


@pytest.mark.slow
def test_two_replicas_on_the_core_hold_the_scouts_map(mesh: Mesh, logs: dict[str, Path], tmp_path: Path,
                                                      pg_url: str) -> None:
    replicas = start_replicas(mesh, tmp_path, 2, [pg_url, pg_url])
    agent = agent_process(tmp_path, mesh.scouts_endpoint, MISSION, "scout-1", logs["scout-1"], "--fault-drop", "0.2",
                          "--fault-seed", "3", "--flush-timeout", "30", "--no-realtime")
    try:
        agent.start()
        for port in replicas.http_ports:
            assert wait_for(partial(holds_agents, port, {"scout-1"}, MISSION), 60.0, every_s=0.2)
        out = finish_agent(agent)
        assert "missing_on_server=0" in out, out[-2000:]
        assert_every_replica_holds(mesh.fusion_endpoint, MISSION, offline_merge(tmp_path, ["scout-1"]), 2)
    finally:
        stop_all([agent, *replicas.processes])


@pytest.mark.slow
def test_a_30_s_partition_heals_with_nothing_lost(mesh: Mesh, logs: dict[str, Path], tmp_path: Path,
                                                  pg_url: str) -> None:
    result = run_partition(mesh, logs, tmp_path, MISSION, down_s=30.0, mission_db=[pg_url, pg_url])
    assert result.down_s >= 30.0 and len(result.counters) == 2


@pytest.mark.slow
def test_the_scouts_router_restarted_heals_too(mesh: Mesh, logs: dict[str, Path], tmp_path: Path, pg_url: str) -> None:
    """The other side of the cut: the scouts lose their router for 10 s and redial it."""
    result = run_partition(mesh, logs, tmp_path, MISSION, down_s=10.0, router="edge", replicas=1,
                           mission_db=[pg_url])
    assert result.down_s >= 10.0
