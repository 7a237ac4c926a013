"""TileData: sparse messages merge into dense tiles exactly; read-outs mark unknown cells NaN."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from schemas import codec
from schemas.cellstats import CellStats
from schemas.geometry import CELLS_PER_TILE
from schemas.limits import STATS_LAYERS
from schemas.messages import TileDelta, TileState
from schemas.testing import assert_tile_close
from schemas.tile import TileData


def random_tile(rng: np.random.Generator, cells: int = 40) -> TileData:
    """A tile with some cells known per layer; values float32-exact, as they come off the wire."""
    tile = TileData()
    for name in STATS_LAYERS:
        k = rng.choice(CELLS_PER_TILE, cells, replace=True)
        values = rng.normal(size=cells).astype(np.float32).astype(np.float64)
        tile.stats[name] = CellStats.from_samples(k, values, CELLS_PER_TILE)
    k = rng.choice(CELLS_PER_TILE, cells, replace=False)
    tile.footholds[k] = rng.integers(0, 5, cells)
    tile.events[k] = rng.integers(0, 3, cells)
    return tile


def to_message(tile: TileData, cls: type[TileDelta] | type[TileState] = TileDelta, seq: int = 1) -> TileDelta:
    layers, slip = tile.sparse_layers()
    return cls(mission="m", agent="a", epoch=1, tile=(-1, 2), res=0.25, seq=seq, t=1.0, layers=layers, slip=slip)


def assert_tiles_close(a: TileData, b: TileData) -> None:
    assert_tile_close(a, b)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 5))
def test_merging_deltas_equals_the_dense_merge(seed: int, count: int) -> None:
    rng = np.random.default_rng(seed)
    parts = [random_tile(rng, int(rng.integers(1, 60))) for _ in range(count)]
    dense = TileData()
    for part in parts:
        dense.merge(part)
    from_wire = TileData()
    for seq, part in enumerate(parts, start=1):
        from_wire.merge_message(codec.decode(codec.encode(to_message(part, seq=seq))))
    assert_tiles_close(from_wire, dense)


def test_sparse_layers_round_trip_through_the_codec() -> None:
    tile = random_tile(np.random.default_rng(3))
    state = codec.decode(codec.encode(to_message(tile, TileState, seq=4)))
    assert isinstance(state, TileState)
    back = TileData.from_message(state)
    assert_tiles_close(back, tile)
    for name in STATS_LAYERS:  # the sparse form carries exactly the known cells
        np.testing.assert_array_equal(state.layers[name].k, np.flatnonzero(tile.stats[name].n > 0))
    assert state.cell_count() == sum(int((s.n > 0).sum()) for s in tile.stats.values()) + int(
        ((tile.footholds > 0) | (tile.events > 0)).sum()
    )


def test_empty_tile_has_no_sparse_layers() -> None:
    tile = TileData()
    assert tile.is_empty() and not tile.known().any()
    assert tile.sparse_layers() == ({}, None)
    tile.events[5] = 1  # an event alone makes a cell known in slip
    layers, slip = tile.sparse_layers()
    assert layers == {} and slip is not None and slip.k.tolist() == [5]
    assert not tile.is_empty()


def test_merge_message_accumulates_and_copy_is_deep() -> None:
    tile = random_tile(np.random.default_rng(5))
    copy = tile.copy()
    msg = to_message(tile)
    tile.merge_message(msg)
    assert_tiles_close(copy, random_tile(np.random.default_rng(5)))  # the copy did not move
    np.testing.assert_array_equal(tile.footholds, 2 * copy.footholds)
    np.testing.assert_array_equal(tile.stats["cot"].n, 2 * copy.stats["cot"].n)


def test_stat_read_outs() -> None:
    tile = TileData()
    tile.stats["elevation"] = CellStats.from_samples([3, 3, 7], [1.0, 2.0, 5.0], CELLS_PER_TILE)
    tile.footholds[[3, 9]] = [4, 2]
    tile.events[[3, 10]] = [1, 1]
    mean = tile.stat("elevation", "mean")
    assert mean.shape == (CELLS_PER_TILE,)
    assert (mean[3], mean[7]) == (1.5, 5.0) and np.isnan(mean[0])
    assert tile.stat("elevation", "n")[3] == 2.0
    std = tile.stat("elevation", "std")
    assert std[3] == pytest.approx(np.std([1.0, 2.0], ddof=1)) and np.isnan(std[7])
    assert np.isnan(tile.stat("cot", "mean")).all()
    rate = tile.stat("slip", "rate")
    assert (rate[3], rate[9]) == (0.25, 0.0) and np.isnan(rate[0]) and np.isnan(rate[10])
    assert tile.stat("slip", "events")[10] == 1.0
    assert tile.known()[[3, 7, 9, 10]].all() and tile.known().sum() == 4
    for layer, stat in [("slip", "mean"), ("elevation", "rate"), ("roughness", "mean")]:
        with pytest.raises(KeyError):
            tile.stat(layer, stat)
