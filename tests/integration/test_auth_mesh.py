"""A locked mesh of two ``zenohd`` routers, configured by ``python -m fusion_server.zenoh_acl``: scouts on
the edge router, the fusion server (user ``fusion``) on the core, the edge dialing the core over mutual
TLS. Both routers deny by default; the router that dials authenticates with its password and each knows
the other by its certificate's common name (the dialed side cannot check the dialer's peer by password).

The protocol crosses both policies (deltas, statuses, tokens, the server's state queries and the
scouts' replies, the applied lists), a core router restart heals with nothing lost, and an
authenticated scout on the edge still cannot write for another."""

from __future__ import annotations

import socket
import subprocess
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import zenoh
from certs import make_pki
from polling import wait_for
from zenoh_lock import SERVER_USER, Lock

from agent.grid import LocalGrid, merge_grids
from agent.node import AgentNode
from agent.settings import AgentSettings
from deploy.zenohd import ZenohdUnavailable, find_zenohd
from fusion_server import zenoh_acl
from fusion_server.service import FusionService
from fusion_server.settings import FusionSettings
from schemas import codec, keys
from schemas.limits import STATS_LAYERS
from schemas.testing import assert_tile_close

pytestmark = pytest.mark.slow

MISSION = "mesh-auth"
AGENTS = ("scout-1", "scout-2")
EDGE_USER = "router-edge"
ROUTER_CN = "scoutmap-router"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class Router:
    """One zenohd process on a config file; ``start`` again after ``stop`` reuses its ports."""

    binary: Path
    config: Path
    log: Path
    probe: str
    lock: Lock
    proc: subprocess.Popen[bytes] | None = None

    def start(self) -> Router:
        with self.log.open("ab") as sink:
            self.proc = subprocess.Popen([str(self.binary), "-c", str(self.config)], stdout=sink,
                                         stderr=subprocess.STDOUT)
        if not wait_for(self._answers, 30.0):
            self.stop()
            pytest.fail(f"zenohd {self.config.name} did not come up: {self.log.read_text()[-2000:]}")
        return self

    def _answers(self) -> bool:
        assert self.proc is not None
        if self.proc.poll() is not None:
            return True
        try:
            with zenoh.open(self.lock.client(self.probe, "scout-1")):
                return True
        except zenoh.ZError:
            return False

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)


@dataclass
class LockedMesh:
    core: Router
    edge: Router
    core_endpoint: str
    edge_endpoint: str
    lock: Lock


def write_config(path: Path, lock: Lock, users: Path, *extra: str) -> Path:
    assert zenoh_acl.main(["--auth", str(lock.auth_file), "--server-user", SERVER_USER, "--router-user", EDGE_USER,
                           "--router-cn", ROUTER_CN, "--users-file", str(users), "--out", str(path),
                           *extra]) == 0
    return path


@pytest.fixture
def mesh(tmp_path: Path) -> Iterator[LockedMesh]:
    try:
        binary = find_zenohd()
    except ZenohdUnavailable as err:
        pytest.skip(str(err))
    pki = make_pki(tmp_path / "pki", clients=(ROUTER_CN,))
    lock = Lock.make(tmp_path / "lock", [*AGENTS, EDGE_USER], locked=True)
    cert = pki.clients[ROUTER_CN]
    tls = ["--tls-cert", str(cert.cert), "--tls-key", str(cert.key), "--tls-ca", str(pki.ca), "--tls-mtls"]
    core_tcp, core_tls = f"tcp/127.0.0.1:{free_port()}", f"tls/127.0.0.1:{free_port()}"
    edge_tcp = f"tcp/127.0.0.1:{free_port()}"
    users = tmp_path / "users"
    core_cfg = write_config(tmp_path / "core.json5", lock, users, "--listen", core_tcp, "--listen", core_tls, *tls)
    edge_cfg = write_config(tmp_path / "edge.json5", lock, users, "--listen", edge_tcp, "--connect", core_tls,
                            "--dial-as", EDGE_USER, *tls)
    core = Router(binary, core_cfg, tmp_path / "core.log", core_tcp, lock).start()
    edge = Router(binary, edge_cfg, tmp_path / "edge.log", edge_tcp, lock)
    try:
        edge.start()
        yield LockedMesh(core, edge, core_tcp, edge_tcp, lock)
    finally:
        edge.stop()
        core.stop()


def observe(grid: LocalGrid, rng: np.random.Generator, n: int = 25) -> None:
    x, y = rng.uniform(-6.0, 6.0, n), rng.uniform(-6.0, 6.0, n)
    for layer in STATS_LAYERS:
        grid.add_stats(layer, x, y, rng.normal(0.4, 0.1, n), 1.0)
    grid.add_slip(x, y, rng.integers(0, 3, n), rng.integers(0, 2, n), 1.0)


PARTITION_S = 30.0
"""How long the core router stays down (the fault matrix's router partition)."""


def publish(nodes: list[AgentNode], grids: list[LocalGrid], rng: np.random.Generator, rounds: int) -> None:
    for _ in range(rounds):
        for node, grid in zip(nodes, grids, strict=True):
            with node.lock:
                observe(grid, rng)
            node.publish_deltas()
            node.publish_status()
        time.sleep(0.05)


def test_a_locked_mesh_carries_the_protocol_through_a_core_restart(mesh: LockedMesh, tmp_path: Path) -> None:
    lock = mesh.lock
    settings = FusionSettings(connect=[mesh.core_endpoint], db=tmp_path / "f.sqlite", commit_interval_s=0.05,
                              resync_min_interval_s=0.1, **lock.server(joins_routers=True))
    rng = np.random.default_rng(5)
    grids = [LocalGrid(MISSION, agent, epoch=300 + i) for i, agent in enumerate(AGENTS)]
    nodes = [AgentNode(AgentSettings(mission=MISSION, agent=g.agent, connect=[mesh.edge_endpoint],
                                     status_period_s=0.2, flush_timeout_s=30.0, fault_drop=0.3, fault_seed=i,
                                     **lock.scout()), g)  # type: ignore[arg-type]
             for i, g in enumerate(grids)]
    with FusionService(settings) as service, nodes[0], nodes[1]:
        assert wait_for(lambda: all(service.registry.is_online(MISSION, a) for a in AGENTS), 30.0)  # tokens cross
        with zenoh.open(lock.client(mesh.edge_endpoint, "scout-1")) as impostor:
            forged = LocalGrid(MISSION, "scout-2", epoch=66)
            observe(forged, rng)
            delta = forged.take_deltas()[0]
            impostor.put(keys.delta(MISSION, "scout-2", *delta.tile), codec.encode(delta))
        publish(nodes, grids, rng, rounds=5)
        assert wait_for(lambda: service.registry.counters["deltas_applied"] > 0, 15.0)
        mesh.core.stop()  # the partition: the server loses its router, the edge its link
        cut_at = time.monotonic()
        while time.monotonic() - cut_at < PARTITION_S:  # the scouts keep mapping; this reaches nobody
            publish(nodes, grids, rng, rounds=1)
            time.sleep(1.0)
        mesh.core.start()
        assert wait_for(lambda: all(service.registry.is_online(MISSION, a) for a in AGENTS), 30.0)
        publish(nodes, grids, rng, rounds=2)
        for node in nodes:
            assert node.shutdown(timeout_s=40.0) == []  # healed across both policies
        assert service.flush(5.0)
        counters = service.registry.counters
        assert counters["resync_applied"] > 0 and counters["deltas_gap"] > 0
        mm = service.registry.mission(MISSION)
        assert mm is not None
        assert {e for e, *_ in mm.applied("scout-2")} == {301}  # the impostor's epoch 66 never arrived
        want = merge_grids(grids)
        with service.registry.lock:
            assert mm.tiles() == sorted(want)
            got = {tile: mm.fused_tile(*tile) for tile in want}
        for tile, data in want.items():
            assert_tile_close(got[tile], data, extremes=False, where=str(tile))
