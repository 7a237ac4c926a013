"""Two meshed ``zenohd`` routers for the integration tests, and the partition scenario over them.

The mesh is docker-compose.yml's: scouts join the *edge* router, the fusion replicas the *core* router,
and the edge router dials the core (and redials after a lost link). :func:`require_zenohd` skips a test
without the binary (naming ``make zenohd``), or fails it when ``CI`` is set: CI builds zenohd, so a
missing binary there is a broken setup, not a reason to skip.

:func:`run_partition` is the partition test as a function of the server's and the scouts' extra
arguments, so that the same scenario reruns with ``--auth`` (``server_args``, ``agent_args``,
``router_config``: the routers' config additions, e.g. authentication and access control).
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

import pytest
from fusion_kit import (
    Tiles,
    agent_process,
    assert_every_replica_holds,
    finish_agent,
    free_port,
    fusion_process,
    holds_agents,
    offline_merge,
    registry_counters,
    stop_all,
    wait_http,
)
from polling import wait_for

from deploy.process import ManagedProcess
from deploy.topology import TOPOLOGY
from deploy.zenohd import ZenohdRouter, ZenohdUnavailable, find_zenohd, plain_client_json5, wait_linked


def require_zenohd() -> Path:
    """The zenohd binary; skip without it (fail under ``CI``)."""
    try:
        return find_zenohd()
    except ZenohdUnavailable as err:
        if os.environ.get("CI"):
            pytest.fail(f"CI is set and {err}")
        pytest.skip(str(err))


@dataclass
class Mesh:
    """The running routers: ``core`` (fusion replicas) and ``edge`` (scouts; dials the core)."""

    core: ZenohdRouter
    edge: ZenohdRouter
    client_json5: Callable[[str], str] = plain_client_json5
    """The probe's client config (credentials on secured routers)."""

    @property
    def fusion_endpoint(self) -> str:
        return self.core.endpoint

    @property
    def scouts_endpoint(self) -> str:
        return self.edge.endpoint

    def linked(self, timeout_s: float = 30.0) -> bool:
        """True once the two routers route to each other."""
        return wait_linked(self.scouts_endpoint, self.fusion_endpoint, timeout_s, self.client_json5)

    def cut(self, down_s: float, router: str = "core") -> float:
        """The partition: one router stops for ``down_s``, then starts again on the same port. ``core``:
        the replicas lose their router and the edge its link (which it redials); ``edge``: the scouts
        lose theirs (they redial). Returns how long the map was unreachable (s)."""
        stopped = self.core if router == "core" else self.edge
        started = time.monotonic()
        stopped.stop()
        time.sleep(down_s)
        stopped.start()
        assert self.linked(), "the edge router did not redial the restarted core"
        return time.monotonic() - started


@contextmanager
def meshed_routers(folder: Path, router_config: Mapping[str, Any] | None = None,
                   client_json5: Callable[[str], str] = plain_client_json5) -> Iterator[Mesh]:
    """The two routers of deploy/topology.py on free loopback ports (``router_config`` added to both
    config files), linked before this yields; ``client_json5`` builds the link probe's client config."""
    binary = require_zenohd()
    core_name, edge_name = (r.name for r in TOPOLOGY.routers)
    core_ep, edge_ep = f"tcp/127.0.0.1:{free_port()}", f"tcp/127.0.0.1:{free_port()}"
    core = ZenohdRouter(core_name, folder, [core_ep], config_extra=router_config, binary=binary)
    edge = ZenohdRouter(edge_name, folder, [edge_ep], [core_ep], config_extra=router_config, binary=binary)
    with core, edge:
        mesh = Mesh(core, edge, client_json5)
        assert mesh.linked(), "the routers did not mesh"
        yield mesh


@dataclass
class Replicas:
    """``fusion-server`` replicas on the core router, each on its own HTTP port."""

    processes: list[ManagedProcess] = field(default_factory=list)
    http_ports: list[int] = field(default_factory=list)


def start_replicas(mesh: Mesh, folder: Path, count: int, mission_db: Sequence[str] | None = None,
                   server_args: Sequence[str] = (), env: Mapping[str, str] | None = None) -> Replicas:
    """``count`` replicas, each on ``mission_db[i]`` (default: a SQLite file each), healthy on return."""
    out = Replicas()
    for i in range(count):
        db = mission_db[i] if mission_db else str(folder / f"fusion-{i + 1}.sqlite")
        port = free_port()
        proc = fusion_process(folder, f"fusion-{i + 1}", mesh.fusion_endpoint, db, port, *server_args, env=env)
        out.processes.append(proc.start())
        out.http_ports.append(port)
    for proc, port in zip(out.processes, out.http_ports, strict=True):
        wait_http(proc, port)
    return out


@dataclass
class PartitionResult:
    want: Tiles
    counters: list[dict[str, float]]
    """Each replica's registry counters after the heal."""
    down_s: float
    agent_outputs: dict[str, str]


def run_partition(mesh: Mesh, logs: Mapping[str, Path], folder: Path, mission: str, *, down_s: float = 30.0,
                  router: str = "core", replicas: int = 2, mission_db: Sequence[str] | None = None,
                  server_args: Sequence[str] = (), agent_args: Sequence[str] = ()) -> PartitionResult:
    """Scouts on the edge, ``replicas`` fusion servers on the core; once every replica holds something of
    every scout, one ``router`` (:meth:`Mesh.cut`) is down for ``down_s`` while the scouts keep
    publishing, then back. Every
    scout ends its graceful flush with nothing missing, and every replica then answers with exactly the
    offline merge of the scouts' grids (asserted here, with the fault: the map unreachable for at least
    ``down_s``, resyncs above 0, and every replica healed by a resync or by picking up another's rows)."""
    fleet = Replicas()
    agents: dict[str, ManagedProcess] = {}
    try:
        fleet = start_replicas(mesh, folder, replicas, mission_db, server_args)
        agents = {a: agent_process(folder, mesh.scouts_endpoint, mission, a, log, "--state-dir",
                                   str(folder / "state"), "--flush-timeout", str(down_s + 60), *agent_args).start()
                  for a, log in logs.items()}
        for port in fleet.http_ports:
            assert wait_for(partial(holds_agents, port, set(logs), mission), 60.0, every_s=0.2)
        unreachable_s = mesh.cut(down_s, router)
        outputs = {a: finish_agent(p, timeout_s=down_s + 90) for a, p in agents.items()}
        for agent, out in outputs.items():
            assert "missing_on_server=0" in out, f"{agent}: {out[-2000:]}"
        want = offline_merge(folder, list(logs))
        assert len(want) >= 4  # the routes cross tile borders
        assert_every_replica_holds(mesh.fusion_endpoint, mission, want, replicas)
        counters = [registry_counters(port) for port in fleet.http_ports]
        assert unreachable_s >= down_s
        # the partition really lost deltas, and the protocol brought them back: resync queries, or (on a
        # shared PostgreSQL) rows another replica had resynced and committed
        assert sum(c.get("resync_applied", 0) for c in counters) > 0, counters
        for c in counters:
            assert c.get("resync_applied", 0) + c.get("store_pickup_applied", 0) > 0, c
        return PartitionResult(want, counters, unreachable_s, outputs)
    finally:
        stop_all([*agents.values(), *fleet.processes])
