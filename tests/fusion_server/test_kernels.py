"""The compiled merge (fusion_server/kernels.py) behind TilePool.merge: bit for bit the sequential
CellStats.merge_at of its entries in order, within 1e-9 of numpy's order-free closed form, and its
indices checked before any compiled code runs."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from import_probe import import_probe, top_level

from fusion_server import kernels
from fusion_server.tile_pool import STATS_FIELDS, TilePool
from schemas.cellstats import CellStats
from schemas.geometry import CELLS_PER_TILE
from schemas.limits import SLIP_LAYER, STATS_LAYERS


def one_per_segment(g: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(seg_slot, offsets, k)`` with entry j alone in segment j, into slot ``g[j] // 1024``."""
    return g // CELLS_PER_TILE, np.arange(g.shape[0] + 1, dtype=np.int64), (g % CELLS_PER_TILE).astype("<u2")


def entries(rng: np.random.Generator, count: int, slots: int, cells: int) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """``count`` entries (wire dtypes) into ``cells`` distinct cells of each slot, repeats likely."""
    g = rng.integers(0, slots, count) * CELLS_PER_TILE + rng.integers(0, cells, count)
    mean = rng.normal(size=count) * 10.0 ** rng.integers(-3, 4, count)
    spread = rng.random(count)
    return g.astype(np.int64), {"n": rng.integers(1, 2**20, count).astype("<u4"), "mean": mean,
                                "m2": spread * 3.0, "min": (mean - spread).astype("<f4"),
                                "max": (mean + spread).astype("<f4")}


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), count=st.integers(1, 600), slots=st.integers(1, 4),
       cells=st.integers(1, 40), segments=st.integers(1, 50))
def test_the_kernel_is_merge_at_entry_by_entry(seed: int, count: int, slots: int, cells: int, segments: int) -> None:
    rng = np.random.default_rng(seed)
    pool = TilePool(capacity=2)
    made = [pool.new() for _ in range(slots + 1)]
    rows = np.asarray([row for row, _ in made[1:]][::-1], np.int64)  # slot s = pool row rows[s]
    g, values = entries(rng, count, slots, cells)
    cuts = np.sort(rng.integers(0, count + 1, segments - 1))
    offsets = np.concatenate([[0], cuts, [count]]).astype(np.int64)
    seg_slot = rng.integers(-1, slots, segments)  # -1: a segment not applied (skipped)
    k = (g % CELLS_PER_TILE).astype("<u2")
    want = [made[int(rows[s])][1].stats["elevation"].copy() for s in range(slots)]
    for seg in range(segments):  # the reference: one entry at a time, in order
        for j in range(offsets[seg], offsets[seg + 1]):
            if seg_slot[seg] < 0:
                continue
            one = CellStats(values["n"][j:j + 1].astype(np.int64), values["mean"][j:j + 1], values["m2"][j:j + 1],
                            values["min"][j:j + 1].astype(np.float64), values["max"][j:j + 1].astype(np.float64))
            want[int(seg_slot[seg])].merge_at([int(k[j])], one)
    pool.merge("elevation", rows, seg_slot, offsets, k, values)
    for s in range(slots):
        got = pool.tiles[int(rows[s])].stats["elevation"]
        for f in STATS_FIELDS:  # the same operations in the same order: equal to the last bit
            np.testing.assert_array_equal(getattr(got, f), getattr(want[s], f), err_msg=f)
    untouched = pool.tiles[made[0][0]].stats["elevation"]
    assert (untouched.n == 0).all() and np.isinf(untouched.min).all()


def test_the_kernel_equals_the_numpy_closed_form() -> None:
    rng = np.random.default_rng(5)
    pools = TilePool(), TilePool()
    for pool in pools:
        for _ in range(3):
            pool.new()
    rows = np.array([2, 0], np.int64)
    for _ in range(4):  # several batches onto the same cells
        g, values = entries(rng, 3000, 2, 200)
        slip = {"footholds": rng.integers(0, 5, 3000).astype("<u4"), "events": rng.integers(0, 2, 3000).astype("<u4")}
        for name in STATS_LAYERS[:2]:
            pools[0].merge(name, rows, *one_per_segment(g), values)
            pools[1].merge_numpy(name, rows, *one_per_segment(g), values)
        pools[0].merge(SLIP_LAYER, rows, *one_per_segment(g), slip)
        pools[1].merge_numpy(SLIP_LAYER, rows, *one_per_segment(g), slip)
    for name in STATS_LAYERS[:2]:
        got, want = pools[0].arrays[name], pools[1].arrays[name]
        for f in ("n", "min", "max"):
            np.testing.assert_array_equal(got[f], want[f], err_msg=f)
        for f in ("mean", "m2"):
            np.testing.assert_allclose(got[f], want[f], rtol=1e-9, atol=1e-12, err_msg=f)
    for f in ("footholds", "events"):
        np.testing.assert_array_equal(pools[0].arrays[SLIP_LAYER][f], pools[1].arrays[SLIP_LAYER][f])


def test_indices_are_checked_before_the_compiled_code_runs() -> None:
    pool = TilePool()
    pool.new()
    rows = np.array([0], np.int64)
    _, values = entries(np.random.default_rng(1), 2, 1, 2)
    two = np.array([0, 2], np.int64)  # one segment of two cells
    with pytest.raises(IndexError):
        pool.merge("cot", rows, np.array([1], np.int64), two, np.array([0, 1], "<u2"), values)  # past the one slot
    with pytest.raises(IndexError):
        pool.merge("cot", rows, np.array([0], np.int64), two, np.array([0, CELLS_PER_TILE], np.int64), values)
    with pytest.raises(IndexError):
        pool.merge("cot", rows, np.array([0], np.int64), two, np.array([-1, 0], np.int64), values)
    with pytest.raises(IndexError):
        pool.merge("cot", np.array([5], np.int64), np.array([0], np.int64), two, np.array([0, 1], "<u2"),
                   values)  # no pool row 5
    with pytest.raises(ValueError):
        pool.merge("cot", rows, np.array([0], np.int64), np.array([0, 1], np.int64), np.array([0], "<u2"),
                   values)  # two values, one cell
    with pytest.raises(ValueError):
        pool.merge("cot", rows, np.array([0, 0], np.int64), np.array([0, 2, 1], np.int64), np.array([0, 1], "<u2"),
                   values)  # offsets that fall
    assert (pool.arrays["cot"]["n"] == 0).all()


def test_warm_compiles_once_then_costs_little() -> None:
    first = kernels.warm()
    again = kernels.warm()
    assert again <= max(first, 0.5)


def test_the_server_loads_numba_only_to_ingest() -> None:
    """Importing the server (``fusion-server --help``, a start that fails on its store) costs no numba."""
    _, loaded = import_probe("fusion_server.cli", "fusion_server.service", "fusion_server.tile_pool")
    assert top_level(loaded, ("numba", "llvmlite")) == []
