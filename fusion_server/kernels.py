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

from schemas.geometry import CELLS_PER_TILE
from schemas.wire import walk

__all__ = ["merge_slip", "merge_stats", "warm"]

_K_BITS = CELLS_PER_TILE.bit_length() - 1
_K_MASK = CELLS_PER_TILE - 1


@njit(cache=True, nogil=True)
def merge_stats(n_arr: Any, mean_arr: Any, m2_arr: Any, min_arr: Any, max_arr: Any, rows: Any, g: Any,
                n_e: Any, mean_e: Any, m2_e: Any, min_e: Any, max_e: Any) -> None:  # pragma: no cover (compiled)
    """Merge entry ``j`` into cell ``g[j] & 1023`` of pool row ``rows[g[j] >> 10]``, for every j in
    order. (Grouping the entries by slot first, to keep one contribution's rows in cache, was tried:
    at 64 contributions the grouping cost more than it saved, 26 against 19 ns an entry.)"""
    for j in range(g.shape[0]):
        r = rows[g[j] >> _K_BITS]
        c = g[j] & _K_MASK
        na = n_arr[r, c]
        nb = np.int64(n_e[j])
        n = na + nb
        ma = mean_arr[r, c]
        d = mean_e[j] - ma
        if n > 0:
            w = nb / n
            mean_arr[r, c] = ma + d * w
            m2_arr[r, c] = m2_arr[r, c] + m2_e[j] + d * d * (na * w)
        else:  # two empty cells (never from the wire: n >= 1 there), as merge_at does
            mean_arr[r, c] = 0.0
            m2_arr[r, c] = m2_arr[r, c] + m2_e[j] + d * d * 0.0
        n_arr[r, c] = n
        lo = np.float64(min_e[j])
        hi = np.float64(max_e[j])
        if lo < min_arr[r, c] or lo != lo:  # np.minimum's rule: a NaN on either side wins
            min_arr[r, c] = lo
        if hi > max_arr[r, c] or hi != hi:
            max_arr[r, c] = hi


@njit(cache=True, nogil=True)
def merge_slip(footholds: Any, events: Any, rows: Any, g: Any, footholds_e: Any,
               events_e: Any) -> None:  # pragma: no cover (compiled)
    """Add entry ``j``'s counters to cell ``g[j] & 1023`` of pool row ``rows[g[j] >> 10]``."""
    for j in range(g.shape[0]):
        r = rows[g[j] >> _K_BITS]
        c = g[j] & _K_MASK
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
    g = np.zeros(1, np.int64)
    pool = {f: np.zeros((1, CELLS_PER_TILE), np.int64 if f == "n" else np.float64)
            for f in ("n", "mean", "m2", "min", "max")}
    values = [np.ones(1, d) for d in ("<u4", "<f8", "<f8", "<f4", "<f4")]
    merge_stats(pool["n"], pool["mean"], pool["m2"], pool["min"], pool["max"], rows, g, *values)
    counts = np.zeros((1, CELLS_PER_TILE), np.int64)
    merge_slip(counts, counts.copy(), rows, g, np.ones(1, "<u4"), np.ones(1, "<u4"))
    return time.perf_counter() - t0
