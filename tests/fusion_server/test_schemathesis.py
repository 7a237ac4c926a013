"""Fuzzing the live OpenAPI with schemathesis (its own CLI, a separate process) for a bounded time.

The server is the real app under uvicorn on a loopback port, run locked (``--auth`` file, schemathesis
sends the admin token), holding map ``m1`` of conftest (and ``band``); path parameters name those
missions, their agents and layers most of the time, so that at least half the requests get a 2xx
(the test checks that, counting the server's answers itself): two thirds of the budget go to valid
requests (``--mode positive``), one third to invalid ones (``--mode negative``: every one must get a
documented 4xx, never a 5xx). The checks are the four the contract
needs: no 5xx (``not_a_server_error``), only documented status codes, content types and response
schemas. ``DELETE /api/v1/missions/{m}`` deletes a scratch mission (the first call; 404 afterwards),
so that the others keep their data.

Any failure fails the test with schemathesis' report (which prints a curl line reproducing it).
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
import uvicorn
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from fusion_server.app import create_app
from fusion_server.registry import Registry
from fusion_server.service import FusionService
from fusion_server.settings import FusionSettings
from schemas.limits import LAYERS

pytestmark = pytest.mark.slow
BUDGET_S = int(os.environ.get("SCOUTMAP_SCHEMATHESIS_S", "60"))
"""Time budget of the fuzzing run (schemathesis ``--max-time``)."""
ADMIN = "schemathesis-admin-Tok3n"
CHECKS = "not_a_server_error,status_code_conformance,content_type_conformance,response_schema_conformance"


class StatusCounter:
    """ASGI wrapper counting the status of every HTTP answer (what the server really sent)."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app
        self.statuses: Counter[int] = Counter()
        self.refused: Counter[str] = Counter()
        """4xx answers by method and path (with the ids): where the fuzzing did not get through."""

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        async def counted(message: Message) -> None:
            if message["type"] == "http.response.start":
                self.statuses[int(message["status"])] += 1
                if 400 <= int(message["status"]) < 500:
                    self.refused[f'{message["status"]} {scope["method"]} {scope["path"][:60]}'] += 1
            await send(message)

        await self.app(scope, receive, counted if scope["type"] == "http" else send)


def config_toml(dictionary_path: Path) -> str:
    layers = ", ".join(f'"{name}"' for name in LAYERS)
    return f"""
[dictionaries.layers]
values = [{layers}]

[parameters]
"path.m" = "m1"
"path.agent" = "scout-1"
"path.layer" = {{ dictionary = "layers", probability = 0.9 }}

[[operations]]
include-name = "DELETE /api/v1/missions/{{m}}"
parameters = {{ "path.m" = "scratch" }}
"""


@pytest.fixture
def live_server(tmp_path: Path, service: FusionService, registry: Registry, band: None
                ) -> Iterator[tuple[str, StatusCounter]]:
    auth = tmp_path / "auth.toml"
    auth.write_text('[zenoh.users]\nscout-1 = "zenoh-pw-1"\n\n'  # a locked router needs a user
                    f'[rest]\npublic_read = false\n[rest.tokens]\n"{ADMIN}" = "admin"\n')
    with registry.lock:
        registry.create_mission("scratch", 0.5)
    settings = FusionSettings(db=tmp_path / "unused.sqlite", listen=["tcp/127.0.0.1:0"], auth=auth)
    counter = StatusCounter(create_app(settings, service, web_dir=tmp_path / "no-web"))
    uv = uvicorn.Server(uvicorn.Config(counter, host="127.0.0.1", port=0, log_level="warning", lifespan="on"))
    thread = threading.Thread(target=uv.run, name="uvicorn-schemathesis", daemon=True)
    thread.start()
    deadline = time.monotonic() + 20
    while not uv.started:
        assert thread.is_alive() and time.monotonic() < deadline, "uvicorn did not start"
        time.sleep(0.05)
    port = uv.servers[0].sockets[0].getsockname()[1]
    try:
        yield f"http://127.0.0.1:{port}", counter
    finally:
        uv.should_exit = True
        thread.join(15)


def test_schemathesis_finds_nothing(live_server: tuple[str, StatusCounter], tmp_path: Path) -> None:
    base, counter = live_server
    assert httpx.get(f"{base}/api/v1/missions", headers={"Authorization": f"Bearer {ADMIN}"}).status_code == 200
    config = tmp_path / "schemathesis.toml"
    config.write_text(config_toml(tmp_path))
    for mode, share in (("positive", 2 / 3), ("negative", 1 / 3)):
        budget_s = max(10, round(BUDGET_S * share))
        cmd = [sys.executable, "-m", "schemathesis.cli", "--config-file", str(config), "run", f"{base}/openapi.json",
               "--checks", CHECKS, "--header", f"Authorization: Bearer {ADMIN}", "--max-time", str(budget_s),
               "--mode", mode, "--workers", "1", "--max-examples", "200", "--seed", "20261217",
               "--phases", "examples,coverage,fuzzing", "--request-timeout", "30", "--suppress-health-check", "all",
               "--no-color"]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=budget_s + 240, cwd=tmp_path,
                              env={**os.environ, "SCHEMATHESIS_TELEMETRY": "false"})
        report = proc.stdout[-12000:] + proc.stderr[-3000:]
        assert proc.returncode == 0, f"schemathesis ({mode}) found problems (exit {proc.returncode}):\n{report}"
    total = sum(counter.statuses.values())
    ok = sum(n for status, n in counter.statuses.items() if 200 <= status < 300)
    assert total >= 200, f"too few requests: {dict(counter.statuses)}\n{report}"
    assert ok >= total / 2, (f"under half the requests got a 2xx: {dict(counter.statuses)}; most refused: "
                             f"{counter.refused.most_common(15)}")
    assert not any(status >= 500 for status in counter.statuses), dict(counter.statuses)
    print(f"schemathesis: {total} requests, {ok} 2xx, statuses {dict(sorted(counter.statuses.items()))}")
