"""The whole fusion protocol across processes: a Zenoh router process, `fusion-server` as a client of it
(SIGKILLed and restarted mid-run), three `scout-agent` processes replaying synthetic trot logs with 30 %
of their deltas dropped plus duplicates and reordering. Once the agents have stopped gracefully, the
fused map — read through the fused/tile queryable and again from the SQLite store — equals the offline
merge of the agents' local grids (``--out``). Two more runs check the graceful flush after SIGTERM and an
agent restarted with the same ``--state-dir`` healing what its previous epoch lost. Each runs open and
locked: with ``--auth`` the router process carries the policy ``python -m fusion_server.zenoh_acl`` writes
for a zenohd (the same access control engine), the server joins it as user ``fusion``, every scout
authenticates as itself."""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import socket
import sqlite3
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
import zenoh
from polling import wait_for
from zenoh_lock import LOCK_MODES, SERVER_USER, Lock

from agent.grid import LocalGrid, merge_grids
from agent.kinematics import RobotModel
from agent.proprio_log import write_log
from agent.synthetic import TrotSpec, trot_frames
from fusion_server.auth_file import load_auth_file
from fusion_server.fused_map import MissionMap
from fusion_server.service import FusionService
from fusion_server.settings import FusionSettings
from fusion_server.store import Store
from fusion_server.zenoh_acl import users_dictionary, write_private, zenohd_config
from schemas import codec, keys
from schemas.messages import AppliedList, TileState
from schemas.testing import assert_tile_close
from schemas.tile import TileData
from schemas.zenoh_config import zenoh_config_json

pytestmark = pytest.mark.slow

MISSION = "e2e"
BIN = Path(sys.executable).parent
ROUTER = """
import sys, zenoh
with open(sys.argv[1], encoding="utf-8") as f, zenoh.open(zenoh.Config.from_json5(f.read())):
    print("ready", flush=True)
    sys.stdin.read()
"""
ROUTES = {  # start (m) and heading (rad): every route crosses tile borders (x = 0 or y = 0)
    "scout-1": ((-1.5, 0.1), 0.0),
    "scout-2": ((0.4, -1.5), math.pi / 2),
    "scout-3": ((1.2, 1.2), 0.75 * math.pi),
}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def clean_env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("SCOUTMAP_")}
    env.update(extra)
    return env


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """One synthetic trot log per agent: 9 s of mission time at 500 Hz, long enough that, on a loaded
    machine too, the agents still publish after the killed server is back (so the restarted one sees gaps)."""
    robot = RobotModel.load("laikago")
    root = tmp_path_factory.mktemp("logs")
    out = {}
    for agent, (start, heading) in ROUTES.items():
        frames = trot_frames(robot, TrotSpec(duration_s=9.0, mission=MISSION, agent=agent, speed_mps=0.5,
                                             start_xy_m=start, heading_rad=heading))
        out[agent] = root / f"{agent}.proprio"
        write_log(out[agent], frames)
    return out


@pytest.fixture(params=LOCK_MODES)
def lock(request: pytest.FixtureRequest, tmp_path: Path) -> Lock:
    return Lock.make(tmp_path / "lock", list(ROUTES), locked=request.param == "auth")


def agent_cmd(endpoint: str, agent: str, log: Path, out: Path, lock: Lock, *extra: str) -> list[str]:
    return [str(BIN / "scout-agent"), "--mission", MISSION, "--agent", agent, "--robot", "laikago",
            "--connect", endpoint, "--proprio", str(log), "--out", str(out), "--publish-period", "0.2",
            "--status-period", "0.25", "--log-level", "INFO", *lock.scout_flags(), *extra]


def start_agent(cmd: list[str]) -> subprocess.Popen[str]:
    return subprocess.Popen(cmd, env=clean_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def finish(proc: subprocess.Popen[str], timeout_s: float = 60.0) -> str:
    out, _ = proc.communicate(timeout=timeout_s)
    assert proc.returncode == 0, out[-3000:]
    return out


def load_grid(out: Path) -> LocalGrid:
    return LocalGrid.load(out / "grid.npz")


def assert_tiles_equal(got: dict[tuple[int, int], TileData], want: dict[tuple[int, int], TileData]) -> None:
    """docs/design.md's invariant: n, footholds, events exactly; mean and m2 to 1e-9 rel / 1e-12 abs."""
    assert sorted(got) == sorted(want) and want
    for tile, w in want.items():
        assert_tile_close(got[tile], w, where=str(tile))


def fused_by_query(endpoint: str, lock: Lock) -> dict[tuple[int, int], TileData]:
    with zenoh.open(lock.client(endpoint, "scout-1")) as session:
        replies = list(session.get(keys.fused_tiles_all(MISSION), timeout=10.0))
    states = [codec.decode_as(r.ok.payload.to_bytes(), TileState) for r in replies if r.ok is not None]
    assert all(s.agent == "fused" and s.epoch == 0 for s in states)
    return {(int(s.tile[0]), int(s.tile[1])): TileData.from_message(s) for s in states}


def fused_from_store(db: Path) -> dict[tuple[int, int], TileData]:
    with Store(db) as store:
        (row,) = [r for r in store.missions() if r.mission == MISSION]
        mm = MissionMap(MISSION, row.res_m, row.gia_support)
        mm.restore(store.contributions(MISSION))
    return {tile: data for tile in mm.tiles() if (data := mm.fused_tile(*tile)) is not None}


def server_answers(endpoint: str, lock: Lock) -> bool:
    """True once a fusion server answers its applied queryable (it replies even for unknown agents; asked
    as scout-1, the one applied list scout-1 may read when locked)."""
    with zenoh.open(lock.client(endpoint, "scout-1")) as session:
        for reply in session.get(keys.fused_applied(MISSION, "scout-1"), timeout=1.0):
            if reply.ok is not None:
                codec.decode_as(reply.ok.payload.to_bytes(), AppliedList)
                return True
    return False


def committed_agents(db: Path) -> set[str]:
    """Agents with at least one committed contribution (read-only, beside the writer: WAL)."""
    if not db.exists():
        return set()
    try:
        with contextlib.closing(sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=1.0)) as conn:
            return {row[0] for row in conn.execute("SELECT DISTINCT agent FROM contributions")}
    except sqlite3.Error:
        return set()


def agent_fault_counters(http_port: int, lock: Lock, name: str) -> dict[str, int]:
    """Per agent, one of the counters its statuses carry, as the server's agents route shows them."""
    body = httpx.get(f"http://127.0.0.1:{http_port}/api/v1/missions/{MISSION}/agents", timeout=10.0,
                     headers=lock.http_headers()).json()
    return {a["agent"]: int(a["counters"].get(name, 0)) for a in body["agents"]}


def registry_counters(http_port: int, lock: Lock) -> dict[str, float]:
    """The server's registry counters from its Prometheus ``/metrics``."""
    text = httpx.get(f"http://127.0.0.1:{http_port}/metrics", timeout=10.0, headers=lock.http_headers()).text
    out = {}
    for line in text.splitlines():
        if line.startswith('scoutmap_registry_events_total{counter="'):
            name, value = line.split('"')[1], line.rsplit(" ", 1)[1]
            out[name] = float(value)
    return out


@pytest.fixture
def router(lock: Lock, tmp_path: Path) -> Iterator[str]:
    """A router process: open, or with the zenohd config of a locked network (its users file 0600)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    config = tmp_path / "router.json5"
    if lock.locked:
        assert lock.auth_file is not None
        auth = load_auth_file(lock.auth_file)
        users = write_private(tmp_path / "router-users", users_dictionary(auth))
        config.write_text(json.dumps(zenohd_config(auth, users, servers=[SERVER_USER], listen=[endpoint])))
    else:
        config.write_text(zenoh_config_json("router", listen=[endpoint]))
    proc = subprocess.Popen([sys.executable, "-c", ROUTER, str(config)], env=clean_env(), text=True,
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE)
    try:
        assert proc.stdout is not None and proc.stdout.readline().strip() == "ready"
        yield endpoint
    finally:
        proc.kill()
        proc.communicate(timeout=10)


def start_fusion_server(endpoint: str, db: Path, log: Path, http_port: int, lock: Lock) -> subprocess.Popen[bytes]:
    """``fusion-server`` as a client of the router (user ``fusion`` when locked); its output goes to
    ``log`` (no pipe to fill)."""
    cmd = [str(BIN / "fusion-server"), "--connect", endpoint, "--http", f"127.0.0.1:{http_port}",
           "--db", str(db), "--log-level", "warning", *lock.server_flags(joins_routers=True)]
    env = clean_env(SCOUTMAP_COMMIT_INTERVAL_S="0.1", SCOUTMAP_RESYNC_MIN_INTERVAL_S="0.2")
    with log.open("ab") as sink:
        proc = subprocess.Popen(cmd, env=env, stdout=sink, stderr=subprocess.STDOUT)
    if not wait_for(lambda: proc.poll() is not None or server_answers(endpoint, lock), 30.0) or proc.poll() is not None:
        proc.kill()
        proc.wait(10)
        pytest.fail(f"fusion-server did not come up: {log.read_text()[-2000:]}")
    return proc


def test_three_lossy_agents_and_a_killed_server_converge(router: str, logs: dict[str, Path], tmp_path: Path,
                                                          lock: Lock) -> None:
    db, server_log, http_port = tmp_path / "fusion.sqlite", tmp_path / "fusion-server.log", free_port()
    server = start_fusion_server(router, db, server_log, http_port, lock)
    try:
        agents = {
            agent: start_agent(agent_cmd(router, agent, log, tmp_path / agent, lock, "--realtime",
                                         "--state-dir", str(tmp_path / "state"), "--flush-timeout", "25",
                                         "--fault-drop", "0.3", "--fault-duplicate", "0.1",
                                         "--fault-reorder", "0.1", "--fault-seed", str(i)))
            for i, (agent, log) in enumerate(logs.items())
        }
        # mid-run, once the store holds something of every agent: kill the server without warning (60 s:
        # three agent processes take over 20 s to start on a loaded 2-core machine)
        assert wait_for(lambda: committed_agents(db) == set(logs), 60.0)
        server.send_signal(signal.SIGKILL)
        server.wait(10)
        time.sleep(0.5)  # deltas published now reach no fusion server at all
        server = start_fusion_server(router, db, server_log, http_port, lock)
        outputs = {agent: finish(proc) for agent, proc in agents.items()}
        for agent, out in outputs.items():
            assert "missing_on_server=0" in out, f"{agent}: {out[-2000:]}"
        want = merge_grids(load_grid(tmp_path / agent) for agent in logs)
        assert len(want) >= 4  # the routes cross tile borders
        assert_tiles_equal(fused_by_query(router, lock), want)
        counters = registry_counters(http_port, lock)  # of the restarted server
        assert counters.get("store_restored", 0) > 0  # it rebuilt what the killed one had committed
        assert counters.get("resync_applied", 0) > 0  # it healed through the agents' digests
        # the losses happened: each agent's own fault counters, as its statuses told the restarted server
        # (a gap on the restarted server needs deltas after its restart, which a slow start may miss)
        dropped = agent_fault_counters(http_port, lock, "fault_dropped")
        assert set(dropped) == set(logs) and all(n > 0 for n in dropped.values()), dropped
        server.send_signal(signal.SIGTERM)  # graceful: final group commit
        assert server.wait(20) == 0, server_log.read_text()[-2000:]
        assert_tiles_equal(fused_from_store(db), want)
    finally:
        if server.poll() is None:
            server.kill()
            server.wait(10)


@pytest.fixture
def fusion(tmp_path: Path, lock: Lock) -> Iterator[tuple[str, FusionService]]:
    """An in-process fusion server that is also the router (faster than a subprocess)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    settings = FusionSettings(listen=[endpoint], db=tmp_path / "inproc.sqlite", commit_interval_s=0.1,
                              resync_min_interval_s=0.2, **lock.server())
    with FusionService(settings) as service:
        yield endpoint, service


def fused_in(service: FusionService) -> dict[tuple[int, int], TileData]:
    with service.registry.lock:
        mm = service.registry.mission(MISSION)
        assert mm is not None
        return {tile: data for tile in mm.tiles() if (data := mm.fused_tile(*tile)) is not None}


def test_sigterm_after_the_last_deltas_were_dropped_still_delivers_them(
        fusion: tuple[str, FusionService], logs: dict[str, Path], tmp_path: Path, lock: Lock) -> None:
    endpoint, service = fusion
    proc = start_agent(agent_cmd(endpoint, "scout-1", logs["scout-1"], tmp_path / "out", lock, "--realtime",
                                 "--fault-drop-final", "--flush-timeout", "20"))
    assert wait_for(lambda: service.registry.counters["deltas_applied"] >= 3, 30.0)
    proc.send_signal(signal.SIGTERM)
    out = finish(proc)
    assert "missing_on_server=0" in out, out[-2000:]
    with service.registry.lock:
        info = service.registry.missions[MISSION].agents["scout-1"]
        assert info.counters.get("fault_dropped_final", 0) > 0  # the final deltas really were dropped
    assert service.registry.counters["resync_applied"] > 0
    assert_tiles_equal(fused_in(service), merge_grids([load_grid(tmp_path / "out")]))


def test_restarted_agent_heals_what_its_previous_epoch_lost(
        fusion: tuple[str, FusionService], logs: dict[str, Path], tmp_path: Path, lock: Lock) -> None:
    endpoint, service = fusion
    state = tmp_path / "state"
    first = finish(start_agent(agent_cmd(endpoint, "scout-2", logs["scout-2"], tmp_path / "first", lock,
                                         "--state-dir", str(state), "--fault-drop-final", "--fault-drop", "0.3",
                                         "--flush-timeout", "0")))
    assert "missing_on_server=0" not in first  # it stopped without healing its losses
    old = load_grid(tmp_path / "first")
    finish(start_agent(agent_cmd(endpoint, "scout-2", logs["scout-3"], tmp_path / "second", lock, "--realtime",
                                 "--state-dir", str(state), "--flush-timeout", "20")))
    new = load_grid(tmp_path / "second")
    assert new.epoch != old.epoch

    def old_epoch_complete() -> bool:
        with service.registry.lock:
            mm = service.registry.mission(MISSION)
            held = sorted((tx, ty, seq) for e, tx, ty, seq in mm.applied("scout-2") if e == old.epoch) if mm else []
        return held == old.digest()

    assert wait_for(old_epoch_complete, 20.0)  # healed from the state dir through the new epoch's queryable
    assert service.flush(5.0)
    assert_tiles_equal(fused_in(service), merge_grids([old, new]))
