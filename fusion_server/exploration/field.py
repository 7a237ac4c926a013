"""A mission's field (the rectangle the team explores) and its division into square blocks.

The field is ``(xmin, ymin, xmax, ymax)`` in metres, mission frame. Its cells are those whose centres lie
inside it (the raster convention, :func:`schemas.geometry.raster_window`), so the field's grid, the REST
rasters and the coverage all count the same cells. A block of side ``block_m`` starts at the field's lower
corner; a cell belongs to the block holding its centre; the last row and column of blocks may be narrower
when the side does not divide the field.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from schemas.geometry import raster_window

Bbox = tuple[float, float, float, float]

DEFAULT_FIELD: Bbox = (-10.0, -10.0, 10.0, 10.0)
"""The lunar terrains' field, [-10, 10]² m: used when neither a setting nor a scout gives one."""
MAX_FIELD_SIDE_M = 1000.0
"""Longest field side accepted (keeps the planner's grid bounded: 4000² cells at 0.25 m)."""
MAX_BLOCKS = 1_000_000
"""Most blocks one coverage request may count."""


class FieldError(ValueError):
    """A field or block size that cannot be used (the message names the problem)."""


def check_field(bbox: Bbox) -> Bbox:
    """``bbox`` as four floats, or FieldError: finite, min < max, sides at most MAX_FIELD_SIDE_M."""
    if len(bbox) != 4:
        raise FieldError(f"a field is xmin,ymin,xmax,ymax (4 numbers), got {len(bbox)}")
    xmin, ymin, xmax, ymax = (float(v) for v in bbox)
    if not all(math.isfinite(v) for v in (xmin, ymin, xmax, ymax)):
        raise FieldError(f"field values must be finite, got {bbox!r}")
    if not (xmin < xmax and ymin < ymax):
        raise FieldError(f"field must have xmin < xmax and ymin < ymax, got {bbox!r}")
    if max(xmax - xmin, ymax - ymin) > MAX_FIELD_SIDE_M:
        raise FieldError(f"field sides must be at most {MAX_FIELD_SIDE_M:g} m, got {bbox!r}")
    return xmin, ymin, xmax, ymax


def parse_field(text: str) -> Bbox:
    """``"xmin,ymin,xmax,ymax"`` → a checked field (FieldError naming what is wrong)."""
    parts = [p.strip() for p in str(text).split(",")]
    if len(parts) != 4:
        raise FieldError(f"field must be xmin,ymin,xmax,ymax (4 numbers), got {text!r}")
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        raise FieldError(f"field must be 4 numbers, got {text!r}") from None
    return check_field(values)  # type: ignore[arg-type]


def field_around(x_m: float, y_m: float, template: Bbox = DEFAULT_FIELD) -> Bbox:
    """``template`` when it holds ``(x_m, y_m)``, else a field of the same size centred there: a mission
    whose first scout starts away from the default field explores around that scout."""
    xmin, ymin, xmax, ymax = template
    if xmin <= x_m <= xmax and ymin <= y_m <= ymax:
        return template
    hx, hy = (xmax - xmin) / 2, (ymax - ymin) / 2
    return x_m - hx, y_m - hy, x_m + hx, y_m + hy


@dataclass(frozen=True)
class FieldGrid:
    """The field's cells ``(ix0 .. ix0+nx-1, iy0 .. iy0+ny-1)`` and their blocks."""

    field: Bbox
    res_m: float
    block_m: float
    ix0: int
    iy0: int
    nx: int
    ny: int
    nbx: int
    """Blocks along x."""
    nby: int
    bx_of_col: np.ndarray
    """``(nx,)`` block column of each cell column."""
    by_of_row: np.ndarray
    """``(ny,)`` block row of each cell row."""

    @staticmethod
    def of(field: Bbox, res_m: float, block_m: float | None = None) -> FieldGrid:
        """The grid of ``field`` at ``res_m`` with blocks of ``block_m`` (default: one cell)."""
        xmin, ymin, xmax, ymax = check_field(field)
        block = float(res_m if block_m is None else block_m)
        if not (math.isfinite(block) and block > 0):
            raise FieldError(f"block_m must be a finite number > 0, got {block_m!r}")
        if block < res_m:  # a block finer than a cell holds no cell of its own (and there would be too many)
            raise FieldError(f"block_m {block:g} is below the map's cell size {res_m:g} m")
        ix0, iy0, nx, ny = raster_window((xmin, ymin, xmax, ymax), res_m)
        nbx = max(1, math.ceil((xmax - xmin) / block - 1e-9))
        nby = max(1, math.ceil((ymax - ymin) / block - 1e-9))
        if nbx * nby > MAX_BLOCKS:
            raise FieldError(f"{nbx}×{nby} blocks of {block:g} m exceed the limit of {MAX_BLOCKS}; "
                             "choose a larger block_m")
        cx = (np.arange(ix0, ix0 + nx) + 0.5) * res_m
        cy = (np.arange(iy0, iy0 + ny) + 0.5) * res_m
        bx = np.clip(np.floor((cx - xmin) / block).astype(np.int64), 0, nbx - 1)
        by = np.clip(np.floor((cy - ymin) / block).astype(np.int64), 0, nby - 1)
        return FieldGrid((xmin, ymin, xmax, ymax), float(res_m), block, ix0, iy0, nx, ny, nbx, nby, bx, by)

    def block_any(self, cells: np.ndarray) -> np.ndarray:
        """``(nby, nbx)`` bool: blocks holding at least one True cell of ``cells`` (``(ny, nx)``)."""
        out = np.zeros((self.nby, self.nbx), bool)
        rows, cols = np.nonzero(cells)
        out[self.by_of_row[rows], self.bx_of_col[cols]] = True
        return out

    def block_centre(self, bx: int, by: int) -> tuple[float, float]:
        """Centre (m) of block ``(bx, by)``, inside the field even for a narrower last block."""
        xmin, ymin, xmax, ymax = self.field
        x0, y0 = xmin + bx * self.block_m, ymin + by * self.block_m
        return (x0 + min(xmax, x0 + self.block_m)) / 2, (y0 + min(ymax, y0 + self.block_m)) / 2

    def block_of(self, x_m: float, y_m: float) -> tuple[int, int] | None:
        """Block holding the point, None outside the field."""
        xmin, ymin, xmax, ymax = self.field
        if not (xmin <= x_m <= xmax and ymin <= y_m <= ymax):
            return None
        return (min(self.nbx - 1, int((x_m - xmin) // self.block_m)),
                min(self.nby - 1, int((y_m - ymin) // self.block_m)))

    def contains(self, x_m: float, y_m: float) -> bool:
        xmin, ymin, xmax, ymax = self.field
        return xmin <= x_m <= xmax and ymin <= y_m <= ymax
