"""fusion_server.zenoh_io against a real Zenoh router (the ZenohIO's own session) and a real client: the
fused-tile and applied queryables, fused updates, the delta ring, status callbacks, state queries
(Resyncer) and the session configuration. The registry holds the REST tests' mission ``m1`` (conftest)."""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh
from polling import wait_for

from fusion_server.ingest import Ingest
from fusion_server.registry import Registry
from fusion_server.settings import FusionSettings
from fusion_server.zenoh_io import ZenohIO, fused_state, session_config
from schemas import codec, keys
from schemas.messages import AgentStatus, AppliedList, FusedUpdates, Pose, TileState, Twist
from schemas.testing import assert_tile_close
from schemas.tile import TileData
from schemas.zenoh_config import zenoh_config_json


@pytest.fixture
def io(registry: Registry, free_endpoint: str, tmp_path: Path) -> Iterator[ZenohIO]:
    """A ZenohIO over ``m1`` whose session is the router; its ingest is not running (items stay queued)."""
    settings = FusionSettings(listen=[free_endpoint], db=tmp_path / "unused.sqlite", resync_timeout_s=1.0)
    ingest = Ingest(registry, settings)
    zio = ZenohIO(registry, ingest, settings)
    with zio.open():
        yield zio


@pytest.fixture
def client(io: ZenohIO, free_endpoint: str) -> Iterator[zenoh.Session]:
    with zenoh.open(zenoh.Config.from_json5(zenoh_config_json("client", connect=[free_endpoint]))) as session:
        yield session


def _get(session: zenoh.Session, selector: str) -> list[tuple[str, bytes]]:
    replies = session.get(selector, consolidation=zenoh.ConsolidationMode.NONE, timeout=5.0)
    return sorted((str(r.ok.key_expr), r.ok.payload.to_bytes()) for r in replies if r.ok is not None)


# ---- queryables ------------------------------------------------------------------------------------

def test_a_fused_tile_query_answers_the_fused_tile(io: ZenohIO, client: zenoh.Session, registry: Registry) -> None:
    ((key, payload),) = _get(client, keys.fused_tile("m1", -1, -1))
    state = codec.decode_as(payload, TileState)
    with registry.lock:
        mm = registry.missions["m1"]
        want, version = mm.fused_tile(-1, -1), mm.tile_version(-1, -1)
    assert key == keys.fused_tile("m1", -1, -1)
    assert (state.agent, state.epoch, tuple(state.tile), state.seq, state.res) == ("fused", 0, (-1, -1), version, 0.25)
    assert_tile_close(TileData.from_message(state), want)


def test_a_wildcard_tile_query_answers_every_tile_and_unknown_tiles_nothing(
        io: ZenohIO, client: zenoh.Session, registry: Registry) -> None:
    got = [key for key, _ in _get(client, keys.fused_tiles_all("m1"))]
    with registry.lock:
        tiles = registry.missions["m1"].tiles()
    assert got == sorted(keys.fused_tile("m1", tx, ty) for tx, ty in tiles)
    assert _get(client, keys.fused_tile("m1", 40, 40)) == []
    assert _get(client, keys.fused_tile("ghost", 0, 0)) == []
    assert registry.counters["queries_tiles"] == 3 and registry.counters["query_errors"] == 0


def test_applied_lists_per_agent(io: ZenohIO, client: zenoh.Session, registry: Registry) -> None:
    ((_, payload),) = _get(client, keys.fused_applied("m1", "scout-1"))
    with registry.lock:
        want = registry.missions["m1"].applied("scout-1")
    assert codec.decode_as(payload, AppliedList).applied == want and len(want) == 3
    ((_, unknown),) = _get(client, keys.fused_applied("m1", "nobody"))
    assert codec.decode_as(unknown, AppliedList).applied == []
    every = _get(client, f"{keys.ROOT}/m1/fused/applied/*")
    assert [key for key, _ in every] == [keys.fused_applied("m1", "scout-1"), keys.fused_applied("m1", "scout-2")]


# ---- outputs -----------------------------------------------------------------------------------------

def test_fused_updates_are_published(io: ZenohIO, client: zenoh.Session) -> None:
    got: list[bytes] = []
    sub = client.declare_subscriber(keys.fused_updates("m1"), lambda s: got.append(s.payload.to_bytes()))
    try:
        def published() -> bool:
            io.publish_updates("m1", 42, [(-1, -1), (0, 0)])
            return wait_for(lambda: bool(got), 0.3)

        assert wait_for(published, 10.0)
    finally:
        sub.undeclare()
    assert codec.decode_as(got[0], FusedUpdates) == FusedUpdates(version=42, tiles=[(-1, -1), (0, 0)])


# ---- inputs ------------------------------------------------------------------------------------------

def test_deltas_wait_in_the_ring_until_drained(io: ZenohIO, client: zenoh.Session,
                                               builder: Callable[..., Any]) -> None:
    b = builder("scout-5")
    b.stats(3, 3, "cot", 0.9)
    (delta,) = b.deltas()
    key, payload = keys.delta("m1", "scout-5", 0, 0), codec.encode(delta)
    pub = client.declare_publisher(key)
    try:
        assert wait_for(lambda: pub.matching_status.matching)
        pub.put(payload)
        drained: list[Any] = []
        assert wait_for(lambda: bool(drained.extend(io.drain_deltas(10)) or drained))
    finally:
        pub.undeclare()
    assert drained == [("delta", key, payload)]
    assert io.drain_deltas(10) == []


def test_statuses_go_to_the_ingest_inbox(io: ZenohIO, client: zenoh.Session) -> None:
    status = AgentStatus(mission="m1", agent="scout-1", epoch=1, t=4.0, robot="laikago",
                         pose=Pose(p=(0.0, 0.0, 0.4), q=(0.0, 0.0, 0.0, 1.0)),
                         twist=Twist(v=(0.0, 0.0, 0.0), w=(0.0, 0.0, 0.0)))
    pub = client.declare_publisher(keys.status("m1", "scout-1"))
    try:
        assert wait_for(lambda: pub.matching_status.matching)
        pub.put(codec.encode(status))
        assert wait_for(lambda: io.ingest.queue.qsize() >= 1)
    finally:
        pub.undeclare()
    outcome = io.ingest.process(io.ingest.queue.take(10, 0.0))
    assert outcome.rejected == 0 and io.registry.missions["m1"].agents["scout-1"].t == 4.0


def test_a_resync_asks_the_agent_and_queues_its_replies(io: ZenohIO, client: zenoh.Session,
                                                        registry: Registry) -> None:
    """The Resyncer's query reaches the agent's state queryable; each reply lands in the ingest inbox.
    A second request while the first is outstanding or just answered is not sent at once (it is deferred:
    test_resync_retry.py)."""
    asked: list[str] = []
    reply = codec.encode(fused_state("m1", 0, 0, 0.25, 1, 1.0, "stride", TileData()))

    def answer(query: zenoh.Query) -> None:
        asked.append(str(query.key_expr))
        query.reply(keys.state("m1", "scout-1", 0, 0), reply)
        query.drop()

    queryable = client.declare_queryable(keys.state("m1", "scout-1", 0, 0), answer)
    try:
        time.sleep(0.2)  # the queryable's declaration reaches the router
        assert io.resyncer is not None and io.resyncer.request("m1", "scout-1", 0, 0)
        assert not io.resyncer.request("m1", "scout-1", 0, 0)  # outstanding, or asked for a moment ago
        assert wait_for(lambda: io.ingest.queue.qsize() >= 1)
    finally:
        queryable.undeclare()
    assert asked == [keys.state("m1", "scout-1", 0, 0)]
    assert io.ingest.queue.take(10, 0.0) == [("state", keys.state("m1", "scout-1", 0, 0), reply)]
    assert registry.counters["resync_requests"] == 1
    assert registry.counters["resync_deduplicated"] + registry.counters["resync_rate_limited"] == 1


# ---- pure parts ----------------------------------------------------------------------------------------

def test_fused_state_is_the_wire_form_of_a_fused_tile(registry: Registry) -> None:
    with registry.lock:
        tile = registry.missions["m1"].fused_tile(0, -1)
    assert tile is not None
    state = fused_state("m1", 0, -1, 0.25, 7, 2.5, "stance", tile)
    back = codec.decode_as(codec.encode(state), TileState)
    assert (back.agent, back.epoch, back.seq, back.t, back.gia_support) == ("fused", 0, 7, 2.5, "stance")
    assert_tile_close(TileData.from_message(back), tile)
    assert fused_state("m1", 0, -1, 0.25, 7, 2.5, "stride", tile).gia_support == "stride"


def test_session_config_is_a_router_unless_told_to_connect(tmp_path: Path) -> None:
    router = session_config(FusionSettings(listen=["tcp/127.0.0.1:7999"], db=tmp_path / "a.sqlite"))
    assert json.loads(router.get_json("mode")) == "router"
    assert json.loads(router.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7999"]
    client = session_config(FusionSettings(connect=["tcp/10.0.0.1:7447"],
                                           db=tmp_path / "b.sqlite"))
    assert json.loads(client.get_json("mode")) == "client"
    assert json.loads(client.get_json("connect/endpoints")) == ["tcp/10.0.0.1:7447"]
