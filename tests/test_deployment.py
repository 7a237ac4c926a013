"""docker-compose.yml and ``make cluster`` are two renderings of one topology (deploy/topology.py), and
name only commands, flags and ports the project really has.

No Docker engine runs here, so the compose file is checked statically: its services and their order of
start are the topology's, every command is the one the topology renders with container addresses and
parses with the program's own argument parser, every endpoint it dials is one a router of the file
listens on, and its host ports are ``make cluster``'s defaults. ``make cluster``'s command lines come from
the same functions with local addresses and parse too (tests/integration/test_cluster.py runs them).
"""

from __future__ import annotations

import argparse
import json
import re
import tomllib
from collections.abc import Callable
from pathlib import Path
from urllib.parse import urlsplit

import pytest
import yaml
import zenoh

from agent.cli import build_parser as agent_parser
from deploy import zenohd
from deploy.cluster import ClusterOptions
from deploy.cluster import build_parser as cluster_parser
from deploy.topology import (
    COMPOSE_DB,
    HTTP_PORT,
    ROUTER_PORT,
    TOPOLOGY,
    LocalAddresses,
    commands,
    compose_commands,
)
from fusion_server.cli import build_parser as fusion_parser
from sim_fleet.cli import build_parser as fleet_parser

ROOT = Path(__file__).resolve().parent.parent
PARSERS: dict[str, Callable[[], argparse.ArgumentParser]] = {
    "fusion-server": fusion_parser, "scout-agent": agent_parser, "sim-fleet": fleet_parser}
ROUTER_NAMES = [r.name for r in TOPOLOGY.routers]
REPLICA_NAMES = [r.name for r in TOPOLOGY.replicas]


@pytest.fixture(scope="module")
def compose() -> dict:
    return yaml.safe_load((ROOT / "docker-compose.yml").read_text())


def _flag_values(cmd: list[str], flag: str) -> list[str]:
    return [cmd[i + 1] for i, word in enumerate(cmd) if word == flag]


def _depends(service: dict) -> set[str]:
    deps = service.get("depends_on", [])
    return set(deps) if isinstance(deps, list) else set(deps.keys())


def test_console_scripts_exist() -> None:
    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    assert set(PARSERS) <= set(scripts)


def test_compose_services_are_the_topology(compose: dict) -> None:
    services = compose["services"]
    assert set(services) == set(TOPOLOGY.services)
    for name in TOPOLOGY.services:
        assert _depends(services[name]) == set(TOPOLOGY.depends_on(name)), name
    assert len(TOPOLOGY.routers) == 2 and len(TOPOLOGY.replicas) == 2
    assert any(r.connect for r in TOPOLOGY.routers)  # meshed


def test_compose_commands_are_the_topology_rendered(compose: dict) -> None:
    for name, want in compose_commands().items():
        assert compose["services"][name]["command"] == want, name


def test_project_commands_parse(compose: dict) -> None:
    seen = set()
    for name, service in compose["services"].items():
        if "build" not in service:
            continue
        program, *args = service["command"]
        assert program in PARSERS, f"service {name} runs unknown program {program}"
        PARSERS[program]().parse_args(args)  # exits (SystemExit) on an unknown flag
        seen.add(program)
    assert {"fusion-server", "sim-fleet"} <= seen


def test_images(compose: dict) -> None:
    services = compose["services"]
    for name in ROUTER_NAMES:
        assert services[name]["image"] == f"eclipse/zenoh:{zenohd.ZENOHD_VERSION}"
    db = services[TOPOLOGY.database]
    assert db["image"].startswith("postgres:")
    url = urlsplit(COMPOSE_DB)
    env = db["environment"]
    assert (env["POSTGRES_USER"], env["POSTGRES_PASSWORD"], env["POSTGRES_DB"]) == (
        url.username, url.password, url.path.lstrip("/"))
    assert url.hostname == TOPOLOGY.database
    for name in [*REPLICA_NAMES, TOPOLOGY.fleet.name]:
        assert services[name]["build"] == "."
        assert services[name]["restart"] == "on-failure"  # a client started before its router retries


def test_every_dialled_endpoint_is_a_router_of_the_file(compose: dict) -> None:
    services = compose["services"]
    for name in ROUTER_NAMES:
        assert _flag_values(services[name]["command"], "--listen") == [f"tcp/0.0.0.0:{ROUTER_PORT}"]
        assert "--no-multicast-scouting" in services[name]["command"]
    dialled = 0
    for name, service in services.items():
        for endpoint in _flag_values(service.get("command", []), "--connect"):
            match = re.fullmatch(r"tcp/([\w-]+):(\d+)", endpoint)
            assert match and match[1] in ROUTER_NAMES and int(match[2]) == ROUTER_PORT, f"{name}: {endpoint}"
            assert match[1] in _depends(service), f"{name} dials {match[1]} without depending on it"
            dialled += 1
    assert dialled == 1 + len(REPLICA_NAMES) + 1  # the edge router, every replica, the fleet


def test_host_ports_are_make_clusters_defaults(compose: dict) -> None:
    services = compose["services"]
    published = [p.split(":")[0] for s in services.values() for p in s.get("ports", [])]
    assert len(published) == len(set(published))
    options = ClusterOptions(out=Path("unused"))
    for i, name in enumerate(ROUTER_NAMES):
        assert services[name]["ports"] == [f"{options.zenoh_port + i}:{ROUTER_PORT}"]
    for i, name in enumerate(REPLICA_NAMES):
        assert services[name]["ports"] == [f"{options.http_port + i}:{HTTP_PORT}"]
        assert _flag_values(services[name]["command"], "--http") == [f"0.0.0.0:{HTTP_PORT}"]


def test_make_cluster_renders_the_same_topology_with_local_addresses() -> None:
    local = LocalAddresses(router_ports={n: 17447 + i for i, n in enumerate(ROUTER_NAMES)},
                           http_ports={n: 18000 + i for i, n in enumerate(REPLICA_NAMES)},
                           out="/tmp/fleet", dsn="postgresql://postgres@127.0.0.1:5999/scoutmap")
    rendered = commands(TOPOLOGY, local)
    assert set(rendered) == set(compose_commands())
    port_of = {f"tcp/127.0.0.1:{local.router_ports[n]}": n for n in ROUTER_NAMES}
    compose_router_of = {f"tcp/{n}:{ROUTER_PORT}": n for n in ROUTER_NAMES}
    for name, cmd in rendered.items():  # the same router graph, whatever the addresses
        want = [compose_router_of[e] for e in _flag_values(compose_commands()[name], "--connect")]
        assert [port_of[e] for e in _flag_values(cmd, "--connect")] == want, name
        if cmd[0] in PARSERS:
            PARSERS[cmd[0]]().parse_args(cmd[1:])
    for name in REPLICA_NAMES:
        assert _flag_values(rendered[name], "--db") == [local.dsn]


def test_make_cluster_target_runs_deploy_cluster() -> None:
    makefile = (ROOT / "Makefile").read_text()
    assert re.search(r"^cluster:.*\n\t.*-m deploy\.cluster", makefile, re.M)
    cluster_parser().parse_args(["--duration-s", "5", "--scouts", "1", "--free-ports", "--store", "sqlite"])


def test_dockerfile_installs_every_package_and_checks_the_dashboard() -> None:
    dockerfile = (ROOT / "Dockerfile").read_text()
    for package in ("schemas", "agent", "fusion_server", "sim_fleet", "web"):
        assert f"COPY {package} " in dockerfile
    assert re.search(r"pip install --no-cache-dir \.", dockerfile) and "pip install -e" not in dockerfile
    assert "files('scoutmap_web')" in dockerfile and "index.html" in dockerfile


def test_router_config_is_one_zenoh_accepts() -> None:
    """zenohd and zenoh-python share the config parser, which rejects unknown keys: what the routers are
    given parses, extras merge into the tables instead of replacing them."""
    config = zenohd.router_config({"connect": {"timeout_ms": {"router": -1}}, "transport": {"link": {}}})
    parsed = zenoh.Config.from_json5(json.dumps(config))
    assert json.loads(parsed.get_json("connect/retry")) == {**zenohd.LINK_RETRY_MS, "period_increase_factor": 2.0}
    assert json.loads(parsed.get_json("scouting/multicast/enabled")) is False
    with pytest.raises(Exception, match="unknown field"):
        zenoh.Config.from_json5(json.dumps(zenohd.router_config({"connect": {"retrys": {}}})))


def test_router_flags_and_endpoints() -> None:
    assert zenohd.router_flags(["tcp/0.0.0.0:7447"], ["tcp/core:7447"]) == [
        "--listen", "tcp/0.0.0.0:7447", "--connect", "tcp/core:7447", "--no-multicast-scouting"]
    assert zenohd.tcp_port("tcp/127.0.0.1:7447") == ("127.0.0.1", 7447)
    with pytest.raises(ValueError, match="tcp/host:port"):
        zenohd.tcp_port("udp/127.0.0.1:7447")
