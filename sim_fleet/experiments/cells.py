"""Cells of a grid (a scout's own, or several merged) as flat arrays, and positions along a route: the
selections every analysis makes (ramp segments, sloped cells, route corridors, distance walked)."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from agent.grid import LocalGrid
from schemas.geometry import cell_center
from schemas.limits import SLIP_LAYER, STATS_LAYERS
from schemas.raster import rasterize
from schemas.tile import TileData

TileKey = tuple[int, int]
Bbox = tuple[float, float, float, float]


@dataclass(frozen=True)
class Cells:
    """Every known cell of a grid: centres (m) and, per layer, the cell's value (NaN unknown): the mean
    of the statistics layers, and the slip layer's ``footholds`` and ``events`` counts."""

    x_m: np.ndarray
    y_m: np.ndarray
    values: Mapping[str, np.ndarray]
    res_m: float

    def select(self, mask: np.ndarray) -> Cells:
        return Cells(self.x_m[mask], self.y_m[mask], {k: v[mask] for k, v in self.values.items()}, self.res_m)

    def where(self, predicate: Callable[[np.ndarray, np.ndarray], np.ndarray]) -> Cells:
        return self.select(np.asarray(predicate(self.x_m, self.y_m), dtype=bool))

    def mean(self, layer: str) -> float:
        """Mean of the known cells' values of a statistics layer (NaN when none)."""
        v = self.values[layer]
        v = v[np.isfinite(v)]
        return float(v.mean()) if v.size else float("nan")

    def slip_events(self) -> int:
        return int(np.nansum(self.values["events"]))

    def footholds(self) -> int:
        return int(np.nansum(self.values["footholds"]))

    def slip_rate(self) -> float:
        """Slip events per foothold over these cells (NaN without a foothold)."""
        fh = self.footholds()
        return self.slip_events() / fh if fh else float("nan")


def grid_cells(source: LocalGrid | Mapping[TileKey, TileData], res_m: float | None = None,
               bbox: Bbox | None = None) -> Cells:
    """The known cells of a scout's grid, or of merged tiles (``merge_grids``; then ``res_m`` and
    ``bbox`` are needed)."""
    tiles: Mapping[TileKey, TileData]
    if isinstance(source, LocalGrid):
        res = source.res_m
        box = bbox or source.bounds()
        tiles = {key: tile for key in source.tiles() if (tile := source.tile_data(*key)) is not None}
    else:
        if res_m is None or bbox is None:
            raise ValueError("merged tiles need res_m and bbox")
        res, box = res_m, bbox
        tiles = source

    def getter(tx: int, ty: int) -> TileData | None:
        return tiles.get((tx, ty))
    if box is None:
        empty = np.empty(0)
        return Cells(empty, empty, {k: empty for k in (*STATS_LAYERS, "footholds", "events")}, res)
    rasters = {layer: rasterize(getter, layer, "mean", box, res) for layer in STATS_LAYERS}
    rasters["footholds"] = rasterize(getter, SLIP_LAYER, "footholds", box, res)
    rasters["events"] = rasterize(getter, SLIP_LAYER, "events", box, res)
    known = np.zeros(rasters["elevation"].shape, dtype=bool)
    for r in rasters.values():
        known |= np.isfinite(r.data)
    rows, cols = np.nonzero(known)
    ix0, iy0 = rasters["elevation"].cell_origin()
    cx, cy = cell_center(ix0 + cols, iy0 + rows, res)
    return Cells(np.asarray(cx, dtype=np.float64), np.asarray(cy, dtype=np.float64),
                 {k: r.data[rows, cols] for k, r in rasters.items()}, res)


def merged_bbox(grids: Sequence[LocalGrid]) -> Bbox | None:
    """The union of the grids' bounds."""
    boxes = [b for b in (g.bounds() for g in grids) if b is not None]
    if not boxes:
        return None
    return (min(b[0] for b in boxes), min(b[1] for b in boxes), max(b[2] for b in boxes), max(b[3] for b in boxes))


def route_position(route: Sequence[tuple[float, float]], x_m: np.ndarray, y_m: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
    """For each point, the arc length (m, from the route's start) of the nearest point of the polyline
    and the distance to it."""
    pts = np.asarray(route, dtype=np.float64)
    x = np.asarray(x_m, dtype=np.float64)[:, None]
    y = np.asarray(y_m, dtype=np.float64)[:, None]
    a, b = pts[:-1], pts[1:]
    seg = b - a
    length = np.linalg.norm(seg, axis=1)
    s0 = np.concatenate([[0.0], np.cumsum(length)])[:-1]
    safe = np.where(length > 0, length, 1.0)
    u = np.clip(((x - a[:, 0]) * seg[:, 0] + (y - a[:, 1]) * seg[:, 1]) / safe**2, 0.0, 1.0)
    px = a[:, 0] + u * seg[:, 0]
    py = a[:, 1] + u * seg[:, 1]
    d = np.hypot(x - px, y - py)
    best = np.argmin(d, axis=1)
    rows = np.arange(d.shape[0])
    return s0[best] + u[rows, best] * length[best], d[rows, best]


def route_length(route: Sequence[tuple[float, float]]) -> float:
    pts = np.asarray(route, dtype=np.float64)
    return float(np.sum(np.linalg.norm(np.diff(pts, axis=0), axis=1)))
