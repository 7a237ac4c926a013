"""The compiled walk of canonical tile bodies (schemas/wire/walk.py) that decode_tile_batch takes first:
it vouches only for what decode_as accepts, with the same values, whatever bytes it is given; what it
does not vouch for still decodes as decode_as decides (through the general path)."""

from __future__ import annotations

from typing import Any

import msgpack
import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from import_probe import import_probe, top_level
from tile_batch_agreement import assert_agrees, make_delta, slip_layer, stats_layer

from schemas import codec, limits
from schemas.wire import walk

MUTATE = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def scan(payloads: list[bytes]) -> tuple[np.ndarray, ...]:
    return walk.scan(*walk.joined(payloads))


def canonical(seq: int = 1, **over: Any) -> bytes:
    return codec.encode(make_delta(seq=seq, **over))


def test_the_walk_reads_canonical_bodies_and_groups_them_by_header() -> None:
    payloads = [canonical(1), canonical(2, t=7.5), canonical(1, agent="b"), canonical(3, layers={})]
    ok, seq, t, _pos, cells, group, reps = scan(payloads)
    assert ok.all()
    assert seq.tolist() == [1, 2, 1, 3] and t.tolist() == [1.0, 7.5, 1.0, 1.0]
    assert group.tolist() == [0, 0, 1, 0] and reps.tolist() == [0, 2]  # seq, t and layers are not the header
    names = list(walk.LAYER_NAMES)
    assert cells[0, names.index("elevation")] == 3 and cells[0, names.index("cot")] == 1
    assert cells[3, names.index("elevation")] == 0 and cells[3, names.index(limits.SLIP_LAYER)] == 3
    batch = assert_agrees(payloads)
    assert batch.slow == []


def test_payloads_read_in_place_scan_as_when_joined() -> None:
    """in_place reads each payload where it lies (CPython: no copy); the walk sees what it sees in a
    joined buffer: the same verdicts, values and groups, and field positions that hold the same bytes."""
    assert walk._BYTES_DATA_OFFSET is not None  # this interpreter takes the in-place path
    payloads = [canonical(1), canonical(2, t=7.5), b"\x80", canonical(1, agent="b"), canonical(3, layers={})]
    buf, starts, ends = walk.in_place(payloads)
    assert [bytes(buf[s:e]) for s, e in zip(starts, ends, strict=True)] == payloads
    here = walk.scan(buf, starts, ends)
    there = walk.scan(*walk.joined(payloads))
    for name, a, b in zip(("ok", "seq", "t"), here[:3], there[:3], strict=True):
        np.testing.assert_array_equal(a, b, err_msg=name)
    np.testing.assert_array_equal(here[4], there[4])  # cells
    np.testing.assert_array_equal(here[5], there[5])  # group
    ok = here[0]
    arrays_here, _ = walk.gather(buf, ok, here[3], here[4])
    arrays_there, _ = walk.gather(walk.joined(payloads)[0], ok, there[3], there[4])
    assert arrays_here.keys() == arrays_there.keys()
    for name, fields in arrays_here.items():
        for f, a in fields.items():
            np.testing.assert_array_equal(a, arrays_there[name][f], err_msg=f"{name}.{f}")


def test_what_the_walk_does_not_vouch_for_goes_the_general_way() -> None:
    body = msgpack.unpackb(canonical(), raw=False)
    reordered = msgpack.packb(dict(reversed(list(body.items()))), use_bin_type=True)  # valid, not canonical
    int_t = msgpack.packb({**body, "t": 2}, use_bin_type=True)  # t as an integer: valid, not a float64
    layer = msgpack.unpackb(canonical(), raw=False)
    layer["layers"]["elevation"]["k"] = np.array([5, 1, 900], "<u2").tobytes()  # not increasing: rejected
    payloads = [reordered, canonical(2), int_t, msgpack.packb(layer, use_bin_type=True), canonical(3)]
    ok = scan(payloads)[0]
    assert ok.tolist() == [False, True, False, True, True]  # the walk checks the form; numpy the values
    batch = assert_agrees(payloads)
    assert [i for i, _ in batch.errors] == [3]
    assert batch.index == [0, 1, 2, 4]


def with_field(seq: int, key: str, value: Any) -> bytes:
    """A canonical payload (key order kept) with one header field replaced: the walk reads its form."""
    body = msgpack.unpackb(canonical(max(seq, 1)), raw=False)
    body[key] = value
    return msgpack.packb(body, use_bin_type=True)


def test_a_bad_group_header_or_seq_is_judged_by_the_model() -> None:
    payloads = [canonical(1), with_field(0, "seq", 0), with_field(1, "mission", "bad mission"),
                with_field(2, "t", float("nan")), with_field(5, "res", -1.0), canonical(3)]
    assert scan(payloads)[0].all()  # all in canonical form: the model has to refuse them
    batch = assert_agrees(payloads)
    assert batch.index == [0, 5] and [i for i, _ in batch.errors] == [1, 2, 3, 4]


@MUTATE
@given(data=st.data())
def test_any_byte_changed_decides_as_decode_as(data: st.DataObject) -> None:
    """The walk's safety: flip, drop or insert bytes anywhere in canonical payloads; every payload is
    still decided exactly as decode_as decides it (the walk may doubt; it must never accept wrongly)."""
    base = [canonical(1), canonical(2, layers={"giim": stats_layer([0, 1023], 3)}, slip=slip_layer([7]))]
    payloads = []
    for payload in base:
        raw = bytearray(payload)
        for _ in range(data.draw(st.integers(1, 3))):
            at = data.draw(st.integers(0, len(raw) - 1))
            action = data.draw(st.sampled_from(["set", "drop", "insert"]))
            value = data.draw(st.integers(0, 255))
            if action == "set":
                raw[at] = value
            elif action == "drop":
                del raw[at]
            else:
                raw.insert(at, value)
        payloads.append(bytes(raw))
    assert_agrees([*payloads, *base])


@settings(max_examples=60, deadline=None)
@given(n_cells=st.lists(st.integers(0, 40), min_size=5, max_size=5), seq=st.integers(1, 2**40),
       t=st.floats(-1e9, 1e9), epoch=st.integers(0, 2**40))
def test_random_canonical_deltas_take_the_walk(n_cells: list[int], seq: int, t: float, epoch: int) -> None:
    rng = np.random.default_rng(seq % 1000)
    layers = {name: stats_layer(sorted(rng.choice(1024, c, replace=False).tolist()), c)
              for name, c in zip(limits.STATS_LAYERS, n_cells, strict=False) if c}
    slip = slip_layer(sorted(rng.choice(1024, n_cells[-1], replace=False).tolist())) if n_cells[-1] else None
    payload = codec.encode(make_delta(seq=seq, t=t, epoch=epoch, layers=layers, slip=slip))
    assert scan([payload])[0].all()
    assert_agrees([payload, payload])


def test_only_the_walk_loads_numba() -> None:
    """A scout imports schemas.codec: that must not pay for numba (the walk is imported on first use)."""
    _, loaded = import_probe("schemas.codec", "schemas.tile_batch", "schemas.messages")
    assert top_level(loaded, ("numba", "llvmlite")) == []
    _, loaded = import_probe("schemas.wire.walk")
    assert "numba" in top_level(loaded, ("numba",))
