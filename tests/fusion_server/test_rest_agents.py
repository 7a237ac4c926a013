"""REST: /agents (pose, trail, last seen, epoch, counters) from statuses observed as the ingest does."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import pytest
from fastapi.testclient import TestClient


def test_agents_list_pose_trail_and_counters(client: TestClient) -> None:
    body = client.get("/api/v1/missions/m1/agents").json()
    assert body["mission"] == "m1"
    s1, s2 = body["agents"]
    assert (s1["agent"], s2["agent"]) == ("scout-1", "scout-2")
    assert s1["online"] is True and s2["online"] is False
    assert s1["pose"] == {"p": [2.0, 0.5, 0.4], "q": [0.0, 0.0, 0.0, 1.0]}
    assert s1["twist"]["v"] == [0.5, 0.0, 0.0]
    assert s1["trail"] == [[0.0, 0.0, 0.0], [1.0, 1.0, 0.0], [2.0, 2.0, 0.5]]
    assert s1["epoch"] == 1 and s1["epochs"] == [1] and s1["robot"] == "laikago"
    assert (s1["applied"], s1["duplicated"], s1["resynced"], s1["gaps"]) == (3, 0, 0, 0)
    assert s1["t"] == 2.0 and s2["age_s"] >= 5.0 > s1["age_s"]
    assert s1["counters"] == {"frames": 10}


def test_duplicates_and_gaps_are_counted(client: TestClient, builder: Callable[..., Any],
                                         feed: Callable[..., Any]) -> None:
    b = builder("scout-3")
    b.stats(0, 0, "giim", 0.3)
    first = b.deltas()
    b.stats(0, 0, "giim", 0.3)
    b.deltas()  # seq 2 lost in transit
    b.stats(0, 0, "giim", 0.3)
    third = b.deltas()
    feed(first + first + third)
    s3 = client.get("/api/v1/missions/m1/agents/scout-3").json()
    assert (s3["applied"], s3["duplicated"], s3["gaps"]) == (1, 1, 1)
    assert s3["pose"] is None and s3["trail"] == []


def test_trail_max_limits_the_points(client: TestClient) -> None:
    s1 = client.get("/api/v1/missions/m1/agents/scout-1", params={"trail_max": 1}).json()
    assert s1["trail"] == [[2.0, 2.0, 0.5]]


@pytest.mark.parametrize(("path", "status"), [("/api/v1/missions/m1/agents/ghost", 404),
                                               ("/api/v1/missions/m1/agents?trail_max=-1", 422),
                                               ("/api/v1/missions/m1/agents?trail_max=nan", 422)])
def test_bad_agent_requests(client: TestClient, path: str, status: int) -> None:
    assert client.get(path).status_code == status
