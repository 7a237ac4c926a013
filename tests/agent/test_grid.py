"""LocalGrid: indexing, delta/snapshot semantics, exact statistics, persistence and input validation."""

from __future__ import annotations

import math
import random
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from agent.grid import GridError, LocalGrid, merge_grids
from schemas.codec import decode, encode
from schemas.limits import STATS_LAYERS
from schemas.messages import TileDelta
from schemas.tile import TileData

RES = 0.25
CELL_CHOICES = [-33, -32, -31, -1, 0, 1, 31, 32]
"""Cell indices on both sides of tile borders (…-33 | -32 … -1 | 0 … 31 | 32…)."""


# ---- reference model: plain per-cell lists of observations ------------------------------------------

class Reference:
    """What every cell should hold, kept the naive way (a list of values per cell)."""

    def __init__(self) -> None:
        self.values: dict[tuple[str, int, int], list[float]] = defaultdict(list)
        self.slip: dict[tuple[int, int], list[int]] = defaultdict(lambda: [0, 0])

    def add_stats(self, layer: str, ix: list[int], iy: list[int], values: list[float]) -> None:
        for cx, cy, v in zip(ix, iy, values, strict=True):
            self.values[(layer, cx, cy)].append(v)

    def add_slip(self, ix: list[int], iy: list[int], fh: list[int], ev: list[int]) -> None:
        for cx, cy, f, e in zip(ix, iy, fh, ev, strict=True):
            if f or e:
                self.slip[(cx, cy)][0] += f
                self.slip[(cx, cy)][1] += e

    def tiles(self) -> set[tuple[int, int]]:
        cells = [(cx, cy) for (_, cx, cy) in self.values] + list(self.slip)
        return {(cx // 32, cy // 32) for cx, cy in cells}

    def assert_tile(self, tile: TileData | None, tx: int, ty: int) -> None:
        """``tile`` holds exactly these statistics (n, counts exact; mean, m2 to 1e-9 rel / 1e-12 abs)."""
        assert tile is not None
        for layer in STATS_LAYERS:
            n = np.zeros(1024, np.int64)
            mean, m2 = np.zeros(1024), np.zeros(1024)
            vmin, vmax = np.full(1024, np.inf), np.full(1024, -np.inf)
            for (name, cx, cy), vals in self.values.items():
                if name != layer or (cx // 32, cy // 32) != (tx, ty):
                    continue
                k = (cy % 32) * 32 + cx % 32
                n[k] = len(vals)
                mean[k] = math.fsum(vals) / len(vals)
                m2[k] = math.fsum((v - mean[k]) ** 2 for v in vals)
                vmin[k], vmax[k] = float(np.float32(min(vals))), float(np.float32(max(vals)))
            stats = tile.stats[layer]
            np.testing.assert_array_equal(stats.n, n, err_msg=layer)
            known = n > 0
            np.testing.assert_allclose(stats.mean[known], mean[known], rtol=1e-9, atol=1e-12, err_msg=layer)
            np.testing.assert_allclose(stats.m2[known], m2[known], rtol=1e-9, atol=1e-12, err_msg=layer)
            np.testing.assert_array_equal(stats.min, vmin, err_msg=layer)
            np.testing.assert_array_equal(stats.max, vmax, err_msg=layer)
        fh, ev = np.zeros(1024, np.int64), np.zeros(1024, np.int64)
        for (cx, cy), (f, e) in self.slip.items():
            if (cx // 32, cy // 32) == (tx, ty):
                fh[(cy % 32) * 32 + cx % 32], ev[(cy % 32) * 32 + cx % 32] = f, e
        np.testing.assert_array_equal(tile.footholds, fh)
        np.testing.assert_array_equal(tile.events, ev)


ZERO = np.zeros(1)


def centres(cells: list[int]) -> np.ndarray:
    return (np.asarray(cells, dtype=np.float64) + 0.5) * RES


def tile_equal(a: TileData, b: TileData) -> bool:
    """Bit-for-bit equality of two tiles."""
    same = np.array_equal(a.footholds, b.footholds) and np.array_equal(a.events, b.events)
    for layer in STATS_LAYERS:
        sa, sb = a.stats[layer], b.stats[layer]
        same &= all(np.array_equal(getattr(sa, f), getattr(sb, f)) for f in ("n", "mean", "m2", "min", "max"))
    return bool(same)


def new_grid() -> LocalGrid:
    return LocalGrid("mission-1", "scout-1", 1234, res_m=RES)


# ---- indexing -------------------------------------------------------------------------------------

@pytest.mark.parametrize(
    ("x", "y", "tile", "k"),
    [
        (-0.01, -0.01, (-1, -1), 31 + 31 * 32),
        (0.0, 0.0, (0, 0), 0),
        (7.99, 0.1, (0, 0), 31),
        (8.0, 0.1, (1, 0), 0),
        (0.1, 8.0, (0, 1), 0),
        (-8.0, -0.01, (-1, -1), 0 + 31 * 32),
        (-8.01, 0.3, (-2, 0), 31 + 1 * 32),
        (-16.0, -16.0, (-2, -2), 0),
    ],
)
def test_observation_lands_in_its_tile_and_cell(x: float, y: float, tile: tuple[int, int], k: int) -> None:
    grid = new_grid()
    grid.add_stats("elevation", np.array([x]), np.array([y]), np.array([1.5]), t=2.0)
    grid.add_slip(np.array([x]), np.array([y]), np.array([1]), np.array([1]), t=2.0)
    assert grid.tiles() == [tile]
    (delta,) = grid.take_deltas()
    assert delta.tile == tile
    assert delta.layers["elevation"].k.tolist() == [k]
    assert delta.slip is not None and delta.slip.k.tolist() == [k]


def test_bounds_are_outer_cell_edges_across_tiles() -> None:
    grid = new_grid()
    assert grid.bounds() is None
    grid.add_stats("cot", np.array([-0.01, 8.1]), np.array([-8.01, 0.3]), np.array([1.0, 2.0]), t=0.0)
    grid.take_deltas()
    grid.add_slip(np.array([0.6]), np.array([9.9]), np.array([2]), np.array([0]), t=1.0)  # pending only
    assert grid.bounds() == (-0.25, -8.25, 8.25, 10.0)


# ---- deltas, snapshots and seq --------------------------------------------------------------------

def test_deltas_carry_only_touched_cells_and_seq_is_per_tile() -> None:
    grid = new_grid()
    assert grid.take_deltas() == []
    grid.add_stats("giim", centres([0, 1]), centres([0, 0]), np.array([0.3, 0.4]), t=1.0)
    (d1,) = grid.take_deltas()
    assert (d1.tile, d1.seq, d1.t) == ((0, 0), 1, 1.0)
    assert grid.take_deltas() == []  # nothing new: no delta, seq unchanged
    grid.add_stats("giim", centres([1, -1]), centres([0, 0]), np.array([0.5, 0.6]), t=3.0)
    grid.add_stats("giam", centres([2]), centres([0]), np.array([2.0]), t=2.5)
    d2, d3 = grid.take_deltas()
    assert (d2.tile, d2.seq) == ((-1, 0), 1)
    assert (d3.tile, d3.seq, d3.t) == ((0, 0), 2, 3.0)
    assert d3.layers["giim"].k.tolist() == [1]  # cell 0 untouched since delta 1
    assert d3.layers["giim"].n.tolist() == [1]
    assert d3.layers["giam"].k.tolist() == [2]
    assert set(d3.layers) == {"giim", "giam"} and d3.slip is None
    assert grid.digest() == [(-1, 0, 1), (0, 0, 2)]
    assert grid.counters["deltas"] == 3


def test_snapshot_excludes_observations_after_the_last_delta() -> None:
    grid = new_grid()
    assert grid.tile_state(0, 0) is None
    grid.add_stats("elevation", centres([3]), centres([4]), np.array([0.1]), t=1.0)
    assert grid.tile_state(0, 0) is None  # pending only: never published
    assert grid.tile_data(0, 0, published_only=True) is None
    assert grid.tiles() == [(0, 0)]
    grid.take_deltas()
    grid.add_stats("elevation", centres([3, 5]), centres([4, 4]), np.array([0.3, 0.7]), t=2.0)
    state = grid.tile_state(0, 0)
    assert state is not None and (state.seq, state.t) == (1, 1.0)
    k = 4 * 32 + 3
    assert state.layers["elevation"].k.tolist() == [k]
    assert state.layers["elevation"].mean.tolist() == [0.1]
    full = grid.tile_data(0, 0)
    assert full is not None and full.stats["elevation"].n[k] == 2 and full.stats["elevation"].n[k + 2] == 1
    assert decode(encode(state)) == state


def test_zero_slip_entries_touch_nothing() -> None:
    grid = new_grid()
    grid.add_slip(centres([0]), centres([0]), np.array([0]), np.array([0]), t=0.0)
    assert grid.tiles() == [] and grid.take_deltas() == []


def test_tile_data_is_a_copy() -> None:
    grid = new_grid()
    grid.add_stats("cot", centres([0]), centres([0]), np.array([1.0]), t=0.0)
    grid.take_deltas()
    data = grid.tile_data(0, 0)
    assert data is not None
    data.stats["cot"].n[0] = 99
    again = grid.tile_data(0, 0)
    assert again is not None and again.stats["cot"].n[0] == 1


# ---- random streams (hypothesis) ------------------------------------------------------------------

cell_st = st.tuples(st.sampled_from(CELL_CHOICES), st.sampled_from(CELL_CHOICES))
cells_st = st.lists(cell_st, min_size=1, max_size=12)
stats_op = st.tuples(
    st.just("stats"), st.sampled_from(STATS_LAYERS), cells_st,
    st.lists(st.floats(-50, 50, allow_nan=False), min_size=12, max_size=12),
)
slip_op = st.tuples(
    st.just("slip"), st.just(""), cells_st,
    st.lists(st.tuples(st.integers(0, 3), st.integers(0, 2)), min_size=12, max_size=12),
)
stream_st = st.lists(st.one_of(stats_op, slip_op, st.just(("take", "", [], []))), min_size=1, max_size=25)


def run_stream(grid: LocalGrid, stream: list, ref_all: Reference) -> tuple[Reference, dict]:
    """Feed a stream, checking each take's deltas; return the reference at the last take, the deltas."""
    ref_published = Reference()
    pending: list = []
    deltas: dict[tuple[int, int], list[TileDelta]] = defaultdict(list)
    for t, (op, layer, cells, payload) in enumerate(stream):
        ix = [c[0] for c in cells]
        iy = [c[1] for c in cells]
        if op == "stats":
            values = payload[: len(cells)]
            grid.add_stats(layer, centres(ix), centres(iy), np.array(values), t=float(t))
            ref_all.add_stats(layer, ix, iy, values)
            pending.append((op, layer, ix, iy, values, float(t)))
        elif op == "slip":
            fh = [p[0] for p in payload[: len(cells)]]
            ev = [p[1] for p in payload[: len(cells)]]
            grid.add_slip(centres(ix), centres(iy), np.array(fh), np.array(ev), t=float(t))
            ref_all.add_slip(ix, iy, fh, ev)
            pending.append((op, layer, ix, iy, (fh, ev), float(t)))
        else:
            new = grid.take_deltas()
            expected_touch: dict = defaultdict(set)
            newest: dict = defaultdict(lambda: -math.inf)
            for p_op, p_layer, p_ix, p_iy, p_payload, p_t in pending:
                if p_op == "stats":
                    ref_published.add_stats(p_layer, p_ix, p_iy, p_payload)
                    entries = [(p_layer, cx, cy) for cx, cy in zip(p_ix, p_iy, strict=True)]
                else:
                    ref_published.add_slip(p_ix, p_iy, *p_payload)
                    entries = [("slip", cx, cy) for cx, cy, f, e in zip(p_ix, p_iy, *p_payload, strict=True)
                               if f or e]
                for name, cx, cy in entries:
                    expected_touch[(cx // 32, cy // 32)].add((name, (cy % 32) * 32 + cx % 32))
                    newest[(cx // 32, cy // 32)] = max(newest[(cx // 32, cy // 32)], p_t)
            pending = []
            assert sorted(d.tile for d in new) == sorted(expected_touch)
            for d in new:
                touched = {(name, int(k)) for name, layer_ in d.layers.items() for k in layer_.k}
                if d.slip is not None:
                    touched |= {("slip", int(k)) for k in d.slip.k}
                assert touched == expected_touch[d.tile]  # only the cells touched since the last delta
                assert d.t == newest[d.tile]
                deltas[d.tile].append(d)
    return ref_published, deltas


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(stream=stream_st)
def test_tile_state_is_the_merge_of_its_deltas(stream: list) -> None:
    grid = new_grid()
    ref_all = Reference()
    ref_published, deltas = run_stream(grid, stream, ref_all)
    assert grid.digest() == [(tx, ty, len(ds)) for (tx, ty), ds in sorted(deltas.items())]
    for (tx, ty), ds in deltas.items():
        assert [d.seq for d in ds] == list(range(1, len(ds) + 1))
        merged = TileData()
        for d in ds:
            merged.merge_message(decode(encode(d)))
        state = grid.tile_state(tx, ty)
        assert state is not None and state.seq == len(ds) and state.t == ds[-1].t
        assert tile_equal(TileData.from_message(decode(encode(state))), merged)
        ref_published.assert_tile(merged, tx, ty)  # the snapshot rule: nothing after the last take
    assert set(grid.tiles()) == ref_all.tiles()
    for tx, ty in grid.tiles():
        ref_all.assert_tile(grid.tile_data(tx, ty), tx, ty)


obs_st = st.lists(
    st.tuples(st.sampled_from((*STATS_LAYERS, "slip")), st.sampled_from(CELL_CHOICES),
              st.sampled_from(CELL_CHOICES), st.floats(-20, 20, allow_nan=False), st.integers(0, 2)),
    min_size=1, max_size=60,
)


@settings(max_examples=60, deadline=None)
@given(obs=obs_st, seed=st.integers(0, 2**32 - 1))
def test_random_partitions_in_random_order_merge_to_the_whole(obs: list, seed: int) -> None:
    rnd = random.Random(seed)
    ref = Reference()
    for layer, cx, cy, v, c in obs:
        if layer == "slip":
            ref.add_slip([cx], [cy], [c], [1 - c % 2])
        else:
            ref.add_stats(layer, [cx], [cy], [v])
    shuffled = obs[:]
    rnd.shuffle(shuffled)
    grids = [new_grid(), LocalGrid("mission-1", "scout-2", 99, res_m=RES)]
    all_deltas: list[TileDelta] = []
    i = 0
    while i < len(shuffled):
        size = rnd.randint(1, 8)
        batch, i = shuffled[i : i + size], i + size
        grid = rnd.choice(grids)
        for layer in sorted({b[0] for b in batch}):
            rows = [b for b in batch if b[0] == layer]
            x, y = centres([r[1] for r in rows]), centres([r[2] for r in rows])
            if layer == "slip":
                fh = np.array([r[4] for r in rows])
                grid.add_slip(x, y, fh, 1 - fh % 2, t=1.0)
            else:
                grid.add_stats(layer, x, y, np.array([r[3] for r in rows]), t=1.0)
        if rnd.random() < 0.4:
            all_deltas.extend(grid.take_deltas())
    offline = merge_grids(grids)  # full contents, including what is still pending
    assert set(offline) == ref.tiles()
    for (tx, ty), tile in offline.items():
        ref.assert_tile(tile, tx, ty)
    for grid in grids:
        all_deltas.extend(grid.take_deltas())
    rnd.shuffle(all_deltas)
    fused: dict[tuple[int, int], TileData] = defaultdict(TileData)
    for d in all_deltas:  # a fusion server applying every delta in arbitrary order
        fused[d.tile].merge_message(decode(encode(d)))
    assert set(fused) == ref.tiles()
    for (tx, ty), tile in fused.items():
        ref.assert_tile(tile, tx, ty)
    assert merge_grids(grids, published_only=True).keys() == fused.keys()


def test_full_grid_equals_per_cell_statistics_of_a_big_batch() -> None:
    rng = np.random.default_rng(7)
    x = rng.uniform(-9, 9, 5000)
    y = rng.uniform(-9, 9, 5000)
    v = rng.normal(3.0, 2.0, 5000)
    grid = new_grid()
    for chunk in np.array_split(np.arange(5000), 37):
        grid.add_stats("elevation", x[chunk], y[chunk], v[chunk], t=0.5)
        if chunk[0] % 3 == 0:
            grid.take_deltas()
    ix = np.floor(x / RES).astype(int)
    iy = np.floor(y / RES).astype(int)
    ref = Reference()
    ref.add_stats("elevation", ix.tolist(), iy.tolist(), v.tolist())
    assert set(grid.tiles()) == ref.tiles()
    for tx, ty in grid.tiles():
        ref.assert_tile(grid.tile_data(tx, ty), tx, ty)
    assert grid.counters["observations"] == 5000


# ---- persistence --------------------------------------------------------------------------------

def test_save_load_round_trip_is_exact(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    grid = LocalGrid("mission-1", "scout-3", 77, res_m=RES, gia_support="stance")
    for t in range(6):
        x, y = rng.uniform(-10, 10, 40), rng.uniform(-10, 10, 40)
        grid.add_stats(STATS_LAYERS[t % 4], x, y, rng.normal(size=40), t=float(t))
        grid.add_slip(x[:5], y[:5], rng.integers(0, 3, 5), rng.integers(0, 2, 5), t=float(t))
        if t % 2 == 0:
            grid.take_deltas()
    grid.add_stats("cot", np.array([np.nan, 1.0]), np.array([0.0, 1.0]), np.array([1.0, 2.0]), t=9.0)
    path = tmp_path / "scout-3.grid"  # no .npz suffix: the exact path is kept
    grid.save(path)
    assert path.exists() and not (tmp_path / "scout-3.grid.npz").exists()
    back = LocalGrid.load(path)
    assert (back.mission, back.agent, back.epoch, back.res_m, back.gia_support) == (
        "mission-1", "scout-3", 77, RES, "stance")
    assert back.counters == grid.counters
    assert back.digest() == grid.digest() and back.tiles() == grid.tiles()
    assert any(grid.tile_state(*tile) is None for tile in grid.tiles())  # a pending-only tile
    for tile in grid.tiles():
        state, state_back = grid.tile_state(*tile), back.tile_state(*tile)
        assert state_back == state if state is None else encode(state_back) == encode(state)
        assert tile_equal(back.tile_data(*tile), grid.tile_data(*tile))
    assert [encode(d) for d in back.take_deltas()] == [encode(d) for d in grid.take_deltas()]


def test_load_rejects_a_file_that_is_not_a_grid(tmp_path: Path) -> None:
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip file")
    with pytest.raises(GridError, match="not a saved local grid"):
        LocalGrid.load(bad)
    other = tmp_path / "other.npz"
    np.savez(other, meta=np.array('{"format": "something-else", "version": 1}'))
    with pytest.raises(GridError, match="not readable"):
        LocalGrid.load(other)


def test_empty_grid_round_trips(tmp_path: Path) -> None:
    grid = new_grid()
    grid.save(tmp_path / "empty.npz")
    back = LocalGrid.load(tmp_path / "empty.npz")
    assert back.tiles() == [] and back.digest() == []


# ---- raster view --------------------------------------------------------------------------------

def test_raster_reads_full_contents_over_the_bounds() -> None:
    grid = new_grid()
    grid.add_stats("giam", np.array([-0.01, 0.26]), np.array([-0.01, 0.01]), np.array([4.0, 5.0]), t=0.0)
    grid.take_deltas()
    grid.add_stats("giam", np.array([-0.01]), np.array([-0.01]), np.array([8.0]), t=1.0)  # pending
    raster = grid.raster("giam")
    assert raster.origin == (-0.25, -0.25) and raster.shape == (2, 3)
    np.testing.assert_array_equal(raster.data, [[6.0, np.nan, np.nan], [np.nan, np.nan, 5.0]])
    assert grid.raster("giam", stat="n").data[0, 0] == 2.0
    empty = new_grid().raster("elevation")
    assert empty.shape == (0, 0)
    with pytest.raises(ValueError, match="rate"):
        grid.raster("giam", stat="rate")


# ---- validation ---------------------------------------------------------------------------------

def test_unknown_layer_is_named() -> None:
    grid = new_grid()
    with pytest.raises(GridError, match="'height'"):
        grid.add_stats("height", np.zeros(1), np.zeros(1), np.zeros(1), t=0.0)
    with pytest.raises(ValueError, match="'slip'"):
        grid.add_stats("slip", np.zeros(1), np.zeros(1), np.zeros(1), t=0.0)


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda g: g.add_stats("cot", np.zeros(2), np.zeros(3), np.zeros(2), t=0.0), "lengths differ"),
        (lambda g: g.add_stats("cot", np.zeros(2), np.zeros(2), np.zeros(1), t=0.0), "lengths differ"),
        (lambda g: g.add_stats("cot", np.zeros((2, 2)), np.zeros(2), np.zeros(2), t=0.0), "1-D"),
        (lambda g: g.add_stats("cot", np.zeros(1), np.zeros(1), np.zeros(1), t=math.nan), "finite mission"),
        (lambda g: g.add_stats("cot", np.zeros(1), np.zeros(1), np.array(["a"]), t=0.0), "numeric"),
        (lambda g: g.add_slip(ZERO, ZERO, np.array([-1]), np.array([0]), t=0.0), "footholds must be >= 0"),
        (lambda g: g.add_slip(ZERO, ZERO, np.array([1]), np.array([0.5]), t=0.0), "events must be integer"),
        (lambda g: g.add_slip(np.zeros(2), np.zeros(2), np.array([1]), np.array([0]), t=0.0), "lengths"),
    ],
)
def test_bad_calls_raise_a_named_error(call, match: str) -> None:
    grid = new_grid()
    with pytest.raises(GridError, match=match):
        call(grid)
    assert grid.tiles() == []


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"mission": "bad mission"}, "mission"),
        ({"agent": ""}, "agent"),
        ({"epoch": -1}, "epoch"),
        ({"res_m": 0.0}, "res_m"),
        ({"gia_support": "both"}, "gia_support"),
    ],
)
def test_bad_construction_raises(kwargs: dict, match: str) -> None:
    args = {"mission": "m", "agent": "a", "epoch": 1, **kwargs}
    with pytest.raises(GridError, match=match):
        LocalGrid(**args)


def test_non_finite_and_out_of_range_entries_are_skipped_and_counted() -> None:
    grid = new_grid()
    x = np.array([0.1, np.nan, 0.1, 0.1, 1e9, 0.1])
    y = np.array([0.1, 0.1, np.inf, 0.1, 0.1, 0.1])
    v = np.array([1.0, 1.0, 1.0, np.nan, 1.0, 1e300])
    grid.add_stats("elevation", x, y, v, t=0.0)
    assert grid.counters["skipped_nonfinite"] == 3
    assert grid.counters["skipped_out_of_range"] == 2
    assert grid.counters["observations"] == 1
    (delta,) = grid.take_deltas()
    assert delta.layers["elevation"].n.tolist() == [1]
    grid.add_slip(np.array([np.nan]), np.array([0.0]), np.array([1]), np.array([1]), t=0.0)
    assert grid.counters["skipped_nonfinite"] == 4 and grid.take_deltas() == []


def test_grid_imports_no_transport_or_simulator() -> None:
    code = (
        "import sys, agent.grid, schemas.raster\n"
        "bad = [m for m in ('zenoh', 'fastapi', 'mujoco', 'pinocchio', 'sqlite3') if m in sys.modules]\n"
        "assert not bad, bad\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
