"""A resync request the Resyncer holds back (rate limit, or a query of the tile still running) is deferred
and asked again, never dropped (docs/design.md, "Gap resync").

The defect these tests pin down: a lossy agent whose last delta of a tile was lost sent its last status
within the rate limit of the tile's previous state query; the request was dropped, no later status came,
and the fused map lacked that delta until the agent's graceful flush happened to ask again. Real parts: the
FusionService's in-process router, real AgentNodes with their state queryables (open and ``--auth``), and
a raw client whose slow queryable holds a query open.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
import zenoh
from polling import wait_for
from zenoh_lock import LOCK_MODES, Lock

from agent.grid import LocalGrid, merge_grids
from agent.node import AgentNode
from agent.settings import AgentSettings
from fusion_server.ingest import Ingest
from fusion_server.registry import Registry
from fusion_server.service import FusionService
from fusion_server.settings import FusionSettings
from fusion_server.zenoh_io import ZenohIO, fused_state
from schemas import codec, keys
from schemas.limits import STATS_LAYERS
from schemas.testing import assert_tile_close
from schemas.tile import TileData
from schemas.zenoh_config import zenoh_config_json

MISSION = "retry"
MIN_INTERVAL_S = 2.0
"""The server's rate limit: long against the few ms between the test's last two statuses."""


def feed(grid: LocalGrid, rng: np.random.Generator, t: float) -> None:
    """Observations at mission time ``t`` in two tiles."""
    x = rng.uniform(0.5, 15.5, 30)
    y = rng.uniform(0.5, 3.5, 30)
    for layer in STATS_LAYERS:
        grid.add_stats(layer, x, y, rng.normal(0.3, 0.1, 30), t)
    grid.add_slip(x, y, rng.integers(0, 3, 30), rng.integers(0, 2, 30), t)


@pytest.fixture(params=LOCK_MODES)
def lock(request: pytest.FixtureRequest, tmp_path: Path) -> Lock:
    return Lock.make(tmp_path / "lock", ["scout-1"], locked=request.param == "auth")


def applied_all(service: FusionService, grid: LocalGrid) -> bool:
    """Whether the server holds every tile of the agent's live epoch at the agent's seq."""
    with service.registry.lock:
        mm = service.registry.mission(MISSION)
        return mm is not None and all(mm.applied_seq(grid.agent, grid.epoch, tx, ty) >= seq
                                      for tx, ty, seq in grid.digest())


def test_a_rate_limited_resync_of_a_lost_last_delta_is_retried(free_endpoint: str, tmp_path: Path,
                                                               lock: Lock) -> None:
    """The last status asks for a tile within the rate limit of its previous query; no status, delta or
    flush follows, yet the server heals the tile once the interval has passed."""
    settings = FusionSettings(listen=[free_endpoint], db=tmp_path / "fusion.sqlite", commit_interval_s=0.05,
                              resync_min_interval_s=MIN_INTERVAL_S, **lock.server())
    rng = np.random.default_rng(5)
    grid = LocalGrid(MISSION, "scout-1", epoch=1)
    agent_settings = AgentSettings(mission=MISSION, agent="scout-1", connect=[free_endpoint],
                                   status_period_s=3600.0, fault_drop_after_t_s=1.0, **lock.scout())
    with FusionService(settings) as service, AgentNode(agent_settings, grid) as node:
        assert wait_for(lambda: service.registry.is_online(MISSION, "scout-1"), 5.0)
        counters = service.registry.counters
        feed(grid, rng, 0.0)
        node.publish_deltas()  # seq 1 of each tile arrives
        assert wait_for(lambda: applied_all(service, grid), 5.0)

        feed(grid, rng, 1.0)
        node.publish_deltas()  # seq 2 is lost (mission time >= 1 s) ...
        node.publish_status()  # ... the digest shows it, and a state query heals it
        assert wait_for(lambda: applied_all(service, grid), 5.0)
        held_back = counters["resync_rate_limited"] + counters["resync_deduplicated"]

        feed(grid, rng, 2.0)
        node.publish_deltas()  # seq 3 is lost too, and this is the agent's last word:
        node.publish_status()  # the server asks within MIN_INTERVAL_S of its last query of these tiles
        assert wait_for(lambda: counters["resync_rate_limited"] + counters["resync_deduplicated"] > held_back, 5.0)
        assert not applied_all(service, grid)  # the fault happened: the tiles lag, the request was held back
        assert node.faults is not None and node.faults.stats.dropped_after_t == 2 * len(grid.digest())

        assert wait_for(lambda: applied_all(service, grid), MIN_INTERVAL_S + 5.0)  # the deferred request
        assert counters["resync_retried"] > 0 and counters["resync_deferred"] > 0
        with service.registry.lock:
            mm = service.registry.mission(MISSION)
            assert mm is not None
            got = {tile: mm.fused_tile(*tile) for tile in mm.tiles()}
        want = merge_grids([grid])
        assert sorted(got) == sorted(want)
        for tile, data in want.items():
            assert_tile_close(got[tile], data, extremes=False, where=str(tile))
        assert wait_for(lambda: node.missing_on_server() == [], 5.0)  # fused/applied: once it is committed


@pytest.fixture
def io(registry: Registry, free_endpoint: str, tmp_path: Path) -> Iterator[ZenohIO]:
    """A ZenohIO whose session is the router, with a short rate limit; its ingest is not running."""
    settings = FusionSettings(listen=[free_endpoint], db=tmp_path / "unused.sqlite", resync_timeout_s=3.0,
                              resync_min_interval_s=0.3)
    zio = ZenohIO(registry, Ingest(registry, settings), settings)
    with zio.open():
        yield zio


@contextlib.contextmanager
def _state_queryable(endpoint: str, answer: Callable[[zenoh.Query], None]) -> Iterator[None]:
    """scout-1's state queryable of tile (0, 0) on a client session of the router, answering with ``answer``."""
    cfg = zenoh.Config.from_json5(zenoh_config_json("client", connect=[endpoint]))
    with zenoh.open(cfg) as client:
        queryable = client.declare_queryable(keys.state("m1", "scout-1", 0, 0), answer)
        try:
            time.sleep(0.2)  # the queryable's declaration reaches the router
            yield
        finally:
            queryable.undeclare()



def test_requests_during_a_running_query_are_asked_once_more_after_it(io: ZenohIO, free_endpoint: str) -> None:
    """A slow agent holds the first query open; three requests meanwhile are deduplicated, and become one
    more query after the first has ended and the interval has passed (the first reply may predate what
    they asked for)."""
    asked: list[float] = []
    release = threading.Event()
    reply = codec.encode(fused_state("m1", 0, 0, 0.25, 1, 1.0, "stride", TileData()))

    def answer(query: zenoh.Query) -> None:
        asked.append(time.monotonic())
        if len(asked) == 1:
            release.wait(5.0)  # the first query stays open until the test lets it go
        query.reply(keys.state("m1", "scout-1", 0, 0), reply)
        query.drop()

    with _state_queryable(free_endpoint, answer):
        resyncer = io.resyncer
        assert resyncer is not None and resyncer.request("m1", "scout-1", 0, 0)
        assert wait_for(lambda: len(asked) == 1, 5.0)
        assert not any(resyncer.request("m1", "scout-1", 0, 0) for _ in range(3))
        assert io.registry.counters["resync_deduplicated"] == 3 and resyncer.deferred == 1
        time.sleep(0.5)
        assert len(asked) == 1  # nothing asked while the first query runs
        release.set()
        assert wait_for(lambda: len(asked) == 2, 5.0)
        time.sleep(0.8)
        assert len(asked) == 2 and resyncer.deferred == 0  # once, not three times
        assert io.registry.counters["resync_retried"] == 1
        assert io.ingest.queue.qsize() == 2  # both replies went to the ingest


def test_a_request_inside_the_interval_waits_for_it(io: ZenohIO, free_endpoint: str) -> None:
    """Right after a query ended, a request is rate-limited and asked when the interval has passed."""
    asked: list[float] = []
    reply = codec.encode(fused_state("m1", 0, 0, 0.25, 1, 1.0, "stride", TileData()))

    def answer(query: zenoh.Query) -> None:
        asked.append(time.monotonic())
        query.reply(keys.state("m1", "scout-1", 0, 0), reply)
        query.drop()

    with _state_queryable(free_endpoint, answer):
        resyncer = io.resyncer
        assert resyncer is not None and resyncer.request("m1", "scout-1", 0, 0)
        assert wait_for(lambda: len(asked) == 1 and resyncer.outstanding == 0, 5.0)
        assert not resyncer.request("m1", "scout-1", 0, 0)
        assert io.registry.counters["resync_rate_limited"] == 1
        assert wait_for(lambda: len(asked) == 2, 5.0)
        assert asked[1] - asked[0] >= 0.3 * 0.9  # not before the interval
