"""``sim-fleet explore``: a team of scouts that ask the fusion server where to go (docs/design.md "Team
exploration"), one spawned process per scout as in ``run``, and the coverage they reach over time.

Each scout starts on level ground (the terrain's landmarks inside the field, then a ring round its
centre), walks one metre out while it asks for its first task, then follows the tasks' paths on its own
estimate until the duration ends or the server says the field is covered.

Coverage, the share of the field's ``block_m`` blocks holding elevation, is reported three ways:

- ``own``: the union of the scouts' own grids (what they published), sampled by each scout;
- ``footprint``: the blocks the scouts' true footholds touched (evaluation only, never seen by a scout);
- ``fused``: the fusion server's elevation raster over the field, polled on the wall clock when the
  server's HTTP address is known (its ``/coverage`` route's answer is kept beside it when it has one).

Outputs in ``DIR``: the run folder of ``run`` plus ``exploration.json`` (curves and totals),
``coverage.png`` and ``exploration.png`` (the fused elevation with the scouts' tracks).
"""

from __future__ import annotations

import json
import math
import threading
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np

from sim_fleet.fleet.coverage import BlockGrid, team_curve
from sim_fleet.fleet.explorer import explore_start
from sim_fleet.fleet.job import ScoutJob
from sim_fleet.fleet.pool import run_fleet, write_summary
from sim_fleet.settings import SimSettings
from sim_fleet.terrains.base import Terrain

COVERAGE_PERIOD_S = 5.0
"""Mission seconds between two points of the team's coverage curves (the scouts sample as often)."""
POLL_PERIOD_S = 5.0
"""Wall seconds between two reads of the fused map's coverage."""


def explore_jobs(settings: SimSettings, terrain: Terrain, out: Path, connect: list[str],
                 state_dir: Path | None = None) -> list[ScoutJob]:
    """One exploring job per scout: its start, the settings' fields, publishing to ``connect``."""
    field = settings.field_bbox
    landmarks = list(terrain.landmarks.values())
    jobs = []
    for i in range(settings.scouts):
        start, ahead = explore_start(field, i, settings.scouts, landmarks)
        jobs.append(ScoutJob(**{
            **settings.explore_job_fields(i), "route": [start, ahead], "route_name": "explore",
            "out_dir": str(out), "publish": settings.publish, "connect": list(connect),
            "state_dir": str(state_dir) if state_dir else None,
        }))
    return jobs


def bearer(token: str | None) -> dict[str, str]:
    """The REST headers of a locked server (``Authorization: Bearer``), none without a token."""
    return {"Authorization": f"Bearer {token}"} if token else {}


def fused_blocks(base: str, mission: str, grid: BlockGrid, timeout_s: float = 10.0,
                 token: str | None = None) -> set[int] | None:
    """Blocks of the field whose cells hold elevation in the fused map (None: no map or no answer)."""
    bbox = ",".join(f"{v:g}" for v in grid.field)
    try:
        resp = httpx.get(f"{base}/api/v1/missions/{mission}/layers/elevation", headers=bearer(token),
                         params={"bbox": bbox, "stat": "n", "format": "json"}, timeout=timeout_s)
    except httpx.HTTPError:
        return None
    if resp.status_code != 200:
        return None
    raster = resp.json()
    data = np.array([[np.nan if v is None else v for v in row] for row in raster["data"]], dtype=float)
    if data.size == 0:
        return set()
    x0, y0 = raster["origin"]
    res = float(raster["res"])
    rows, cols = np.nonzero(np.isfinite(data) & (data > 0))
    return grid.blocks_of_points(x0 + (cols + 0.5) * res, y0 + (rows + 0.5) * res)


def server_coverage(base: str, mission: str, block_m: float, timeout_s: float = 5.0,
                    token: str | None = None) -> dict[str, Any] | None:
    """The server's own ``/coverage`` answer (None where the route is missing or fails)."""
    try:
        resp = httpx.get(f"{base}/api/v1/missions/{mission}/coverage", params={"block_m": block_m},
                         timeout=timeout_s, headers=bearer(token))
    except httpx.HTTPError:
        return None
    return resp.json() if resp.status_code == 200 else None


class CoveragePoller:
    """A thread reading the fused map's coverage every ``POLL_PERIOD_S`` wall seconds (with the wall time
    since the fleet started and the scouts' mission time as the server last heard it)."""

    def __init__(self, base: str, mission: str, grid: BlockGrid, period_s: float = POLL_PERIOD_S,
                 token: str | None = None) -> None:
        self.base, self.mission, self.grid, self.period_s, self.token = base, mission, grid, period_s, token
        self.samples: list[dict[str, Any]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="coverage-poller", daemon=True)
        self._t0 = time.monotonic()

    def __enter__(self) -> CoveragePoller:
        self._t0 = time.monotonic()
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=30)

    def _mission_time(self) -> float | None:
        try:
            resp = httpx.get(f"{self.base}/api/v1/missions/{self.mission}/agents", params={"trail_max": 0},
                             timeout=5.0, headers=bearer(self.token))
            if resp.status_code != 200:
                return None
            body = resp.json()
            agents = body.get("agents", body) if isinstance(body, dict) else body
            rows = agents.values() if isinstance(agents, dict) else agents
            times = [float(a["t"]) for a in rows if isinstance(a, dict) and a.get("t") is not None]
            return min(times) if times else None
        except (httpx.HTTPError, ValueError, KeyError, TypeError):
            return None

    def sample(self) -> dict[str, Any]:
        blocks = fused_blocks(self.base, self.mission, self.grid, token=self.token)
        row: dict[str, Any] = {"wall_s": time.monotonic() - self._t0, "mission_t_s": self._mission_time(),
                               "fused": None if blocks is None else self.grid.fraction(blocks)}
        answer = server_coverage(self.base, self.mission, self.grid.block_m, token=self.token)
        if answer is not None:
            row["server"] = answer
        self.samples.append(row)
        return row

    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            self.sample()


def summarize(summaries: list[dict[str, Any]], grid: BlockGrid, duration_s: float,
              poller: CoveragePoller | None, final_fused: set[int] | None) -> dict[str, Any]:
    """The fleet's exploration figures: team curves over mission time and the totals."""
    period = COVERAGE_PERIOD_S
    end_s = max([duration_s, *(float(s["sim_time_s"]) for s in summaries)])  # the last batch may end past it
    times = [round(k * period, 6) for k in range(math.floor(end_s / period) + 1)]
    if times[-1] < end_s:
        times.append(end_s)
    own = [[(float(t), list(o)) for t, o, _ in s["exploration"]["coverage_series"]] for s in summaries]
    foot = [[(float(t), list(f)) for t, _, f in s["exploration"]["coverage_series"]] for s in summaries]
    return {
        "field": list(grid.field), "block_m": grid.block_m, "blocks": grid.count,
        "times_s": times, "team_own": team_curve(own, grid, times), "team_footprint": team_curve(foot, grid, times),
        "fused_samples": poller.samples if poller is not None else [],
        "final": {
            "own": team_curve(own, grid, [math.inf])[0], "footprint": team_curve(foot, grid, [math.inf])[0],
            "fused": None if final_fused is None else grid.fraction(final_fused),
            "distance_m": sum(float(s["odometer_m"]) for s in summaries),
            "falls": sum(bool(s["fell"]) for s in summaries),
            "mission_time_s": min(float(s["sim_time_s"]) for s in summaries),
            "tasks": {k: sum(int(s["exploration"]["tasks"].get(k, 0)) for s in summaries)
                      for k in ("tasks_taken", "tasks_reached", "tasks_abandoned", "hazards")},
        },
    }


def run_explore(settings: SimSettings, terrain: Terrain, out: Path, connect: list[str],
                server_url: str | None = None, progress: bool = True, state_dir: Path | None = None,
                token: str | None = None) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """Run the exploring fleet; returns the scouts' summaries and the exploration figures (also written
    to ``out/exploration.json`` with the pictures). ``token``: the REST bearer of a locked server."""
    from sim_fleet.fleet.explore_plots import plot_coverage, plot_exploration

    grid = BlockGrid(settings.field_bbox, settings.block_m)
    jobs = explore_jobs(settings, terrain, out, connect, state_dir)
    poller = CoveragePoller(server_url, settings.mission, grid, token=token) if server_url else None
    if poller is not None:
        with poller:
            summaries = run_fleet(jobs, progress=progress)
        final = fused_blocks(server_url, settings.mission, grid, token=token) if server_url else None
    else:
        summaries = run_fleet(jobs, progress=progress)
        final = None
    figures = summarize(summaries, grid, settings.duration_s, poller, final)
    write_summary(out, summaries, {"settings": settings.model_dump(), "terrain": settings.terrain,
                                   "command": "explore"})
    (out / "exploration.json").write_text(json.dumps(figures, indent=2))
    figures["pictures"] = [str(plot_coverage(figures, out / "coverage.png")),
                           str(plot_exploration(out, figures, server_url, settings.mission, token))]
    return summaries, figures
