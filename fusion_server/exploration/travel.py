"""Travel cost from one cell to every cell of a cost grid: the ``paths/plan`` graph, single source.

The graph is the planner's (fusion_server.paths.plan): 8-connected cell centres, an edge costing its
length times the mean of its two cells' costs (the exact line integral of the straight move). One
Dijkstra from the scout gives the cost of reaching every candidate target at once, which is what ranking
hundreds of frontier blocks per re-plan needs (``paths.plan`` answers one start and one goal).

:func:`cheapest_cells` reads the cheapest path itself off the same Dijkstra, and :func:`smooth_cells`
straightens it (any-angle by line of sight): an 8-connected path over uniform unknown ground is a
staircase of straight and diagonal legs, longer than the straight line and full of turns for the trot;
a leg is replaced by the straight segment whenever no cell under that segment costs more than the
dearest cell of the legs it replaces and the segment costs no more than those legs, so a shortcut
never cuts across ground the path went round.
"""

from __future__ import annotations

import itertools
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


def cheapest_cells(graph: csr_matrix, shape: tuple[int, int], start: tuple[int, int],
                   goal: tuple[int, int]) -> list[tuple[int, int]]:
    """Cells ``(row, col)`` of the cheapest path from ``start`` to ``goal`` (both ends included); empty
    when the goal cannot be reached."""
    nx = shape[1]
    s, g = start[0] * nx + start[1], goal[0] * nx + goal[1]
    dist, pred = dijkstra(graph, directed=False, indices=s, return_predecessors=True)
    if not np.isfinite(dist[g]):
        return []
    out = [g]
    while out[-1] != s:
        out.append(int(pred[out[-1]]))
    return [(int(i // nx), int(i % nx)) for i in reversed(out)]


def segment_cells(a: tuple[int, int], b: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Rows and columns of the cells the straight segment between two cell centres passes (sampled
    every quarter cell, both ends included)."""
    n = max(2, 4 * max(abs(b[0] - a[0]), abs(b[1] - a[1])) + 1)
    t = np.linspace(0.0, 1.0, n)
    rows = np.rint(a[0] + t * (b[0] - a[0])).astype(np.int64)
    cols = np.rint(a[1] + t * (b[1] - a[1])).astype(np.int64)
    return rows, cols


def smooth_cells(cells: list[tuple[int, int]], cost: np.ndarray) -> list[tuple[int, int]]:
    """``cells`` (a path) reduced to the vertices of its line-of-sight shortcuts: from each vertex, the
    farthest later cell whose straight segment meets no cell dearer than the dearest path cell between
    them (and no infinite one) and costs no more than that stretch of the path (the line integrals in
    cell units). The second rule keeps a path that starts on dear ground (a scout in the field's edge
    band or on a steep wall) leaving it the cheapest way, instead of cutting straight along it."""
    if len(cells) <= 2:
        return list(cells)
    path_cost = np.array([cost[r, c] for r, c in cells])
    steps = np.array([math.hypot(b[0] - a[0], b[1] - a[1]) for a, b in itertools.pairwise(cells)])
    along = np.concatenate([[0.0], np.cumsum(steps * 0.5 * (path_cost[1:] + path_cost[:-1]))])
    out = [cells[0]]
    i = 0
    while i < len(cells) - 1:
        best = i + 1
        for j in range(len(cells) - 1, i + 1, -1):
            rows, cols = segment_cells(cells[i], cells[j])
            seg = cost[rows, cols]
            if not (np.all(np.isfinite(seg)) and float(seg.max()) <= float(path_cost[i:j + 1].max()) + 1e-9):
                continue
            length = math.hypot(cells[j][0] - cells[i][0], cells[j][1] - cells[i][1])
            if length * float(seg.mean()) <= float(along[j] - along[i]) * (1.0 + 1e-6) + 1e-9:
                best = j
                break
        out.append(cells[best])
        i = best
    return out
