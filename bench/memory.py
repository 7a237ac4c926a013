"""Memory per known cell on the server and per visited cell in an agent (tracemalloc: numpy reports its
array buffers to it, so the figures are the bytes the data structures hold, without the interpreter).

Two ways to cover ground, at 0.25 m cells:

- ``area``: every cell of a ``--side-m`` square observed (every layer), the dense extreme;
- ``walk``: a scout's walk of ``--walk-m`` metres (a lawnmower with 8 m between lines), observations
  in a 0.5 m band under the body: tiles are crossed, not filled, as in the field.

Agent: one LocalGrid fed those observations; bytes over the visited cells (any layer). Server: the
same observations as deltas from ``--agents`` agents (each observes the whole pattern, so every tile
has that many contributions), merged by a MissionMap; bytes over the known cells of the fused map,
once with only the contributions (what the ingest keeps) and once after every fused tile was read
(the cache the REST reads build).

Prints one JSON object.
"""

from __future__ import annotations

import argparse
import gc
import json
import sys
import tracemalloc
from typing import Any

import numpy as np

from agent.grid import LocalGrid
from fusion_server.fused_map import MissionMap, columns_of
from schemas.limits import STATS_LAYERS

RES_M = 0.25


def pattern(kind: str, side_m: float, walk_m: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Observation points: a filled square or a lawnmower walk (0.5 m band)."""
    if kind == "area":
        c = (np.arange(int(side_m / RES_M)) + 0.5) * RES_M
        x, y = np.meshgrid(c, c)
        return x.ravel(), y.ravel()
    s = np.arange(0.0, walk_m, 0.05)
    line = (s // 100.0).astype(np.int64)
    along = s % 100.0
    x = np.where(line % 2 == 0, along, 100.0 - along)
    y = 8.0 * line + rng.uniform(-0.25, 0.25, s.shape[0])
    return x, y


def feed(grid: LocalGrid, x: np.ndarray, y: np.ndarray, rng: np.random.Generator) -> None:
    for layer in STATS_LAYERS:
        grid.add_stats(layer, x, y, rng.normal(0.3, 0.1, x.shape[0]), 1.0)
    grid.add_slip(x, y, rng.integers(0, 3, x.shape[0]), rng.integers(0, 2, x.shape[0]), 1.0)


def measured(build: Any) -> tuple[int, Any]:
    """Bytes still allocated by ``build()``'s result (tracemalloc), and the result."""
    gc.collect()
    tracemalloc.start()
    before = tracemalloc.get_traced_memory()[0]
    obj = build()
    gc.collect()
    after = tracemalloc.get_traced_memory()[0]
    tracemalloc.stop()
    return after - before, obj


def run(kind: str, side_m: float, walk_m: float, agents: int) -> dict[str, Any]:
    rng = np.random.default_rng(0)
    x, y = pattern(kind, side_m, walk_m, rng)

    def agent_grid() -> LocalGrid:
        grid = LocalGrid("mem", "scout-0", 1, RES_M)
        feed(grid, x, y, np.random.default_rng(1))
        return grid

    grid_bytes, grid = measured(agent_grid)
    visited = 0
    for tile in grid.tiles():
        data = grid.tile_data(*tile)
        known = data.footholds > 0
        for stats in data.stats.values():
            known |= stats.n > 0
        visited += int(np.count_nonzero(known))
    deltas = []
    for a in range(agents):
        g = LocalGrid("mem", f"scout-{a}", 1, RES_M)
        feed(g, x, y, np.random.default_rng(2 + a))
        deltas += g.take_deltas()
    del grid

    def server_map() -> MissionMap:
        mm = MissionMap("mem", RES_M, "stride")
        mm.merge_columns(columns_of(deltas))
        mm.finish_batch()
        return mm

    map_bytes, mm = measured(server_map)
    tracemalloc.start()
    before = tracemalloc.get_traced_memory()[0]
    known_cells = 0
    for tile in mm.tiles():
        fused = mm._fused_of(tile)  # builds the cache, as a REST read does
        if fused is not None:
            known_cells += int(np.count_nonzero(fused.known()))
    gc.collect()
    cache_bytes = tracemalloc.get_traced_memory()[0] - before
    tracemalloc.stop()
    return {
        "observations": int(x.shape[0]), "agent_visited_cells": visited, "agent_tiles": len(mm.tiles()),
        "agent_bytes_per_visited_cell": round(grid_bytes / max(visited, 1), 1),
        "server_agents": agents, "server_contributions": mm.contribution_count(),
        "server_known_cells": known_cells,
        "server_bytes_per_known_cell": round(map_bytes / max(known_cells, 1), 1),
        "server_bytes_per_known_cell_with_fused_cache": round((map_bytes + cache_bytes) / max(known_cells, 1), 1),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--side-m", type=float, default=64.0)
    p.add_argument("--walk-m", type=float, default=2000.0)
    p.add_argument("--agents", type=int, default=2)
    args = p.parse_args(argv)
    result = {kind: run(kind, args.side_m, args.walk_m, args.agents) for kind in ("area", "walk")}
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
