"""MissionMap: seq rules per contribution, state replacement, epochs, and the fusion invariant
(fused == offline merge) under random loss, duplication, reordering and batching."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fusion_server import tile_pool
from fusion_server.fused_map import ApplyResult, MissionMap, columns_of
from schemas.cellstats import CellStats
from schemas.limits import STATS_LAYERS
from schemas.messages import AgentStatus, Pose, SlipLayer, StatsLayer, TileDelta, TileState, Twist
from schemas.testing import assert_tile_close
from schemas.tile import TileData

RES = 0.25


def make_delta(rng: np.random.Generator, agent: str, epoch: int, tile: tuple[int, int], seq: int,
               cells: int = 16) -> TileDelta:
    """A random delta: a random subset of layers over random cells (float32-exact extremes)."""
    layers = {}
    for name in STATS_LAYERS:
        if rng.random() < 0.25:
            continue
        k = np.sort(rng.choice(1024, size=int(rng.integers(1, cells + 1)), replace=False))
        n = rng.integers(1, 6, k.size)
        mean = rng.normal(0.0, 2.0, k.size) + 100.0 * (name == "elevation")
        lo = (mean - rng.random(k.size)).astype(np.float32).astype(np.float64)
        hi = (mean + rng.random(k.size)).astype(np.float32).astype(np.float64)
        stats = CellStats(n=n, mean=mean, m2=rng.random(k.size) * (n - 1), min=lo, max=hi)
        layers[name] = StatsLayer.from_cellstats(k, stats)
    slip = None
    if rng.random() < 0.8:
        k = np.sort(rng.choice(1024, size=int(rng.integers(1, cells + 1)), replace=False)).astype("<u2")
        slip = SlipLayer(k=k, footholds=rng.integers(0, 4, k.size).astype("<u4"),
                         events=rng.integers(0, 2, k.size).astype("<u4"))
    return TileDelta(mission="m", agent=agent, epoch=epoch, tile=tile, res=RES, seq=seq, t=float(seq),
                     layers=layers, slip=slip)


def state_of(deltas: list[TileDelta], seq: int) -> TileState:
    """The cumulative TileState of deltas 1..seq (what an agent's queryable answers)."""
    data = TileData()
    for d in deltas[:seq]:
        data.merge_message(d)
    layers, slip = data.sparse_layers()
    d0 = deltas[0]
    return TileState(mission="m", agent=d0.agent, epoch=d0.epoch, tile=d0.tile, res=RES, seq=seq,
                     t=float(seq), layers=layers, slip=slip)


def merged(deltas: list[TileDelta]) -> TileData:
    data = TileData()
    for d in deltas:
        data.merge_message(d)
    return data


def assert_tile_equal(got: TileData | None, want: TileData) -> None:
    """The invariant's tolerances: counts exact, mean/m2 to 1e-9 relative or 1e-12 absolute."""
    assert_tile_close(got, want)


def status(agent: str, epoch: int, digest: list[tuple[int, int, int]],
           held: list[tuple[int, list[tuple[int, int, int]]]] | None = None) -> AgentStatus:
    return AgentStatus(mission="m", agent=agent, epoch=epoch, t=1.0, robot="laikago",
                       pose=Pose(p=(1.0, 2.0, 0.0), q=(0.0, 0.0, 0.0, 1.0)),
                       twist=Twist(v=(0.0, 0.0, 0.0), w=(0.0, 0.0, 0.0)), digest=digest, held=held or [])


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(7)


def test_in_order_deltas_merge_and_bump_the_version(rng: np.random.Generator) -> None:
    mm = MissionMap("m", RES, "stride")
    deltas = [make_delta(rng, "a", 1, (0, -1), s) for s in (1, 2, 3)]
    assert [mm.apply_delta(d) for d in deltas] == [ApplyResult.APPLIED] * 3
    assert mm.version == 3 and mm.tile_version(0, -1) == 3 and mm.tile_version(5, 5) == 0
    assert_tile_equal(mm.fused_tile(0, -1), merged(deltas))
    assert_tile_equal(mm.agent_tile("a", 0, -1), merged(deltas))
    assert mm.applied("a") == [(1, 0, -1, 3)]
    assert mm.agents["a"].applied == 3
    assert mm.tiles() == [(0, -1)]


def test_duplicate_is_ignored_and_changes_nothing(rng: np.random.Generator) -> None:
    mm = MissionMap("m", RES, "stride")
    d1, d2 = make_delta(rng, "a", 1, (0, 0), 1), make_delta(rng, "a", 1, (0, 0), 2)
    mm.apply_delta(d1)
    mm.apply_delta(d2)
    version = mm.version
    assert mm.apply_delta(d1) is ApplyResult.DUPLICATE
    assert mm.apply_delta(d2) is ApplyResult.DUPLICATE
    assert mm.version == version
    assert mm.agents["a"].duplicated == 2
    assert_tile_equal(mm.fused_tile(0, 0), merged([d1, d2]))


def test_gap_is_dropped_and_a_state_heals_it(rng: np.random.Generator) -> None:
    mm = MissionMap("m", RES, "stride")
    deltas = [make_delta(rng, "a", 1, (2, 3), s) for s in range(1, 6)]
    mm.apply_delta(deltas[0])
    assert mm.apply_delta(deltas[2]) is ApplyResult.GAP
    assert mm.applied("a") == [(1, 2, 3, 1)] and mm.agents["a"].gaps == 1
    assert_tile_equal(mm.fused_tile(2, 3), merged(deltas[:1]))
    # first delta of an unknown contribution with seq > 1: a gap too, and no contribution appears
    assert mm.apply_delta(make_delta(rng, "b", 1, (2, 3), 4)) is ApplyResult.GAP
    assert mm.applied("b") == []
    assert mm.apply_state(state_of(deltas, 3)) is True
    assert mm.applied("a") == [(1, 2, 3, 3)]
    assert mm.apply_delta(deltas[3]) is ApplyResult.APPLIED
    assert_tile_equal(mm.fused_tile(2, 3), merged(deltas[:4]))


def test_state_replaces_c_only_when_newer(rng: np.random.Generator) -> None:
    mm = MissionMap("m", RES, "stride")
    deltas = [make_delta(rng, "a", 1, (0, 0), s) for s in range(1, 5)]
    for d in deltas[:3]:
        mm.apply_delta(d)
    version = mm.version
    assert mm.apply_state(state_of(deltas, 2)) is False  # older than last: ignored
    assert mm.apply_state(state_of(deltas, 3)) is False  # equal: ignored
    assert mm.version == version
    assert mm.apply_state(state_of(deltas, 4)) is True
    assert mm.version == version + 1
    assert mm.agents["a"].resynced == 1
    assert_tile_equal(mm.fused_tile(0, 0), merged(deltas))


def test_new_epoch_adds_a_contribution_and_keeps_the_old_one(rng: np.random.Generator) -> None:
    mm = MissionMap("m", RES, "stride")
    old = [make_delta(rng, "a", 1, (0, 0), s) for s in (1, 2)]
    new = [make_delta(rng, "a", 2, (0, 0), s) for s in (1, 2)]
    for d in [*old, *new]:
        assert mm.apply_delta(d) is ApplyResult.APPLIED
    assert mm.applied("a") == [(1, 0, 0, 2), (2, 0, 0, 2)]
    assert_tile_equal(mm.fused_tile(0, 0), merged(old + new))
    assert_tile_equal(mm.agent_tile("a", 0, 0), merged(old + new))
    assert mm.agents["a"].epochs == {1, 2}


def test_two_agents_fuse_and_keep_per_agent_views(rng: np.random.Generator) -> None:
    mm = MissionMap("m", RES, "stride")
    a = [make_delta(rng, "a", 1, (0, 0), s) for s in (1, 2)]
    b = [make_delta(rng, "b", 9, (0, 0), s) for s in (1, 2, 3)]
    mm.merge_columns(columns_of([a[0], b[0], b[1], a[1], b[2]]))  # one batch, interleaved
    assert mm.finish_batch() == [(0, 0)] and mm.version == 1
    assert_tile_equal(mm.fused_tile(0, 0), merged(a + b))
    assert_tile_equal(mm.agent_tile("b", 0, 0), merged(b))
    assert mm.agent_tile("c", 0, 0) is None
    k = int(a[0].slip.k[0]) if a[0].slip is not None else int(next(iter(a[0].layers.values())).k[0])
    assert "a" in mm.contributors(0, 0, k)
    assert mm.contributors(0, 0, 5000) == []


def test_bounds_are_the_outer_edges_of_known_cells() -> None:
    mm = MissionMap("m", RES, "stride")
    assert mm.bounds() is None
    k = np.array([0, 1023], "<u2")  # first and last cell of tile (-1, 2)
    d = TileDelta(mission="m", agent="a", epoch=1, tile=(-1, 2), res=RES, seq=1, t=0.0,
                  slip=SlipLayer(k=k, footholds=np.ones(2, "<u4"), events=np.zeros(2, "<u4")))
    mm.apply_delta(d)
    side = 32 * RES
    assert mm.bounds() == pytest.approx((-side, 2 * side, 0.0, 3 * side))


def test_lagging_compares_digest_and_held_with_applied(rng: np.random.Generator) -> None:
    mm = MissionMap("m", RES, "stride")
    for s in (1, 2):
        mm.apply_delta(make_delta(rng, "a", 5, (0, 0), s))
    mm.apply_delta(make_delta(rng, "a", 4, (1, 0), 1))
    st_ = status("a", 5, digest=[(0, 0, 2), (0, 1, 1)], held=[(4, [(1, 0, 1), (2, 0, 3)])])
    assert sorted(mm.lagging(st_)) == [(4, 2, 0), (5, 0, 1)]
    assert mm.lagging(status("a", 5, digest=[(0, 0, 2)])) == []


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), drop=st.floats(0.0, 0.6), dup=st.floats(0.0, 0.5),
       shuffle=st.booleans(), max_batch=st.integers(1, 12))
def test_fused_equals_offline_merge_under_loss_dup_reorder(
        seed: int, drop: float, dup: float, shuffle: bool, max_batch: int) -> None:
    rng = np.random.default_rng(seed)
    streams: dict[tuple[str, int, tuple[int, int]], list[TileDelta]] = {}
    for agent in ("a", "b"):
        for epoch in (1, 2):
            for tile in ((0, 0), (-1, 0), (3, -2)):
                n = int(rng.integers(1, 7))
                streams[(agent, epoch, tile)] = [make_delta(rng, agent, epoch, tile, s, cells=8)
                                                 for s in range(1, n + 1)]
    wire: list[TileDelta] = []
    for deltas in streams.values():
        for d in deltas:
            if rng.random() < drop:
                continue
            wire.append(d)
            if rng.random() < dup:
                wire.append(d)
    order = rng.permutation(len(wire)) if shuffle else np.arange(len(wire))
    wire = [wire[i] for i in order]

    mm = MissionMap("m", RES, "stride")
    i = 0
    while i < len(wire):
        batch = wire[i:i + int(rng.integers(1, max_batch + 1))]
        i += len(batch)
        results = mm.merge_columns(columns_of(batch))
        for d, result in zip(batch, results, strict=True):
            if result is ApplyResult.GAP:  # resync: the agent has published at least up to d.seq
                mm.merge_state(state_of(streams[(d.agent, d.epoch, d.tile)], d.seq))
        mm.finish_batch()
    for (agent, epoch, tile), deltas in streams.items():  # anti-entropy from the final digests
        if mm.applied_seq(agent, epoch, *tile) < len(deltas):
            mm.apply_state(state_of(deltas, len(deltas)))

    for tile in ((0, 0), (-1, 0), (3, -2)):
        everything = [d for (_, _, t), ds in streams.items() if t == tile for d in ds]
        assert_tile_equal(mm.fused_tile(*tile), merged(everything))
        only_a = [d for (a, _, t), ds in streams.items() if t == tile and a == "a" for d in ds]
        assert_tile_equal(mm.agent_tile("a", *tile), merged(only_a))
    assert sorted(mm.applied("b")) == sorted(
        (e, t[0], t[1], len(ds)) for (a, e, t), ds in streams.items() if a == "b")


@pytest.mark.parametrize("dense_fill", [0, 10**9])  # never / always the whole-row merge
def test_sparse_and_dense_merges_both_equal_the_offline_merge(
        dense_fill: int, rng: np.random.Generator, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(tile_pool, "_DENSE_FILL", dense_fill)
    streams = [[make_delta(rng, agent, 1, tile, s, cells=64) for s in range(1, 9)]
               for agent in ("a", "b") for tile in ((0, 0), (-1, 2))]
    wire = [d for round_ in zip(*streams, strict=True) for d in round_]  # each stream in seq order
    wire += wire[5:20]  # duplicates
    mm = MissionMap("m", RES, "stride")
    results = []
    for i in range(0, len(wire), 7):
        results += mm.merge_columns(columns_of(wire[i:i + 7]))
        mm.finish_batch()
    assert results.count(ApplyResult.APPLIED) == 32 and results.count(ApplyResult.DUPLICATE) == 15
    for tile in ((0, 0), (-1, 2)):
        assert_tile_equal(mm.fused_tile(*tile), merged([d for ds in streams for d in ds if d.tile == tile]))
        assert_tile_equal(mm.agent_tile("b", *tile),
                          merged([d for ds in streams for d in ds if d.tile == tile and d.agent == "b"]))
