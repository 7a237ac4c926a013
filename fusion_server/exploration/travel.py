"""Travel cost from one cell to every cell of a cost grid: the ``paths/plan`` graph, single source.

The graph is the planner's (fusion_server.paths.plan): 8-connected cell centres, an edge costing its
length times the mean of its two cells' costs (the exact line integral of the straight move). One
Dijkstra from the scout gives the cost of reaching every candidate target at once, which is what ranking
hundreds of frontier blocks per re-plan needs (``paths.plan`` answers one start and one goal).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.sparse import coo_matrix, csr_matrix
from scipy.sparse.csgraph import dijkstra

_STEPS = ((1, 0, 1.0), (0, 1, 1.0), (1, 1, math.sqrt(2.0)), (1, -1, math.sqrt(2.0)))
"""Half of the 8-neighbourhood (the graph is undirected): (dx, dy, step length in cells)."""


def cost_graph(cost: np.ndarray, res_m: float) -> csr_matrix:
    """The undirected grid graph of ``cost`` (``(ny, nx)``, per metre), nodes numbered row-major."""
    ny, nx = cost.shape
    index = np.arange(nx * ny).reshape(ny, nx)
    rows, cols, vals = [], [], []
    for dx, dy, step in _STEPS:
        ya, yb = (0, ny - dy) if dy >= 0 else (-dy, ny)
        a = index[ya:yb, 0:nx - dx]
        b = index[ya + dy:yb + dy, dx:nx]
        ca = cost[ya:yb, 0:nx - dx]
        cb = cost[ya + dy:yb + dy, dx:nx]
        rows.append(a.ravel())
        cols.append(b.ravel())
        vals.append((step * res_m * (ca + cb) / 2).ravel())
    return coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                      shape=(nx * ny, nx * ny)).tocsr()


def travel_costs(graph: csr_matrix, shape: tuple[int, int], start: tuple[int, int]) -> np.ndarray:
    """``(ny, nx)`` cheapest cost from cell ``start = (row, col)`` to every cell (inf if unreachable)."""
    ny, nx = shape
    dist = dijkstra(graph, directed=False, indices=start[0] * nx + start[1])
    return np.asarray(dist).reshape(ny, nx)
