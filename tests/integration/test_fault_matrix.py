"""The fault matrix: real processes over the zenohd mesh (scouts on the edge router, the fusion server on
the core), one fault per test, each first asserting that its fault really happened and each ending with
the fused map equal to the offline merge of the scouts' grids (n, footholds, events exactly; mean and m2
to 1e-9 relative).

| fault | test |
|---|---|
| the fusion server SIGKILLed three times during one run | ``test_server_killed_three_times`` |
| an agent stopped with losses and restarted with its state dir | ``test_agent_restarted_with_its_state_dir`` |
| a router restarted (the replicas' for 30 s; the scouts' for 10 s) | tests/integration/test_zenohd_mesh.py |
| the server frozen (SIGSTOP) for 5 s while the scouts publish | ``test_server_frozen_for_5_s`` |

The single-SIGKILL and in-process agent-restart cases stay in test_fusion_end_to_end.py.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from fusion_kit import (
    MESH_MISSION,
    agent_grid,
    agent_process,
    agents_seen,
    assert_every_replica_holds,
    finish_agent,
    free_port,
    fusion_process,
    offline_merge,
    registry_counters,
    server_answers,
    shared_trot_logs,
    stop_all,
    wait_http,
)
from polling import wait_for
from zenohd_fixture import Mesh, meshed_routers

from agent.grid import merge_grids
from deploy.process import ManagedProcess

pytestmark = pytest.mark.slow
MISSION = MESH_MISSION
WALKERS = ("scout-1", "scout-2")
"""The scouts of the server-fault runs (two processes are enough to interleave; the CPU is shared)."""


@pytest.fixture
def mesh(tmp_path: Path) -> Iterator[Mesh]:
    with meshed_routers(tmp_path / "routers") as routers:
        yield routers


@pytest.fixture(scope="module")
def logs() -> dict[str, Path]:
    """The walkers' logs, and scout-3's for the restarted agent's second epoch."""
    return shared_trot_logs(12.0, ("scout-1", "scout-2", "scout-3"))


def process_state(pid: int) -> str:
    """The kernel's state letter of ``pid`` (``T``: stopped by a signal)."""
    stat = Path(f"/proc/{pid}/stat").read_text()
    return stat.rsplit(")", 1)[1].split()[0]


def test_server_killed_three_times(mesh: Mesh, logs: dict[str, Path], tmp_path: Path) -> None:
    db, port = str(tmp_path / "fusion.sqlite"), free_port()
    server = fusion_process(tmp_path, "fusion", mesh.fusion_endpoint, db, port).start()
    agents = [agent_process(tmp_path, mesh.scouts_endpoint, MISSION, a, log, "--state-dir", str(tmp_path / "state"),
                            "--flush-timeout", "60", "--fault-drop", "0.1", "--fault-seed", str(i))
              for i, (a, log) in enumerate(logs.items()) if a in WALKERS]
    try:
        wait_http(server, port)
        for agent in agents:
            agent.start()
        pids = [server.pid]
        for _ in range(3):
            assert wait_for(lambda: agents_seen(port, MISSION) == set(WALKERS), 60.0, every_s=0.2)
            time.sleep(1.0)  # some commits of this incarnation
            server.kill()
            server.start()
            pids.append(server.pid)
            wait_http(server, port)
        assert len(set(pids)) == 4  # three kills: four incarnations
        outputs = [finish_agent(a) for a in agents]
        for out in outputs:
            assert "missing_on_server=0" in out, out[-2000:]
        want = offline_merge(tmp_path, list(WALKERS))
        assert_every_replica_holds(mesh.fusion_endpoint, MISSION, want, 1)
        counters = registry_counters(port)  # of the last incarnation
        assert counters.get("store_restored", 0) > 0
    finally:
        stop_all([*agents, server])


def test_agent_restarted_with_its_state_dir(mesh: Mesh, logs: dict[str, Path], tmp_path: Path) -> None:
    port = free_port()
    server = fusion_process(tmp_path, "fusion", mesh.fusion_endpoint, str(tmp_path / "fusion.sqlite"), port).start()
    state = str(tmp_path / "state")
    first = agent_process(tmp_path, mesh.scouts_endpoint, MISSION, "scout-2", logs["scout-2"], "--state-dir", state,
                          "--fault-drop", "0.3", "--fault-drop-final", "--flush-timeout", "0", "--no-realtime",
                          name="first")
    second = agent_process(tmp_path, mesh.scouts_endpoint, MISSION, "scout-2", logs["scout-3"], "--state-dir", state,
                           "--flush-timeout", "40", name="second")
    try:
        wait_http(server, port)
        out = finish_agent(first.start())
        assert "missing_on_server=0" not in out  # it stopped with losses it did not heal
        old = agent_grid(tmp_path, "first")
        out = finish_agent(second.start())
        assert first.pid != second.pid and "missing_on_server=0" in out, out[-2000:]
        new = agent_grid(tmp_path, "second")
        assert new.epoch != old.epoch
        counters = registry_counters(port)
        assert counters.get("resync_applied", 0) > 0
        assert_every_replica_holds(mesh.fusion_endpoint, MISSION, merge_grids([old, new]), 1)
    finally:
        stop_all([first, second, server])


def test_server_frozen_for_5_s(mesh: Mesh, logs: dict[str, Path], tmp_path: Path) -> None:
    port = free_port()
    server = fusion_process(tmp_path, "fusion", mesh.fusion_endpoint, str(tmp_path / "fusion.sqlite"), port).start()
    agents: list[ManagedProcess] = []
    try:
        wait_http(server, port)
        agents = [agent_process(tmp_path, mesh.scouts_endpoint, MISSION, a, log, "--flush-timeout", "40",
                                "--publish-period", "0.05").start() for a, log in logs.items() if a in WALKERS]
        assert wait_for(lambda: agents_seen(port, MISSION) == set(WALKERS), 60.0, every_s=0.2)
        server.freeze()
        frozen_at = time.monotonic()
        try:
            assert wait_for(lambda: process_state(server.pid) == "T", 5.0)  # the signal arrives asynchronously
            assert not server_answers(mesh.scouts_endpoint, MISSION, timeout_s=2.0)  # the fault: no answer
            time.sleep(max(0.0, 5.0 - (time.monotonic() - frozen_at)))
            assert all(a.running for a in agents)  # the scouts published throughout
        finally:
            server.resume()
        outputs = [finish_agent(a) for a in agents]
        for out in outputs:
            assert "missing_on_server=0" in out, out[-2000:]
        server.check_running()  # it survived the stall
        assert_every_replica_holds(mesh.fusion_endpoint, MISSION, offline_merge(tmp_path, list(WALKERS)), 1)
    finally:
        stop_all([*agents, server])
