"""SQLite store: contributions persist and rebuild the same fused map; upserts never go back in seq;
agents and dead letters survive; the store thread group-commits and flushes."""

from __future__ import annotations

import contextlib
import sqlite3
import time
from pathlib import Path

import numpy as np

from fusion_server.fused_map import ContributionSnapshot, MissionMap
from fusion_server.registry import Registry
from fusion_server.service import FusionService
from fusion_server.settings import FusionSettings
from fusion_server.store import MissionRow, PendingWrites, Store, StoreWriter, state_blob, state_of
from schemas import codec
from schemas.cellstats import CellStats
from schemas.messages import AgentStatus, Pose, SlipLayer, StatsLayer, TileDelta, Twist
from schemas.tile import TileData

RES = 0.25


def delta(rng: np.random.Generator, agent: str, epoch: int, tile: tuple[int, int], seq: int) -> TileDelta:
    k = np.sort(rng.choice(1024, 40, replace=False))
    n = rng.integers(1, 5, k.size)
    mean = rng.normal(size=k.size)
    stats = CellStats(n=n, mean=mean, m2=rng.random(k.size),
                      min=(mean - 1).astype(np.float32).astype(float), max=(mean + 1).astype(np.float32).astype(float))
    return TileDelta(mission="m", agent=agent, epoch=epoch, tile=tile, res=RES, seq=seq, t=0.5 * seq,
                     layers={"elevation": StatsLayer.from_cellstats(k, stats),
                             "giam": StatsLayer.from_cellstats(k[:5], stats.take(np.arange(5)))},
                     slip=SlipLayer(k=k.astype("<u2"), footholds=n.astype("<u4"), events=(n % 2).astype("<u4")))


def filled_map(rng: np.random.Generator) -> MissionMap:
    mm = MissionMap("m", RES, "stride")
    for agent, epoch in (("a", 1), ("a", 2), ("b", 7)):
        for tile in ((0, 0), (-3, 1)):
            for seq in range(1, 4):
                mm.apply_delta(delta(rng, agent, epoch, tile, seq))
    return mm


def pending_of(mm: MissionMap) -> PendingWrites:
    return PendingWrites([MissionRow(mm.mission, mm.res_m, mm.gia_support)],
                         [(mm.mission, snap, mm.res_m, mm.gia_support) for snap in mm.take_dirty()], [], [])


def assert_same(a: TileData | None, b: TileData | None) -> None:
    assert a is not None and b is not None
    np.testing.assert_array_equal(a.footholds, b.footholds)
    np.testing.assert_array_equal(a.events, b.events)
    for name, s in a.stats.items():
        o = b.stats[name]
        np.testing.assert_array_equal(s.n, o.n)
        np.testing.assert_allclose(s.mean, o.mean, rtol=1e-12, atol=0)
        np.testing.assert_allclose(s.m2, o.m2, rtol=1e-12, atol=0)
        np.testing.assert_array_equal(s.min, o.min)
        np.testing.assert_array_equal(s.max, o.max)


def test_persist_and_rebuild_equals(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    mm = filled_map(rng)
    with Store(tmp_path / "s.sqlite") as store:
        assert store.write(pending_of(mm)) == 6
    with Store(tmp_path / "s.sqlite") as store:
        assert [(r.mission, r.res_m, r.gia_support) for r in store.missions()] == [("m", RES, "stride")]
        again = MissionMap("m", RES, "stride")
        assert again.restore(store.contributions("m")) == 6
    assert again.tiles() == mm.tiles()
    for agent in ("a", "b"):
        assert again.applied(agent) == mm.applied(agent)
    for tile in mm.tiles():
        assert_same(again.fused_tile(*tile), mm.fused_tile(*tile))
        assert_same(again.agent_tile("a", *tile), mm.agent_tile("a", *tile))
    assert again.bounds() == mm.bounds()


def test_upsert_keeps_the_highest_seq(tmp_path: Path) -> None:
    rng = np.random.default_rng(4)
    mm = MissionMap("m", RES, "stride")
    mm.apply_delta(delta(rng, "a", 1, (0, 0), 1))
    older = pending_of(mm)
    mm.apply_delta(delta(rng, "a", 1, (0, 0), 2))
    newer = pending_of(mm)
    with Store(tmp_path / "s.sqlite") as store:
        store.write(newer)
        store.write(older)  # a late retry of an older commit must not roll the contribution back
        (snap,) = list(store.contributions("m"))
    assert snap.seq == 2
    assert_same(snap.data, mm.fused_tile(0, 0))


def test_a_corrupt_blob_is_reported_and_skipped(tmp_path: Path) -> None:
    rng = np.random.default_rng(5)
    mm = filled_map(rng)
    with Store(tmp_path / "s.sqlite") as store:
        store.write(pending_of(mm))
    with contextlib.closing(sqlite3.connect(tmp_path / "s.sqlite")) as db, db:
        db.execute("UPDATE contributions SET blob = x'c1' WHERE agent = 'b' AND tx = 0")
    bad: list[str] = []
    with Store(tmp_path / "s.sqlite") as store:
        snaps = list(store.contributions("m", lambda where, _msg: bad.append(where)))
    assert len(snaps) == 5 and bad == ["m/b/7/0/0"]


def test_service_rebuilds_missions_agents_and_dead_letters(tmp_path: Path) -> None:
    rng = np.random.default_rng(6)
    mm = filled_map(rng)
    st = AgentStatus(mission="m", agent="a", epoch=2, t=3.0, robot="laikago",
                     pose=Pose(p=(1.0, 2.0, 0.3), q=(0.0, 0.0, 0.0, 1.0)),
                     twist=Twist(v=(0.1, 0.0, 0.0), w=(0.0, 0.0, 0.0)), digest=[(0, 0, 3)])
    registry = Registry()
    letter = registry.add_dead_letter("undecodable", "scoutmap/m/agent/a/delta/0/0", b"\x00\x01garbage")
    pending = pending_of(mm)
    pending.agents.append(("m", "a", st.model_dump(mode="json"), 123.0))
    pending.dead_letters.append(letter)
    with Store(tmp_path / "s.sqlite") as store:
        store.write(pending)
    service = FusionService(FusionSettings(db=tmp_path / "s.sqlite"))
    assert service.rebuild() == 6
    again = service.registry.mission("m")
    assert again is not None and again.version == 1
    assert again.applied("a") == mm.applied("a")
    info = again.agents["a"]
    assert info.pose == st.pose and info.epoch == 2 and info.last_seen == 123.0 and not info.online
    (dead,) = service.registry.dead_letters()
    assert dead["reason"] == "undecodable" and dead["head"] == b"\x00\x01garbage".hex()


def test_store_writer_group_commits_and_flushes(tmp_path: Path) -> None:
    rng = np.random.default_rng(8)
    mm = MissionMap("m", RES, "stride")
    commits: list[int] = []
    errors: list[Exception] = []
    writer = StoreWriter(tmp_path / "w.sqlite", lambda: pending_of(mm), interval_s=30.0,
                         on_commit=lambda rows, _s: commits.append(rows), on_error=errors.append)
    writer.start()
    try:
        for seq in range(1, 4):
            mm.apply_delta(delta(rng, "a", 1, (0, 0), seq))
        t0 = time.monotonic()
        assert writer.flush(5.0)  # long interval: only the explicit flush commits
        assert time.monotonic() - t0 < 5.0
        mm.apply_delta(delta(rng, "a", 1, (1, 0), 1))
    finally:
        writer.stop(5.0)  # the final commit writes the last change
    assert not errors
    assert sum(commits) >= 2
    with Store(tmp_path / "w.sqlite") as store:
        assert sorted((s.tx, s.ty, s.seq) for s in store.contributions("m")) == [(0, 0, 3), (1, 0, 1)]


def test_the_fast_blob_is_the_tile_state_encoding_byte_for_byte() -> None:
    rng = np.random.default_rng(9)
    mm = filled_map(rng)
    full = TileData()
    k = np.arange(1024)
    full.stats["cot"].put(k, CellStats(n=np.full(1024, 3), mean=rng.normal(size=1024), m2=rng.random(1024),
                                       min=np.full(1024, -1.5), max=np.full(1024, 2.25)))
    full.footholds[:] = 1
    snaps = [*mm.take_dirty(), ContributionSnapshot("c", 3, 5, -5, 9, 4.5, full)]
    assert len(snaps) == 7
    for policy in ("stride", "stance"):
        for snap in snaps:
            assert state_blob("m", snap, RES, policy) == codec.encode(state_of("m", snap, RES, policy))


def test_take_dirty_encodes_under_the_lock_what_a_copy_would_store(tmp_path: Path) -> None:
    rng = np.random.default_rng(10)
    mm, twin = filled_map(rng), filled_map(np.random.default_rng(10))
    copies = {(s.agent, s.epoch, s.tx, s.ty): s for s in twin.take_dirty()}
    encoded = mm.take_dirty(lambda snap: state_blob("m", snap, RES, "stride"))
    assert len(encoded) == len(copies) == 6 and mm.take_dirty() == []
    for snap in encoded:
        assert snap.data is None and snap.blob is not None
        assert snap.blob == state_blob("m", copies[(snap.agent, snap.epoch, snap.tx, snap.ty)], RES, "stride")
    with Store(tmp_path / "e.sqlite") as store:
        store.write(PendingWrites([MissionRow("m", RES, "stride")], [("m", s, RES, "stride") for s in encoded], [], []))
        again = MissionMap("m", RES, "stride")
        assert again.restore(store.contributions("m")) == 6
    for tile in mm.tiles():
        assert_same(again.fused_tile(*tile), mm.fused_tile(*tile))
