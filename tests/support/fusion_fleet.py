"""Real processes for the multi-server tests: a Zenoh router process, ``fusion-server`` replicas as its
clients, ``scout-agent`` processes fed synthetic trot frames over Zenoh, and the readers that compare
what every replica serves (told apart by the Zenoh id of the replier) with the offline merge.

The test feeds the agents' proprio frames itself (:class:`ProprioFeeder`, agents run ``--proprio
zenoh``), phase by phase: a fault (a replica killed, the database stopped) then happens between two
known parts of the input, however slow the machine is, instead of racing a replay clock."""

from __future__ import annotations

import contextlib
import os
import queue
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import httpx
import pytest
import zenoh
from polling import wait_for

from agent.kinematics import RobotModel
from agent.synthetic import TrotSpec, trot_frames
from deploy.postgres import free_port
from fusion_server.fused_map import MissionMap
from fusion_server.store import open_store
from schemas import codec, keys
from schemas.messages import AppliedList, ProprioFrames, TileState
from schemas.testing import assert_tile_close
from schemas.tile import TileData
from schemas.zenoh_config import zenoh_config_json

BIN = Path(sys.executable).parent
ROUTER = """
import sys, zenoh
from schemas.zenoh_config import zenoh_config_json
with zenoh.open(zenoh.Config.from_json5(zenoh_config_json("router", listen=[sys.argv[1]]))):
    print("ready", flush=True)
    sys.stdin.read()
"""
Tiles = dict[tuple[int, int], TileData]


def clean_env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("SCOUTMAP_")}
    env.update(extra)
    return env


@contextlib.contextmanager
def zenoh_router() -> Iterator[str]:
    """A Zenoh router in its own process; its endpoint."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = subprocess.Popen([sys.executable, "-c", ROUTER, endpoint], env=clean_env(), text=True,
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE)
    try:
        assert proc.stdout is not None and proc.stdout.readline().strip() == "ready"
        yield endpoint
    finally:
        proc.kill()
        proc.communicate(timeout=10)


def trot_batches(mission: str, routes: dict[str, tuple[tuple[float, float], float]],
                 duration_s: float) -> dict[str, list[ProprioFrames]]:
    """Synthetic trot frame batches per agent (start xy in m, heading in rad)."""
    robot = RobotModel.load("laikago")
    return {agent: trot_frames(robot, TrotSpec(duration_s=duration_s, mission=mission, agent=agent, speed_mps=0.5,
                                               start_xy_m=start, heading_rad=heading))
            for agent, (start, heading) in routes.items()}


def start_agent(endpoint: str, mission: str, agent: str, out: Path, *extra: str) -> subprocess.Popen[str]:
    """``scout-agent --proprio zenoh`` (fed by a :class:`ProprioFeeder`), grid written to ``out``."""
    cmd = [str(BIN / "scout-agent"), "--mission", mission, "--agent", agent, "--robot", "laikago",
           "--connect", endpoint, "--proprio", "zenoh", "--out", str(out), "--publish-period", "0.2",
           "--status-period", "0.25", "--log-level", "INFO", *extra]
    return subprocess.Popen(cmd, env=clean_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def finish(proc: subprocess.Popen[str], timeout_s: float = 180.0) -> str:
    """SIGTERM (graceful flush) and the agent's output; it must exit 0."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    out, _ = proc.communicate(timeout=timeout_s)
    assert proc.returncode == 0, out[-3000:]
    return out


class ProprioFeeder:
    """Publishes agents' proprio frames from the test (a Zenoh client of the router)."""

    def __init__(self, endpoint: str, mission: str, agents: list[str]) -> None:
        self._stack = contextlib.ExitStack()
        conf = zenoh.Config.from_json5(zenoh_config_json("client", connect=[endpoint]))
        self._session = self._stack.enter_context(zenoh.open(conf))
        self._statuses: queue.Queue[str] = queue.Queue()
        self._sub = self._session.declare_subscriber(
            keys.all_status(mission), lambda s: self._statuses.put(str(s.key_expr)))
        self._pubs = {a: self._session.declare_publisher(keys.proprio(mission, a),
                                                         congestion_control=zenoh.CongestionControl.BLOCK)
                      for a in agents}
        self._mission = mission
        self._sent = dict.fromkeys(agents, 0)

    def wait_ready(self, timeout_s: float = 120.0) -> None:
        """Until every agent published a status (its proprio subscriber is declared by then)."""
        waiting = {keys.status(self._mission, a) for a in self._pubs}
        deadline = time.monotonic() + timeout_s
        while waiting:
            waiting.discard(self._statuses.get(timeout=max(0.1, deadline - time.monotonic())))

    def feed(self, batches: dict[str, list[ProprioFrames]], start: float, stop: float, pause_s: float = 0.02) -> None:
        """The fraction ``[start, stop)`` of every agent's batches, interleaved, ``pause_s`` apart."""
        parts = {a: b[int(start * len(b)):int(stop * len(b))] for a, b in batches.items()}
        for i in range(max(len(p) for p in parts.values())):
            for agent, part in parts.items():
                if i < len(part):
                    self._pubs[agent].put(codec.encode(part[i]))
                    self._sent[agent] += 1
            time.sleep(pause_s)

    def close(self) -> None:
        for pub in self._pubs.values():
            pub.undeclare()
        self._sub.undeclare()
        self._stack.close()

    def __enter__(self) -> ProprioFeeder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass
class Replica:
    """One ``fusion-server`` process (a Zenoh client of the router) with its HTTP port and log."""

    proc: subprocess.Popen[bytes]
    http_port: int
    log: Path

    @property
    def pid(self) -> int:
        return self.proc.pid

    def metrics(self) -> dict[str, float]:
        """``registry_events_total`` counters by name, and the plain ``scoutmap_*`` gauges by name."""
        text = httpx.get(f"http://127.0.0.1:{self.http_port}/metrics", timeout=10.0).text
        out: dict[str, float] = {}
        for line in text.splitlines():
            if line.startswith('scoutmap_registry_events_total{counter="'):
                out[line.split('"')[1]] = float(line.rsplit(" ", 1)[1])
            elif line.startswith("scoutmap_") and "{" not in line and " " in line:
                name, value = line.split(" ", 1)
                out[name.removeprefix("scoutmap_")] = float(value)
        return out

    def counter(self, name: str) -> float:
        return self.metrics().get(name, 0.0)

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(10)

    def stop(self) -> int:
        """SIGTERM (graceful: final commit); the exit code."""
        self.proc.terminate()
        return self.proc.wait(30)


def start_replica(endpoint: str, db: str | Path, log: Path, http_port: int | None = None, **env: str) -> Replica:
    """``fusion-server --connect endpoint --db db``, up once its REST API answers (after its start)."""
    port = http_port or free_port()
    cmd = [str(BIN / "fusion-server"), "--connect", endpoint, "--http", f"127.0.0.1:{port}", "--db", str(db),
           "--log-level", "warning"]
    environ = clean_env(SCOUTMAP_COMMIT_INTERVAL_S="0.1", SCOUTMAP_RESYNC_MIN_INTERVAL_S="0.2",
                        SCOUTMAP_STORE_POLL_S="0.5", SCOUTMAP_STORE_RETRY_MAX_S="1.0", **env)
    with log.open("ab") as sink:
        proc = subprocess.Popen(cmd, env=environ, stdout=sink, stderr=subprocess.STDOUT)

    def up() -> bool:
        try:
            return httpx.get(f"http://127.0.0.1:{port}/api/v1/health", timeout=1.0).status_code == 200
        except httpx.HTTPError:
            return False

    if not wait_for(lambda: proc.poll() is not None or up(), 60.0, every_s=0.2) or proc.poll() is not None:
        proc.kill()
        proc.wait(10)
        pytest.fail(f"fusion-server did not come up: {log.read_text()[-2000:]}")
    return Replica(proc, port, log)


def fused_by_replier(endpoint: str, mission: str) -> dict[str, Tiles]:
    """Every fused tile each server answering on the routers serves, by the Zenoh id of the server."""
    conf = zenoh.Config.from_json5(zenoh_config_json("client", connect=[endpoint]))
    with zenoh.open(conf) as session:
        replies = list(session.get(keys.fused_tiles_all(mission), timeout=10.0, target=zenoh.QueryTarget.ALL,
                                   consolidation=zenoh.ConsolidationMode.NONE))
    out: dict[str, Tiles] = {}
    for reply in replies:
        if reply.ok is None:
            continue
        state = codec.decode_as(reply.ok.payload.to_bytes(), TileState)
        out.setdefault(str(reply.replier_id), {})[(int(state.tile[0]), int(state.tile[1]))] = \
            TileData.from_message(state)
    return out


def applied_by_replier(endpoint: str, mission: str, agent: str) -> dict[str, list[tuple[int, int, int, int]]]:
    """Each server's ``fused/applied/<agent>`` answer, by the Zenoh id of the server."""
    conf = zenoh.Config.from_json5(zenoh_config_json("client", connect=[endpoint]))
    with zenoh.open(conf) as session:
        replies = list(session.get(keys.fused_applied(mission, agent), timeout=5.0, target=zenoh.QueryTarget.ALL,
                                   consolidation=zenoh.ConsolidationMode.NONE))
    out: dict[str, list[tuple[int, int, int, int]]] = {}
    for r in replies:
        if r.ok is not None:
            applied = codec.decode_as(r.ok.payload.to_bytes(), AppliedList).applied
            out[str(r.replier_id)] = [(int(e), int(tx), int(ty), int(seq)) for e, tx, ty, seq in applied]
    return out


def fused_from_store(db: str | Path, mission: str) -> Tiles:
    with open_store(db) as store:
        (row,) = [r for r in store.missions() if r.mission == mission]
        mm = MissionMap(mission, row.res_m, row.gia_support)
        mm.restore(store.contributions(mission))
    return {tile: data for tile in mm.tiles() if (data := mm.fused_tile(*tile)) is not None}


def stored_agents(db: str | Path, mission: str) -> set[str]:
    """Agents with at least one committed contribution (empty while the store cannot be read)."""
    try:
        with open_store(db) as store:
            return {snap.agent for snap in store.contributions(mission)}
    except Exception:
        return set()


def assert_tiles_equal(got: Tiles, want: Tiles) -> None:
    """docs/design.md's invariant: n, footholds, events exactly; mean and m2 to 1e-9 rel / 1e-12 abs."""
    assert sorted(got) == sorted(want) and want
    for tile, w in want.items():
        assert_tile_close(got[tile], w, where=str(tile))


def tiles_equal(got: Tiles, want: Tiles) -> bool:
    try:
        assert_tiles_equal(got, want)
    except AssertionError:
        return False
    return True


def every_replica_serves(endpoint: str, mission: str, want: Tiles, replicas: int) -> bool:
    """True when exactly ``replicas`` servers answer and each serves ``want``."""
    maps = fused_by_replier(endpoint, mission)
    return len(maps) == replicas and all(tiles_equal(m, want) for m in maps.values())
