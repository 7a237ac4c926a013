"""agent.task_client over a real in-process Zenoh router: asking for a task (no answer, bad answers from
one replica beside a good one) and the task in the statuses a TaskingNode publishes."""

from __future__ import annotations

import queue
import socket
import time
from collections.abc import Iterator

import pytest
import zenoh
from polling import wait_for

from agent.grid import LocalGrid
from agent.settings import AgentSettings
from agent.task_client import TaskingNode, ask_task
from agent.tasking import TaskFollower
from schemas import codec, keys
from schemas.messages import AgentStatus, Task
from schemas.zenoh_config import zenoh_config_json

MISSION, AGENT = "tasking", "scout-7"


def _endpoint() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


@pytest.fixture
def router() -> Iterator[tuple[str, zenoh.Session]]:
    endpoint = _endpoint()
    with zenoh.open(zenoh.Config.from_json5(zenoh_config_json("router", listen=[endpoint]))) as session:
        yield endpoint, session


@pytest.fixture
def client(router: tuple[str, zenoh.Session]) -> Iterator[zenoh.Session]:
    with zenoh.open(zenoh.Config.from_json5(zenoh_config_json("client", connect=[router[0]]))) as session:
        yield session


def test_no_server_means_no_task(client: zenoh.Session) -> None:
    t0 = time.monotonic()
    assert ask_task(client, MISSION, AGENT, timeout_s=0.5) is None
    assert time.monotonic() - t0 < 2.0


def test_bad_answers_are_skipped_and_a_valid_one_is_taken(router: tuple[str, zenoh.Session],
                                                         client: zenoh.Session) -> None:
    _, server = router
    good = Task(mission=MISSION, agent=AGENT, target=(2.0, -1.0), path=[(0.0, 0.0), (2.0, -1.0)], reason="frontier")
    other = Task(mission=MISSION, agent="scout-8", target=(9.0, 9.0), path=[(9.0, 9.0)], reason="frontier")

    def answer(query: zenoh.Query) -> None:
        key = keys.fused_task(MISSION, AGENT)
        query.reply(key, b"\x93not a task")  # a broken replica
        query.reply(key, codec.encode(other))  # another agent's task on this key
        query.reply(key, codec.encode(good))
        query.drop()

    queryable = server.declare_queryable(keys.fused_task(MISSION, AGENT), answer)
    try:
        assert wait_for(lambda: ask_task(client, MISSION, AGENT) is not None, timeout_s=10.0)
        task = ask_task(client, MISSION, AGENT)
        assert task is not None and task.target == (2.0, -1.0) and task.path == good.path
    finally:
        queryable.undeclare()


def test_a_tasking_nodes_statuses_carry_the_task(router: tuple[str, zenoh.Session]) -> None:
    endpoint, server = router
    statuses: queue.Queue[bytes] = queue.Queue()
    sub = server.declare_subscriber(keys.status(MISSION, AGENT), lambda s: statuses.put(s.payload.to_bytes()))
    follower = TaskFollower()
    settings = AgentSettings.explicit(mission=MISSION, agent=AGENT, connect=[endpoint], status_period_s=0.1)
    grid = LocalGrid(MISSION, AGENT, epoch=1)
    try:
        with TaskingNode(settings, grid, follower=follower) as node:
            assert node.ask() is None  # nobody answers: counted, nothing else
            follower.offer(Task(mission=MISSION, agent=AGENT, target=(3.0, 4.0), path=[], reason="operator"),
                           0.0, (0.0, 0.0))

            def en_route_seen() -> bool:
                node.tick()
                while not statuses.empty():
                    status = codec.decode_as(statuses.get(), AgentStatus)
                    if status.task_state == "en_route":
                        assert status.task_target == (3.0, 4.0) and status.fallen is False
                        assert status.counters["tasks_taken"] == 1 and status.counters["task_queries"] == 1
                        return True
                return False

            assert wait_for(en_route_seen, timeout_s=10.0, every_s=0.1)
    finally:
        sub.undeclare()
