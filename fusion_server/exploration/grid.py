"""The fused map read into arrays over a window of cells: what is known, what a metre costs, the frontier.

The cost is :func:`fusion_server.paths.cell_cost`, the one ``paths/plan`` uses, so exploration targets
avoid the slippery and unstable ground the path planner avoids. A cell is *known* when any layer holds it
(``paths.CellSampler.known``'s rule). The frontier (docs/design.md "Team exploration"): unknown cells
inside the field with a known cell among their 8 neighbours; the same rule on blocks gives the frontier
blocks the planner targets (a block is known when it holds a known cell).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy import ndimage

from fusion_server.exploration.field import FieldGrid
from fusion_server.exploration.hazard import HazardCost, add_hazard, edge_mask
from fusion_server.paths import Prior, Weights, cell_cost
from schemas.limits import SLIP_LAYER, STATS_LAYERS
from schemas.raster import GetTile, read_window

BoolArray = npt.NDArray[np.bool_]

_EIGHT = np.ones((3, 3), bool)
"""8-neighbourhood (with the centre, which the frontier rule masks out)."""


def layer_known(get_tile: GetTile, ix0: int, iy0: int, nx: int, ny: int) -> dict[str, BoolArray]:
    """``(ny, nx)`` known masks per layer: a CellStats layer's mean, the slip layer's footholds."""
    out = {layer: np.isfinite(read_window(get_tile, layer, "mean", ix0, iy0, nx, ny)) for layer in STATS_LAYERS}
    out[SLIP_LAYER] = np.isfinite(read_window(get_tile, SLIP_LAYER, "footholds", ix0, iy0, nx, ny))
    return out


def frontier(known: BoolArray, inside: BoolArray | None = None) -> BoolArray:
    """Unknown cells (inside ``inside``, default everywhere) with at least one known 8-neighbour."""
    near = ndimage.binary_dilation(known, structure=_EIGHT)
    out = near & ~known
    return out if inside is None else out & inside


@dataclass(frozen=True)
class MapGrid:
    """The map over the window ``(ix0, iy0, nx, ny)`` (the field and a margin), rows = y."""

    ix0: int
    iy0: int
    nx: int
    ny: int
    res_m: float
    known: BoolArray
    """``(ny, nx)``: known in any layer."""
    cost: np.ndarray
    """``(ny, nx)``: cost per metre (paths.cell_cost)."""
    inside: BoolArray
    """``(ny, nx)``: the cell belongs to the field."""
    field: FieldGrid
    hazard: BoolArray | None = None
    """``(ny, nx)``: cells whose cost holds the hazard term (fusion_server.exploration.hazard), None
    when no hazard rule was applied."""

    @staticmethod
    def read(get_tile: GetTile, field: FieldGrid, weights: Weights, prior: Prior, margin_cells: int = 4,
             hazard: HazardCost | None = None) -> MapGrid:
        """Read the field (plus ``margin_cells`` around it, room for paths along its edge) from the map;
        with ``hazard``, steep known ground, the unknown just beyond it and the field's edge band cost more."""
        ix0, iy0 = field.ix0 - margin_cells, field.iy0 - margin_cells
        nx, ny = field.nx + 2 * margin_cells, field.ny + 2 * margin_cells

        def read(layer: str, stat: str) -> np.ndarray:
            return read_window(get_tile, layer, stat, ix0, iy0, nx, ny)

        known = np.isfinite(read(SLIP_LAYER, "footholds"))
        for layer in STATS_LAYERS:
            known |= np.isfinite(read(layer, "mean"))
        cost = cell_cost(known, read("cot", "mean"), read(SLIP_LAYER, "rate"), read("giim", "mean"),
                         read("giam", "mean"), weights, prior)
        grid = MapGrid.of(known, cost, field, margin_cells)
        if hazard is None:
            return grid
        edge = edge_mask(ix0, iy0, nx, ny, field.res_m, field.field, hazard.edge_m)
        cost, mask = add_hazard(grid.cost, read("elevation", "mean"), known, field.res_m, hazard, edge)
        return MapGrid(grid.ix0, grid.iy0, grid.nx, grid.ny, grid.res_m, grid.known, cost, grid.inside,
                       field, mask)

    @staticmethod
    def of(known: BoolArray, cost: np.ndarray, field: FieldGrid, margin_cells: int) -> MapGrid:
        """From arrays over the field widened by ``margin_cells`` (tests build maps by hand this way)."""
        ny, nx = known.shape
        if (ny, nx) != (field.ny + 2 * margin_cells, field.nx + 2 * margin_cells) or cost.shape != known.shape:
            raise ValueError(f"map arrays {known.shape}/{cost.shape} do not match the field plus margin")
        inside = np.zeros((ny, nx), bool)
        inside[margin_cells:margin_cells + field.ny, margin_cells:margin_cells + field.nx] = True
        return MapGrid(field.ix0 - margin_cells, field.iy0 - margin_cells, nx, ny, field.res_m,
                       known.astype(bool), np.asarray(cost, np.float64), inside, field)

    def field_known(self) -> BoolArray:
        """``(field.ny, field.nx)``: the known mask cut to the field."""
        r0, c0 = self.field.iy0 - self.iy0, self.field.ix0 - self.ix0
        return self.known[r0:r0 + self.field.ny, c0:c0 + self.field.nx]

    def frontier_cells(self) -> BoolArray:
        """``(ny, nx)``: the frontier inside the field."""
        return frontier(self.known, self.inside)

    def block_known(self) -> BoolArray:
        """``(nby, nbx)``: blocks of the field holding a known cell."""
        return self.field.block_any(self.field_known())

    def frontier_blocks(self) -> BoolArray:
        """``(nby, nbx)``: unknown blocks with a known 8-neighbour block; every block when none is known
        (a team that has mapped nothing inside the field yet may go anywhere in it)."""
        bk = self.block_known()
        if not bk.any():
            return np.ones_like(bk)
        return frontier(bk)

    def cell_centre(self, row: int, col: int) -> tuple[float, float]:
        """Centre (m) of window cell ``(row, col)``."""
        return (self.ix0 + col + 0.5) * self.res_m, (self.iy0 + row + 0.5) * self.res_m

    def cell_of(self, x_m: float, y_m: float) -> tuple[int, int] | None:
        """``(row, col)`` of a position in the window, None outside it."""
        c = int(np.floor(x_m / self.res_m)) - self.ix0
        r = int(np.floor(y_m / self.res_m)) - self.iy0
        return (r, c) if 0 <= r < self.ny and 0 <= c < self.nx else None

    def nearest_cell(self, x_m: float, y_m: float) -> tuple[int, int]:
        """``(row, col)`` of the position, clamped into the window (a scout just outside it)."""
        c = int(np.floor(x_m / self.res_m)) - self.ix0
        r = int(np.floor(y_m / self.res_m)) - self.iy0
        return min(max(r, 0), self.ny - 1), min(max(c, 0), self.nx - 1)
