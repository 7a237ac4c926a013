"""TilePool: rows as TileData views that survive growth, independent row copies, and the batched merge
equal to TileData.merge (sparse and dense paths), exact where CellStats is exact."""

from __future__ import annotations

import numpy as np
import pytest

from fusion_server import tile_pool
from fusion_server.tile_pool import TilePool, overwrite
from schemas.cellstats import CellStats
from schemas.geometry import CELLS_PER_TILE
from schemas.limits import SLIP_LAYER, STATS_LAYERS
from schemas.testing import assert_tile_close
from schemas.tile import TileData


def random_tile(rng: np.random.Generator, cells: int) -> tuple[np.ndarray, TileData]:
    """A tile with ``cells`` known cells (sorted k) in every layer, extremes exact in float32."""
    k = np.sort(rng.choice(CELLS_PER_TILE, cells, replace=False))
    tile = TileData()
    for name in STATS_LAYERS:
        n = rng.integers(1, 5, cells)
        mean = rng.normal(size=cells)
        lo = (mean - rng.random(cells)).astype(np.float32).astype(np.float64)
        hi = (mean + rng.random(cells)).astype(np.float32).astype(np.float64)
        tile.stats[name].merge_at(k, CellStats(n=n, mean=mean, m2=rng.random(cells), min=lo, max=hi))
    tile.footholds[k] += rng.integers(0, 4, cells)
    tile.events[k] += rng.integers(0, 2, cells)
    return k, tile


def assert_same(got: TileData, want: TileData) -> None:
    assert_tile_close(got, want)


def test_views_stay_bound_to_their_rows_when_the_pool_grows() -> None:
    rng = np.random.default_rng(1)
    pool = TilePool(capacity=2)
    made = []
    for _ in range(5):  # grows 2 -> 4 -> 8
        row, tile = pool.new()
        _, src = random_tile(rng, 32)
        overwrite(tile, src)
        made.append((row, tile, src))
    assert [row for row, _, _ in made] == list(range(5))
    assert pool.arrays[SLIP_LAYER]["footholds"].shape == (8, CELLS_PER_TILE)
    for row, tile, src in made:
        assert_same(tile, src)
        assert np.shares_memory(tile.stats["elevation"].mean, pool.arrays["elevation"]["mean"])
        assert np.shares_memory(tile.footholds, pool.arrays[SLIP_LAYER]["footholds"][row])


def test_copy_rows_are_independent_of_the_pool() -> None:
    rng = np.random.default_rng(2)
    pool = TilePool()
    row, tile = pool.new()
    _, src = random_tile(rng, 16)
    overwrite(tile, src)
    (copy,) = pool.copy_rows([row])
    tile.footholds[:] += 1
    tile.stats["elevation"].n[:] += 1
    assert_same(copy, src)
    assert pool.copy_rows([]) == []


@pytest.mark.parametrize(("method", "dense_fill"), [("merge", 0), ("merge_numpy", 0), ("merge_numpy", 10**9)])
def test_merge_equals_tiledata_merge(method: str, dense_fill: int, monkeypatch: pytest.MonkeyPatch) -> None:
    """The kernel and numpy's closed form (never / always over whole rows) agree with TileData.merge."""
    monkeypatch.setattr(tile_pool, "_DENSE_FILL", dense_fill)
    rng = np.random.default_rng(3)
    pool = TilePool()
    rows, want = [], []
    for _ in range(3):
        row, tile = pool.new()
        _, start = random_tile(rng, 100)
        overwrite(tile, start)
        rows.append(row)
        want.append(start.copy())
    # two entries per slot (slot s = pool row rows[s], in reverse order), one touching a cell twice
    slot_rows = np.asarray(rows[::-1], np.int64)
    ks, slots, parts = [], [], []
    for slot in range(len(slot_rows)):
        for _ in range(2):
            k, part = random_tile(rng, 40)
            ks.append(k)
            slots.append(slot)
            parts.append((k, part))
            want[len(rows) - 1 - slot].merge(part)
    seg_slot = np.asarray(slots, np.int64)
    offsets = np.concatenate([[0], np.cumsum([k.shape[0] for k in ks])]).astype(np.int64)
    k_all = np.concatenate(ks)
    merge = getattr(pool, method)
    for name in STATS_LAYERS:
        values = {f: np.concatenate([getattr(p.stats[name], f)[k] for k, p in parts]) for f in tile_pool.STATS_FIELDS}
        values["n"] = values["n"].astype("<u4")
        values["min"], values["max"] = values["min"].astype("<f4"), values["max"].astype("<f4")
        merge(name, slot_rows, seg_slot, offsets, k_all, values)
    slip = {f: np.concatenate([getattr(p, f)[k] for k, p in parts]).astype("<u4") for f in tile_pool.SLIP_FIELDS}
    merge(SLIP_LAYER, slot_rows, seg_slot, offsets, k_all, slip)
    for row, expected in zip(rows, want, strict=True):
        assert_same(pool.tiles[row], expected)
