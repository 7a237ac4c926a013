"""fusion_server.service: the fusion core's lifecycle with real parts (SQLite file, Zenoh router on a
free loopback port, the ingest and store threads): start/stop, what was merged survives a restart,
the gauges, a start that fails leaves nothing running."""

from __future__ import annotations

import socket
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import zenoh

from fusion_server.errors import FusionError, StoreError
from fusion_server.service import FusionService
from fusion_server.settings import FusionSettings
from schemas import codec, keys
from schemas.messages import AgentStatus, Pose, Twist
from schemas.testing import assert_tile_close
from schemas.zenoh_config import zenoh_config_json


@pytest.fixture
def settings(tmp_path: Path, free_endpoint: str) -> FusionSettings:
    return FusionSettings(db=tmp_path / "fusion.sqlite", listen=[free_endpoint], commit_interval_s=0.05)


def _status(t: float) -> AgentStatus:
    return AgentStatus(mission="m1", agent="scout-9", epoch=1, t=t, robot="laikago",
                       pose=Pose(p=(1.0, 2.0, 0.4), q=(0.0, 0.0, 0.0, 1.0)),
                       twist=Twist(v=(0.2, 0.0, 0.0), w=(0.0, 0.0, 0.0)))


def test_start_and_stop(settings: FusionSettings) -> None:
    service = FusionService(settings)
    assert not service.running and service.started_at is None
    with service:
        assert service.running and service.started_at is not None
        with pytest.raises(FusionError, match="already started"):
            service.start()
        # the service is the router: a client session can join it
        cfg = zenoh.Config.from_json5(zenoh_config_json("client", connect=settings.listen))
        with zenoh.open(cfg) as client:
            assert str(client.zid())
    assert not service.running
    service.stop()  # idempotent


def test_what_the_ingest_merged_survives_a_restart(settings: FusionSettings, builder: Callable[..., Any]) -> None:
    b = builder("scout-9", mission="m1", res_m=settings.res_m)
    b.stats(-3, 2, "elevation", 0.5, n=2, m2=0.02, vmin=0.4, vmax=0.6)
    b.slip(-3, 2, 4, 1)
    (delta,) = b.deltas()
    tx, ty = delta.tile
    with FusionService(settings) as first:
        assert first.ingest.offer("delta", keys.delta("m1", "scout-9", tx, ty), codec.encode(delta))
        assert first.ingest.offer("status", keys.status("m1", "scout-9"), codec.encode(_status(5.0)))
        assert first.flush(10.0)
        assert first.registry.counters["store_commits"] >= 1
        with first.registry.lock:
            want = first.registry.missions["m1"].fused_tile(tx, ty)
            want_applied = first.registry.missions["m1"].applied("scout-9")
    second = FusionService(settings)
    assert second.rebuild() == 1  # one contribution, read back from the SQLite file
    mm = second.registry.missions["m1"]
    assert_tile_close(mm.fused_tile(tx, ty), want)
    assert mm.applied("scout-9") == want_applied
    assert mm.agents["scout-9"].t == 5.0 and mm.agents["scout-9"].pose == _status(5.0).pose


def test_gauges_are_current_levels(settings: FusionSettings, builder: Callable[..., Any]) -> None:
    service = FusionService(settings)
    assert service.gauges() == {"ingest_queue_depth": 0, "ingest_queue_capacity": settings.ingest_queue,
                                "missions": 0, "contributions": 0, "tiles": 0, "uptime_s": 0.0,
                                "store_ok": 0, "store_failures": 0, "store_pending_rows": 0}  # not started
    b = builder("scout-1", mission="g", res_m=settings.res_m)
    for ix in (0, 40):  # two tiles
        b.stats(ix, 0, "cot", 0.7)
    for d in b.deltas():
        assert service.ingest.offer("delta", keys.delta("g", "scout-1", *d.tile), codec.encode(d))
    assert service.gauges()["ingest_queue_depth"] == 2  # not started: the items wait in the inbox
    with service:
        assert service.flush(10.0)
        levels = service.gauges()
    assert {k: levels[k] for k in ("ingest_queue_depth", "missions", "contributions", "tiles")} == {
        "ingest_queue_depth": 0, "missions": 1, "contributions": 2, "tiles": 2}
    assert levels["uptime_s"] >= 0.0
    assert (levels["store_ok"], levels["store_failures"], levels["store_pending_rows"]) == (1, 0, 0)


def test_a_bad_store_path_fails_the_start(tmp_path: Path, free_endpoint: str) -> None:
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    service = FusionService(FusionSettings(db=blocker / "fusion.sqlite", listen=[free_endpoint]))
    with pytest.raises(StoreError):
        service.start()
    assert not service.running


def test_a_start_that_fails_late_stops_what_it_had_started(settings: FusionSettings) -> None:
    """Zenoh cannot listen (the port is taken) after the store and ingest threads are up: both stop."""
    host, port = settings.listen[0].removeprefix("tcp/").rsplit(":", 1)
    with socket.socket() as busy:
        busy.bind((host, int(port)))
        busy.listen()
        service = FusionService(settings)
        before = set(threading.enumerate())
        with pytest.raises(Exception):  # noqa: B017 - zenoh's own error type for a failed listen
            service.start()
    assert not service.running and service.ingest.thread_id is None
    left = [t.name for t in set(threading.enumerate()) - before if t.name.startswith("fusion-")]
    assert left == []
    with service:  # the port is free again: the same service starts
        assert service.running
