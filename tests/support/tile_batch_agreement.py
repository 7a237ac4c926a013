"""The agreement check between ``decode_tile_batch`` and ``codec.decode_as``, shared by the batch
decoder's tests and the compiled walk's: for every payload both accept or both reject (same reason,
field and message), and an accepted payload's columns hold exactly the model's values."""

from __future__ import annotations

from typing import Any

import msgpack
import numpy as np

from schemas import codec, limits
from schemas.cellstats import CellStats
from schemas.errors import WireError
from schemas.messages import SlipLayer, StatsLayer, TileDelta, TileState

TileCls = type[TileDelta] | type[TileState]


def stats_layer(k: list[int], seed: int = 0) -> StatsLayer:
    rng = np.random.default_rng(seed)
    mean = rng.normal(size=len(k))
    return StatsLayer.from_cellstats(np.asarray(k), CellStats(rng.integers(1, 9, len(k)), mean, rng.random(len(k)),
                                                              mean - 1.0, mean + 1.0))


def slip_layer(k: list[int]) -> SlipLayer:
    return SlipLayer(k=np.asarray(k, "<u2"), footholds=np.arange(1, len(k) + 1, dtype="<u4"),
                     events=(np.arange(len(k)) % 2).astype("<u4"))


def make_delta(cls: TileCls = TileDelta, **over: Any) -> Any:
    fields: dict[str, Any] = {
        "mission": "m", "agent": "a", "epoch": 11, "tile": (0, 0), "res": 0.25, "seq": 1, "t": 1.0,
        "layers": {"elevation": stats_layer([1, 5, 900]), "cot": stats_layer([3], 1)},
        "slip": slip_layer([1, 5, 900]),
    }
    fields.update(over)
    return cls(**fields)


def body_of(msg: Any) -> dict[str, Any]:
    return msgpack.unpackb(codec.encode(msg), raw=False)


def pack(body: Any) -> bytes:
    return msgpack.packb(body, use_bin_type=True)


def reference(payload: Any, cls: TileCls) -> Any:
    try:
        return codec.decode_as(payload, cls)
    except WireError as err:
        return err


def assert_agrees(payloads: list[Any], cls: TileCls = TileDelta, arena: codec.DecodeArena | None = None
                  ) -> codec.TileBatch:
    """The batch decides every payload as decode_as does, with the same values or the same error."""
    batch = codec.decode_tile_batch(payloads, cls, arena)
    errors = dict(batch.errors)
    assert batch.index == sorted(batch.index)
    assert set(batch.index).isdisjoint(errors) and set(batch.index) | set(errors) == set(range(len(payloads)))
    rows = {i: r for r, i in enumerate(batch.index)}
    for i, payload in enumerate(payloads):
        want = reference(payload, cls)
        if isinstance(want, WireError):
            assert i in errors, f"payload {i}: the batch accepted what decode_as rejects ({want})"
            got = errors[i]
            assert (got.reason, got.field, str(got)) == (want.reason, want.field, str(want))
            continue
        assert i in rows, f"payload {i}: the batch rejected what decode_as accepts ({errors.get(i)})"
        r = rows[i]
        assert (batch.mission[r], batch.agent[r], batch.epoch[r], batch.tile[r], batch.seq[r], batch.t[r],
                batch.res[r], batch.gia_support[r]) == (want.mission, want.agent, want.epoch, tuple(want.tile),
                                                        want.seq, want.t, want.res, want.gia_support)
        for name in limits.LAYERS:
            layer = want.slip if name == limits.SLIP_LAYER else want.layers.get(name)
            seg = batch.layers[name].segment(r) if name in batch.layers else None
            if layer is None:
                assert seg is None
                continue
            assert seg is not None
            for field in type(layer).DTYPES:
                np.testing.assert_array_equal(seg[field], getattr(layer, field))
                assert seg[field].dtype == getattr(layer, field).dtype
    return batch


# ---- the mutation table (moved here from the ingest tests, which keep their own at ingest level) ---
