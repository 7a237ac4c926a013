"""The fusion protocol end to end in one process: a real FusionService (the router) and real
:class:`agent.node.AgentNode` s fed by local grids, with deltas dropped, duplicated and reordered by the
agent's fault injector. Gaps and digests resync through the agents' state queryables; the fused map ends
equal to the offline merge of the grids; restarts of the server and of an agent lose nothing. Every test
runs open and locked (``--auth``: password authentication and the default-deny policy on the router,
each scout authenticated as itself): the protocol works unchanged under the policy."""

from __future__ import annotations

import socket
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import zenoh
from polling import wait_for
from zenoh_lock import LOCK_MODES, Lock

from agent.grid import LocalGrid, merge_grids
from agent.node import AgentNode
from agent.settings import AgentSettings
from fusion_server.service import FusionService
from fusion_server.settings import FusionSettings
from schemas import codec, keys
from schemas.limits import STATS_LAYERS
from schemas.messages import AppliedList, TileState
from schemas.testing import assert_tile_close
from schemas.tile import TileData

MISSION = "proto"


def free_endpoint() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def feed(grid: LocalGrid, rng: np.random.Generator, t: float, n: int = 40) -> None:
    """Random observations around the origin (several tiles, negative coordinates included)."""
    x = rng.uniform(-10.0, 10.0, n)
    y = rng.uniform(-10.0, 10.0, n)
    for layer in STATS_LAYERS:
        grid.add_stats(layer, x, y, rng.normal(0.3, 0.1, n), t)
    grid.add_slip(x, y, rng.integers(0, 3, n), rng.integers(0, 2, n), t)


def node_for(endpoint: str, agent: str, grid: LocalGrid, lock: Lock, state_dir: Path | None = None,
             **faults: object) -> AgentNode:
    settings = AgentSettings(mission=MISSION, agent=agent, connect=[endpoint], flush_timeout_s=10.0,
                             status_period_s=0.2, state_dir=state_dir, **lock.scout(),
                             **faults)  # type: ignore[arg-type]
    return AgentNode(settings, grid)


def assert_fused_equals(service: FusionService, want: dict[tuple[int, int], TileData]) -> None:
    with service.registry.lock:
        mm = service.registry.mission(MISSION)
        assert mm is not None
        assert mm.tiles() == sorted(want)
        got = {tile: mm.fused_tile(*tile) for tile in want}
    for tile, data in want.items():
        assert_tile_close(got[tile], data, extremes=False, where=str(tile))


@pytest.fixture
def endpoint() -> str:
    return free_endpoint()


@pytest.fixture(params=LOCK_MODES)
def lock(request: pytest.FixtureRequest, tmp_path: Path) -> Lock:
    return Lock.make(tmp_path / "lock", ["scout-1", "scout-2"], locked=request.param == "auth")


@pytest.fixture
def service(endpoint: str, tmp_path: Path, lock: Lock) -> Iterator[FusionService]:
    settings = FusionSettings(listen=[endpoint], db=tmp_path / "fusion.sqlite", commit_interval_s=0.05,
                              resync_min_interval_s=0.1, **lock.server())
    with FusionService(settings) as svc:
        yield svc


def run_agent(node: AgentNode, grid: LocalGrid, rng: np.random.Generator, steps: int) -> None:
    for i in range(steps):
        feed(grid, rng, t=float(i))
        node.publish_deltas()
        if i % 5 == 0:
            node.publish_status()
        time.sleep(0.005)


def test_lossy_agents_converge_to_the_offline_merge(service: FusionService, endpoint: str, lock: Lock) -> None:
    rng = np.random.default_rng(11)
    grids = [LocalGrid(MISSION, f"scout-{i}", epoch=1000 + i) for i in (1, 2)]
    nodes = [node_for(endpoint, g.agent, g, lock, fault_drop=0.3, fault_duplicate=0.1, fault_reorder=0.1,
                      fault_seed=i) for i, g in enumerate(grids)]
    with nodes[0], nodes[1]:
        assert wait_for(lambda: all(service.registry.is_online(MISSION, g.agent) for g in grids), 5.0)
        for _ in range(2):
            for node, grid in zip(nodes, grids, strict=True):
                run_agent(node, grid, rng, steps=10)
        for node in nodes:
            assert node.shutdown(timeout_s=15.0) == []  # graceful flush: the server holds everything
        counters = service.registry.counters
        assert counters["deltas_gap"] > 0 and counters["resync_applied"] > 0
        assert counters["deltas_duplicate"] > 0
        assert_fused_equals(service, merge_grids(grids))
    assert wait_for(lambda: not service.registry.is_online(MISSION, "scout-1"), 5.0)

    # the queryables: applied list per agent, fused tiles with seq = tile version
    with zenoh.open(lock.client(endpoint, "scout-1")) as client:
        replies = [r.ok for r in client.get(keys.fused_applied(MISSION, "scout-1"), timeout=5.0) if r.ok]
        (applied,) = [codec.decode_as(s.payload.to_bytes(), AppliedList) for s in replies]
        assert sorted((tx, ty, seq) for _, tx, ty, seq in applied.applied) == grids[0].digest()
        states = [codec.decode_as(r.ok.payload.to_bytes(), TileState)
                  for r in client.get(keys.fused_tiles_all(MISSION), timeout=5.0) if r.ok]
    mm = service.registry.mission(MISSION)
    assert mm is not None
    assert sorted(tuple(s.tile) for s in states) == mm.tiles()
    for s in states:
        assert s.agent == "fused" and s.epoch == 0 and s.seq == mm.tile_version(*s.tile) > 0
        tile = TileData.from_message(s)
        want = merge_grids(grids)[tuple(s.tile)]  # type: ignore[index]
        np.testing.assert_array_equal(tile.footholds, want.footholds)


def test_server_restart_resyncs_from_live_digests(endpoint: str, tmp_path: Path, lock: Lock) -> None:
    rng = np.random.default_rng(12)
    settings = FusionSettings(listen=[endpoint], db=tmp_path / "fusion.sqlite", commit_interval_s=0.05,
                              resync_min_interval_s=0.1, **lock.server())
    grid = LocalGrid(MISSION, "scout-1", epoch=2000)
    node = node_for(endpoint, "scout-1", grid, lock, fault_drop=0.2, fault_seed=3)
    first = FusionService(settings)
    first.start()
    try:
        with node:
            assert wait_for(lambda: first.registry.is_online(MISSION, "scout-1"), 5.0)
            run_agent(node, grid, rng, steps=10)
            assert first.flush(5.0)
            first.stop()
            run_agent(node, grid, rng, steps=5)  # server down: these deltas go nowhere
            with FusionService(settings) as second:
                mm = second.registry.mission(MISSION)
                assert mm is not None and mm.contribution_count() > 0  # rebuilt from the store
                assert wait_for(lambda: second.registry.is_online(MISSION, "scout-1"), 15.0)  # reconnected
                run_agent(node, grid, rng, steps=2)
                assert node.shutdown(timeout_s=15.0) == []
                assert_fused_equals(second, merge_grids([grid]))
    finally:
        first.stop()


def test_restarted_agent_heals_what_its_previous_epoch_lost(
        service: FusionService, endpoint: str, tmp_path: Path, lock: Lock) -> None:
    rng = np.random.default_rng(13)
    state_dir = tmp_path / "state"
    old = LocalGrid(MISSION, "scout-1", epoch=3000)
    with node_for(endpoint, "scout-1", old, lock, state_dir=state_dir, fault_drop_final=True) as node:
        run_agent(node, old, rng, steps=4)
        feed(old, rng, t=10.0)
        assert node.shutdown(timeout_s=0.0) != []  # last deltas dropped, no time to heal them
    new = LocalGrid(MISSION, "scout-1", epoch=3001)
    with node_for(endpoint, "scout-1", new, lock, state_dir=state_dir) as node:
        assert node.held.epochs  # the old epoch is served from disk
        run_agent(node, new, rng, steps=3)
        assert node.shutdown(timeout_s=15.0) == []
        mm = service.registry.mission(MISSION)
        assert mm is not None
        assert wait_for(lambda: sorted((tx, ty, seq) for e, tx, ty, seq in mm.applied("scout-1")
                                       if e == 3000) == old.digest(), 15.0)
        assert service.flush(5.0)
        assert_fused_equals(service, merge_grids([old, new]))
