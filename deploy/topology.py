"""The deployment past one machine, described once: which routers exist and whom they dial, which fusion
replicas join which router, where the scouts join, and the database they share.

``docker-compose.yml`` and ``make cluster`` (``deploy/cluster.py``) are two renderings of this one
description: the same command lines, with the addresses of containers (every service its own host, the
ports inside the containers fixed) or of local processes (one host, a port each).
``tests/test_deployment.py`` checks the compose file against :func:`compose_commands`, and
``deploy/cluster.py`` builds its processes from :func:`commands` with :class:`LocalAddresses`.

The shape: scouts join an *edge* router, which dials the *core* router the fusion replicas join. The edge
router keeps retrying its link, so a cut (the core router down, a network partition) heals on its own;
the no-loss protocol (gaps, digests, resync) then brings back what was published in between.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Protocol

from deploy.zenohd import router_flags

ROUTER_PORT = 7447
"""Zenoh port of a router inside its container (the official image's)."""
HTTP_PORT = 8000
"""The fusion server's HTTP port inside its container."""
COMPOSE_DB = "postgresql://scoutmap:scoutmap@postgres:5432/scoutmap"
"""The compose file's database: the ``postgres`` service with the user, password and database its
environment creates."""


@dataclass(frozen=True)
class Router:
    """A ``zenohd`` router; ``connect`` names the routers it dials (and redials after a lost link)."""

    name: str
    connect: tuple[str, ...] = ()


@dataclass(frozen=True)
class Replica:
    """A ``fusion-server`` replica, a Zenoh client of ``router``, on the shared database."""

    name: str
    router: str


@dataclass(frozen=True)
class Fleet:
    """The simulated scouts (``sim-fleet run``), Zenoh clients of ``router``; scout ``i`` walks
    ``routes[i % len(routes)]``."""

    name: str
    router: str
    scouts: int
    terrain: str
    routes: tuple[str, ...]
    mission: str
    duration_s: float


@dataclass(frozen=True)
class Topology:
    routers: tuple[Router, ...]
    replicas: tuple[Replica, ...]
    fleet: Fleet
    database: str = "postgres"
    """The service name of the database (compose) / what ``make cluster`` starts with deploy/postgres.py."""

    def router(self, name: str) -> Router:
        (found,) = [r for r in self.routers if r.name == name]
        return found

    @property
    def services(self) -> tuple[str, ...]:
        """Every process of the deployment, in start order (database, routers, replicas, scouts)."""
        return (self.database, *(r.name for r in self.routers), *(r.name for r in self.replicas), self.fleet.name)

    def depends_on(self, service: str) -> tuple[str, ...]:
        """What must run before ``service``: its router and database, or the routers it dials."""
        if service in {r.name for r in self.routers}:
            return self.router(service).connect
        for replica in self.replicas:
            if replica.name == service:
                return (replica.router, self.database)
        if service == self.fleet.name:
            return (self.fleet.router, *(r.name for r in self.replicas))
        return ()


TOPOLOGY = Topology(
    routers=(Router("router-core"), Router("router-edge", connect=("router-core",))),
    replicas=(Replica("fusion-1", "router-core"), Replica("fusion-2", "router-core")),
    fleet=Fleet("fleet", "router-edge", scouts=3, terrain="lunar:7", routes=("direct", "via-a", "via-b"),
                mission="demo", duration_s=150.0),
)
"""The deployment of docker-compose.yml and ``make cluster``."""


class Addresses(Protocol):
    """Where the processes of one rendering listen and find each other."""

    def router_listen(self, router: str) -> str: ...
    def router_endpoint(self, router: str) -> str: ...
    def http_bind(self, replica: str) -> str: ...
    def db(self, replica: str) -> str: ...
    def fleet_out(self) -> str: ...


class ComposeAddresses:
    """docker-compose.yml: every service is a host named like the service, ports are the images'."""

    def router_listen(self, router: str) -> str:
        return f"tcp/0.0.0.0:{ROUTER_PORT}"

    def router_endpoint(self, router: str) -> str:
        return f"tcp/{router}:{ROUTER_PORT}"

    def http_bind(self, replica: str) -> str:
        return f"0.0.0.0:{HTTP_PORT}"

    def db(self, replica: str) -> str:
        return COMPOSE_DB

    def fleet_out(self) -> str:
        return "/runs"


@dataclass
class LocalAddresses:
    """``make cluster``: one host (loopback), a port per router and replica, one database URL for all
    replicas (PostgreSQL) or, with ``sqlite_dir``, a SQLite file per replica."""

    router_ports: Mapping[str, int]
    http_ports: Mapping[str, int]
    out: str
    dsn: str | None = None
    sqlite_dir: str | None = None
    host: str = "127.0.0.1"
    extra: dict[str, list[str]] = field(default_factory=dict)

    def router_listen(self, router: str) -> str:
        return f"tcp/{self.host}:{self.router_ports[router]}"

    def router_endpoint(self, router: str) -> str:
        return self.router_listen(router)

    def http_bind(self, replica: str) -> str:
        return f"{self.host}:{self.http_ports[replica]}"

    def db(self, replica: str) -> str:
        if self.dsn is not None:
            return self.dsn
        if self.sqlite_dir is None:
            raise ValueError("LocalAddresses needs a dsn or a sqlite_dir")
        return f"{self.sqlite_dir}/{replica}.sqlite"

    def fleet_out(self) -> str:
        return self.out


def router_command(topology: Topology, router: str, addresses: Addresses) -> list[str]:
    """zenohd's flags (the official image's entrypoint is zenohd, so this is the compose ``command``)."""
    spec = topology.router(router)
    return router_flags([addresses.router_listen(router)], [addresses.router_endpoint(c) for c in spec.connect])


def replica_command(topology: Topology, replica: str, addresses: Addresses) -> list[str]:
    (spec,) = [r for r in topology.replicas if r.name == replica]
    return ["fusion-server", "--connect", addresses.router_endpoint(spec.router), "--http",
            addresses.http_bind(replica), "--db", addresses.db(replica), "--log-level", "warning"]


def fleet_command(topology: Topology, addresses: Addresses, scouts: int | None = None,
                  duration_s: float | None = None) -> list[str]:
    fleet = topology.fleet
    scouts = fleet.scouts if scouts is None else scouts
    argv = ["sim-fleet", "run", "--scouts", str(scouts), "--terrain", fleet.terrain]
    for i in range(scouts):
        argv += ["--route", fleet.routes[i % len(fleet.routes)]]
    argv += ["--connect", addresses.router_endpoint(fleet.router), "--mission", fleet.mission,
             "--duration-s", f"{fleet.duration_s if duration_s is None else duration_s:g}",
             "--out", addresses.fleet_out()]
    return argv


def commands(topology: Topology, addresses: Addresses, scouts: int | None = None,
             duration_s: float | None = None) -> dict[str, list[str]]:
    """Every ScoutMap and router process's command line, by service name (the database aside: an image
    in compose, deploy/postgres.py in ``make cluster``)."""
    out = {r.name: router_command(topology, r.name, addresses) for r in topology.routers}
    out.update({r.name: replica_command(topology, r.name, addresses) for r in topology.replicas})
    out[topology.fleet.name] = fleet_command(topology, addresses, scouts, duration_s)
    return out


def compose_commands(topology: Topology = TOPOLOGY) -> dict[str, list[str]]:
    """What docker-compose.yml's ``command`` of each service must be."""
    return commands(topology, ComposeAddresses())
