"""A mission's contribution tiles as rows of per-field 2-D arrays, and the batched CellStats merge
into them (the hot half of :meth:`fusion_server.fused_map.MissionMap.merge_columns`).

Split from ``fused_map.py`` so that each module keeps one job: the mission map owns the fusion protocol
(seq rules, contributions, lazy fused tiles, reads); this module owns the memory layout and the closed-
form merge of many entries at once. Pure numpy over :mod:`schemas` types: no Zenoh, no locks (the
registry lock guards every call through the mission map).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from schemas.cellstats import CELL_RECORD, CellStats
from schemas.geometry import CELLS_PER_TILE
from schemas.limits import SLIP_LAYER, STATS_LAYERS
from schemas.tile import TileData

STATS_FIELDS = ("n", "mean", "m2", "min", "max")
SLIP_FIELDS = ("footholds", "events")
assert CELL_RECORD.names == STATS_FIELDS
IntArray = npt.NDArray[np.int64]
_K_BITS = CELLS_PER_TILE.bit_length() - 1
_K_MASK = CELLS_PER_TILE - 1
assert 1 << _K_BITS == CELLS_PER_TILE
_DENSE_FILL = 2
"""A layer's merge goes dense (whole rows) with at least one entry per this many cells of its slots."""


def _merge_grouped(fields: dict[str, np.ndarray], rows: IntArray, g: IntArray, values: dict[str, np.ndarray],
                   size: int, slip: bool) -> None:
    """Merge entries into a layer of the pool, grouped by slot-space index ``g = slot * 1024 + k``
    (0 <= g < size; slot ``s`` is pool row ``rows[s]``): every touched cell once, exact and order-free.

    The indices are first compacted to 0..touched-1 (one boolean mark over ``size``), so every
    bincount runs over the touched cells only. The cell's current value joins its group as one more
    entry, so one pass does both the grouping and the merge into the pool: for CellStats the parallel
    update in closed form (``N = Σ n``, ``M = Σ n·mean / N``, ``m2 = Σ m2 + Σ n·(mean - M)²``, the sums
    over the new entries and the cell's old value); slip counters add. A batch with at least one entry
    per ``_DENSE_FILL`` cells of its slots skips the compaction (see :func:`_merge_dense`)."""
    if g.shape[0] * _DENSE_FILL >= size:
        _merge_dense(fields, rows, g, values, size, slip)
        return
    mark = np.zeros(size, np.bool_)
    mark[g] = True
    touched = np.flatnonzero(mark)
    count = touched.shape[0]
    pos = np.empty(size, np.int64)
    pos[touched] = np.arange(count)
    inv = pos[g]  # the rank of each entry's cell among the touched ones
    idx = rows[touched >> _K_BITS], touched & _K_MASK  # 1024 cells: shifts, not divmod
    if slip:
        for f in SLIP_FIELDS:
            fields[f][idx] += np.bincount(inv, weights=values[f], minlength=count).astype(np.int64)
        return
    n_arr, mean_arr, m2_arr, min_arr, max_arr = (fields[f] for f in STATS_FIELDS)
    n0 = n_arr[idx]
    mean0 = mean_arr[idx]
    n0_f = n0.astype(np.float64)
    n_e = values["n"].astype(np.float64)  # once: bincount and the products would each cast u4
    mean_e = values["mean"]
    n_new = np.bincount(inv, weights=n_e, minlength=count)
    n_tot = n0_f + n_new  # >= 1: every entry has n >= 1
    mean = (np.bincount(inv, weights=n_e * mean_e, minlength=count) + n0_f * mean0) / n_tot
    dev_e = mean_e - mean[inv]
    dev0 = mean0 - mean
    m2 = np.bincount(inv, weights=values["m2"] + n_e * (dev_e * dev_e), minlength=count)
    m2 += m2_arr[idx] + n0_f * (dev0 * dev0)
    # in the values' own dtype: ufunc.at is ~30x slower when it must cast (f4 extremes into f8)
    vmin = np.full(count, np.inf, values["min"].dtype)
    vmax = np.full(count, -np.inf, values["max"].dtype)
    np.minimum.at(vmin, inv, values["min"])
    np.maximum.at(vmax, inv, values["max"])
    n_arr[idx] = n0 + n_new.astype(np.int64)
    mean_arr[idx] = mean
    m2_arr[idx] = m2
    min_arr[idx] = np.minimum(min_arr[idx], vmin)
    max_arr[idx] = np.maximum(max_arr[idx], vmax)


def _merge_dense(fields: dict[str, np.ndarray], rows: IntArray, g: IntArray, values: dict[str, np.ndarray],
                 size: int, slip: bool) -> None:
    """:func:`_merge_grouped` over whole rows: under a heavy load a batch holds many deltas per
    contribution, most of each tile's cells are touched, and contiguous row copies plus bincounts over
    the slots' cells beat compacting the touched ones (one random scatter and gather per entry fewer).
    Untouched cells come out bit for bit as they were (their mean is kept, the other sums add 0)."""
    shape = (rows.shape[0], CELLS_PER_TILE)
    if slip:
        for f in SLIP_FIELDS:
            fields[f][rows] += np.bincount(g, weights=values[f], minlength=size).astype(np.int64).reshape(shape)
        return
    n_arr, mean_arr, m2_arr, min_arr, max_arr = (fields[f] for f in STATS_FIELDS)
    n0 = n_arr[rows].reshape(-1)
    mean0 = mean_arr[rows].reshape(-1)
    n0_f = n0.astype(np.float64)
    n_e = values["n"].astype(np.float64)
    mean_e = values["mean"]
    n_new = np.bincount(g, weights=n_e, minlength=size)
    mean = mean0.copy()
    np.divide(np.bincount(g, weights=n_e * mean_e, minlength=size) + n0_f * mean0, n0_f + n_new, out=mean,
              where=n_new > 0)
    dev_e = mean_e - mean[g]
    dev0 = mean0 - mean
    m2 = m2_arr[rows].reshape(-1) + np.bincount(g, weights=values["m2"] + n_e * (dev_e * dev_e), minlength=size)
    m2 += n0_f * (dev0 * dev0)
    vmin = min_arr[rows].reshape(-1)
    vmax = max_arr[rows].reshape(-1)
    np.minimum.at(vmin, g, values["min"].astype(np.float64))  # same dtype: ufunc.at is slow when it casts
    np.maximum.at(vmax, g, values["max"].astype(np.float64))
    n_arr[rows] = (n0 + n_new.astype(np.int64)).reshape(shape)
    mean_arr[rows] = mean.reshape(shape)
    m2_arr[rows] = m2.reshape(shape)
    min_arr[rows] = vmin.reshape(shape)
    max_arr[rows] = vmax.reshape(shape)


class TilePool:
    """Every contribution tile of a mission map as one row of per-layer 2-D arrays.

    A CellStats layer's cells are records (:data:`CELL_RECORD`: a cell's five fields side by side), so
    merging an entry touches one cache line, not five: with the rows of many contributions far larger
    than the CPU's caches (64 contributions: 10 MB), the kernel alone went from 17.6 to 10.3 ns an
    entry, the ingest's merge from 5.5 to 4.5 µs a delta. Each tile's :class:`TileData` is a view of
    its row (strided field views of the records), so the read side sees plain TileData while a merge
    batch reaches every touched cell of every touched tile in one compiled pass — no per-tile numpy
    calls. Growing reallocates (doubling) and rebinds the views in place; nothing outside this module
    holds on to a tile's arrays.
    """

    def __init__(self, capacity: int = 16) -> None:
        self.tiles: list[TileData] = []
        self.cells: dict[str, np.ndarray] = {}
        """Per CellStats layer: the rows as one array of :data:`CELL_RECORD` records."""
        self.arrays: dict[str, dict[str, np.ndarray]] = {}
        """Per layer and field: the rows as a 2-D array (for CellStats layers a view of ``cells``)."""
        self._allocate(capacity)

    def _allocate(self, capacity: int) -> None:
        old, used = self.arrays, len(self.tiles)
        self.cells = {}
        for name in STATS_LAYERS:
            cells = self.cells[name] = np.zeros((capacity, CELLS_PER_TILE), CELL_RECORD)
            cells["min"], cells["max"] = np.inf, -np.inf
        self.arrays = {name: {f: cells[f] for f in STATS_FIELDS} for name, cells in self.cells.items()}
        self.arrays[SLIP_LAYER] = {f: np.zeros((capacity, CELLS_PER_TILE), np.int64) for f in SLIP_FIELDS}
        for name, fields in old.items():
            for f, a in fields.items():
                self.arrays[name][f][:used] = a[:used]
        for row, tile in enumerate(self.tiles):
            for name, stats in tile.stats.items():
                for f in STATS_FIELDS:
                    setattr(stats, f, self.arrays[name][f][row])
            tile.footholds = self.arrays[SLIP_LAYER]["footholds"][row]
            tile.events = self.arrays[SLIP_LAYER]["events"][row]

    def new(self) -> tuple[int, TileData]:
        """A fresh (empty) tile and its row."""
        row = len(self.tiles)
        if row == self.arrays[SLIP_LAYER]["footholds"].shape[0]:
            self._allocate(2 * row)
        a = self.arrays
        tile = TileData({name: CellStats(*(a[name][f][row] for f in STATS_FIELDS)) for name in STATS_LAYERS},
                        a[SLIP_LAYER]["footholds"][row], a[SLIP_LAYER]["events"][row])
        self.tiles.append(tile)
        return row, tile

    def copy_rows(self, rows: list[int]) -> list[TileData]:
        """Copies of the given rows (one gather per field, whatever their number: the store thread
        takes them under the registry lock, so this keeps the ingest waiting as briefly as possible)."""
        if not rows:
            return []
        idx = np.asarray(rows, np.int64)
        block = {name: {f: a[idx] for f, a in fields.items()} for name, fields in self.arrays.items()}
        slip = block[SLIP_LAYER]
        return [TileData({name: CellStats(*(block[name][f][j] for f in STATS_FIELDS)) for name in STATS_LAYERS},
                         slip["footholds"][j], slip["events"][j]) for j in range(len(rows))]

    def merge(self, name: str, rows: IntArray, seg_slot: IntArray, offsets: IntArray, k: np.ndarray,
              values: dict[str, np.ndarray]) -> None:
        """Merge segments of entries into layer ``name``: entries ``offsets[s]:offsets[s+1]`` (cells
        ``k``, ``values`` one per entry) go to pool row ``rows[seg_slot[s]]``, in entry order; a
        segment with ``seg_slot[s] < 0`` is skipped. Done by the compiled kernels of
        :mod:`fusion_server.kernels` (one pass; :meth:`merge_numpy` is the closed form they replace)."""
        from fusion_server import kernels  # numba: loaded by the first merge (or Ingest.start), not on import

        self._check(rows, seg_slot, offsets, k, values)
        if name == SLIP_LAYER:
            fields = self.arrays[name]
            kernels.merge_slip(fields["footholds"], fields["events"], rows, seg_slot, offsets, k,
                               values["footholds"], values["events"])
        else:
            kernels.merge_stats(self.cells[name], rows, seg_slot, offsets, k, values["n"], values["mean"],
                                values["m2"], values["min"], values["max"])

    def _check(self, rows: IntArray, seg_slot: IntArray, offsets: IntArray, k: np.ndarray,
               values: dict[str, np.ndarray]) -> None:
        """Every index and length of a :meth:`merge`, checked once per call: the kernels do not."""
        if offsets.shape[0] != seg_slot.shape[0] + 1 or any(v.shape != k.shape for v in values.values()):
            raise ValueError(f"{offsets.shape[0]} offsets for {seg_slot.shape[0]} segments, or values not one per cell")
        if offsets[0] != 0 or offsets[-1] != k.shape[0] or (np.diff(offsets) < 0).any():
            raise ValueError("segment offsets must rise from 0 to the number of cells")
        if seg_slot.shape[0] and int(seg_slot.max()) >= rows.shape[0]:
            raise IndexError(f"segment slot past the {rows.shape[0]} slots")
        if k.shape[0] and (int(k.min()) < 0 or int(k.max()) >= CELLS_PER_TILE):
            raise IndexError(f"cell index out of a tile's {CELLS_PER_TILE} cells")
        if rows.shape[0] and (int(rows.min()) < 0 or int(rows.max()) >= len(self.tiles)):
            raise IndexError("pool row out of range")

    def merge_numpy(self, name: str, rows: IntArray, seg_slot: IntArray, offsets: IntArray, k: np.ndarray,
                    values: dict[str, np.ndarray]) -> None:
        """:meth:`merge` in numpy's closed form (:func:`_merge_grouped`): the order-free reference the
        kernels are tested against (equal to 1e-9 relative; counts exact)."""
        self._check(rows, seg_slot, offsets, k, values)
        slot = np.repeat(seg_slot, np.diff(offsets))
        keep = slot >= 0
        g = slot[keep] * CELLS_PER_TILE + k[keep]
        _merge_grouped(self.arrays[name], rows, g, {f: v[keep] for f, v in values.items()},
                       rows.shape[0] * CELLS_PER_TILE, name == SLIP_LAYER)


def overwrite(dst: TileData, src: TileData) -> None:
    """In place (``dst`` may be a pool view): make ``dst`` equal ``src``."""
    for name, stats in dst.stats.items():
        for f in STATS_FIELDS:
            getattr(stats, f)[...] = getattr(src.stats[name], f)
    dst.footholds[...] = src.footholds
    dst.events[...] = src.events


__all__ = ["SLIP_FIELDS", "STATS_FIELDS", "IntArray", "TilePool", "overwrite"]
