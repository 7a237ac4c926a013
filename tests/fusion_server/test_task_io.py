"""fusion_server.task_io: the ``fused/task/<agent>`` queryable against a real Zenoh router (the ZenohIO's
own session, as the server runs it) and a real client session. The registry holds mission ``m1``
(conftest): scout-1 online at (2, 0.5), scout-2 offline at (-1, -1); the field is [-5, 5]²."""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import zenoh
from polling import wait_for

from fusion_server.exploration.service import Exploration
from fusion_server.ingest import Ingest
from fusion_server.registry import Registry
from fusion_server.settings import FusionSettings
from fusion_server.zenoh_io import ZenohIO
from schemas import codec, keys
from schemas.messages import AgentStatus, Pose, StatsLayer, Task, TileDelta, Twist
from schemas.zenoh_config import zenoh_config_json


@pytest.fixture
def io(registry: Registry, free_endpoint: str, tmp_path: Path) -> Iterator[ZenohIO]:
    settings = FusionSettings(listen=[free_endpoint], db=tmp_path / "unused.sqlite", field="-5,-5,5,5")
    zio = ZenohIO(registry, Ingest(registry, settings), settings)
    zio.exploration = Exploration(registry, settings.field_bbox, settings.planner_config())
    with zio.open():
        yield zio


@pytest.fixture
def client(io: ZenohIO, free_endpoint: str) -> Iterator[zenoh.Session]:
    with zenoh.open(zenoh.Config.from_json5(zenoh_config_json("client", connect=[free_endpoint]))) as session:
        yield session


def _status(x: float, y: float, t: float) -> AgentStatus:
    return AgentStatus(mission="m1", agent="scout-1", epoch=1, t=t, robot="laikago",
                       pose=Pose(p=(x, y, 0.4), q=(0.0, 0.0, 0.0, 1.0)), twist=Twist(v=(0, 0, 0), w=(0, 0, 0)))


def _tasks(session: zenoh.Session, selector: str) -> dict[str, Task]:
    replies = session.get(selector, consolidation=zenoh.ConsolidationMode.NONE, timeout=5.0)
    out = {}
    for r in replies:
        assert r.ok is not None, r.err
        task = codec.decode_as(r.ok.payload.to_bytes(), Task)
        assert str(r.ok.key_expr) == keys.fused_task(task.mission, task.agent)
        out[task.agent] = task
    return out


def test_an_online_scout_gets_a_frontier_target_and_a_path_from_its_position(
        client: zenoh.Session, registry: Registry) -> None:
    task = _tasks(client, keys.fused_task("m1", "scout-1"))["scout-1"]
    assert task.reason == "frontier" and task.target is not None
    assert -5 <= task.target[0] <= 5 and -5 <= task.target[1] <= 5
    assert task.path[0] == (2.0, 0.5) and task.path[-1] == task.target
    assert registry.counters["queries_tasks"] == 1 and registry.counters["query_errors"] == 0


def test_asking_has_no_side_effect(client: zenoh.Session) -> None:
    first = _tasks(client, keys.fused_task("m1", "scout-1"))
    again = [_tasks(client, keys.fused_task("m1", "scout-1")) for _ in range(3)]
    assert all(a == first for a in again)


def test_offline_unknown_agents_and_missions_get_no_target_with_the_reason(client: zenoh.Session) -> None:
    assert _tasks(client, keys.fused_task("m1", "scout-2"))["scout-2"].reason == "no_target"  # offline
    for mission, agent in (("m1", "nobody"), ("ghost", "scout-1")):
        task = _tasks(client, keys.fused_task(mission, agent))[agent]
        assert (task.target, task.path, task.reason) == (None, [], "unknown_agent")


def test_a_wildcard_answers_every_known_agent(client: zenoh.Session) -> None:
    got = _tasks(client, keys.all_fused_tasks("m1"))
    assert sorted(got) == ["scout-1", "scout-2"]
    assert got["scout-1"].reason == "frontier" and got["scout-2"].target is None


def test_arriving_at_the_target_gives_a_new_one(client: zenoh.Session, registry: Registry) -> None:
    first = _tasks(client, keys.fused_task("m1", "scout-1"))["scout-1"]
    assert first.target is not None
    with registry.lock:
        registry.missions["m1"].agent("scout-1").observe_status(
            _status(first.target[0], first.target[1], t=10.0), time.time(), 0.5, 1.0)
    second = _tasks(client, keys.fused_task("m1", "scout-1"))["scout-1"]
    assert second.target is not None and second.target != first.target
    assert math.dist(second.path[0], first.target) < 1e-9


def test_the_started_service_answers_task_queries(tmp_path: Path, free_endpoint: str) -> None:
    """The wiring: FusionService declares the queryable with its own Exploration (settings' field)."""
    from fusion_server.service import FusionService

    settings = FusionSettings(listen=[free_endpoint], db=tmp_path / "svc.sqlite", field="-4,-4,4,4")
    with FusionService(settings) as svc:
        with svc.registry.lock:
            svc.registry.create_mission("m2").agent("scout-9").observe_status(
                _status(1.0, 1.0, 1.0).model_copy(update={"mission": "m2", "agent": "scout-9"}), time.time(), 0.5, 1.0)
        svc.registry.set_online("m2", "scout-9", True)
        cfg = zenoh.Config.from_json5(zenoh_config_json("client", connect=[free_endpoint]))
        with zenoh.open(cfg) as session:
            task = _tasks(session, keys.fused_task("m2", "scout-9"))["scout-9"]
    assert task.reason == "frontier" and task.target is not None
    assert all(-4 <= v <= 4 for v in task.target)


def test_a_scout_whose_token_disappears_loses_its_target_over_zenoh(tmp_path: Path, free_endpoint: str) -> None:
    """End to end through the router and the ingest: a scout with a liveliness token, a delta and a status
    gets a target; when its token goes, its task becomes no_target and the claim is released."""
    from fusion_server.service import FusionService

    settings = FusionSettings(listen=[free_endpoint], db=tmp_path / "svc.sqlite", field="-4,-4,4,4")
    one = StatsLayer(k=np.array([0], "<u2"), n=np.array([1], "<u4"), mean=np.zeros(1), m2=np.zeros(1),
                     min=np.zeros(1, "<f4"), max=np.zeros(1, "<f4"))
    delta = TileDelta(mission="m3", agent="scout-5", epoch=1, tile=(0, 0), res=0.25, seq=1, t=1.0,
                      layers={"elevation": one})
    status = _status(0.1, 0.1, 1.0).model_copy(update={"mission": "m3", "agent": "scout-5"})
    with FusionService(settings) as svc:
        cfg = zenoh.Config.from_json5(zenoh_config_json("client", connect=[free_endpoint]))
        with zenoh.open(cfg) as session:
            token = session.liveliness().declare_token(keys.agent_token("m3", "scout-5"))

            def seen() -> bool:
                session.put(keys.delta("m3", "scout-5", 0, 0), codec.encode(delta))
                session.put(keys.status("m3", "scout-5"), codec.encode(status))
                with svc.registry.lock:
                    mm = svc.registry.mission("m3")
                    info = mm.agents.get("scout-5") if mm is not None else None
                    return info is not None and info.pose is not None and info.online

            assert wait_for(seen, timeout_s=10.0, every_s=0.2)
            task = _tasks(session, keys.fused_task("m3", "scout-5"))["scout-5"]
            assert task.reason == "frontier" and task.target is not None
            token.undeclare()
            assert wait_for(lambda: not svc.registry.is_online("m3", "scout-5"), timeout_s=10.0)
            gone = _tasks(session, keys.fused_task("m3", "scout-5"))["scout-5"]
            assert (gone.target, gone.reason) == (None, "no_target")
            assert "scout-5" not in svc.exploration.claims("m3")
