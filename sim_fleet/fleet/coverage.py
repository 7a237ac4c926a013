"""Coverage of an exploration field by blocks, for evaluation: which ``block_m`` squares of the field a
scout's own grid holds elevation in, and which its true footholds touched.

The field ``(xmin, ymin, xmax, ymax)`` (m) is cut into blocks from its lower corner (the last row and
column narrower when the side does not divide), as the fusion server's ``/coverage`` does; a point
belongs to the block holding it, a grid cell to the block holding its centre. Blocks are numbered
``by * nbx + bx``. Team coverage is the union of the scouts' blocks over the number of blocks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from agent.grid import LocalGrid
from schemas.geometry import cell_center, cell_of_flat

Bbox = tuple[float, float, float, float]


@dataclass(frozen=True)
class BlockGrid:
    """The field's blocks."""

    field: Bbox
    block_m: float

    def __post_init__(self) -> None:
        xmin, ymin, xmax, ymax = self.field
        if not (xmin < xmax and ymin < ymax) or not self.block_m > 0:
            raise ValueError(f"a field needs xmin < xmax, ymin < ymax and block_m > 0: {self.field}, "
                             f"{self.block_m}")

    @property
    def nbx(self) -> int:
        return max(1, math.ceil((self.field[2] - self.field[0]) / self.block_m - 1e-9))

    @property
    def nby(self) -> int:
        return max(1, math.ceil((self.field[3] - self.field[1]) / self.block_m - 1e-9))

    @property
    def count(self) -> int:
        return self.nbx * self.nby

    def blocks_of_points(self, x_m: npt.ArrayLike, y_m: npt.ArrayLike) -> set[int]:
        """Ids of the blocks holding the points inside the field (NaN and outside points skipped)."""
        x = np.asarray(x_m, dtype=float).ravel()
        y = np.asarray(y_m, dtype=float).ravel()
        xmin, ymin, xmax, ymax = self.field
        inside = (x >= xmin) & (x <= xmax) & (y >= ymin) & (y <= ymax)
        if not inside.any():
            return set()
        bx = np.minimum(((x[inside] - xmin) // self.block_m).astype(np.int64), self.nbx - 1)
        by = np.minimum(((y[inside] - ymin) // self.block_m).astype(np.int64), self.nby - 1)
        return {int(b) for b in np.unique(by * self.nbx + bx)}

    def blocks_of_grid(self, grid: LocalGrid, layer: str = "elevation") -> set[int]:
        """Blocks holding a cell of ``grid`` that is known in ``layer`` (published or pending)."""
        out: set[int] = set()
        for tx, ty in grid.tiles():
            tile = grid.tile_data(tx, ty)
            if tile is None:
                continue
            k = np.flatnonzero(tile.stats[layer].n > 0)
            if k.size:
                ix, iy = cell_of_flat(tx, ty, k)
                cx, cy = cell_center(ix, iy, grid.res_m)
                out |= self.blocks_of_points(cx, cy)
        return out

    def fraction(self, blocks: set[int]) -> float:
        return len(blocks) / self.count


def team_curve(series: list[list[tuple[float, list[int]]]], grid: BlockGrid,
               times_s: list[float]) -> list[float]:
    """Team coverage at each of ``times_s``: the union of every scout's newest sample at or before it.

    ``series[i]`` is scout i's ``(t_s, blocks so far)`` samples in time order."""
    out = []
    for t in times_s:
        union: set[int] = set()
        for samples in series:
            newest: list[int] = []
            for ts, blocks in samples:
                if ts > t + 1e-9:
                    break
                newest = blocks
            union.update(newest)
        out.append(grid.fraction(union))
    return out
