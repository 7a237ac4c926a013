"""docker-compose.yml names only commands, flags and ports the project really has.

No Docker engine runs here, so the file is checked statically: every project command parses with the
program's own argument parser, every endpoint it connects to is one a service of the file listens on,
and no two services publish the same host port.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest
import yaml

from agent.cli import build_parser as agent_parser
from fusion_server.cli import build_parser as fusion_parser
from sim_fleet.cli import build_parser as fleet_parser

ROOT = Path(__file__).resolve().parent.parent
PARSERS = {"fusion-server": fusion_parser, "scout-agent": agent_parser, "sim-fleet": fleet_parser}


@pytest.fixture(scope="module")
def compose() -> dict:
    return yaml.safe_load((ROOT / "docker-compose.yml").read_text())


def test_console_scripts_exist() -> None:
    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    assert set(PARSERS) <= set(scripts)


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


def test_router_uses_official_image_and_endpoints_match(compose: dict) -> None:
    services = compose["services"]
    router = services["router"]
    assert router["image"].startswith("eclipse/zenoh")
    listen = router["command"][router["command"].index("--listen") + 1]
    port = listen.rsplit(":", 1)[1]
    for name, service in services.items():
        cmd = service.get("command", [])
        for i, word in enumerate(cmd):
            if word == "--connect":
                assert cmd[i + 1] == f"tcp/router:{port}", f"{name} connects to {cmd[i + 1]}"


def test_host_ports_distinct_and_fusion_keeps_8000(compose: dict) -> None:
    published = [p.split(":")[0] for s in compose["services"].values() for p in s.get("ports", [])]
    assert len(published) == len(set(published))
    assert "8000:8000" in compose["services"]["fusion"]["ports"]
    router_cmd = compose["services"]["router"]["command"]
    if "--rest-http-port" in router_cmd:
        assert router_cmd[router_cmd.index("--rest-http-port") + 1] != "8000"


def test_dockerfile_copies_every_package() -> None:
    dockerfile = (ROOT / "Dockerfile").read_text()
    for package in ("schemas", "agent", "fusion_server", "sim_fleet", "web"):
        assert f"COPY {package} " in dockerfile
