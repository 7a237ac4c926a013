"""Compiled merge of many decoded layer entries into a mission's tile pool (numba, one pass).

The numpy merge (:mod:`fusion_server.tile_pool`'s closed form: bincounts, gathers and ``ufunc.at`` per
field) costs some 25 passes over a layer's entries; at 320 entries a delta that was a quarter of the
server's CPU per delta. The kernels here walk the entries once, in their order, and apply to each
cell exactly what :meth:`schemas.cellstats.CellStats.merge_at` applies (the same operations in the
same order, so a run of deltas merged here equals the offline merge delta by delta to the last bit):

    n = na + nb;  d = mean_b - mean_a;  mean = mean_a + d * (nb / n)
    m2 = m2_a + m2_b + d * d * (na * (nb / n));  min, max = the lesser, the greater

The slip counters add. Entries arrive in wire dtypes (u2 cell, u4 count, f8 mean/m2, f4 extremes)
and are widened per entry. The kernels release the GIL (``nogil``): while one merges, Zenoh's
threads and the REST handlers of the same process run.

Compiled at first use and cached next to this module (``cache=True``: ``__pycache__``, nothing
downloaded); :func:`warm` compiles or loads the wire-dtype specialisations before the ingest thread
starts, so that the first delta does not pay for it (other dtypes, e.g. a test's int64 counts,
compile on first use).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from numba import njit

from schemas.cellstats import CELL_RECORD
from schemas.geometry import CELLS_PER_TILE
from schemas.wire import walk

__all__ = ["merge_slip", "merge_stats", "warm"]


@njit(cache=True, nogil=True)
def merge_stats(cells: Any, rows: Any, seg_slot: Any, offsets: Any, k: Any, n_e: Any, mean_e: Any, m2_e: Any,
                min_e: Any, max_e: Any) -> None:  # pragma: no cover (compiled)
    """Merge entry ``j`` of segment ``s`` (``offsets[s] <= j < offsets[s+1]``) into cell ``k[j]`` of
    pool row ``rows[seg_slot[s]]`` (``cells``: records of n, mean, m2, min, max), for every j in
    order; a segment with ``seg_slot[s] < 0`` is skipped. Segments are the decoded deltas as they are:
    no per-entry index arrays are built (they cost the ingest more than this loop). (Grouping the
    entries by slot first, to keep one contribution's rows in cache, was tried: at 64 contributions
    it cost more than it saved.)"""
    for s in range(seg_slot.shape[0]):
        slot = seg_slot[s]
        if slot < 0:
            continue
        r = rows[slot]
        for j in range(offsets[s], offsets[s + 1]):
            cell = cells[r, np.int64(k[j])]
            na = cell.n
            nb = np.int64(n_e[j])
            n = na + nb
            ma = cell.mean
            d = mean_e[j] - ma
            if n > 0:
                w = nb / n
                cell.mean = ma + d * w
                cell.m2 = cell.m2 + m2_e[j] + d * d * (na * w)
            else:  # two empty cells (never from the wire: n >= 1 there), as merge_at does
                cell.mean = 0.0
                cell.m2 = cell.m2 + m2_e[j] + d * d * 0.0
            cell.n = n
            lo = np.float64(min_e[j])
            hi = np.float64(max_e[j])
            if lo < cell.min or lo != lo:  # np.minimum's rule: a NaN on either side wins
                cell.min = lo
            if hi > cell.max or hi != hi:
                cell.max = hi


@njit(cache=True, nogil=True)
def merge_slip(footholds: Any, events: Any, rows: Any, seg_slot: Any, offsets: Any, k: Any, footholds_e: Any,
               events_e: Any) -> None:  # pragma: no cover (compiled)
    """Add the counters of entry ``j`` of segment ``s`` to cell ``k[j]`` of pool row ``rows[seg_slot[s]]``
    (segments with ``seg_slot[s] < 0`` skipped)."""
    for s in range(seg_slot.shape[0]):
        slot = seg_slot[s]
        if slot < 0:
            continue
        r = rows[slot]
        for j in range(offsets[s], offsets[s + 1]):
            c = np.int64(k[j])
            footholds[r, c] += np.int64(footholds_e[j])
            events[r, c] += np.int64(events_e[j])


def warm() -> float:
    """Compile (or load from the cache) what the ingest uses: the merge at the wire's dtypes (decoded
    models hold the same arrays) and the decoder's walk. Returns the seconds it took: from the cache
    1.5 s on the 2-core VM at load 15 (5 s at load 50); compiling 33 s at load 18 (166 s at load 50),
    which ``make .venv/.installed`` does once."""
    t0 = time.perf_counter()
    walk.warm()
    rows = np.zeros(1, np.int64)
    seg_slot = np.zeros(1, np.int64)
    offsets = np.array([0, 1], np.int64)
    k = np.zeros(1, "<u2")
    values = [np.ones(1, d) for d in ("<u4", "<f8", "<f8", "<f4", "<f4")]
    merge_stats(np.zeros((1, CELLS_PER_TILE), CELL_RECORD), rows, seg_slot, offsets, k, *values)
    counts = np.zeros((1, CELLS_PER_TILE), np.int64)
    merge_slip(counts, counts.copy(), rows, seg_slot, offsets, k, np.ones(1, "<u4"), np.ones(1, "<u4"))
    return time.perf_counter() - t0
