"""Per-cell running statistics ``(n, mean, m2, min, max)`` and their exact, order-free merge.

A :class:`CellStats` holds *arrays* over cells (one entry per cell), so every operation is vectorised.
The merge is Chan, Golub and LeVeque's parallel update of Welford's running moments::

    n = na + nb;  d = mb - ma;  mean = ma + d*nb/n;  m2 = m2a + m2b + d*d*na*nb/n

It is associative and commutative, which is the whole reason the fusion server can merge deltas of
several scouts in any order and any batching and still equal the offline merge. Cells with ``n == 0``
are *unknown*: their mean and m2 are 0 and their min/max are +inf/-inf, the identities of the merge.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
CountArray = npt.NDArray[np.int64]
CELL_RECORD = np.dtype([("n", np.int64), ("mean", np.float64), ("m2", np.float64), ("min", np.float64),
                        ("max", np.float64)])
"""One cell's statistics side by side, in CellStats's dtypes (40 bytes): how the fusion server's tile
pool lays out its cells, so that merging an entry touches one cache line; ``records[f]`` is a field's
(strided) array, a CellStats view of the records."""


@dataclass
class CellStats:
    """Statistics of ``len(n)`` cells; ``n[i] == 0`` marks cell ``i`` unknown."""

    n: CountArray
    mean: FloatArray
    m2: FloatArray
    min: FloatArray
    max: FloatArray

    # ---- construction -------------------------------------------------------------------------

    @classmethod
    def empty(cls, size: int) -> CellStats:
        """``size`` unknown cells (the merge identity)."""
        return cls(
            n=np.zeros(size, np.int64),
            mean=np.zeros(size),
            m2=np.zeros(size),
            min=np.full(size, np.inf),
            max=np.full(size, -np.inf),
        )

    @classmethod
    def from_samples(cls, cell: npt.ArrayLike, value: npt.ArrayLike, size: int) -> CellStats:
        """Statistics of samples ``value[j]`` that fell in cells ``cell[j]`` (0 <= cell < size).

        Two-pass (mean first, then squared deviations), so a batch is as exact as one-by-one Welford.
        """
        cell_a = np.asarray(cell, dtype=np.int64)
        value_a = np.asarray(value, dtype=np.float64)
        n = np.bincount(cell_a, minlength=size).astype(np.int64)
        total = np.bincount(cell_a, weights=value_a, minlength=size)
        mean = np.divide(total, n, out=np.zeros(size), where=n > 0)
        dev = value_a - mean[cell_a]
        m2 = np.bincount(cell_a, weights=dev * dev, minlength=size).astype(np.float64)
        vmin = np.full(size, np.inf)
        vmax = np.full(size, -np.inf)
        np.minimum.at(vmin, cell_a, value_a)
        np.maximum.at(vmax, cell_a, value_a)
        return cls(n=n, mean=mean, m2=m2, min=vmin, max=vmax)

    def copy(self) -> CellStats:
        return CellStats(self.n.copy(), self.mean.copy(), self.m2.copy(), self.min.copy(), self.max.copy())

    def __len__(self) -> int:
        return int(self.n.shape[0])

    # ---- algebra ------------------------------------------------------------------------------

    def merge(self, other: CellStats) -> CellStats:
        """Cell-by-cell merge of two equally long CellStats (returns a new object)."""
        out = self.copy()
        out.merge_at(np.arange(len(other)), other)
        return out

    def merge_at(self, idx: npt.ArrayLike, other: CellStats) -> None:
        """In place: merge ``other[j]`` into cell ``idx[j]`` of ``self``; ``idx`` holds no repeats."""
        idx_a = np.asarray(idx, dtype=np.int64)
        na = self.n[idx_a]
        nb = other.n
        n = na + nb
        safe_n = np.where(n > 0, n, 1)
        ma = self.mean[idx_a]
        d = other.mean - ma
        self.mean[idx_a] = np.where(n > 0, ma + d * (nb / safe_n), 0.0)
        # na * (nb / n) in float: the int64 product na * nb overflows for counts near the u32 wire limit
        self.m2[idx_a] = self.m2[idx_a] + other.m2 + d * d * (na * (nb / safe_n))
        self.n[idx_a] = n
        self.min[idx_a] = np.minimum(self.min[idx_a], other.min)
        self.max[idx_a] = np.maximum(self.max[idx_a], other.max)

    def take(self, idx: npt.ArrayLike) -> CellStats:
        """The cells ``idx`` as a new CellStats (e.g. the touched cells of a tile)."""
        idx_a = np.asarray(idx, dtype=np.int64)
        return CellStats(self.n[idx_a], self.mean[idx_a], self.m2[idx_a], self.min[idx_a], self.max[idx_a])

    def put(self, idx: npt.ArrayLike, other: CellStats) -> None:
        """In place: overwrite cells ``idx`` with ``other`` (used to scatter a sparse layer)."""
        idx_a = np.asarray(idx, dtype=np.int64)
        self.n[idx_a] = other.n
        self.mean[idx_a] = other.mean
        self.m2[idx_a] = other.m2
        self.min[idx_a] = other.min
        self.max[idx_a] = other.max

    # ---- read-outs ----------------------------------------------------------------------------

    def known(self) -> npt.NDArray[np.bool_]:
        return self.n > 0

    def std(self) -> FloatArray:
        """Sample standard deviation ``sqrt(m2/(n-1))``; NaN where ``n < 2``."""
        out = np.full(len(self), np.nan)
        ok = self.n >= 2
        out[ok] = np.sqrt(np.maximum(self.m2[ok], 0.0) / (self.n[ok] - 1))
        return out

    def stat(self, name: str) -> FloatArray:
        """One statistic as float64, NaN for unknown cells: ``mean, n, std, min, max``."""
        if name == "n":
            return self.n.astype(np.float64)
        if name == "std":
            return self.std()
        values = {"mean": self.mean, "min": self.min, "max": self.max}[name]
        return np.where(self.n > 0, values, np.nan)


CELLSTATS_STATS = ("mean", "n", "std", "min", "max")
"""Statistics a CellStats layer can be read as."""
SLIP_STATS = ("footholds", "events", "rate")
"""Statistics the slip layer can be read as."""


def slip_stat(footholds: npt.ArrayLike, events: npt.ArrayLike, name: str) -> FloatArray:
    """Slip read-out, NaN where no foothold and no event was seen (unknown)."""
    fh = np.asarray(footholds, dtype=np.float64)
    ev = np.asarray(events, dtype=np.float64)
    known = (fh > 0) | (ev > 0)
    if name == "footholds":
        values = fh
    elif name == "events":
        values = ev
    elif name == "rate":
        values = np.divide(ev, fh, out=np.full(fh.shape, np.nan), where=fh > 0)
    else:
        raise KeyError(name)
    return np.where(known, values, np.nan)
