"""The layer-array checks of the wire, run over many layers at once: the batched decoder's, and the
fast path of the single decoder's (so both accept exactly the same layers).

StatsLayer's and SlipLayer's validators check one layer in ~8 numpy calls (~0.5 µs each). The helpers
below run the same checks over the concatenation of many layers in a handful of calls, whatever
their number, with every per-layer step a C-level call (map, itemgetter, join). They only ever
*accept*: at any anomaly the caller hands the message to the per-layer validators, which reject it
with the field named (tests/schemas/test_codec_batch.py checks that both decide alike).
"""

from __future__ import annotations

import itertools
import operator
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from schemas import limits
from schemas.messages import SlipLayer, StatsLayer
from schemas.wire.canonical import LAYER_FIELDS, UNSET

__all__ = ["LayerBatch", "LayerFields", "LayerGroups", "LayerShape", "assemble_layers", "assemble_struct_layers",
           "group_by_shape", "layer_shape", "scan_layers", "segment_offsets", "struct_scan"]

_U2, _U4, _F8, _F4 = (np.dtype(d) for d in ("<u2", "<u4", "<f8", "<f4"))
_LAYER_FIELDS = LAYER_FIELDS
_WIDTHS = {name: np.array([np.dtype(d).itemsize for d in
                           (SlipLayer if name == limits.SLIP_LAYER else StatsLayer).DTYPES.values()], np.int64)
           for name in limits.LAYERS}
# _columns spells out the dtypes (k <u2, n <u4, mean/m2 <f8, min/max <f4; slip: k <u2, footholds/events
# <u4); tests/schemas/test_codec.py pins them.
LayerFields = tuple[Any, ...]
"""One layer's wire fields in DTYPES order (``k`` first); bytes when well-formed."""


class LayerShape:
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


_SHAPES: dict[tuple[Any, ...], LayerShape] = {}
"""Shapes by layer-name tuple: at most the 325 orderings of distinct known names."""


def scan_layers(layers: Any) -> tuple[LayerShape, tuple[LayerFields, ...]] | None:
    """The fields of every layer of a tile, or None unless it is a map of known layers, each an
    exactly-keyed map (field types and sizes are checked in batch by :func:`assemble_layers`)."""
    if type(layers) is not dict:
        return None
    names = tuple(layers)
    shape = _SHAPES.get(names)
    if shape is None:
        if not all(type(name) is str and name in _LAYER_FIELDS for name in names):
            return None
        shape = _SHAPES[names] = LayerShape(names)
    values = tuple(layers.values())
    try:  # len() and itemgetter raise TypeError for anything but a map (bytes, str, list, None, ...)
        if tuple(map(len, values)) != shape.sizes:
            return None
        return shape, tuple(map(operator.call, shape.getters, values))
    except (KeyError, TypeError):
        return None


def segment_offsets(cells: np.ndarray) -> np.ndarray:
    """Segment bounds from cell counts: ``[0, c0, c0 + c1, ...]``."""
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


LayerGroups = dict[LayerShape, tuple[list[int], list[tuple[LayerFields, ...]]]]
"""Rows by layer shape: ``shape -> (row numbers, each row's layer fields)``."""


def group_by_shape(scans: Sequence[tuple[LayerShape, tuple[LayerFields, ...]]]) -> LayerGroups:
    groups: LayerGroups = {}
    for r, (shape, fields) in enumerate(scans):
        group = groups.get(shape)
        if group is None:
            groups[shape] = ([r], [fields])
        else:
            group[0].append(r)
            group[1].append(fields)
    return groups


def assemble_layers(groups: LayerGroups) -> tuple[dict[str, LayerBatch], set[int]]:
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
        offsets = segment_offsets(cells)
        k = arrays.pop("k")
        if _cells_ok(k, offsets, checks):
            out[name] = LayerBatch(np.asarray(rows, np.int64), offsets, k, arrays)
        else:
            bad.update(rows[j] for j in _bad_segments(k, offsets, checks))
    return out, bad


def assemble_struct_layers(layers: Sequence[Any]) -> tuple[dict[str, LayerBatch], set[int]]:
    """:func:`assemble_layers` for rows decoded by :data:`schemas.wire.canonical.TILE_BODY`
    (``layers[r]`` is row r's layers Struct; every field is bytes by construction): per layer, its
    rows in order, one ``len`` pass and one join per field. The same checks, the same verdicts."""
    out: dict[str, LayerBatch] = {}
    bad: set[int] = set()
    everyone = range(len(layers))
    for name, getters in _STRUCT_GETTERS.items():
        col = list(map(getters[0], layers))
        present = list(map(operator.is_not, col, itertools.repeat(UNSET)))
        if not any(present):
            continue
        if all(present):
            rows: list[int] = list(everyone)
        else:
            rows = list(itertools.compress(everyone, present))
            col = list(itertools.compress(col, present))
        columns = [list(map(getter, col)) for getter in getters[1:]]
        size = len(rows)
        lens = np.stack([np.fromiter(map(len, c), np.int64, size) for c in columns])
        cells = lens[0] >> 1
        ok = (lens == cells * _WIDTHS[name][:, None]).all(axis=0)  # k_bytes == 2 * cells too
        ok &= (cells >= 1) & (cells <= limits.MAX_CELLS_PER_LAYER)
        if not ok.all():
            bad.update(rows[j] for j in np.flatnonzero(~ok).tolist())
            continue
        arrays, checks = _columns(columns, name == limits.SLIP_LAYER)
        offsets = segment_offsets(cells)
        k = arrays.pop("k")
        if _cells_ok(k, offsets, checks):
            out[name] = LayerBatch(np.asarray(rows, np.int64), offsets, k, arrays)
        else:
            bad.update(rows[j] for j in _bad_segments(k, offsets, checks))
    return out, bad


def struct_scan(layers: Any) -> tuple[LayerShape, tuple[LayerFields, ...]]:
    """A layers Struct in :func:`scan_layers`' form (names in ``limits.LAYERS`` order)."""
    present = [(name, getters) for name, getters in _STRUCT_GETTERS.items() if getters[0](layers) is not UNSET]
    shape = layer_shape(tuple(name for name, _ in present))
    return shape, tuple(tuple(getter(getters[0](layers)) for getter in getters[1:]) for _, getters in present)


_STRUCT_GETTERS = {name: (operator.attrgetter(name), *map(operator.attrgetter, fields))
                   for name, fields in LAYER_FIELDS.items()}
"""Per layer: the layers Struct's attribute, then each of the layer's fields."""


def layer_shape(names: tuple[str, ...]) -> LayerShape:
    """The (cached) shape of known layer names in this order."""
    shape = _SHAPES.get(names)
    if shape is None:
        shape = _SHAPES[names] = LayerShape(names)
    return shape


