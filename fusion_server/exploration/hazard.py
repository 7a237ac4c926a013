"""Steep ground in the fused map and the unknown ground just beyond it: what exploration keeps away from.

A proprioceptive scout feels a crater only once its feet are on the wall, and the trot does not get out
of a 25-30° crater floor; the fused map, though, holds the elevation of every cell a scout stood on. A
known cell whose elevation slope (central differences over known neighbours) exceeds ``steep_deg`` is
*steep*; an unknown cell within ``rim_m`` of a steep cell is *beyond a steep rim*, where the crater most
likely goes on. Both get ``hazard_cost`` added per metre, so the planner's travel costs, targets and
paths (the same cost grid) route round them instead of through them; the rest of the cost is
:func:`fusion_server.paths.cell_cost`'s, unchanged.

The field's *edge band* is costly the same way: the cells within ``edge_m`` of the field's border and
those outside it. The scouts walk on their own estimates, which drift by up to about half a metre, and
the simulated ground ends a metre beyond the field: a path along the edge, placed by a drifted estimate,
walks off it. Edge blocks' centres (the targets) lie ``block_m / 2`` = 1 m inside, on the band's inner
border, so every block stays reachable and its walk still maps it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy import ndimage

BoolArray = npt.NDArray[np.bool_]


@dataclass(frozen=True)
class HazardCost:
    """The steepness rule and its cost (defaults of the server's ``explore_*`` settings)."""

    steep_deg: float = 14.0
    """Known slope above which a cell is steep: the lunar undulation stays within 15° and mostly far
    below; crater walls reach 20-30°, and the mapped cells of a wall a scout backed off from or fell on
    start above this."""
    rim_m: float = 1.5
    """Unknown cells this close to a steep cell are costly too: a crater's wall goes on about its radius
    (0.4-1.25 m on the lunar field) past where it was felt."""
    hazard_cost: float = 20.0
    """Added cost per metre (typical ground costs about 1.5): a detour of several metres beats one metre
    of crater."""
    edge_m: float = 1.0
    """Width of the field's costly edge band (and everything outside the field): twice the onboard
    estimate's drift of about 0.5 m, and no wider than half a 2 m block, so edge blocks' centres stay
    outside it."""
    edge_cost: float = 20.0
    """Added cost per metre in the edge band: a path runs along the band's inner border, not in it."""

    def check(self) -> None:
        for name in ("steep_deg", "rim_m", "hazard_cost", "edge_m", "edge_cost"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
        if self.steep_deg >= 90:
            raise ValueError(f"steep_deg must be below 90, got {self.steep_deg!r}")


def slope_rad(elevation_m: np.ndarray, res_m: float) -> np.ndarray:
    """``(ny, nx)`` slope (rad) of each known cell from the known neighbours on either side (central
    difference where both are known, one-sided where one is); NaN where no neighbour along either axis
    is known or the cell itself is unknown."""
    z = np.asarray(elevation_m, dtype=np.float64)
    grads = []
    for axis in (0, 1):
        fwd = np.full_like(z, np.nan)
        bwd = np.full_like(z, np.nan)
        if axis == 0:
            fwd[:-1] = z[1:] - z[:-1]
            bwd[1:] = z[1:] - z[:-1]
        else:
            fwd[:, :-1] = z[:, 1:] - z[:, :-1]
            bwd[:, 1:] = z[:, 1:] - z[:, :-1]
        both = np.isfinite(fwd) & np.isfinite(bwd)
        g = np.where(both, 0.5 * (fwd + bwd), np.where(np.isfinite(fwd), fwd, bwd)) / res_m
        grads.append(g)
    gy, gx = grads
    have = np.isfinite(gx) | np.isfinite(gy)  # a missing axis counts as level (the slope is at least this)
    out = np.arctan(np.hypot(np.nan_to_num(gx, nan=0.0), np.nan_to_num(gy, nan=0.0)))
    return np.where(have & np.isfinite(z), out, np.nan)


def hazard_mask(elevation_m: np.ndarray, known: BoolArray, res_m: float, rule: HazardCost) -> BoolArray:
    """``(ny, nx)``: steep known cells and the unknown cells within ``rim_m`` of one."""
    slope = slope_rad(np.where(known, elevation_m, np.nan), res_m)
    steep = np.nan_to_num(slope, nan=0.0) > math.radians(rule.steep_deg)
    if not steep.any():
        return steep
    r = max(0, math.floor(rule.rim_m / res_m))
    yy, xx = np.mgrid[-r:r + 1, -r:r + 1]
    disk = (xx * xx + yy * yy) * res_m * res_m <= rule.rim_m * rule.rim_m
    near = ndimage.binary_dilation(steep, structure=disk)
    return steep | (near & ~known)


def edge_mask(ix0: int, iy0: int, nx: int, ny: int, res_m: float, field: tuple[float, float, float, float],
              edge_m: float) -> BoolArray:
    """``(ny, nx)`` over the window of cells ``(ix0, iy0, nx, ny)``: cells whose centre lies outside the
    field shrunk by ``edge_m`` on every side (the edge band and all outside the field)."""
    xmin, ymin, xmax, ymax = field
    cx = (np.arange(ix0, ix0 + nx) + 0.5) * res_m
    cy = (np.arange(iy0, iy0 + ny) + 0.5) * res_m
    in_x = (cx > xmin + edge_m) & (cx < xmax - edge_m)
    in_y = (cy > ymin + edge_m) & (cy < ymax - edge_m)
    return ~(in_y[:, None] & in_x[None, :])


def add_hazard(cost: np.ndarray, elevation_m: np.ndarray, known: BoolArray, res_m: float,
               rule: HazardCost, edge: BoolArray | None = None) -> tuple[np.ndarray, BoolArray]:
    """``cost`` with ``hazard_cost`` added on the hazard mask and ``edge_cost`` on ``edge`` (the
    :func:`edge_mask`, None: no edge band), and the union of both masks."""
    mask = hazard_mask(elevation_m, known, res_m, rule)
    out = np.where(mask, cost + rule.hazard_cost, cost)
    if edge is not None:
        out = np.where(edge, out + rule.edge_cost, out)
        mask = mask | edge
    return out, mask
