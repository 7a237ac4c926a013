"""Many tile messages at once: the fusion server's batched decoder (``decode_tile_batch``) and the
batch checks of layer arrays it shares with :func:`schemas.codec.decode`.

Moved out of ``schemas/codec.py`` so that each module keeps one job: the codec is the stateless
``encode``/``decode`` of single messages; this module turns thousands of TileDelta payloads into
columns without building a model per message, and accepts exactly what ``codec.decode_as`` accepts
(any doubt goes to it). ``schemas.codec`` re-exports :func:`decode_tile_batch`, :class:`TileBatch` and
:class:`LayerBatch`. The codec imports this module's layer checks, so this module reaches the codec
only at call time (on the doubt path), never at import.
"""

from __future__ import annotations

import itertools
import operator
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import msgpack
import numpy as np

from schemas import limits
from schemas.errors import WireError
from schemas.messages import SlipLayer, StatsLayer, TileDelta, TileState

__all__ = ["DecodeArena", "LayerBatch", "TileBatch", "decode_tile_batch"]


# ---- layer arrays, checked in batches (shared by codec.decode and decode_tile_batch) ---------------
#
# StatsLayer's and SlipLayer's validators check one layer in ~8 numpy calls (~0.5 µs each). The helpers
# below run the same checks over the concatenation of many layers in a handful of calls, whatever
# their number, with every per-layer step a C-level call (map, itemgetter, join). They only ever
# *accept*: at any anomaly the caller hands the message to the per-layer validators, which reject it
# with the field named (tests/schemas/test_codec_batch.py checks that both decide alike).

_U2, _U4, _F8, _F4 = (np.dtype(d) for d in ("<u2", "<u4", "<f8", "<f4"))
_LAYER_FIELDS = {name: tuple((SlipLayer if name == limits.SLIP_LAYER else StatsLayer).DTYPES)
                 for name in limits.LAYERS}
_WIDTHS = {name: np.array([np.dtype(d).itemsize for d in
                           (SlipLayer if name == limits.SLIP_LAYER else StatsLayer).DTYPES.values()], np.int64)
           for name in limits.LAYERS}
# _columns spells out the dtypes (k <u2, n <u4, mean/m2 <f8, min/max <f4; slip: k <u2, footholds/events
# <u4); tests/schemas/test_codec.py pins them.
LayerFields = tuple[Any, ...]
"""One layer's wire fields in DTYPES order (``k`` first); bytes when well-formed."""


class _Shape:
    """The layer names of a tile in wire order, and how to read and size-check their fields."""

    __slots__ = ("getters", "k_of_field", "k_pos", "names", "sizes", "starts", "width", "widths")

    def __init__(self, names: tuple[str, ...]) -> None:
        self.names = names
        self.getters = tuple(operator.itemgetter(*_LAYER_FIELDS[name]) for name in names)
        self.sizes = tuple(len(_LAYER_FIELDS[name]) for name in names)
        self.starts = tuple(itertools.accumulate(self.sizes, initial=0))[:-1]
        self.width = sum(self.sizes)
        self.k_pos = np.array(self.starts, np.int64)
        """Column of each layer's ``k`` in a row's flattened fields."""
        self.k_of_field = np.repeat(np.arange(len(names)), self.sizes)
        """The layer of each flattened field."""
        self.widths = np.concatenate([_WIDTHS[name] for name in names]) if names else np.zeros(0, np.int64)
        """Bytes per cell of each flattened field (``k`` included)."""


_SHAPES: dict[tuple[Any, ...], _Shape] = {}
"""Shapes by layer-name tuple: at most the 325 orderings of distinct known names."""


def _scan_layers(layers: Any) -> tuple[_Shape, tuple[LayerFields, ...]] | None:
    """The fields of every layer of a tile, or None unless it is a map of known layers, each an
    exactly-keyed map (field types and sizes are checked in batch by :func:`_assemble`)."""
    if type(layers) is not dict:
        return None
    names = tuple(layers)
    shape = _SHAPES.get(names)
    if shape is None:
        if not all(type(name) is str and name in _LAYER_FIELDS for name in names):
            return None
        shape = _SHAPES[names] = _Shape(names)
    values = tuple(layers.values())
    try:  # len() and itemgetter raise TypeError for anything but a map (bytes, str, list, None, ...)
        if tuple(map(len, values)) != shape.sizes:
            return None
        return shape, tuple(map(operator.call, shape.getters, values))
    except (KeyError, TypeError):
        return None


def _offsets(cells: np.ndarray) -> np.ndarray:
    out = np.zeros(cells.shape[0] + 1, np.int64)
    np.cumsum(cells, out=out[1:])
    return out


def _columns(columns: Sequence[Sequence[Any]], slip: bool) -> tuple[dict[str, np.ndarray], tuple[np.ndarray, ...]]:
    """Well-formed layers concatenated (``columns[f]`` = field f of every layer): the fields in wire
    dtypes, and what to check: counts (``n``, >= 1), then floats (finite), pairs sharing one buffer."""
    k = np.frombuffer(b"".join(columns[0]), _U2)
    size = k.shape[0]
    if slip:
        u4 = np.frombuffer(b"".join(itertools.chain(columns[1], columns[2])), _U4)
        return {"k": k, "footholds": u4[:size], "events": u4[size:]}, ()
    n = np.frombuffer(b"".join(columns[1]), _U4)
    f8 = np.frombuffer(b"".join(itertools.chain(columns[2], columns[3])), _F8)
    f4 = np.frombuffer(b"".join(itertools.chain(columns[4], columns[5])), _F4)
    fields = {"k": k, "n": n, "mean": f8[:size], "m2": f8[size:], "min": f4[:size], "max": f4[size:]}
    return fields, (n, f8, f4)


def _cells_ok(k: np.ndarray, offsets: np.ndarray, checks: tuple[np.ndarray, ...]) -> bool:
    """Whether every segment ``k[offsets[j]:offsets[j+1]]`` (none empty) is strictly increasing and
    < 1024, every count >= 1 and every float finite: a few numpy calls whatever the segment count."""
    if k.shape[0] == 0:
        return True
    if int(k.max()) >= limits.MAX_CELLS_PER_LAYER:
        return False
    starts = offsets[1:-1]
    steps = np.count_nonzero(k[1:] <= k[:-1])  # counts the segment starts that do not increase too
    if steps and steps != np.count_nonzero(k[starts] <= k[starts - 1]):
        return False
    counts, *floats = checks or (None,)
    if counts is not None and np.count_nonzero(counts) != counts.shape[0]:
        return False
    return all(bool(np.isfinite(values).all()) for values in floats)


def _bad_segments(k: np.ndarray, offsets: np.ndarray, checks: tuple[np.ndarray, ...]) -> list[int]:
    """The segments :func:`_cells_ok` objects to (only called when it does)."""
    bad = k >= limits.MAX_CELLS_PER_LAYER
    bad[1:] |= k[1:] <= k[:-1]
    bad[offsets[:-1]] = k[offsets[:-1]] >= limits.MAX_CELLS_PER_LAYER  # a segment start follows nothing
    if checks:
        counts, *floats = checks
        bad |= counts == 0
        for values in floats:
            bad |= ~np.isfinite(values.reshape(-1, k.shape[0])).all(axis=0)
    return sorted(set((np.searchsorted(offsets, np.flatnonzero(bad), side="right") - 1).tolist()))


@dataclass(frozen=True)
class LayerBatch:
    """One layer of many tiles, concatenated: segment ``j`` (cells ``offsets[j]:offsets[j+1]``, never
    empty) belongs to row ``row[j]``; segments are grouped by layer shape, not sorted by row. Arrays
    in wire dtypes (read-only views of the joined payload bytes)."""

    row: np.ndarray
    offsets: np.ndarray
    k: np.ndarray
    fields: dict[str, np.ndarray]
    """``n, mean, m2, min, max`` (CellStats layers) or ``footholds, events`` (slip)."""

    def owner(self) -> np.ndarray:
        """The row of every cell."""
        return np.repeat(self.row, np.diff(self.offsets))

    def segment(self, row: int) -> dict[str, np.ndarray] | None:
        """``k`` and the fields of one row, None when the row lacks this layer."""
        found = np.flatnonzero(self.row == row)
        if found.size == 0:
            return None
        lo, hi = int(self.offsets[found[0]]), int(self.offsets[found[0] + 1])
        return {"k": self.k[lo:hi], **{f: a[lo:hi] for f, a in self.fields.items()}}


Groups = dict[_Shape, tuple[list[int], list[tuple[LayerFields, ...]]]]
"""Rows by layer shape: ``shape -> (row numbers, each row's layer fields)``."""


def _group(scans: Sequence[tuple[_Shape, tuple[LayerFields, ...]]]) -> Groups:
    groups: Groups = {}
    for r, (shape, fields) in enumerate(scans):
        group = groups.get(shape)
        if group is None:
            groups[shape] = ([r], [fields])
        else:
            group[0].append(r)
            group[1].append(fields)
    return groups


def _assemble(groups: Groups) -> tuple[dict[str, LayerBatch], set[int]]:
    """Every layer of the rows as one LayerBatch, or the rows whose layers break the wire rules:
    a field not raw bytes, ``k`` not 1..1024 whole entries, a field not as long as ``k``, ``k`` not
    strictly increasing or >= 1024, a count of 0, a float not finite."""
    pieces: dict[str, list[tuple[list[int], np.ndarray, list[list[Any]]]]] = {}
    bad: set[int] = set()
    for shape, (rows, fields) in groups.items():
        if not shape.width:
            continue
        flat = list(itertools.chain.from_iterable(itertools.chain.from_iterable(fields)))
        try:  # a field with a length but not raw bytes (str, list, map) is caught by the join below
            lens = np.fromiter(map(len, flat), np.int64, len(flat))
        except TypeError:
            lens = np.fromiter((len(x) if type(x) is bytes else -1 for x in flat), np.int64, len(flat))
        lens = lens.reshape(len(rows), shape.width)
        cells = lens[:, shape.k_pos] >> 1
        ok = (lens == cells[:, shape.k_of_field] * shape.widths).all(axis=1)  # k_bytes == 2 * cells too
        ok &= ((cells >= 1) & (cells <= limits.MAX_CELLS_PER_LAYER)).all(axis=1)
        for j, (name, start, size) in enumerate(zip(shape.names, shape.starts, shape.sizes, strict=True)):
            columns = [flat[start + f::shape.width] for f in range(size)]
            pieces.setdefault(name, []).append((rows, cells[:, j], columns))
        if not ok.all():
            bad.update(rows[j] for j in np.flatnonzero(~ok).tolist())
    if bad:
        return {}, bad
    out: dict[str, LayerBatch] = {}
    for name, parts in pieces.items():
        if len(parts) == 1:
            rows, cells, columns = parts[0]
        else:
            rows = list(itertools.chain.from_iterable(p[0] for p in parts))
            cells = np.concatenate([p[1] for p in parts])
            columns = [list(itertools.chain.from_iterable(p[2][f] for p in parts)) for f in range(len(parts[0][2]))]
        try:
            arrays, checks = _columns(columns, name == limits.SLIP_LAYER)
        except TypeError:  # b"".join takes only bytes-like fields; msgpack unpacks bytes and nothing else such
            bad.update(rows[j] for j, row_fields in enumerate(zip(*columns, strict=True))
                       if not all(type(x) is bytes for x in row_fields))
            continue
        offsets = _offsets(cells)
        k = arrays.pop("k")
        if _cells_ok(k, offsets, checks):
            out[name] = LayerBatch(np.asarray(rows, np.int64), offsets, k, arrays)
        else:
            bad.update(rows[j] for j in _bad_segments(k, offsets, checks))
    return out, bad


def _shape(names: tuple[str, ...]) -> _Shape:
    shape = _SHAPES.get(names)
    if shape is None:
        shape = _SHAPES[names] = _Shape(names)
    return shape


# ---- many tile messages at once: the fusion server's hot path --------------------------------------
#
# ``decode`` builds pydantic models (tens of µs a delta); the fusion server takes tens of thousands of
# deltas a second, so it decodes them here straight into columns. A payload takes the fast path only
# in its canonical form (what ``encode`` writes: every field present, exact Python types); its header
# is judged by the model itself (each distinct header validated once and remembered, seq and t by
# their extremes over the batch), its layers by the batch helpers above. Any doubt, whatever it is,
# sends the payload through ``decode_as``, which accepts it (its values then join the columns) or
# raises the WireError that names the field. So the batch accepts exactly what ``decode_as`` accepts.

_ROW_FIELDS = ("v", "kind", "mission", "agent", "epoch", "tile", "res", "T", "seq", "t", "gia_support",
               "layers")
_ROW = operator.itemgetter(*_ROW_FIELDS)
_ROW_TYPES = (int, str, str, str, int, tuple, float, int, int, float, str, dict)
_V, _KIND, _MISSION, _AGENT, _EPOCH, _TILE, _RES, _T, _SEQ, _TIME, _GIA, _LAYERS = range(len(_ROW_FIELDS))
_HEADER_CACHE: dict[tuple[Any, ...], bool] = {}
"""The model's verdicts on ``(cls, mission, agent, epoch, tile, res, T, gia_support)`` of exact types:
a pure function, so a header seen once (every delta of a contribution shares it) is never validated
again. Cleared when full."""
_HEADER_CACHE_MAX = 1 << 16
Scan = tuple[_Shape, tuple[LayerFields, ...]]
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
    gia_support: list[str]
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
            layers[name] = LayerBatch(renumber[layer.row[segments]], _offsets(counts[segments]), layer.k[cells],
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
    from schemas import codec  # at call time: the codec imports this module
    header = (limits.SCHEMA_VERSION, msg.KIND, msg.mission, msg.agent, int(msg.epoch),
              (int(msg.tile[0]), int(msg.tile[1])), float(msg.res), int(msg.T), int(msg.seq), float(msg.t),
              str(msg.gia_support), None)
    layers: list[tuple[str, Any]] = [*msg.layers.items()]
    if msg.slip is not None:
        layers.append((limits.SLIP_LAYER, msg.slip))
    shape = _shape(tuple(name for name, _ in layers))
    fields = tuple(tuple(codec._bin(getattr(layer, f), d) for f, d in type(layer).DTYPES.items())
                   for _, layer in layers)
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
    if len(payloads) <= _CHUNK:
        return _decode_chunk(payloads, cls)
    return _concat([_decode_chunk(payloads[i:i + _CHUNK], cls) for i in range(0, len(payloads), _CHUNK)], _CHUNK,
                   arena)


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
        layers[name] = LayerBatch(np.concatenate([layer.row + b for b, layer in have]), _offsets(cells),
                                  stacked(name, "k", [layer.k for _, layer in have]),
                                  {f: stacked(name, f, [layer.fields[f] for _, layer in have])
                                   for f in have[0][1].fields})
    return TileBatch([i + c * step for c, part in enumerate(parts) for i in part.index], joined("mission"),
                     joined("agent"), joined("epoch"), joined("tile"), joined("seq"), joined("t"), joined("res"),
                     joined("gia_support"), layers,
                     [(i + c * step, err) for c, part in enumerate(parts) for i, err in part.errors],
                     [i + c * step for c, part in enumerate(parts) for i in part.slow])


def _decode_chunk(payloads: Sequence[Any], cls: TileCls) -> TileBatch:
    rows: list[tuple[Any, ...]] = []
    where: list[int] = []
    scans: list[Scan] = []
    doubt: list[int] = []
    unpackb = msgpack.unpackb
    for i, payload in enumerate(payloads):
        if type(payload) is not bytes or len(payload) > limits.MAX_TILE_BYTES:
            doubt.append(i)
            continue
        try:
            body = unpackb(payload, raw=False, strict_map_key=True, use_list=False)
        except Exception:
            doubt.append(i)
            continue
        if type(body) is not dict or len(body) != len(_ROW_FIELDS):
            doubt.append(i)
            continue
        try:
            row = _ROW(body)
        except KeyError:
            doubt.append(i)
            continue
        scanned = _scan_layers(row[_LAYERS])
        if scanned is None:
            doubt.append(i)
            continue
        rows.append(row)
        where.append(i)
        scans.append(scanned)
    keep = list(range(len(rows)))
    columns = list(zip(*rows, strict=True))
    bad = _header_doubts(rows, cls, columns) if rows else set()
    while True:
        if bad:
            doubt += [where[r] for r in bad]
            keep = [r for r in keep if r not in bad]
        layers, bad_kept = _assemble(_group([scans[r] for r in keep]))
        if not bad_kept:
            break
        bad = {keep[j] for j in bad_kept}
    errors: list[tuple[int, WireError]] = []
    accepted: list[tuple[int, tuple[Any, ...], Scan]] = []
    if doubt:
        from schemas.codec import decode_as  # at call time: the codec imports this module
    for i in sorted(doubt):
        try:
            accepted.append((i, *_row_of(decode_as(payloads[i], cls))))
        except WireError as err:
            errors.append((i, err))
    if not doubt:  # every payload took the fast path: the header's columns are the batch's
        cols: list[Any] = [list(col) for col in columns] or [[] for _ in _ROW_FIELDS]
        return TileBatch(where, cols[_MISSION], cols[_AGENT], cols[_EPOCH], cols[_TILE], cols[_SEQ], cols[_TIME],
                         cols[_RES], cols[_GIA], layers, errors, [])
    entries = [(where[r], rows[r], scans[r]) for r in keep]
    if accepted:  # in payload order; the codec vouches for these, the checks only pass again
        entries = sorted(entries + accepted, key=operator.itemgetter(0))
        layers, bad_kept = _assemble(_group([e[2] for e in entries]))
        if bad_kept:
            raise AssertionError(f"decode_tile_batch disagrees with decode_as on payloads {sorted(bad_kept)}")
    cols = [list(col) for col in zip(*(e[1] for e in entries), strict=True)] or [[] for _ in _ROW_FIELDS]
    return TileBatch([e[0] for e in entries], cols[_MISSION], cols[_AGENT], cols[_EPOCH], cols[_TILE], cols[_SEQ],
                     cols[_TIME], cols[_RES], cols[_GIA], layers, errors, sorted(doubt))
