"""``make cluster``: docker-compose.yml's topology as plain processes, for machines without Docker.

Two meshed ``zenohd`` routers (deploy/zenohd.py), a throwaway PostgreSQL cluster (deploy/postgres.py),
two ``fusion-server`` replicas on it and the scouts (``sim-fleet run``), all built from
``deploy.topology.TOPOLOGY``, the description the compose file is checked against. It prints the URLs,
then runs until Ctrl-C (or SIGTERM) or ``--duration-s``, and stops everything in reverse order: the
scouts first (their graceful flush), then the replicas, the routers, the database.

``--store sqlite`` gives each replica its own SQLite file instead of PostgreSQL (no shared store: each
replica still ingests every delta, but one replica's ``fused/applied`` answer no longer speaks for the
other).
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import Literal

import httpx

from deploy.postgres import PostgresCluster, free_port
from deploy.process import ManagedProcess, ProcessFailed, log_tail
from deploy.topology import TOPOLOGY, LocalAddresses, Topology, commands
from deploy.zenohd import ZenohdRouter, find_zenohd, wait_linked

Store = Literal["postgres", "sqlite"]
BIN = Path(sys.executable).parent
"""The programs of this interpreter's environment (the venv ``make`` set up)."""


@dataclass
class ClusterOptions:
    """What ``make cluster`` can be told (``python -m deploy.cluster --help``)."""

    out: Path
    duration_s: float | None = None
    scouts: int = TOPOLOGY.fleet.scouts
    sim_duration_s: float = TOPOLOGY.fleet.duration_s
    store: Store = "postgres"
    zenoh_port: int = 7447
    http_port: int = 8000
    free_ports: bool = False
    fleet: bool = True


def _ports(names: tuple[str, ...], first: int, free: bool) -> dict[str, int]:
    return {name: free_port() if free else first + i for i, name in enumerate(names)}


def wait_healthy(url: str, process: ManagedProcess, timeout_s: float = 60.0) -> None:
    """Until ``url``/api/v1/health answers 200; :class:`ProcessFailed` if the process dies or never does."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        process.check_running()
        try:
            if httpx.get(f"{url}/api/v1/health", timeout=1.0).status_code == 200:
                return
        except httpx.HTTPError:
            pass
        time.sleep(0.2)
    raise ProcessFailed(f"{process.name} not healthy at {url} after {timeout_s} s:\n{log_tail(process.log_path)}")


@dataclass
class Cluster:
    """The running processes; :meth:`start` brings them up in order, :meth:`stop` takes them down in
    reverse (whatever had started)."""

    options: ClusterOptions
    topology: Topology = TOPOLOGY
    postgres: PostgresCluster | None = None
    routers: dict[str, ZenohdRouter] = field(default_factory=dict)
    replicas: dict[str, ManagedProcess] = field(default_factory=dict)
    fleet: ManagedProcess | None = None
    addresses: LocalAddresses | None = None

    @property
    def urls(self) -> dict[str, str]:
        """Each replica's dashboard and API base URL."""
        assert self.addresses is not None
        return {name: f"http://{self.addresses.http_bind(name)}" for name in self.replicas}

    def start(self) -> Cluster:
        opts, top = self.options, self.topology
        opts.out.mkdir(parents=True, exist_ok=True)
        find_zenohd()  # fail before anything starts when the router is missing
        dsn = None
        if opts.store == "postgres":
            self.postgres = PostgresCluster.temporary("scoutmap-cluster-pg-")
            dsn = self.postgres.start()
        self.addresses = LocalAddresses(
            router_ports=_ports(tuple(r.name for r in top.routers), opts.zenoh_port, opts.free_ports),
            http_ports=_ports(tuple(r.name for r in top.replicas), opts.http_port, opts.free_ports),
            out=str(opts.out / "fleet"), dsn=dsn, sqlite_dir=str(opts.out) if dsn is None else None)
        argv = commands(top, self.addresses, scouts=opts.scouts, duration_s=opts.sim_duration_s)
        for router in top.routers:  # in order: a router's dial targets are up before it
            self.routers[router.name] = ZenohdRouter(
                router.name, opts.out / "routers", [self.addresses.router_listen(router.name)],
                [self.addresses.router_endpoint(c) for c in router.connect]).start()
        for router in top.routers:
            for target in router.connect:
                if not wait_linked(self.addresses.router_endpoint(router.name),
                                   self.addresses.router_endpoint(target)):
                    raise ProcessFailed(f"{router.name} does not route to {target}")
        for replica in top.replicas:
            cmd = [str(BIN / argv[replica.name][0]), *argv[replica.name][1:]]
            self.replicas[replica.name] = ManagedProcess(replica.name, cmd, opts.out / f"{replica.name}.log",
                                                         new_session=True).start()
        for name, url in self.urls.items():
            wait_healthy(url, self.replicas[name])
        if opts.fleet:
            cmd = [str(BIN / argv[top.fleet.name][0]), *argv[top.fleet.name][1:], "--no-progress"]
            self.fleet = ManagedProcess(top.fleet.name, cmd, opts.out / "fleet.log", new_session=True).start()
        return self

    def stop(self) -> None:
        """Scouts (SIGINT: their graceful flush), replicas (SIGTERM: the final commit), routers, database."""
        if self.fleet is not None:
            self.fleet.stop(60.0, signal.SIGINT)
        for replica in reversed(self.replicas.values()):
            replica.stop(20.0)
        for router in reversed(self.routers.values()):
            router.stop()
        if self.postgres is not None:
            self.postgres.stop()
            self.postgres.remove()  # a throwaway cluster: its data dies with it

    def describe(self) -> str:
        assert self.addresses is not None
        lines = [f"{name}: {url}/   (API {url}/docs)" for name, url in self.urls.items()]
        lines += [f"{name}: {router.endpoint}" for name, router in self.routers.items()]
        if self.postgres is not None:
            lines.append(f"{self.topology.database}: {self.postgres.dsn}")
        lines.append(f"logs: {self.options.out}")
        return "\n".join(lines)


@contextmanager
def running(options: ClusterOptions) -> Iterator[Cluster]:
    """A started cluster, stopped on the way out whatever happens."""
    cluster = Cluster(options)
    try:
        yield cluster.start()
    finally:
        cluster.stop()


def _interrupt(signum: int, frame: FrameType | None) -> None:
    raise KeyboardInterrupt


def build_parser() -> argparse.ArgumentParser:
    defaults = ClusterOptions(out=Path("runs/cluster"))
    parser = argparse.ArgumentParser(prog="python -m deploy.cluster", description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, help="logs, databases and the fleet's run folder (default "
                                                  "runs/cluster-<time>)")
    parser.add_argument("--duration-s", type=float, help="stop after this many seconds (default: until Ctrl-C)")
    parser.add_argument("--scouts", type=int, default=defaults.scouts, help="simulated scouts")
    parser.add_argument("--sim-duration-s", type=float, default=defaults.sim_duration_s,
                        help="simulated seconds per scout")
    parser.add_argument("--store", choices=("postgres", "sqlite"), default=defaults.store,
                        help="one PostgreSQL for both replicas, or a SQLite file each")
    parser.add_argument("--zenoh-port", type=int, default=defaults.zenoh_port,
                        help="first router port (one port per router)")
    parser.add_argument("--http-port", type=int, default=defaults.http_port,
                        help="first replica HTTP port (one port per replica)")
    parser.add_argument("--free-ports", action="store_true", help="pick free ports instead (tests)")
    parser.add_argument("--no-fleet", dest="fleet", action="store_false", help="routers and replicas only")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    out = args.out or Path("runs") / f"cluster-{time.strftime('%Y%m%d-%H%M%S')}"
    options = ClusterOptions(out=out, duration_s=args.duration_s, scouts=args.scouts,
                             sim_duration_s=args.sim_duration_s, store=args.store, zenoh_port=args.zenoh_port,
                             http_port=args.http_port, free_ports=args.free_ports, fleet=args.fleet)
    # Ctrl-C stops the cluster even when it was started with SIGINT ignored (``nohup ... &`` and other
    # background runners), and the processes it starts then get SIGINT's default again (their graceful stop).
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _interrupt)
    started = time.monotonic()
    try:
        with running(options) as cluster:
            print(cluster.describe(), flush=True)
            until = f"for {args.duration_s:g} s" if args.duration_s else "until Ctrl-C"
            print(f"cluster ready (pid {os.getpid()}), {until}", flush=True)
            fleet_reported = False
            while args.duration_s is None or time.monotonic() - started < args.duration_s:
                for replica in cluster.replicas.values():
                    replica.check_running()
                if cluster.fleet is not None and not fleet_reported and not cluster.fleet.running:
                    print(f"fleet finished (exit {cluster.fleet.returncode}); still serving", flush=True)
                    fleet_reported = True
                time.sleep(0.5)
    except KeyboardInterrupt:
        print("stopping", flush=True)
    except ProcessFailed as err:
        print(f"cluster failed: {err}", file=sys.stderr, flush=True)
        return 1
    print("cluster stopped", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
