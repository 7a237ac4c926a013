"""Many tile messages at once: the fusion server's batched decoder (``decode_tile_batch``).

The single-message decoder (:mod:`schemas.wire.message`) builds pydantic models; this module turns
thousands of TileDelta payloads into columns without building a model per message, and accepts
exactly what ``decode_as`` accepts: the layers through the same batch checks
(:mod:`schemas.wire.layer_batch`), the headers through the same model validator, and any doubt
through ``decode_as`` itself. ``schemas.codec`` re-exports :func:`decode_tile_batch`,
:class:`TileBatch` and :class:`DecodeArena`.
"""

from __future__ import annotations

import itertools
import operator
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from schemas import limits
from schemas.errors import WireError
from schemas.limits import GiaSupport
from schemas.messages import TileDelta, TileState
from schemas.wire.canonical import LAYERS_STRUCT, TILE_BODY
from schemas.wire.layer_batch import (
    LayerBatch,
    LayerFields,
    LayerShape,
    _bad_segments,
    _cells_ok,
    assemble_layers,
    assemble_struct_layers,
    group_by_shape,
    layer_shape,
    segment_offsets,
    struct_scan,
)
from schemas.wire.layers import layer_bins
from schemas.wire.message import decode_as

__all__ = ["DecodeArena", "LayerBatch", "TileBatch", "decode_tile_batch"]


# ---- many tile messages at once: the fusion server's hot path --------------------------------------
#
# ``decode`` builds pydantic models (tens of µs a delta); the fusion server takes tens of thousands of
# deltas a second, so it decodes them here straight into columns. A payload takes the fast path only
# in its canonical form (what ``encode`` writes: every field present, exact Python types), read in one
# C call per payload by the typed Structs of schemas.wire.canonical (no dict, no key string); its header
# is judged by the model itself (each distinct header validated once and remembered, seq and t by
# their extremes over the batch), its layers by the batch checks of schemas.wire.layer_batch. Any doubt,
# whatever it is, sends the payload through ``decode_as``, which accepts it (its values then join the columns) or
# raises the WireError that names the field. So the batch accepts exactly what ``decode_as`` accepts.

_ROW_FIELDS = ("v", "kind", "mission", "agent", "epoch", "tile", "res", "T", "seq", "t", "gia_support",
               "layers")
_ROW = operator.attrgetter(*_ROW_FIELDS)
_ROW_TYPES = (int, str, str, str, int, tuple, float, int, int, float, str, LAYERS_STRUCT)
_V, _KIND, _MISSION, _AGENT, _EPOCH, _TILE, _RES, _T, _SEQ, _TIME, _GIA, _LAYERS = range(len(_ROW_FIELDS))
_HEADER_CACHE: dict[tuple[Any, ...], bool] = {}
"""The model's verdicts on ``(cls, mission, agent, epoch, tile, res, T, gia_support)`` of exact types:
a pure function, so a header seen once (every delta of a contribution shares it) is never validated
again. Cleared when full."""
_HEADER_CACHE_MAX = 1 << 16
Scan = tuple[LayerShape, tuple[LayerFields, ...]]
TileCls = type[TileDelta] | type[TileState]


@dataclass(frozen=True)
class TileBatch:
    """The accepted payloads of a batch as columns (row ``r`` is payload ``index[r]``, rows in payload
    order) and the rejected ones as ``(payload index, WireError)``."""

    index: list[int]
    mission: list[str]
    agent: list[str]
    epoch: list[int]
    tile: list[tuple[int, int]]
    seq: list[int]
    t: list[float]
    res: list[float]
    gia_support: list[GiaSupport]
    layers: dict[str, LayerBatch]
    errors: list[tuple[int, WireError]]
    slow: list[int] = field(default_factory=list)
    """Payloads the fast path had a doubt about, judged by ``decode_as`` (accepted or in ``errors``)."""

    def __len__(self) -> int:
        return len(self.index)

    def subset(self, rows: Sequence[int]) -> TileBatch:
        """Only the given rows (renumbered in increasing order); the rejects are kept as they are."""
        picked = sorted(set(rows))
        keep = np.zeros(len(self), bool)
        keep[picked] = True
        renumber = np.cumsum(keep) - 1
        layers = {}
        for name, layer in self.layers.items():
            segments = keep[layer.row]
            if not segments.any():
                continue
            counts = np.diff(layer.offsets)
            cells = np.repeat(segments, counts)
            layers[name] = LayerBatch(renumber[layer.row[segments]], segment_offsets(counts[segments]), layer.k[cells],
                                      {f: a[cells] for f, a in layer.fields.items()})

        def pick(col: list[Any]) -> list[Any]:
            return [col[r] for r in picked]

        return TileBatch(pick(self.index), pick(self.mission), pick(self.agent), pick(self.epoch),
                         pick(self.tile), pick(self.seq), pick(self.t), pick(self.res), pick(self.gia_support),
                         layers, list(self.errors), list(self.slow))


def _model_accepts(cls: TileCls, header: tuple[Any, ...], seq: Any, t: Any) -> bool:
    mission, agent, epoch, tile, res, big_t, gia = header
    try:
        cls.model_validate({"mission": mission, "agent": agent, "epoch": epoch, "tile": tile, "res": res,
                            "T": big_t, "seq": seq, "t": t, "gia_support": gia})
    except Exception:  # WireError, ValidationError, anything: not for the fast path
        return False
    return True


def _outside(values: Sequence[Any], accepts: Callable[[Any], bool]) -> set[int]:
    """Rows whose value the model refuses, for a field whose valid values form one interval (seq, t):
    walk the sorted distinct values in from both ends until the model accepts one."""
    bad_rows = {r for r, value in enumerate(values) if value != value}  # NaN: for the codec to judge
    ordered = sorted({value for value in values if value == value})
    bad_values = set()
    for side in (ordered, ordered[::-1]):
        for value in side:
            if accepts(value):
                break
            bad_values.add(value)
    return bad_rows | {r for r, value in enumerate(values) if value in bad_values}


def _header_doubts(rows: Sequence[tuple[Any, ...]], cls: TileCls, cols: Sequence[Sequence[Any]]) -> set[int]:
    """Rows whose header the fast path cannot vouch for (the codec will judge them); ``cols`` are
    the rows' columns (``zip(*rows)``).

    Relies on the model checking seq and t each on its own (an interval each, whatever the other
    fields): then a batch whose extremes pass, under a header that passes, passes everywhere.
    """
    bad: set[int] = set()
    for col, typ in zip(cols, _ROW_TYPES, strict=True):
        if not set(map(type, col)) <= {typ}:
            bad.update(r for r, value in enumerate(col) if type(value) is not typ)
    if cols[_V].count(limits.SCHEMA_VERSION) + cols[_KIND].count(cls.KIND) != 2 * len(rows):
        bad.update(r for r, row in enumerate(rows) if row[_V] != limits.SCHEMA_VERSION or row[_KIND] != cls.KIND)
    tiles = cols[_TILE]
    if bad or not (set(map(len, tiles)) == {2} and set(map(type, itertools.chain.from_iterable(tiles))) <= {int}):
        bad.update(r for r, tile in enumerate(tiles)
                   if type(tile) is not tuple or len(tile) != 2 or type(tile[0]) is not int or type(tile[1]) is not int)
    headers = list(zip(cols[_MISSION], cols[_AGENT], cols[_EPOCH], tiles, cols[_RES], cols[_T], cols[_GIA],
                       strict=True))
    verdicts: dict[tuple[Any, ...], bool] = {}
    distinct = set(headers) if not bad else (header for r, header in enumerate(headers) if r not in bad)
    for header in distinct:  # a bad row may hold unhashable values: without bad rows all are exact types
        if header in verdicts:
            continue
        key = (cls, *header)
        verdict = _HEADER_CACHE.get(key)
        if verdict is None:
            verdict = _model_accepts(cls, header, 1, 0.0)
            if len(_HEADER_CACHE) >= _HEADER_CACHE_MAX:
                _HEADER_CACHE.clear()
            _HEADER_CACHE[key] = verdict
        verdicts[header] = verdict
    if not all(verdicts.values()):
        bad.update([r for r, header in enumerate(headers) if r not in bad and not verdicts[header]])
    good = [r for r in range(len(rows)) if r not in bad] if bad else range(len(rows))
    if not good:
        return bad
    ref = headers[good[0]]
    seqs = [cols[_SEQ][r] for r in good] if bad else cols[_SEQ]
    if not (_model_accepts(cls, ref, min(seqs), 0.0) and _model_accepts(cls, ref, max(seqs), 0.0)):
        bad.update(good[j] for j in _outside(seqs, lambda s: _model_accepts(cls, ref, s, 0.0)))
    times = np.fromiter(cols[_TIME] if len(good) == len(rows) else (cols[_TIME][r] for r in good), np.float64,
                        len(good))
    if not (_model_accepts(cls, ref, 1, float(times.min())) and _model_accepts(cls, ref, 1, float(times.max()))):
        bad.update(good[j] for j in _outside(times.tolist(), lambda t: _model_accepts(cls, ref, 1, t)))
    return bad


def _row_of(msg: TileDelta | TileState) -> tuple[tuple[Any, ...], Scan]:
    """A decoded model in the fast path's row form (a payload the codec accepted after a doubt)."""
    header = (limits.SCHEMA_VERSION, msg.KIND, msg.mission, msg.agent, int(msg.epoch),
              (int(msg.tile[0]), int(msg.tile[1])), float(msg.res), int(msg.T), int(msg.seq), float(msg.t),
              str(msg.gia_support), None)
    layers: list[tuple[str, Any]] = [*msg.layers.items()]
    if msg.slip is not None:
        layers.append((limits.SLIP_LAYER, msg.slip))
    shape = layer_shape(tuple(name for name, _ in layers))
    fields = tuple(layer_bins(layer) for _, layer in layers)
    return header, (shape, fields)


_CHUNK = 256
"""Payloads decoded together before their arrays are joined: small enough that the unpacked bins are
still in the CPU cache when joined (decoding 4096 at once costs ~1.5x as much per payload)."""


class DecodeArena:
    """Reusable memory for the layer arrays of :func:`decode_tile_batch` (arrays decoded with an arena
    are views of it, valid until its next decode): fresh, the ~9 KB of arrays per delta of a large
    batch came from the OS at every batch, two page faults per delta, a sixth of the decode."""

    def __init__(self) -> None:
        self._buffers: dict[tuple[str, str, str], np.ndarray] = {}

    def take(self, name: str, field_name: str, dtype: np.dtype[Any], size: int) -> np.ndarray:
        """``size`` elements (contents undefined) of the buffer of ``(name, field_name, dtype)``."""
        key = (name, field_name, dtype.str)
        buf = self._buffers.get(key)
        if buf is None or buf.shape[0] < size:  # grows by doubling
            buf = self._buffers[key] = np.empty(max(size, 0 if buf is None else 2 * buf.shape[0]), dtype)
        return buf[:size]


def decode_tile_batch(payloads: Sequence[Any], cls: TileCls = TileDelta, arena: DecodeArena | None = None
                      ) -> TileBatch:
    """Decode many ``cls`` payloads into columns. A payload is accepted exactly when
    ``decode_as(payload, cls)`` accepts it, with the same values; else it is listed in ``errors``
    with the WireError ``decode_as`` raises. Raises nothing for bad input. With ``arena`` the layer
    arrays of a batch of more than one chunk live in it (see :class:`DecodeArena`)."""
    if payloads and set(map(type, payloads)) == {bytes}:
        return _decode_walked(payloads, cls, arena)
    return _decode_general(payloads, cls, arena)


def _decode_general(payloads: Sequence[Any], cls: TileCls, arena: DecodeArena | None = None) -> TileBatch:
    """:func:`decode_tile_batch` without the compiled walk: the typed read of each canonical body, the
    batch checks, ``decode_as`` for any doubt."""
    if len(payloads) <= _CHUNK:
        return _decode_chunk(payloads, cls)
    return _concat([_decode_chunk(payloads[i:i + _CHUNK], cls) for i in range(0, len(payloads), _CHUNK)], _CHUNK,
                   arena)


def _decode_walked(payloads: Sequence[bytes], cls: TileCls, arena: DecodeArena | None) -> TileBatch:
    """:func:`decode_tile_batch` through the compiled walk (:mod:`schemas.wire.walk`): the layers of
    every payload in canonical form read in one pass and checked by a few numpy calls per layer (the
    batch's, not the payload's), each distinct header judged once by
    the model (through its group's first payload), seq and t by their extremes; the payloads the walk
    does not vouch for go through :func:`_decode_general` and join the rows in payload order."""
    from schemas.wire import walk  # numba: loaded by the one process that decodes batches

    n = len(payloads)
    buf, starts, ends = walk.in_place(payloads)
    ok, seq, t, pos, cells, group, reps = walk.scan(buf, starts, ends)
    ok &= ends - starts <= limits.MAX_TILE_BYTES
    heads: list[tuple[Any, ...] | None] = []
    for i in reps.tolist():
        try:
            heads.append(_ROW(TILE_BODY.decode(payloads[i])))
        except Exception:  # e.g. a string that is not UTF-8: the general path judges the group
            heads.append(None)
    decodable = [g for g, row in enumerate(heads) if row is not None]
    rows = [row for row in heads if row is not None]
    bad = _header_doubts(rows, cls, list(zip(*rows, strict=True))) if rows else set()
    good_group = np.zeros(len(heads), bool)
    good_group[[g for j, g in enumerate(decodable) if j not in bad]] = True
    accept = ok & good_group[np.maximum(group, 0)] if len(heads) else np.zeros(n, bool)
    if accept.any():
        _check_seq_t(accept, seq, t, heads[int(group[int(np.argmax(accept))])], cls)
    while True:
        arrays, _total = walk.gather(buf, accept, pos, cells, None if arena is None else arena.take)
        acc = np.flatnonzero(accept)
        acc_cells = cells[acc]
        layers, bad_rows = _walked_layers(walk.LAYER_NAMES, arrays, acc_cells)
        if not bad_rows:
            break
        accept[acc[bad_rows]] = False  # rare: a layer rule broken; the general path names it
    grp = group[acc]

    def column(c: int) -> list[Any]:
        return _per_row([None if h is None else h[c] for h in heads], grp)

    walked = TileBatch(acc.tolist(), column(_MISSION), column(_AGENT), column(_EPOCH), column(_TILE),
                       seq[acc].tolist(), t[acc].tolist(), column(_RES), column(_GIA), layers, [])
    if acc.shape[0] == n:
        return walked
    doubted = np.flatnonzero(~accept).tolist()
    rest = _decode_general([payloads[i] for i in doubted], cls)
    return _interleave(walked, _renumbered(rest, doubted))


def _walked_layers(names: tuple[str, ...], arrays: dict[str, dict[str, np.ndarray]], cells: np.ndarray
                   ) -> tuple[dict[str, LayerBatch], list[int]]:
    """The gathered layers as LayerBatches (``cells[r, j]``: cells of layer ``names[j]`` in row r), and
    the rows breaking a layer rule (``k`` strictly increasing and < 1024, counts >= 1, floats finite),
    checked over each whole layer in a few numpy calls (:func:`_cells_ok`)."""
    layers: dict[str, LayerBatch] = {}
    bad: set[int] = set()
    for j, name in enumerate(names):
        if name not in arrays:
            continue
        present = np.flatnonzero(cells[:, j])
        fields = dict(arrays[name])
        k = fields.pop("k")
        offsets = segment_offsets(cells[present, j])
        checks = () if name == limits.SLIP_LAYER else tuple(fields[f] for f in ("n", "mean", "m2", "min", "max"))
        if _cells_ok(k, offsets, checks):
            layers[name] = LayerBatch(present, offsets, k, fields)
        else:
            bad.update(present[_bad_segments(k, offsets, checks)].tolist())
    return layers, sorted(bad)


def _per_row(values: list[Any], group: np.ndarray) -> list[Any]:
    """``values[group[r]]`` for every row r (one gather of an object array)."""
    objects = np.empty(len(values), object)
    for j, value in enumerate(values):
        objects[j] = value
    out: list[Any] = objects[group].tolist()
    return out


def _check_seq_t(accept: np.ndarray, seq: np.ndarray, t: np.ndarray, head: tuple[Any, ...] | None,
                 cls: TileCls) -> None:
    """Clear ``accept`` where the model refuses a row's seq or t, judged under one accepted header
    ``head`` by the extremes, as :func:`_header_doubts` does (each is an interval of its own)."""
    assert head is not None
    ref = (head[_MISSION], head[_AGENT], head[_EPOCH], head[_TILE], head[_RES], head[_T], head[_GIA])
    acc = np.flatnonzero(accept)
    seqs, times = seq[acc], t[acc]
    if not (_model_accepts(cls, ref, int(seqs.min()), 0.0) and _model_accepts(cls, ref, int(seqs.max()), 0.0)):
        accept[acc[sorted(_outside(seqs.tolist(), lambda s: _model_accepts(cls, ref, s, 0.0)))]] = False
    if np.isnan(times).any() or not (_model_accepts(cls, ref, 1, float(times.min()))
                                     and _model_accepts(cls, ref, 1, float(times.max()))):
        accept[acc[sorted(_outside(times.tolist(), lambda v: _model_accepts(cls, ref, 1, v)))]] = False


def _renumbered(batch: TileBatch, where: list[int]) -> TileBatch:
    """``batch`` of the payloads ``where`` (its index ``i`` is payload ``where[i]``), in payload numbers."""
    return TileBatch([where[i] for i in batch.index], batch.mission, batch.agent, batch.epoch, batch.tile,
                     batch.seq, batch.t, batch.res, batch.gia_support, batch.layers,
                     [(where[i], err) for i, err in batch.errors], [where[i] for i in batch.slow])


def _interleave(a: TileBatch, b: TileBatch) -> TileBatch:
    """Two batches of disjoint payloads as one, rows in payload order (segments need no order)."""
    index = a.index + b.index
    order = sorted(range(len(index)), key=index.__getitem__)
    new_row = np.empty(len(index), np.int64)
    new_row[order] = np.arange(len(index))

    def col(name: str) -> list[Any]:
        both = getattr(a, name) + getattr(b, name)
        return [both[r] for r in order]

    layers: dict[str, LayerBatch] = {}
    for name in [*a.layers, *(n for n in b.layers if n not in a.layers)]:
        have = [(shift, part.layers[name]) for shift, part in ((0, a), (len(a), b)) if name in part.layers]
        if len(have) == 1:  # one side only (e.g. every doubted payload was rejected): its arrays as they are
            shift, layer = have[0]
            layers[name] = LayerBatch(new_row[layer.row + shift], layer.offsets, layer.k, layer.fields)
            continue
        layers[name] = LayerBatch(
            np.concatenate([new_row[layer.row + shift] for shift, layer in have]),
            segment_offsets(np.concatenate([np.diff(layer.offsets) for _, layer in have])),
            np.concatenate([layer.k for _, layer in have]),
            {f: np.concatenate([layer.fields[f] for _, layer in have]) for f in have[0][1].fields})
    return TileBatch(sorted(index), col("mission"), col("agent"), col("epoch"), col("tile"), col("seq"), col("t"),
                     col("res"), col("gia_support"), layers, sorted(a.errors + b.errors, key=lambda e: e[0]),
                     sorted(a.slow + b.slow))


def _concat(parts: list[TileBatch], step: int, arena: DecodeArena | None = None) -> TileBatch:
    """Batches of consecutive payload chunks (``step`` payloads each) as one batch."""
    def joined(col: str) -> list[Any]:
        return list(itertools.chain.from_iterable(getattr(part, col) for part in parts))

    def stacked(name: str, f: str, arrays: list[np.ndarray]) -> np.ndarray:
        if arena is None:
            return np.concatenate(arrays)
        return np.concatenate(arrays, out=arena.take(name, f, arrays[0].dtype, sum(a.shape[0] for a in arrays)))

    base = np.cumsum([0] + [len(part) for part in parts])
    layers: dict[str, LayerBatch] = {}
    for name in {name for part in parts for name in part.layers}:
        have = [(int(base[c]), part.layers[name]) for c, part in enumerate(parts) if name in part.layers]
        cells = np.concatenate([np.diff(layer.offsets) for _, layer in have])
        layers[name] = LayerBatch(np.concatenate([layer.row + b for b, layer in have]), segment_offsets(cells),
                                  stacked(name, "k", [layer.k for _, layer in have]),
                                  {f: stacked(name, f, [layer.fields[f] for _, layer in have])
                                   for f in have[0][1].fields})
    return TileBatch([i + c * step for c, part in enumerate(parts) for i in part.index], joined("mission"),
                     joined("agent"), joined("epoch"), joined("tile"), joined("seq"), joined("t"), joined("res"),
                     joined("gia_support"), layers,
                     [(i + c * step, err) for c, part in enumerate(parts) for i, err in part.errors],
                     [i + c * step for c, part in enumerate(parts) for i in part.slow])


def _decode_chunk(payloads: Sequence[Any], cls: TileCls) -> TileBatch:
    structs: list[Any] = []
    where: list[int] = []
    doubt: list[int] = []
    decode = TILE_BODY.decode
    for i, payload in enumerate(payloads):
        if type(payload) is not bytes or len(payload) > limits.MAX_TILE_BYTES:
            doubt.append(i)
            continue
        try:
            structs.append(decode(payload))
        except Exception:  # not the canonical form (or not msgpack at all): for the codec to judge
            doubt.append(i)
            continue
        where.append(i)
    rows: list[tuple[Any, ...]] = list(map(_ROW, structs))
    keep = list(range(len(rows)))
    columns = list(zip(*rows, strict=True))
    bad = _header_doubts(rows, cls, columns) if rows else set()
    layer_col = list(columns[_LAYERS]) if rows else []
    while True:
        if bad:
            doubt += [where[r] for r in bad]
            keep = [r for r in keep if r not in bad]
        layers, bad_kept = assemble_struct_layers([layer_col[r] for r in keep] if len(keep) < len(rows)
                                                  else layer_col)
        if not bad_kept:
            break
        bad = {keep[j] for j in bad_kept}
    errors: list[tuple[int, WireError]] = []
    accepted: list[tuple[int, tuple[Any, ...], Scan]] = []
    for i in sorted(doubt):
        try:
            accepted.append((i, *_row_of(decode_as(payloads[i], cls))))
        except WireError as err:
            errors.append((i, err))
    if not doubt:  # every payload took the fast path: the header's columns are the batch's
        cols: list[Any] = [list(col) for col in columns] or [[] for _ in _ROW_FIELDS]
        return TileBatch(where, cols[_MISSION], cols[_AGENT], cols[_EPOCH], cols[_TILE], cols[_SEQ], cols[_TIME],
                         cols[_RES], cols[_GIA], layers, errors, [])
    entries = [(where[r], rows[r], struct_scan(layer_col[r])) for r in keep]
    if accepted:  # in payload order; the codec vouches for these, the checks only pass again
        entries = sorted(entries + accepted, key=operator.itemgetter(0))
        layers, bad_kept = assemble_layers(group_by_shape([e[2] for e in entries]))
        if bad_kept:
            raise AssertionError(f"decode_tile_batch disagrees with decode_as on payloads {sorted(bad_kept)}")
    cols = [list(col) for col in zip(*(e[1] for e in entries), strict=True)] or [[] for _ in _ROW_FIELDS]
    return TileBatch([e[0] for e in entries], cols[_MISSION], cols[_AGENT], cols[_EPOCH], cols[_TILE], cols[_SEQ],
                     cols[_TIME], cols[_RES], cols[_GIA], layers, errors, sorted(doubt))
