"""Team exploration end to end: a real ``fusion-server`` (its embedded Zenoh router, its planner) and
simulated scouts in their own processes asking it for tasks over Zenoh.

1. ``sim-fleet explore``: 2 scouts on an 8 × 8 m flat field reach in 40 s a stated share of the field's 2 m
   blocks in the fused map, every scout reaching targets, no fall.
2. A scout SIGKILLed while it walks to its target: the server releases the target (its liveliness
   token is gone) and the remaining scout takes the area over (it is sent into the block the killed
   scout was walking to, or maps it on the way).
"""

from __future__ import annotations

import contextlib
import json
import multiprocessing as mp
import os
import signal
import socket
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from polling import wait_for

from sim_fleet.fleet.coverage import BlockGrid
from sim_fleet.fleet.explore import explore_jobs, fused_blocks
from sim_fleet.fleet.lifetime import stop_process
from sim_fleet.fleet.pool import run_scout
from sim_fleet.settings import SimSettings
from sim_fleet.terrains.registry import make_terrain

pytestmark = pytest.mark.slow

BIN = Path(sys.executable).parent
FIELD = "-4,-4,4,4"
COVERAGE_40S = 0.5
"""Share of the 16 blocks two scouts map in 40 s of mission time: each walks about 7 m after its 1 s
stand and the 1 m walk out; a block entered every 2 m or so when the targets waste little travel (a run
on this machine had 69 % of the blocks known after 30 s)."""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextlib.contextmanager
def fusion_server(tmp: Path) -> Iterator[tuple[str, str]]:
    """A fusion server on free ports with the test field; yields (http base, zenoh endpoint)."""
    http, zport = _free_port(), _free_port()
    endpoint = f"tcp/127.0.0.1:{zport}"
    log = (tmp / "server.log").open("wb")
    proc = subprocess.Popen([str(BIN / "fusion-server"), "--http", f"127.0.0.1:{http}", "--listen", endpoint,
                             "--db", str(tmp / "db.sqlite"), f"--field={FIELD}"], stdout=log, stderr=subprocess.STDOUT)
    base = f"http://127.0.0.1:{http}"

    def healthy() -> bool:
        try:
            return httpx.get(f"{base}/api/v1/health", timeout=1.0).status_code == 200
        except httpx.HTTPError:
            return False

    try:
        assert wait_for(healthy, timeout_s=240.0, every_s=0.2), (tmp / "server.log").read_text()[-2000:]
        yield base, endpoint
    finally:
        stop_process(proc, timeout_s=20.0)
        log.close()


def _tasks(base: str, mission: str) -> dict[str, dict[str, Any]]:
    try:
        resp = httpx.get(f"{base}/api/v1/missions/{mission}/tasks", timeout=5.0)
    except httpx.HTTPError:
        return {}
    return {t["agent"]: t for t in resp.json()["tasks"]} if resp.status_code == 200 else {}


def _mission_t(base: str, mission: str, agent: str) -> float:
    try:
        resp = httpx.get(f"{base}/api/v1/missions/{mission}/agents/{agent}", params={"trail_max": 0}, timeout=5.0)
    except httpx.HTTPError:
        return 0.0
    return float(resp.json().get("t") or 0.0) if resp.status_code == 200 else 0.0


def test_two_scouts_cover_a_small_field(tmp_path: Path) -> None:
    mission = "explore-2"
    with fusion_server(tmp_path) as (base, endpoint):
        out = tmp_path / "run"
        proc = subprocess.run(
            [str(BIN / "sim-fleet"), "explore", "--scouts", "2", "--terrain", "flat", f"--field={FIELD}",
             "--duration", "40", "--speedup", "0", "--connect", endpoint, "--server-url", base,
             "--mission", mission, "--out", str(out), "--no-progress"],
            capture_output=True, text=True, timeout=2400, env={**os.environ, "COLUMNS": "160"},
        )
        assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
        figures = json.loads((out / "exploration.json").read_text())
        final = figures["final"]
        assert final["falls"] == 0
        assert final["fused"] >= COVERAGE_40S, f"fused coverage {final['fused']:.2f} < {COVERAGE_40S}: {final}"
        # the fused map holds what the scouts' own grids hold (nothing lost on the way)
        assert final["fused"] >= final["own"] - 1e-9
        summary = json.loads((out / "run_summary.json").read_text())
        for scout in summary["scouts"]:  # each followed several targets (a target ends when reached or
            # when its block is mapped on the way)
            assert scout["exploration"]["tasks"]["tasks_taken"] >= 2, scout["exploration"]["tasks"]
        assert "team exploration" in proc.stdout and (out / "coverage.png").exists() \
            and (out / "exploration.png").exists()
        # the statuses carried the task: the server shows both scouts with their own account
        tasks = _tasks(base, mission)
        assert set(tasks) == {"scout-1", "scout-2"}
        assert all(t["task_state"] in ("en_route", "reached", "idle", "abandoned") for t in tasks.values())


def test_a_killed_scouts_target_is_released_and_its_area_taken_over(tmp_path: Path) -> None:
    mission = "explore-kill"
    ctx = mp.get_context("spawn")
    with fusion_server(tmp_path) as (base, endpoint):
        settings = SimSettings.explicit(scouts=2, terrain="flat", field=FIELD, duration_s=150.0, speedup=0.0,
                                        mission=mission, connect=[endpoint])
        jobs = explore_jobs(settings, make_terrain("flat"), tmp_path / "run", [endpoint])
        procs = [ctx.Process(target=run_scout, args=(job,), name=job.agent) for job in jobs]
        for p in procs:
            p.start()
        try:
            grid = BlockGrid(tuple(float(v) for v in FIELD.split(",")), 2.0)  # type: ignore[arg-type]

            def walking_far_from_target() -> bool:
                """scout-2 en route, still outside its target's block (more than 1.6 m from its centre)."""
                t = _tasks(base, mission).get("scout-2", {})
                if t.get("task_state") != "en_route" or t.get("target") is None or t.get("position") is None:
                    return False
                (x, y), (px, py) = t["target"], t["position"]
                return _mission_t(base, mission, "scout-2") > 3.0 and ((x - px) ** 2 + (y - py) ** 2) ** 0.5 > 1.6

            assert wait_for(walking_far_from_target, timeout_s=600, every_s=0.5)
            released = tuple(_tasks(base, mission)["scout-2"]["target"])
            (block,) = grid.blocks_of_points([released[0]], [released[1]])
            assert block not in (fused_blocks(base, mission, grid) or set())
            os.kill(procs[1].pid, signal.SIGKILL)  # type: ignore[arg-type]
            procs[1].join(timeout=10)
            # its token is gone at once: the target is released, the scout shown offline without one
            assert wait_for(lambda: (t := _tasks(base, mission).get("scout-2", {})).get("online") is False
                            and t.get("target") is None, timeout_s=30, every_s=0.5), _tasks(base, mission)
            # the remaining scout takes the area over: it is sent into the block scout-2 was walking to, or
            # maps it on its way

            def taken_over() -> bool:
                target = _tasks(base, mission).get("scout-1", {}).get("target")
                if target is not None and grid.blocks_of_points([target[0]], [target[1]]) == {block}:
                    return True
                return block in (fused_blocks(base, mission, grid) or set())

            assert wait_for(taken_over, timeout_s=1800, every_s=1.0), \
                f"block of {released} never taken over: {_tasks(base, mission)}"
            assert procs[0].is_alive() or procs[0].exitcode == 0
        finally:
            for p in procs:
                if p.is_alive():
                    p.kill()
                p.join(timeout=10)
