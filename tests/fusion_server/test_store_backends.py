"""The store interface on both engines (SQLite file, real PostgreSQL): contributions rebuild the same
map, writes are idempotent in any order, the schema is versioned, task overrides and mission deletion,
the planner lock, and the pickup cursor that shows one writer's rows to another."""

from __future__ import annotations

import sqlite3
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from polling import wait_for

from fusion_server.errors import StoreError
from fusion_server.fused_map import ContributionSnapshot, MissionMap
from fusion_server.settings import load_settings
from fusion_server.store import MissionRow, PendingWrites, SqliteStore, StoreBackend, StoreWriter, open_store
from fusion_server.store.postgres import masked_url
from fusion_server.store.schema import LATEST_VERSION, MIGRATIONS
from schemas.cellstats import CellStats
from schemas.messages import SlipLayer, StatsLayer, TileDelta
from schemas.testing import assert_tile_close

RES = 0.25


def delta(rng: np.random.Generator, agent: str, epoch: int, tile: tuple[int, int], seq: int,
          mission: str = "m") -> TileDelta:
    k = np.sort(rng.choice(1024, 30, replace=False))
    n = rng.integers(1, 5, k.size)
    mean = rng.normal(size=k.size)
    stats = CellStats(n=n, mean=mean, m2=rng.random(k.size),
                      min=(mean - 1).astype(np.float32).astype(float), max=(mean + 1).astype(np.float32).astype(float))
    return TileDelta(mission=mission, agent=agent, epoch=epoch, tile=tile, res=RES, seq=seq, t=0.5 * seq,
                     layers={"elevation": StatsLayer.from_cellstats(k, stats)},
                     slip=SlipLayer(k=k.astype("<u2"), footholds=n.astype("<u4"), events=(n % 2).astype("<u4")))


def pending_of(mm: MissionMap) -> PendingWrites:
    return PendingWrites([MissionRow(mm.mission, mm.res_m, mm.gia_support)],
                         [(mm.mission, snap, mm.res_m, mm.gia_support) for snap in mm.take_dirty()], [], [])


@pytest.fixture(params=["sqlite", "postgres"])
def db(request: pytest.FixtureRequest, tmp_path: Path) -> str | Path:
    if request.param == "sqlite":
        return tmp_path / "s.sqlite"
    return str(request.getfixturevalue("pg_url"))


@pytest.fixture
def store(db: str | Path) -> Iterator[StoreBackend]:
    with open_store(db, writer_id="w-test") as opened:
        yield opened


def test_contributions_rebuild_the_same_map(store: StoreBackend) -> None:
    rng = np.random.default_rng(1)
    mm = MissionMap("m", RES, "stride")
    for agent, epoch in (("a", 1), ("a", 2), ("b", 7)):
        for tile in ((0, 0), (-3, 1)):
            for seq in range(1, 4):
                mm.apply_delta(delta(rng, agent, epoch, tile, seq))
    assert store.write(pending_of(mm)) == 6
    assert [(r.mission, r.res_m, r.gia_support) for r in store.missions()] == [("m", RES, "stride")]
    again = MissionMap("m", RES, "stride")
    assert again.restore(store.contributions("m")) == 6
    for agent in ("a", "b"):
        assert again.applied(agent) == mm.applied(agent)
    for tile in mm.tiles():
        assert_tile_close(again.fused_tile(*tile), mm.fused_tile(*tile))


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(order=st.permutations(list(range(5))), repeat=st.lists(st.integers(0, 4), max_size=4))
def test_writes_are_idempotent_in_any_order(store: StoreBackend, order: list[int], repeat: list[int]) -> None:
    """Five versions of one contribution (seq 1..5), written in any order, some again: the row holds seq 5."""
    rng = np.random.default_rng(2)
    mission = f"p{abs(hash((tuple(order), tuple(repeat)))) % 10**9}"
    mm = MissionMap(mission, RES, "stride")
    versions = []
    for seq in range(1, 6):
        mm.apply_delta(delta(rng, "a", 1, (2, -1), seq, mission))
        versions.append(pending_of(mm))
    newest = mm.fused_tile(2, -1)
    for i in [*order, *repeat]:
        store.write(versions[i])
    (snap,) = list(store.contributions(mission))
    assert snap.seq == 5
    again = MissionMap(mission, RES, "stride")
    again.restore([snap])
    assert_tile_close(again.fused_tile(2, -1), newest)


def test_the_schema_is_versioned_and_migrates_once(db: str | Path) -> None:
    with open_store(db) as first:
        assert first.schema_version() == LATEST_VERSION == MIGRATIONS[-1].version
    with open_store(db) as second:  # reopening applies nothing again
        assert second.schema_version() == LATEST_VERSION


def test_an_sqlite_file_from_before_versioning_is_upgraded_in_place(tmp_path: Path) -> None:
    path = tmp_path / "old.sqlite"
    with sqlite3.connect(path) as old:
        old.executescript(MIGRATIONS[0].sqlite)
        old.execute("INSERT INTO missions VALUES ('m', 0.25, 'stride')")
    with open_store(path) as store:
        assert store.schema_version() == LATEST_VERSION
        assert [r.mission for r in store.missions()] == ["m"]
        store.save_task_override("m", "a", 1.0, 2.0, 3.0)  # the table migration 2 added
        assert store.task_overrides("m") == {"a": (1.0, 2.0)}


def test_task_overrides_and_mission_deletion(store: StoreBackend) -> None:
    rng = np.random.default_rng(3)
    for mission in ("m", "keep"):
        mm = MissionMap(mission, RES, "stride")
        mm.apply_delta(delta(rng, "a", 1, (0, 0), 1, mission))
        pending = pending_of(mm)
        pending.agents.append((mission, "a", {"mission": mission}, 12.0))
        store.write(pending)
    store.save_task_override("m", "a", 1.5, -2.0, 10.0)
    store.save_task_override("m", "a", 3.0, 4.0, 11.0)  # replaces
    store.save_task_override("m", "b", -1.0, 0.5, 12.0)
    store.save_task_override("keep", "a", 9.0, 9.0, 1.0)
    assert store.task_overrides("m") == {"a": (3.0, 4.0), "b": (-1.0, 0.5)}
    store.clear_task_override("m", "b")
    store.clear_task_override("m", "nobody")  # nothing to clear is no error
    assert store.task_overrides("m") == {"a": (3.0, 4.0)}
    store.delete_mission("m")
    assert [r.mission for r in store.missions()] == ["keep"]
    assert list(store.contributions("m")) == [] and store.agents("m") == [] and store.task_overrides("m") == {}
    assert len(list(store.contributions("keep"))) == 1 and store.task_overrides("keep") == {"a": (9.0, 9.0)}


def test_sqlite_plans_alone(tmp_path: Path) -> None:
    with open_store(tmp_path / "p.sqlite") as a, open_store(tmp_path / "p.sqlite") as b:
        assert a.planner_lock("m") and b.planner_lock("m")
        assert a.changes_since(0) == ([], 0)


def test_one_postgres_replica_plans_at_a_time(pg_url: str) -> None:
    a, b = open_store(pg_url, writer_id="a"), open_store(pg_url, writer_id="b")
    try:
        assert a.planner_lock("m")
        assert a.planner_lock("m")  # held: still True, not stacked
        assert not b.planner_lock("m")
        assert b.planner_lock("other")  # one lock per mission
        a.close()  # the holder goes away: the lock is free once its server process has ended
        assert wait_for(lambda: b.planner_lock("m"), 10.0, every_s=0.05)
    finally:
        a.close()
        b.close()


def test_postgres_shows_each_writer_the_others_rows_once(pg_url: str) -> None:
    rng = np.random.default_rng(4)
    a, b = open_store(pg_url, writer_id="a"), open_store(pg_url, writer_id="b")
    try:
        start = b.change_cursor()
        mm = MissionMap("m", RES, "stride")
        for seq in (1, 2):
            mm.apply_delta(delta(rng, "a", 1, (0, 0), seq))
        mm.apply_delta(delta(rng, "a", 1, (1, 0), 1))
        newest = pending_of(mm)
        a.write(newest)
        rows, cursor = b.changes_since(start)
        assert sorted((r.agent, r.epoch, r.tx, r.ty, r.seq) for r in rows) == [("a", 1, 0, 0, 2), ("a", 1, 1, 0, 1)]
        assert rows[0].mission == "m" and rows[0].res_m == RES and rows[0].gia_support == "stride"
        assert b.changes_since(cursor) == ([], cursor)  # nothing new: nothing again
        own, own_cursor = a.changes_since(start)
        assert own == [] and own_cursor == cursor  # a's own rows are skipped, the cursor still moves
        b.write(newest)  # the same seqs again: no row changes, so nothing new for a either
        assert a.changes_since(own_cursor) == ([], own_cursor)
    finally:
        a.close()
        b.close()


def test_the_password_never_shows() -> None:
    assert masked_url("postgresql://u:s3cret@db:5432/x") == "postgresql://u:***@db:5432/x"
    assert masked_url("postgresql://u@db/x") == "postgresql://u@db/x"


class FlakyStore(SqliteStore):
    """A real SQLite store whose first ``fail`` writes raise StoreError (the fault-injecting wrapper)."""

    def __init__(self, path: Path, fail: int) -> None:
        super().__init__(path)
        self.fail = fail
        self.attempts: list[float] = []

    def write(self, pending: PendingWrites) -> int:
        self.attempts.append(time.monotonic())
        if len(self.attempts) <= self.fail:
            raise StoreError("injected failure")
        return super().write(pending)


def test_the_writer_backs_off_keeps_every_row_and_writes_the_newest(tmp_path: Path) -> None:
    rng = np.random.default_rng(5)
    mm = MissionMap("m", RES, "stride")
    flaky = FlakyStore(tmp_path / "f.sqlite", fail=4)
    errors: list[Exception] = []
    written: list[int] = []
    sizes: list[int] = []
    writer = StoreWriter(lambda: flaky, lambda: pending_of(mm), interval_s=0.02,
                         on_commit=lambda rows, _s: written.append(rows), on_error=errors.append,
                         retry_max_s=0.1, on_written=lambda p: sizes.append(len(p.contributions)))
    for seq in (1, 2):
        mm.apply_delta(delta(rng, "a", 1, (0, 0), seq))
    writer.start()
    try:
        assert wait_for(lambda: len(errors) >= 2, 10.0)
        mm.apply_delta(delta(rng, "a", 1, (0, 0), 3))  # a newer version of the held row, and a new row
        mm.apply_delta(delta(rng, "a", 1, (5, 5), 1))
        assert wait_for(lambda: written, 10.0)
        assert writer.healthy and writer.pending_rows == 0
    finally:
        writer.stop(5.0)
    assert len(errors) == 4 and all(isinstance(e, StoreError) for e in errors)
    gaps = np.diff(flaky.attempts[:5])
    assert gaps[0] >= 0.035 and gaps[1] >= 0.075 and gaps[3] >= 0.095  # 0.04, 0.08, then retry_max_s 0.1
    assert sizes[0] == 2  # one row per contribution: the held seq 2 gave way to seq 3, not both
    with SqliteStore(tmp_path / "f.sqlite") as store:
        assert sorted((s.tx, s.ty, s.seq) for s in store.contributions("m")) == [(0, 0, 3), (5, 5, 1)]


def test_settings_take_a_path_or_a_postgres_url(monkeypatch: pytest.MonkeyPatch) -> None:
    assert load_settings(db="postgresql://u@h:5/d").db == "postgresql://u@h:5/d"
    assert load_settings(db="some/file.sqlite").db == Path("some/file.sqlite")
    monkeypatch.setenv("SCOUTMAP_DB", "postgres://u@h/d")
    assert load_settings().db == "postgres://u@h/d"


@settings(max_examples=60, deadline=None)
@given(batches=st.lists(st.lists(st.tuples(st.sampled_from(["a", "b"]), st.integers(0, 2), st.integers(1, 9)),
                                 max_size=6), min_size=1, max_size=5))
def test_held_batches_keep_one_row_per_contribution_with_the_highest_seq(
        batches: list[list[tuple[str, int, int]]]) -> None:
    """However many failed commits pile up, the retry holds each contribution once, at its highest seq,
    and each agent's status once."""
    def pending(rows: list[tuple[str, int, int]]) -> PendingWrites:
        return PendingWrites([MissionRow("m", RES, "stride")],
                             [("m", ContributionSnapshot(agent, 1, tx, 0, seq, 0.0, None, b""), RES, "stride")
                              for agent, tx, seq in rows], [("m", agent, {}, float(seq)) for agent, _, seq in rows], [])

    held = PendingWrites([], [], [], [])
    for rows in batches:
        held = held.extended(pending(rows))
    want: dict[tuple[str, int], int] = {}
    for rows in batches:
        for agent, tx, seq in rows:
            want[(agent, tx)] = max(want.get((agent, tx), 0), seq)
    got = {(s.agent, s.tx): s.seq for _, s, _, _ in held.contributions}
    assert got == want and len(held.contributions) == len(want)
    assert len(held.missions) == 1 and len(held.agents) == len({a for rows in batches for a, _, _ in rows})
