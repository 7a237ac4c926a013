"""A compiled walk of canonical tile bodies (numba): many payloads' layers read and checked in one pass.

The batched decoder's per-payload cost was structural: msgspec builds ~30 ``bytes`` objects per delta
(one per layer field), then Python joins them per field and numpy checks them. This walk reads every
payload of a batch straight from its bytes, where it lies (:func:`in_place`), in two compiled passes:

1. :func:`scan` checks each payload's *canonical* form — what ``encode`` writes: a 12-entry map with
   the keys in encode's order, ``seq`` an integer, ``t`` a float64, ``layers`` a map of distinct known
   layer names, each a map of exactly its fields in DTYPES order, each a ``bin`` as long as its cells
   (1..1024) need. (The layer rules on the values — ``k`` strictly increasing and < 1024, counts
   >= 1, floats finite — are the caller's, over the gathered arrays: numpy does them faster than a
   walk over unaligned bytes.) It returns seq and t, where each layer's fields sit, and a group per distinct *header*
   (the bytes of every field but seq, t and the layers, compared byte for byte: the deltas of one
   contribution share it), so the caller judges one header per group with the model.
2. :func:`gather` copies the layer fields of the payloads the caller accepted into one buffer, layer
   by layer in payload order (views of it in wire dtypes are the batch's arrays).

The walk only ever *accepts*: a payload it does not vouch for (anything not in that exact form, any
rule broken) goes back to the decoder's general path, which judges it as ``decode_as`` does. Loaded
only by the process that decodes batches (the fusion server): numba is not imported by ``schemas``
itself. Compiled at first use and cached next to this module (``cache=True``).
"""

from __future__ import annotations

import ctypes
import sys
from collections.abc import Callable, Sequence
from typing import Any

import msgpack
import numpy as np
from numba import njit

from schemas import limits
from schemas.messages import SlipLayer, StatsLayer

__all__ = ["LAYER_NAMES", "TOP_KEYS", "WIDTHS", "gather", "in_place", "joined", "scan"]

TOP_KEYS = ("v", "kind", "mission", "agent", "epoch", "tile", "res", "T", "seq", "t", "gia_support", "layers")
"""The canonical body's keys in encode's order (:func:`schemas.wire.envelope.pack`, ``encode_tile``)."""
LAYER_NAMES = limits.LAYERS
_FIELDS = {name: tuple((SlipLayer if name == limits.SLIP_LAYER else StatsLayer).DTYPES) for name in LAYER_NAMES}
_MAX_FIELDS = max(len(f) for f in _FIELDS.values())
WIDTHS = np.zeros((len(LAYER_NAMES), _MAX_FIELDS), np.int64)
"""Bytes per cell of each layer's fields (DTYPES order, ``k`` first; 0 past the last field)."""
for _l, _name in enumerate(LAYER_NAMES):
    for _f, _dtype in enumerate((SlipLayer if _name == limits.SLIP_LAYER else StatsLayer).DTYPES.values()):
        WIDTHS[_l, _f] = np.dtype(_dtype).itemsize
_DTYPES = {name: tuple((f, np.dtype(d)) for f, d in
                       (SlipLayer if name == limits.SLIP_LAYER else StatsLayer).DTYPES.items())
           for name in LAYER_NAMES}
_NFIELDS = np.array([len(_FIELDS[name]) for name in LAYER_NAMES], np.int64)
_SLIP = LAYER_NAMES.index(limits.SLIP_LAYER)


def _tokens(words: tuple[str, ...] | list[str]) -> tuple[np.ndarray, np.ndarray]:
    """The msgpack bytes of each string, concatenated, and their offsets."""
    packed = [msgpack.packb(w, use_bin_type=True) for w in words]
    offsets = np.zeros(len(packed) + 1, np.int64)
    offsets[1:] = np.cumsum([len(p) for p in packed])
    return np.frombuffer(b"".join(packed), np.uint8).copy(), offsets


_TOP, _TOP_OFF = _tokens(TOP_KEYS)
_NAMES, _NAMES_OFF = _tokens(LAYER_NAMES)
_FIELD_TOKENS, _FIELD_OFF = _tokens([f for name in LAYER_NAMES for f in _FIELDS[name]])
_FIELD_BASE = np.zeros(len(LAYER_NAMES), np.int64)
_FIELD_BASE[1:] = np.cumsum(_NFIELDS)[:-1]
_SEQ, _TIME, _GIA, _LAYERS = (TOP_KEYS.index(k) for k in ("seq", "t", "gia_support", "layers"))
_MAX_CELLS = limits.MAX_CELLS_PER_LAYER


# ---- msgpack items (positions in ``buf``; a return of -1 = not in the expected form) -----------------

@njit(cache=True, inline="always")
def _match(buf: Any, p: Any, end: Any, tokens: Any, lo: Any, hi: Any) -> Any:  # pragma: no cover
    """``p`` past the token ``tokens[lo:hi]`` if it is there, else -1."""
    if p + hi - lo > end:
        return -1
    for j in range(hi - lo):
        if buf[p + j] != tokens[lo + j]:
            return -1
    return p + hi - lo


@njit(cache=True, inline="always")
def _be(buf: Any, p: Any, size: Any) -> Any:  # pragma: no cover
    """An unsigned big-endian integer of ``size`` bytes (<= 7, or 8 below 2**63)."""
    v = np.int64(0)
    for j in range(size):
        v = (v << 8) | np.int64(buf[p + j])
    return v


@njit(cache=True)
def _int(buf: Any, p: Any, end: Any) -> Any:  # pragma: no cover
    """``(position after, value)`` of a msgpack integer (any width, value within int64), or (-1, 0)."""
    if p >= end:
        return -1, 0
    b = np.int64(buf[p])
    if b <= 0x7F:
        return p + 1, b
    if b >= 0xE0:
        return p + 1, b - 256
    if 0xCC <= b <= 0xCF:  # uint 8/16/32/64
        size = 1 << (b - 0xCC)
        if p + 1 + size > end or (size == 8 and buf[p + 1] >= 0x80):
            return -1, 0
        return p + 1 + size, _be(buf, p + 1, size)
    if 0xD0 <= b <= 0xD3:  # int 8/16/32/64 (two's complement)
        size = 1 << (b - 0xD0)
        if p + 1 + size > end:
            return -1, 0
        v = _be(buf, p + 1, size) if size < 8 else 0
        if size == 8:
            for j in range(8):
                v = (v << 8) | np.int64(buf[p + 1 + j])  # wraps into int64: the two's complement value
        elif v >= 1 << (8 * size - 1):
            v -= 1 << (8 * size)
        return p + 1 + size, v
    return -1, 0


@njit(cache=True)
def _str(buf: Any, p: Any, end: Any) -> Any:  # pragma: no cover
    """Position after a msgpack str (any width), or -1."""
    if p >= end:
        return -1
    b = np.int64(buf[p])
    if 0xA0 <= b <= 0xBF:
        q = p + 1 + (b - 0xA0)
    elif 0xD9 <= b <= 0xDB:
        size = 1 << (b - 0xD9)
        if p + 1 + size > end:
            return -1
        q = p + 1 + size + _be(buf, p + 1, size)
    else:
        return -1
    return q if q <= end else -1


@njit(cache=True)
def _bin(buf: Any, p: Any, end: Any) -> Any:  # pragma: no cover
    """``(data start, data length)`` of a msgpack bin, or (-1, 0)."""
    if p >= end:
        return -1, 0
    b = np.int64(buf[p])
    if not 0xC4 <= b <= 0xC6:
        return -1, 0
    size = 1 << (b - 0xC4)
    if p + 1 + size > end:
        return -1, 0
    length = _be(buf, p + 1, size)
    if p + 1 + size + length > end:
        return -1, 0
    return p + 1 + size, length


@njit(cache=True)
def _f8(buf: Any, p: Any, tmp: Any) -> Any:  # pragma: no cover
    """The big-endian float64 at ``p`` (msgpack's), through a one-element scratch array."""
    v = np.uint64(0)
    for j in range(8):
        v = (v << np.uint64(8)) | np.uint64(buf[p + j])
    tmp[0] = v
    return tmp.view(np.float64)[0]


@njit(cache=True)
def _layers(buf: Any, p: Any, end: Any, i: Any, pos: Any, cells: Any, names: Any, names_off: Any,
            fields: Any, fields_off: Any, field_base: Any, nfields: Any, widths: Any) -> Any:  # pragma: no cover
    """Walk a ``layers`` map into ``pos[i]`` / ``cells[i]``; position after it, or -1."""
    if p >= end:
        return -1
    b = np.int64(buf[p])
    if not 0x80 <= b <= 0x80 + names_off.shape[0] - 1:
        return -1
    p += 1
    for _ in range(b - 0x80):
        found = -1
        for name in range(names_off.shape[0] - 1):
            q = _match(buf, p, end, names, names_off[name], names_off[name + 1])
            if q >= 0:
                found = name
                p = q
                break
        if found < 0 or cells[i, found] != 0:  # unknown or repeated layer
            return -1
        nf = nfields[found]
        if p >= end or buf[p] != 0x80 + nf:
            return -1
        p += 1
        n_cells = -1
        for f in range(nf):
            t = field_base[found] + f
            p = _match(buf, p, end, fields, fields_off[t], fields_off[t + 1])
            if p < 0:
                return -1
            start, length = _bin(buf, p, end)
            if start < 0:
                return -1
            if f == 0:
                if length & 1:
                    return -1
                n_cells = length >> 1
                if n_cells < 1 or n_cells > _MAX_CELLS:
                    return -1
            elif length != n_cells * widths[found, f]:
                return -1
            pos[i, found, f] = start
            p = start + length
        cells[i, found] = n_cells
    return p


@njit(cache=True)
def _scan(buf: Any, starts: Any, ends: Any, top: Any, top_off: Any, names: Any, names_off: Any, fields: Any,
          fields_off: Any, field_base: Any, nfields: Any, widths: Any) -> Any:  # pragma: no cover
    n = starts.shape[0]
    n_layers = names_off.shape[0] - 1
    ok = np.zeros(n, np.bool_)
    seq = np.zeros(n, np.int64)
    t = np.zeros(n, np.float64)
    spans = np.zeros((n, 4), np.int64)  # header bytes: [0, 1) and [2, 3)
    pos = np.zeros((n, n_layers, widths.shape[1]), np.int64)
    cells = np.zeros((n, n_layers), np.int64)
    tmp = np.zeros(1, np.uint64)
    n_keys = top_off.shape[0] - 1
    for i in range(n):
        p, end = starts[i], ends[i]
        if p >= end or buf[p] != 0x80 + n_keys:
            continue
        p += 1
        spans[i, 0] = p
        for key in range(n_keys):
            if key == _SEQ:
                spans[i, 1] = p
            elif key == _GIA:
                spans[i, 2] = p
            elif key == _LAYERS:
                spans[i, 3] = p
            p = _match(buf, p, end, top, top_off[key], top_off[key + 1])
            if p < 0:
                break
            if key == _SEQ:
                p, value = _int(buf, p, end)
                seq[i] = value
            elif key == _TIME:
                if p + 9 > end or buf[p] != 0xCB:
                    p = -1
                else:
                    t[i] = _f8(buf, p + 1, tmp)
                    p += 9
            elif key == _LAYERS:
                p = _layers(buf, p, end, i, pos, cells, names, names_off, fields, fields_off, field_base,
                            nfields, widths)
            elif key == 5:  # tile: a 2-array of integers
                if p >= end or buf[p] != 0x92:
                    p = -1
                else:
                    p, _ = _int(buf, p + 1, end)
                    if p >= 0:
                        p, _ = _int(buf, p, end)
            elif key == 6:  # res: a float64
                p = p + 9 if p + 9 <= end and buf[p] == 0xCB else -1
            elif key == 1 or key == 2 or key == 3 or key == _GIA:  # kind, mission, agent, gia_support
                p = _str(buf, p, end)
            else:  # v, epoch, T
                p, _ = _int(buf, p, end)
            if p < 0:
                break
        ok[i] = p == end
    group = np.full(n, -1, np.int64)
    reps = _group(buf, spans, ok, group)
    return ok, seq, t, pos, cells, group, reps


@njit(cache=True)
def _group(buf: Any, spans: Any, ok: Any, group: Any) -> Any:  # pragma: no cover
    """``group[i]`` := the group of payload i's header bytes (first-seen order); the first payload of
    each group. Open addressing on an FNV-1a hash, every match confirmed byte for byte."""
    n = ok.shape[0]
    size = 1
    while size < 2 * n + 2:
        size <<= 1
    table = np.full(size, -1, np.int64)
    hashes = np.zeros(n, np.uint64)
    reps = np.zeros(n, np.int64)
    n_groups = 0
    for i in range(n):
        if not ok[i]:
            continue
        h = np.uint64(14695981039346656037)
        for part in (0, 2):
            for p in range(spans[i, part], spans[i, part + 1]):
                h = (h ^ np.uint64(buf[p])) * np.uint64(1099511628211)
        s = np.int64(h & np.uint64(size - 1))
        while True:
            g = table[s]
            if g < 0:
                table[s] = n_groups
                hashes[n_groups] = h
                reps[n_groups] = i
                group[i] = n_groups
                n_groups += 1
                break
            if hashes[g] == h and _same_header(buf, spans, reps[g], i):
                group[i] = g
                break
            s = (s + 1) & (size - 1)
    return reps[:n_groups].copy()


@njit(cache=True)
def _same_header(buf: Any, spans: Any, a: Any, b: Any) -> Any:  # pragma: no cover
    for part in (0, 2):
        la = spans[a, part + 1] - spans[a, part]
        if la != spans[b, part + 1] - spans[b, part]:
            return False
        for j in range(la):
            if buf[spans[a, part] + j] != buf[spans[b, part] + j]:
                return False
    return True


@njit(cache=True, nogil=True)
def _gather(buf: Any, accept: Any, pos: Any, cells: Any, widths: Any, field_base: Any,
            outs: Any) -> Any:  # pragma: no cover
    n, n_layers = cells.shape
    fill = np.zeros(len(outs), np.uint64)
    for i in range(n):
        if not accept[i]:
            continue
        for lay in range(n_layers):
            c = cells[i, lay]
            if c == 0:
                continue
            for f in range(widths.shape[1]):
                length = c * widths[lay, f]
                if length == 0:
                    continue
                slot = field_base[lay] + f
                out = outs[slot]
                o = fill[slot]
                src = np.uint64(pos[i, lay, f])
                for j in range(np.uint64(length)):  # unsigned: no wraparound test, the loop vectorises
                    out[o + j] = buf[src + j]
                fill[slot] = o + np.uint64(length)


def scan(buf: np.ndarray, starts: np.ndarray, ends: np.ndarray) -> tuple[np.ndarray, ...]:
    """Walk payload ``i`` = ``buf[starts[i]:ends[i]]`` for every i (see the module docstring; the
    payloads may lie anywhere in ``buf``, e.g. where :func:`in_place` finds them).

    Returns ``ok`` (bool: the walk vouches for its form and layers), ``seq`` (int64), ``t`` (float64),
    ``pos`` (i, layer, field: where the field's bytes start), ``cells`` (i, layer: 0 = absent),
    ``group`` (i: its header's group, -1 where not ok) and ``reps`` (each group's first payload)."""
    result: tuple[np.ndarray, ...] = _scan(buf, starts, ends, _TOP, _TOP_OFF, _NAMES, _NAMES_OFF, _FIELD_TOKENS,
                                           _FIELD_OFF, _FIELD_BASE, _NFIELDS, WIDTHS)
    return result


def joined(payloads: Sequence[bytes]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(buf, starts, ends)`` of the payloads copied end to end into one new buffer."""
    n = len(payloads)
    bounds = np.zeros(n + 1, np.int64)
    np.cumsum(np.fromiter(map(len, payloads), np.int64, n), out=bounds[1:])
    return np.frombuffer(b"".join(payloads), np.uint8), bounds[:-1], bounds[1:]


class _Span:
    """Read-only memory ``[base, base + size)`` as numpy sees an array (``__array_interface__``)."""

    def __init__(self, base: int, size: int) -> None:
        self.__array_interface__ = {"data": (base, True), "shape": (size,), "typestr": "|u1", "version": 3}


def _bytes_data_offset() -> int | None:
    """Where a ``bytes`` object's data starts, from its address (``id``): CPython's ``PyBytesObject``
    keeps it inline after the header (``__basicsize__`` counts its terminating NUL). Checked on live
    objects; None where that does not hold (another interpreter), so :func:`in_place` joins instead."""
    if sys.implementation.name != "cpython":
        return None
    offset = bytes.__basicsize__ - 1
    probes = [bytes(range(256)) * 4, b"\x93" * 9000]
    return offset if all(ctypes.string_at(id(b) + offset, len(b)) == b for b in probes) else None


_BYTES_DATA_OFFSET = _bytes_data_offset()


def in_place(payloads: Sequence[bytes]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(buf, starts, ends)`` for :func:`scan` and :func:`gather` that read the payloads where they
    are: ``buf`` spans the memory from the lowest payload to the end of the highest, and only the
    payloads' own bytes are ever read. Joining them first (:func:`joined`) copied every byte a second
    time into fresh pages, a tenth of the ingest's time. The payloads must be exact ``bytes`` and stay
    referenced while the arrays are used."""
    if _BYTES_DATA_OFFSET is None or not payloads:
        return joined(payloads)
    n = len(payloads)
    starts = np.fromiter(map(id, payloads), np.int64, n)
    starts += _BYTES_DATA_OFFSET
    ends = starts + np.fromiter(map(len, payloads), np.int64, n)
    base = int(starts.min())
    buf = np.asarray(_Span(base, int(ends.max()) - base))
    starts -= base
    ends -= base
    return buf, starts, ends


def gather(buf: np.ndarray, accept: np.ndarray, pos: np.ndarray, cells: np.ndarray,
           alloc: Callable[[str, str, np.dtype[Any], int], np.ndarray] | None = None
           ) -> tuple[dict[str, dict[str, np.ndarray]], np.ndarray]:
    """The accepted payloads' layer fields, payloads in order: ``({layer: {field: array}}, total)``
    (``total[l]`` cells of layer l; layers no accepted payload has are left out). Each array comes
    from ``alloc(layer, field, dtype, cells)`` when given (e.g. an arena's), else is new."""
    total = cells[accept].sum(axis=0) if accept.any() else np.zeros(cells.shape[1], np.int64)
    arrays: dict[str, dict[str, np.ndarray]] = {}
    outs: list[np.ndarray] = []
    for lay, name in enumerate(LAYER_NAMES):
        size = int(total[lay])
        fields = {}
        for f, dtype in _DTYPES[name]:
            a = alloc(name, f, dtype, size) if alloc is not None else np.empty(size, dtype)
            fields[f] = a
            outs.append(a.view(np.uint8))
        if size:
            arrays[name] = fields
    _gather(buf, accept, pos, cells, WIDTHS, _FIELD_BASE, tuple(outs))
    return arrays, total


def warm() -> None:
    """Compile (or load from the cache) both passes, on one delta with every layer."""
    from schemas.cellstats import CellStats
    from schemas.messages import TileDelta
    from schemas.wire.message import encode

    k = np.array([0, 1], np.int64)
    stats = CellStats(np.ones(2, np.int64), np.zeros(2), np.zeros(2), np.zeros(2), np.zeros(2))
    delta = TileDelta(mission="warm", agent="warm", epoch=1, tile=(0, 0), res=0.25, seq=1, t=0.0,
                      layers={name: StatsLayer.from_cellstats(k, stats) for name in limits.STATS_LAYERS},
                      slip=SlipLayer(k=k.astype("<u2"), footholds=np.ones(2, "<u4"), events=np.zeros(2, "<u4")))
    payload = encode(delta)
    buf, starts, ends = in_place([payload])
    ok, _seq, _t, pos, cells, _group, _reps = scan(buf, starts, ends)
    gather(buf, ok, pos, cells)
