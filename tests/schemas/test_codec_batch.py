"""decode_tile_batch, the fusion server's batched decoder, against codec.decode_as: for every payload,
valid or not, both accept or both reject (same reason, field and message), and an accepted payload's
columns hold exactly the model's values."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from tile_batch_agreement import TileCls, assert_agrees, body_of, make_delta, pack, slip_layer, stats_layer

from schemas import codec, limits
from schemas.messages import SlipLayer, StatsLayer, TileDelta, TileState

FUZZ = settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _set(path: tuple[Any, ...], value: object) -> Callable[[dict[str, Any]], None]:
    def mutate(body: dict[str, Any]) -> None:
        target = body
        for part in path[:-1]:
            target = target[part]
        target[path[-1]] = value
    return mutate


def _del(path: tuple[Any, ...]) -> Callable[[dict[str, Any]], None]:
    def mutate(body: dict[str, Any]) -> None:
        target = body
        for part in path[:-1]:
            target = target[part]
        del target[path[-1]]
    return mutate


def _mutations() -> dict[str, Callable[[dict[str, Any]], None]]:
    elev = ("layers", "elevation")
    out: dict[str, Callable[[dict[str, Any]], None]] = {"none": lambda b: None}
    table: dict[str, list[Any]] = {
        "v": [True, 1.0, 2, "1"], "epoch": [-1, 1.0, "11", True, 2**64 - 1, 0], "seq": [0, 1.5, True, -3, 2**64 - 1],
        "tile": [[0], [0, 0, 0], [0.0, 0], [True, 0], [2**20 + 1, 0], [-(2**20), 2**20]],
        "res": [0.5, 0, 1, float("nan"), float("inf"), -0.25, True], "t": [float("nan"), float("inf"), 3, "1.0", True],
        "T": [31, 32.0, True], "gia_support": ["stance", 1, "x"], "mission": ["other", b"m", "m\n", "m" * 65],
        "agent": ["b", "fused", 5, ""], "kind": ["tile_state", "agent_status", 3], "layers": [[], None, {}],
        "slip": [None], "extra": [1],
    }
    for name, values in table.items():
        for value in values:
            out[f"{name}={value!r}"] = _set((name,), value)
    for name in ("v", "kind", "mission", "agent", "epoch", "tile", "res", "seq", "t", "T", "gia_support", "layers"):
        out[f"del {name}"] = _del((name,))
    out.update({
        "k unsorted": _set((*elev, "k"), np.array([5, 1, 900], "<u2").tobytes()),
        "k repeat": _set((*elev, "k"), np.array([1, 1, 900], "<u2").tobytes()),
        "k 1024": _set((*elev, "k"), np.array([1, 5, 1024], "<u2").tobytes()),
        "k odd bytes": _set((*elev, "k"), b"\x01\x00\x05\x00\x07"),
        "n zero": _set((*elev, "n"), np.array([1, 0, 3], "<u4").tobytes()),
        "mean nan": _set((*elev, "mean"), np.array([0.5, np.nan, 1.0]).tobytes()),
        "m2 inf": _set((*elev, "m2"), np.array([0.5, np.inf, 1.0]).tobytes()),
        "min nan": _set((*elev, "min"), np.array([0.5, np.nan, 1.0], "<f4").tobytes()),
        "max -inf": _set((*elev, "max"), np.array([0.5, -np.inf, 1.0], "<f4").tobytes()),
        "max short": _set((*elev, "max"), np.array([0.5, 1.0], "<f4").tobytes()),
        "n as list": _set((*elev, "n"), [1, 2, 3]),
        "n as str": _set((*elev, "n"), "abcdefghijkl"),
        "extra layer field": _set((*elev, "std"), b""),
        "missing layer field": _del((*elev, "m2")),
        "unknown layer": _set(("layers", "roughness"), {}),
        "bytes layer name": _set(("layers", b"cot"), {}),
        "empty layer": _set(elev, {f: b"" for f in StatsLayer.DTYPES}),
        "slip events short": _set(("layers", "slip", "events"), b"\x00\x00\x00\x00"),
        "slip k unsorted": _set(("layers", "slip", "k"), np.array([900, 5, 1], "<u2").tobytes()),
        "slip k 1024": _set(("layers", "slip", "k"), np.array([1, 5, 1024], "<u2").tobytes()),
        "layer not a map": _set(elev, b"x"),
        "layer as 6 bytes": _set(elev, b"abcdef"),
        "layer as list": _set(elev, [1, 2, 3, 4, 5, 6]),
        "layers reordered": lambda b: b.update(layers=dict(reversed(list(b["layers"].items())))),
        "slip only": lambda b: b.update(layers={"slip": b["layers"]["slip"]}),
        "too many cells": _set(("layers", "giim"), {f: np.resize(np.arange(1025) % 1024 if f == "k" else np.ones(1),
                                                                 1025).astype(d).tobytes()
                                                    for f, d in StatsLayer.DTYPES.items()}),
        "too large": _set(("pad",), b"\0" * limits.MAX_TILE_BYTES),
    })
    return out


MUTATIONS = _mutations()


@pytest.mark.parametrize("cls", [TileDelta, TileState])
def test_every_mutation_is_decided_like_decode_as(cls: TileCls) -> None:
    payloads = []
    for mutate in MUTATIONS.values():
        body = body_of(make_delta(cls))
        mutate(body)
        payloads.append(pack(body))
    batch = assert_agrees(payloads, cls)
    assert 0 < len(batch) < len(payloads)  # both verdicts occur


def test_non_payloads_are_rejected_like_decode_as() -> None:
    assert_agrees([b"", b"\xc1", b"\x93\x01\x02\x03", bytearray(codec.encode(make_delta())),
                   memoryview(codec.encode(make_delta())), 5, "text", None, codec.encode(make_delta())[:-7]])


def test_the_fast_path_takes_canonical_payloads_and_only_doubts_the_others() -> None:
    good = [codec.encode(make_delta(seq=s, tile=(s % 3, -s))) for s in range(1, 9)]
    body = body_of(make_delta(seq=9))
    body["t"] = 9  # valid (an int time), but not the canonical form: the codec decides it
    batch = assert_agrees([*good, pack(body)])
    assert len(batch) == 9 and batch.slow == [8] and not batch.errors


def test_many_chunks_keep_payload_order_and_errors() -> None:
    payloads: list[Any] = []
    for i in range(700):
        body = body_of(make_delta(seq=i + 1, tile=(i % 5, 0), layers={"giam": stats_layer([i % 1000, 1010], i)}))
        if i % 97 == 0:
            body["layers"]["giam"]["mean"] = np.array([0.0, math.nan]).tobytes()
        payloads.append(pack(body))
    batch = assert_agrees(payloads)
    assert [i for i, _ in batch.errors] == [i for i in range(700) if i % 97 == 0]
    assert len(batch.layers["giam"].k) == 2 * len(batch)


def test_an_arena_holds_the_columns_of_many_chunks_and_is_reused() -> None:
    def run(base: int) -> list[Any]:
        out: list[Any] = []
        for i in range(600):
            layers = {"giam": stats_layer([i % 1000, 1010], base + i), "cot": stats_layer([(base + i) % 1000], i)}
            body = body_of(make_delta(seq=base + i + 1, tile=(i % 5, 0), layers=layers))
            if i % 101 == 0:
                body["layers"]["cot"]["n"] = np.array([0], "<u4").tobytes()
            out.append(pack(body))
        return out

    arena = codec.DecodeArena()
    first = assert_agrees(run(0), arena=arena)
    mean = first.layers["giam"].fields["mean"]
    assert np.shares_memory(mean, arena.take("giam", "mean", mean.dtype, 1))
    assert [i for i, _ in first.errors] == [i for i in range(600) if i % 101 == 0]
    second = assert_agrees(run(1000), arena=arena)  # the same buffers again, now with the new values
    assert np.shares_memory(second.layers["giam"].fields["mean"], mean)
    assert second.seq[:2] == [1002, 1003]


def test_subset_keeps_rows_and_their_cells() -> None:
    payloads = [codec.encode(make_delta(seq=s, layers={"cot": stats_layer(list(range(s)), s)})) for s in range(1, 7)]
    batch = codec.decode_tile_batch(payloads)
    part = batch.subset([4, 1])
    assert part.seq == [2, 5]
    seg = part.layers["cot"].segment(1)
    assert seg is not None
    np.testing.assert_array_equal(seg["k"], np.arange(5))
    np.testing.assert_array_equal(seg["mean"], codec.decode(payloads[4]).layers["cot"].mean)


# ---- hypothesis: random valid deltas, randomly mutated, in random batches ---------------------------

msgpack_values = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**63), 2**64 - 1) | st.floats() | st.text(max_size=8)
    | st.binary(max_size=24),
    lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=8), children, max_size=4),
    max_leaves=8,
)
special = st.sampled_from([0, 1, 1023, 1024, 65535, math.nan, math.inf, -math.inf, -0.0, 2**32 - 1])


@st.composite
def layers_of(draw: st.DrawFn) -> tuple[dict[str, StatsLayer], SlipLayer | None]:
    names = draw(st.lists(st.sampled_from(limits.STATS_LAYERS), unique=True, max_size=4))
    cells = st.lists(st.integers(0, 1023), min_size=1, max_size=12, unique=True).map(sorted)
    layers = {name: stats_layer(draw(cells), i) for i, name in enumerate(names)}
    return layers, (slip_layer(draw(cells)) if draw(st.booleans()) else None)


@st.composite
def payloads(draw: st.DrawFn, cls: TileCls) -> Any:
    layers, slip = draw(layers_of())
    msg = make_delta(cls, layers=layers, slip=slip, epoch=draw(st.sampled_from([0, 11, 2**63 - 1, 2**64 - 1])),
                     seq=draw(st.integers(1, 5)), t=draw(st.sampled_from([0.0, -1.5, 1e300])),
                     tile=draw(st.sampled_from([(0, 0), (-3, 7), (2**20, -(2**20))])),
                     gia_support=draw(st.sampled_from(limits.GIA_SUPPORT_POLICIES)))
    body = body_of(msg)
    action = draw(st.sampled_from(["keep", "replace", "delete", "array", "bytes"]))
    if action == "bytes":
        raw = bytearray(pack(body))
        for _ in range(draw(st.integers(1, 3))):
            raw[draw(st.integers(0, len(raw) - 1))] = draw(st.integers(0, 255))
        return bytes(raw[: draw(st.integers(1, len(raw)))])
    if action == "array" and body["layers"]:
        name = draw(st.sampled_from(sorted(body["layers"])))
        field = draw(st.sampled_from(sorted(body["layers"][name])))
        dtype = (SlipLayer if name == "slip" else StatsLayer).DTYPES[field]
        values = np.frombuffer(body["layers"][name][field], dtype).copy()
        value = draw(special)
        if np.dtype(dtype).kind != "f" and not isinstance(value, int):
            value = 0
        values[draw(st.integers(0, values.size - 1))] = np.asarray(value).astype(dtype)
        body["layers"][name][field] = values.tobytes()
    elif action in ("replace", "delete"):
        paths = [(key,) for key in body] + [("layers", n) for n in body["layers"]] + [
            ("layers", n, f) for n in body["layers"] for f in body["layers"][n]]
        path = draw(st.sampled_from(paths))
        parent = body
        for key in path[:-1]:
            parent = parent[key]
        if action == "delete":
            del parent[path[-1]]
        else:
            parent[path[-1]] = draw(msgpack_values | special)
    return pack(body)


@FUZZ
@given(st.sampled_from([TileDelta, TileState]).flatmap(
    lambda cls: st.tuples(st.just(cls), st.lists(payloads(cls), min_size=1, max_size=6))))  # type: ignore[arg-type]
def test_hypothesis_batch_agrees_with_decode_as(case: tuple[TileCls, list[Any]]) -> None:
    cls, batch_payloads = case
    assert_agrees(batch_payloads, cls)
