"""The zenohd side of a locked network: ``python -m fusion_server.zenoh_acl`` writes a zenohd config from
the ``--auth`` file, a real ``zenohd`` runs it, the fusion server joins it as user ``fusion`` and lossy
scouts publish through it. The map heals through the router's policy (the server's state queries, the
scouts' replies, the applied lists all cross it), and what a scout must not do is refused there."""

from __future__ import annotations

import os
import subprocess
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import zenoh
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
from schemas.zenoh_config import Credentials, zenoh_config_json

pytestmark = pytest.mark.slow

MISSION = "zd"
AGENTS = ("scout-1", "scout-2")


def free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def zenohd(tmp_path: Path) -> Iterator[tuple[str, Lock]]:
    """A zenohd with the generated config (and its process output in ``zenohd.log``)."""
    try:
        binary = find_zenohd()
    except ZenohdUnavailable as err:
        pytest.skip(str(err))
    lock = Lock.make(tmp_path / "lock", AGENTS, locked=True)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    config, users = tmp_path / "zenohd.json5", tmp_path / "users"
    assert zenoh_acl.main(["--auth", str(lock.auth_file), "--server-user", SERVER_USER, "--listen", endpoint,
                           "--users-file", str(users), "--out", str(config)]) == 0
    assert os.stat(users).st_mode & 0o077 == 0  # the users file is private
    log = (tmp_path / "zenohd.log").open("wb")
    proc = subprocess.Popen([str(binary), "-c", str(config)], stdout=log, stderr=subprocess.STDOUT)
    try:
        def up() -> bool:
            try:
                with zenoh.open(lock.client(endpoint, "scout-1")):
                    return True
            except zenoh.ZError:
                return False

        if not wait_for(lambda: proc.poll() is not None or up(), 20.0) or proc.poll() is not None:
            pytest.fail(f"zenohd did not come up: {(tmp_path / 'zenohd.log').read_text()[-2000:]}")
        yield endpoint, lock
    finally:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)
        log.close()


def observe(grid: LocalGrid, seed: int) -> None:
    rng = np.random.default_rng(seed)
    for _ in range(4):
        x, y = rng.uniform(-6.0, 6.0, 25), rng.uniform(-6.0, 6.0, 25)
        for layer in STATS_LAYERS:
            grid.add_stats(layer, x, y, rng.normal(0.4, 0.1, 25), 1.0)
        grid.add_slip(x, y, rng.integers(0, 3, 25), rng.integers(0, 2, 25), 1.0)


def test_locked_zenohd_carries_the_protocol_and_refuses_impersonation(
        zenohd: tuple[str, Lock], tmp_path: Path) -> None:
    endpoint, lock = zenohd
    wrong = zenoh.Config.from_json5(zenoh_config_json("client", connect=[endpoint],
                                                      credentials=Credentials("scout-1", "wrong")))
    with pytest.raises(zenoh.ZError), zenoh.open(wrong):
        pass
    settings = FusionSettings(connect=[endpoint], db=tmp_path / "f.sqlite", commit_interval_s=0.05,
                              resync_min_interval_s=0.1, **lock.server(joins_routers=True))
    with FusionService(settings) as service:
        with zenoh.open(lock.client(endpoint, "scout-1")) as impostor:  # valid credentials, wrong keys
            forged = LocalGrid(MISSION, "scout-2", epoch=66)
            observe(forged, seed=9)
            delta = forged.take_deltas()[0]
            token = impostor.liveliness().declare_token(keys.agent_token(MISSION, "scout-2"))
            own = impostor.liveliness().declare_token(keys.agent_token(MISSION, "scout-1"))
            impostor.put(keys.delta(MISSION, "scout-2", *delta.tile), codec.encode(delta))
            assert wait_for(lambda: service.registry.is_online(MISSION, "scout-1"), 10.0)  # its own token
            assert not service.registry.is_online(MISSION, "scout-2")  # declared first, refused
            own.undeclare()
            grids = []
            for i, agent in enumerate(AGENTS):
                grid = LocalGrid(MISSION, agent, epoch=100 + i)
                observe(grid, seed=i)
                node_settings = AgentSettings(mission=MISSION, agent=agent, connect=[endpoint], status_period_s=0.2,
                                              fault_drop=0.5, fault_seed=i, **lock.scout())  # type: ignore[arg-type]
                with AgentNode(node_settings, grid) as node:
                    assert wait_for(lambda a=agent: service.registry.is_online(MISSION, a), 10.0)
                    node.publish_deltas()
                    node.publish_status()
                    assert node.shutdown(timeout_s=20.0) == []  # healed through zenohd's policy
                grids.append(grid)
            token.undeclare()
        assert service.flush(5.0)
        counters = service.registry.counters
        assert counters["resync_applied"] > 0
        mm = service.registry.mission(MISSION)
        assert mm is not None
        assert 66 not in {e for e, *_ in mm.applied("scout-2")}  # the impostor's delta never arrived
        want = merge_grids(grids)
        with service.registry.lock:
            assert mm.tiles() == sorted(want)
            got = {tile: mm.fused_tile(*tile) for tile in want}
        for tile, data in want.items():
            assert_tile_close(got[tile], data, extremes=False, where=str(tile))
