"""The batched decoder's typed read of the canonical tile body (schemas/wire/canonical.py) against
``decode_as`` on what a dict-based read cannot express: repeated keys, and bytes that msgpack types
differently (str, ext, bin where a map belongs). Both must decide alike, with the same values."""

from __future__ import annotations

from typing import Any

import msgpack
import numpy as np
import pytest

from schemas import codec
from schemas.cellstats import CellStats
from schemas.errors import WireError
from schemas.messages import StatsLayer, TileDelta
from schemas.wire.canonical import TILE_BODY


def delta(seq: int = 1) -> TileDelta:
    k = np.array([1, 5, 900])
    mean = np.array([0.5, -1.0, 2.0])
    layer = StatsLayer.from_cellstats(k, CellStats(np.array([1, 2, 3]), mean, np.array([0.0, 0.5, 1.0]),
                                                   mean - 1, mean + 1))
    return TileDelta(mission="m", agent="a", epoch=3, tile=(1, -2), res=0.25, seq=seq, t=4.0,
                     layers={"elevation": layer})


def pairs(body: dict[str, Any]) -> list[tuple[str, Any]]:
    return list(body.items())


def packed_map(items: list[tuple[str, Any]]) -> bytes:
    """A msgpack map of these items in this order (repeats allowed, which a dict cannot hold)."""
    out = bytearray(msgpack.packb({}))  # fixmap header of 0 entries, patched below
    assert len(items) < 16
    out[0] = 0x80 | len(items)
    for key, value in items:
        out += msgpack.packb(key, use_bin_type=True) + msgpack.packb(value, use_bin_type=True)
    return bytes(out)


def decide(payload: bytes) -> Any:
    try:
        return codec.decode_as(payload, TileDelta)
    except WireError as err:
        return err


def assert_batch_agrees(payload: bytes) -> None:
    want = decide(payload)
    batch = codec.decode_tile_batch([payload], TileDelta)
    if isinstance(want, WireError):
        ((_, got),) = batch.errors
        assert (got.reason, got.field, str(got)) == (want.reason, want.field, str(want))
        return
    assert not batch.errors and batch.index == [0]
    assert (batch.mission[0], batch.agent[0], batch.epoch[0], batch.tile[0], batch.seq[0], batch.t[0],
            batch.res[0]) == (want.mission, want.agent, want.epoch, tuple(want.tile), want.seq, want.t, want.res)
    seg = batch.layers["elevation"].segment(0)
    assert seg is not None
    for field in StatsLayer.DTYPES:
        np.testing.assert_array_equal(seg[field], getattr(want.layers["elevation"], field))


def test_the_canonical_body_takes_the_fast_path() -> None:
    payload = codec.encode(delta())
    TILE_BODY.decode(payload)  # no exception: the typed read accepts what encode writes
    batch = codec.decode_tile_batch([payload], TileDelta)
    assert batch.slow == [] and batch.index == [0]
    assert_batch_agrees(payload)


@pytest.mark.parametrize("key", ["seq", "t", "mission", "epoch"])
def test_a_repeated_header_key_keeps_its_last_value_in_both(key: str) -> None:
    body = msgpack.unpackb(codec.encode(delta()), raw=False)
    items = pairs(body)
    replacement = {"seq": 7, "t": 9.5, "mission": "other", "epoch": 4}[key]
    items.append((key, replacement))
    assert_batch_agrees(packed_map(items))


def test_a_repeated_layer_keeps_its_last_value_in_both() -> None:
    body = msgpack.unpackb(codec.encode(delta()), raw=False)
    other = msgpack.unpackb(codec.encode(delta()), raw=False)["layers"]["elevation"]
    other["mean"] = np.array([3.0, 4.0, 5.0]).tobytes()
    raw_layers = packed_map([("elevation", body["layers"]["elevation"]), ("elevation", other)])
    items = [(k, v) for k, v in pairs(body) if k != "layers"]
    head = bytearray(packed_map(items))  # the layers map is spliced in raw: a dict cannot hold the repeat
    head[0] = 0x80 | (len(items) + 1)
    assert_batch_agrees(bytes(head) + msgpack.packb("layers") + raw_layers)


@pytest.mark.parametrize("value", [
    "text", msgpack.ExtType(1, b"\x01\x00"), [1, 5, 900], {"k": b"\x01\x00"}, None, 5,
])
def test_a_layer_field_that_is_not_bin_is_judged_by_the_codec(value: Any) -> None:
    body = msgpack.unpackb(codec.encode(delta()), raw=False)
    body["layers"]["elevation"]["k"] = value
    payload = msgpack.packb(body, use_bin_type=True)
    assert_batch_agrees(payload)
    assert codec.decode_tile_batch([payload], TileDelta).slow == [0]


@pytest.mark.parametrize(("key", "value"), [("res", 1), ("t", 4), ("epoch", True), ("seq", 2.0), ("tile", [1])])
def test_a_value_of_another_msgpack_type_is_judged_by_the_codec(key: str, value: Any) -> None:
    body = msgpack.unpackb(codec.encode(delta()), raw=False)
    body[key] = value
    payload = msgpack.packb(body, use_bin_type=True)
    assert_batch_agrees(payload)
    assert codec.decode_tile_batch([payload], TileDelta).slow == [0]


def test_trailing_bytes_and_truncation_are_judged_by_the_codec() -> None:
    payload = codec.encode(delta())
    for bad in (payload + b"\x00", payload[:-1], payload[: len(payload) // 2]):
        assert_batch_agrees(bad)
