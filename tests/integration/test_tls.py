"""TLS endpoints (``tls/host:port`` with ``--tls-cert/--tls-key/--tls-ca``), mutual TLS optional: a
fusion server listening on TLS only, scouts publishing through it, and the connections it must refuse.
The certificates come from a throwaway CA made by the test (tests/support/certs.py)."""

from __future__ import annotations

import socket
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import zenoh
from certs import Pki, make_pki
from zenoh_lock import Lock

from agent.errors import SettingsError as AgentSettingsError
from agent.grid import LocalGrid, merge_grids
from agent.node import AgentNode
from agent.settings import AgentSettings
from fusion_server.service import FusionService
from fusion_server.settings import FusionSettings
from schemas.limits import STATS_LAYERS
from schemas.testing import assert_tile_close
from schemas.zenoh_config import TlsFiles, zenoh_config_json

MISSION = "tls"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def pki(tmp_path_factory: pytest.TempPathFactory) -> Pki:
    return make_pki(tmp_path_factory.mktemp("pki"), clients=("scout-1", "scout-2"))


def server_settings(pki: Pki, port: int, db: Path, mtls: bool, **extra: object) -> FusionSettings:
    return FusionSettings(listen=[f"tls/127.0.0.1:{port}"], db=db, commit_interval_s=0.05,
                          tls_cert=pki.server.cert, tls_key=pki.server.key, tls_ca=pki.ca, tls_mtls=mtls,
                          **extra)  # type: ignore[arg-type]


def opens(endpoint: str, tls: TlsFiles | None) -> bool:
    cfg = zenoh.Config.from_json5(zenoh_config_json("client", connect=[endpoint], tls=tls))
    try:
        with zenoh.open(cfg):
            return True
    except zenoh.ZError:
        return False


def observe(grid: LocalGrid, seed: int) -> None:
    rng = np.random.default_rng(seed)
    x, y = rng.uniform(-5.0, 5.0, 30), rng.uniform(-5.0, 5.0, 30)
    for layer in STATS_LAYERS:
        grid.add_stats(layer, x, y, rng.normal(0.4, 0.1, 30), 1.0)
    grid.add_slip(x, y, rng.integers(0, 3, 30), rng.integers(0, 2, 30), 1.0)


def publish_over_tls(service: FusionService, endpoint: str, pki: Pki, agent: str, mtls: bool,
                     **extra: object) -> LocalGrid:
    grid = LocalGrid(MISSION, agent, epoch=11)
    observe(grid, seed=len(agent))
    client = pki.clients[agent]
    settings = AgentSettings(mission=MISSION, agent=agent, connect=[endpoint], status_period_s=0.2,
                             tls_ca=pki.ca, tls_cert=client.cert if mtls else None,
                             tls_key=client.key if mtls else None, tls_mtls=mtls, **extra)  # type: ignore[arg-type]
    with AgentNode(settings, grid) as node:
        node.publish_deltas()
        assert node.shutdown(timeout_s=10.0) == []
    return grid


def assert_map_is(service: FusionService, grids: list[LocalGrid]) -> None:
    assert service.flush(5.0)
    want = merge_grids(grids)
    with service.registry.lock:
        mm = service.registry.mission(MISSION)
        assert mm is not None and mm.tiles() == sorted(want)
        got = {tile: mm.fused_tile(*tile) for tile in want}
    for tile, data in want.items():
        assert_tile_close(got[tile], data, extremes=False, where=str(tile))


@pytest.fixture
def tls_server(pki: Pki, tmp_path: Path) -> Iterator[tuple[int, FusionService]]:
    port = free_port()
    with FusionService(server_settings(pki, port, tmp_path / "f.sqlite", mtls=False)) as service:
        yield port, service


def test_a_tls_only_server_maps_tls_scouts_and_refuses_plain_tcp_and_unknown_cas(
        tls_server: tuple[int, FusionService], pki: Pki) -> None:
    port, service = tls_server
    endpoint = f"tls/127.0.0.1:{port}"
    grid = publish_over_tls(service, endpoint, pki, "scout-1", mtls=False)
    assert_map_is(service, [grid])
    assert opens(f"tls/localhost:{port}", TlsFiles(ca=pki.ca))  # the name is checked too, and matches
    assert not opens(f"tcp/127.0.0.1:{port}", None)  # plain TCP on the TLS port
    assert not opens(endpoint, TlsFiles(ca=pki.other_ca))  # a CA that did not sign the server
    with pytest.raises(AgentSettingsError, match="cannot connect"):
        AgentNode(AgentSettings(mission=MISSION, agent="scout-2", connect=[f"tcp/127.0.0.1:{port}"]),
                  LocalGrid(MISSION, "scout-2", epoch=1)).open()


def test_mutual_tls_with_auth_refuses_clients_without_a_certificate(pki: Pki, tmp_path: Path) -> None:
    lock = Lock.make(tmp_path / "lock", ["scout-1", "scout-2"], locked=True)
    port = free_port()
    endpoint = f"tls/127.0.0.1:{port}"
    settings = server_settings(pki, port, tmp_path / "m.sqlite", mtls=True, **lock.server())
    with FusionService(settings) as service:
        grid = publish_over_tls(service, endpoint, pki, "scout-2", mtls=True, **lock.scout())
        assert_map_is(service, [grid])
        assert not opens(endpoint, TlsFiles(ca=pki.ca))  # no client certificate
        client = pki.clients["scout-1"]
        with_cert = TlsFiles(cert=client.cert, key=client.key, ca=pki.ca, mtls=True)
        assert not opens(endpoint, with_cert)  # a certificate, but no password: --auth still applies
        cfg = zenoh.Config.from_json5(zenoh_config_json("client", connect=[endpoint], tls=with_cert,
                                                        credentials=lock.credentials("scout-1")))
        with zenoh.open(cfg):
            pass
