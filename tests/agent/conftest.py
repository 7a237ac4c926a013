"""Fixtures of the agent tests that talk Zenoh: an in-process router on a free loopback port and a
client session on it (real parts; each test gets its own router)."""

from __future__ import annotations

import socket
from collections.abc import Iterator

import pytest
import zenoh

from schemas.zenoh_config import zenoh_config_json


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def endpoint() -> Iterator[str]:
    ep = f"tcp/127.0.0.1:{_free_port()}"
    with zenoh.open(zenoh.Config.from_json5(zenoh_config_json("router", listen=[ep]))):
        yield ep


@pytest.fixture
def client(endpoint: str) -> Iterator[zenoh.Session]:
    with zenoh.open(zenoh.Config.from_json5(zenoh_config_json("client", connect=[endpoint]))) as s:
        yield s
