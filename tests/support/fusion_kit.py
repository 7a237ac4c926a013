"""Real ScoutMap processes for the integration suites over routers: synthetic trot logs, ``scout-agent``
replaying them, ``fusion-server`` replicas as Zenoh clients, and what the tests read back (the fused map
of each replica through the fused/tile queryable, the offline merge, counters).

The same moves as tests/integration/test_fusion_end_to_end.py, as :class:`deploy.process.ManagedProcess`
objects (restart, SIGKILL, SIGSTOP by pid) that replay logs in real time, for the mesh, fault matrix and
cluster suites (and the security work, which reruns them with ``--auth``). The readers that tell replicas
apart come from tests/support/fusion_fleet.py, the replica suite's kit.
"""

from __future__ import annotations

import atexit
import functools
import math
import shutil
import signal
import sys
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path

import httpx
import zenoh
from fusion_fleet import Tiles, assert_tiles_equal, clean_env, every_replica_serves, fused_by_replier
from polling import wait_for

from agent.grid import LocalGrid, merge_grids
from agent.kinematics import RobotModel
from agent.proprio_log import write_log
from agent.synthetic import TrotSpec, trot_frames
from deploy.postgres import free_port
from deploy.process import ManagedProcess, ProcessFailed, log_tail
from schemas import codec, keys
from schemas.messages import AppliedList
from schemas.zenoh_config import zenoh_config_json

BIN = Path(sys.executable).parent
ROUTES = {  # start (m) and heading (rad): every route crosses tile borders (x = 0 or y = 0)
    "scout-1": ((-1.5, 0.1), 0.0),
    "scout-2": ((0.4, -1.5), math.pi / 2),
    "scout-3": ((1.2, 1.2), 0.75 * math.pi),
}
__all__ = ["Tiles", "assert_tiles_equal", "clean_env", "free_port", "fused_by_replier"]  # re-exported for the suites


def write_trot_logs(folder: Path, mission: str, duration_s: float, agents: Sequence[str] = tuple(ROUTES)
                    ) -> dict[str, Path]:
    """One synthetic trot log per agent (500 Hz, 0.5 m/s along its route of :data:`ROUTES`)."""
    robot = RobotModel.load("laikago")
    folder.mkdir(parents=True, exist_ok=True)
    out = {}
    for agent in agents:
        start, heading = ROUTES[agent]
        frames = trot_frames(robot, TrotSpec(duration_s=duration_s, mission=mission, agent=agent, speed_mps=0.5,
                                             start_xy_m=start, heading_rad=heading))
        out[agent] = folder / f"{agent}.proprio"
        write_log(out[agent], frames)
    return out


MESH_MISSION = "mesh"
"""The mission of the suites over the mesh: each test has its own routers and database, so they share
one set of logs (:func:`shared_trot_logs`)."""
_SHARED_LOGS = Path(tempfile.mkdtemp(prefix="scoutmap-trot-logs-"))
atexit.register(shutil.rmtree, _SHARED_LOGS, True)


@functools.cache
def _shared_logs(mission: str, duration_s: float, agents: tuple[str, ...]) -> tuple[tuple[str, Path], ...]:
    folder = _SHARED_LOGS / f"{mission}-{duration_s:g}"
    return tuple(write_trot_logs(folder, mission, duration_s, agents).items())


def shared_trot_logs(duration_s: float, agents: Sequence[str], mission: str = MESH_MISSION) -> dict[str, Path]:
    """The logs of ``agents``: every agent of :data:`ROUTES` is written once per test session (by
    :func:`write_trot_logs`), so suites asking for the same duration share the cost (seconds of CPU each)."""
    return {a: p for a, p in _shared_logs(mission, duration_s, tuple(ROUTES)) if a in agents}


def agent_process(folder: Path, endpoint: str, mission: str, agent: str, log: Path, *extra: str,
                  name: str | None = None) -> ManagedProcess:
    """``scout-agent`` replaying ``log`` in real time through ``endpoint``; its grid goes to
    ``folder/<name>/grid.npz``, its output to ``folder/<name>.log`` (not started yet)."""
    name = name or agent
    cmd = [str(BIN / "scout-agent"), "--mission", mission, "--agent", agent, "--robot", "laikago",
           "--connect", endpoint, "--proprio", str(log), "--out", str(folder / name), "--publish-period", "0.2",
           "--status-period", "0.25", "--realtime", "--log-level", "INFO", *extra]
    return ManagedProcess(name, cmd, folder / f"{name}.log", env=clean_env())


def finish_agent(agent: ManagedProcess, timeout_s: float = 90.0) -> str:
    """Wait for a graceful end (exit 0) and return its output."""
    code = agent.wait(timeout_s)
    out = log_tail(agent.log_path, 100_000)
    assert code == 0, out[-3000:]
    return out


def agent_grid(folder: Path, name: str) -> LocalGrid:
    return LocalGrid.load(folder / name / "grid.npz")


def offline_merge(folder: Path, names: Sequence[str]) -> Tiles:
    """The merge of the named agents' saved grids: what the fused map must equal."""
    return merge_grids(agent_grid(folder, name) for name in names)


def server_answers(endpoint: str, mission: str, timeout_s: float = 1.0) -> bool:
    """True once a fusion server answers its applied queryable through ``endpoint``."""
    conf = zenoh.Config.from_json5(zenoh_config_json("client", connect=[endpoint]))
    with zenoh.open(conf) as session:
        for reply in session.get(keys.fused_applied(mission, "nobody"), timeout=timeout_s):
            if reply.ok is not None:
                codec.decode_as(reply.ok.payload.to_bytes(), AppliedList)
                return True
    return False


def fusion_process(folder: Path, name: str, endpoint: str, db: str, http_port: int, *extra: str,
                   env: Mapping[str, str] | None = None) -> ManagedProcess:
    """``fusion-server`` as a Zenoh client of ``endpoint`` on store ``db`` (not started yet); short
    commit and resync intervals, as in the end-to-end suite."""
    cmd = [str(BIN / "fusion-server"), "--connect", endpoint, "--http", f"127.0.0.1:{http_port}", "--db", db,
           "--log-level", "warning", *extra]
    full_env = clean_env(SCOUTMAP_COMMIT_INTERVAL_S="0.1", SCOUTMAP_RESYNC_MIN_INTERVAL_S="0.2", **(env or {}))
    return ManagedProcess(name, cmd, folder / f"{name}.log", env=full_env)


def wait_http(process: ManagedProcess, http_port: int, timeout_s: float = 60.0) -> None:
    """Until the server's ``/api/v1/health`` answers (:class:`ProcessFailed` with its log otherwise)."""
    def healthy() -> bool:
        process.check_running()
        try:
            return httpx.get(f"http://127.0.0.1:{http_port}/api/v1/health", timeout=1.0).status_code == 200
        except httpx.HTTPError:
            return False

    if not wait_for(healthy, timeout_s, every_s=0.2):
        raise ProcessFailed(f"{process.name} not healthy after {timeout_s} s:\n{log_tail(process.log_path)}")


def registry_counters(http_port: int) -> dict[str, float]:
    """The server's registry counters from its Prometheus ``/metrics``."""
    text = httpx.get(f"http://127.0.0.1:{http_port}/metrics", timeout=10.0).text
    out = {}
    for line in text.splitlines():
        if line.startswith('scoutmap_registry_events_total{counter="'):
            name, value = line.split('"')[1], line.rsplit(" ", 1)[1]
            out[name] = float(value)
    return out


def agents_seen(http_port: int, mission: str) -> set[str]:
    """The agents a server has merged something of (its REST mission meta; empty before the mission)."""
    try:
        resp = httpx.get(f"http://127.0.0.1:{http_port}/api/v1/missions/{mission}", timeout=5.0)
    except httpx.HTTPError:
        return set()
    return set(resp.json()["agents"]) if resp.status_code == 200 else set()


def holds_agents(http_port: int, agents: set[str], mission: str) -> bool:
    """True when the server has merged something of exactly ``agents`` (a ``wait_for`` condition)."""
    return agents_seen(http_port, mission) == agents


def assert_every_replica_holds(endpoint: str, mission: str, want: Tiles, replicas: int) -> None:
    """Each of ``replicas`` fusion servers answers with exactly the offline merge ``want`` (asked again
    for a few seconds: a replica may still be merging the last resync replies)."""
    wait_for(lambda: every_replica_serves(endpoint, mission, want, replicas), 10.0, every_s=0.5)
    by_replier = fused_by_replier(endpoint, mission)
    assert len(by_replier) == replicas, f"{len(by_replier)} replicas answered, {replicas} expected"
    for tiles in by_replier.values():
        assert_tiles_equal(tiles, want)


def stop_all(processes: Sequence[ManagedProcess]) -> None:
    """Whatever still runs, SIGTERM then SIGKILL (test teardown)."""
    for process in processes:
        process.stop(10.0, signal.SIGTERM)
