"""REST: ``/tasks`` (list, operator override PUT) and ``/coverage`` over mission ``m1`` (conftest):
scout-1 online at (2, 0.5), scout-2 offline at (-1, -1); no field setting, so the field is the default
[-10, 10]² (the first scout is inside it). Known cells and their 2 m blocks of that field:

=========  ======================  ==========  ================
cell       centre (m)              block       layers / agent
=========  ======================  ==========  ================
(-1, -1)   (-0.125, -0.125)        (4, 4)      elevation s1, cot s2
(0, 0)     (0.125, 0.125)          (5, 5)      elevation s1
(0, -1)    (0.125, -0.125)         (5, 4)      slip s2
(-40, 3)   (-9.875, 0.875)         (0, 5)      elevation s1
=========  ======================  ==========  ================
"""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient

URL = "/api/v1/missions/m1"


def _task(client: TestClient, agent: str) -> dict[str, object]:
    r = client.get(f"{URL}/tasks")
    assert r.status_code == 200, r.text
    return next(t for t in r.json()["tasks"] if t["agent"] == agent)


def test_tasks_list_every_scout_with_field_frontier_and_coverage(client: TestClient) -> None:
    r = client.get(f"{URL}/tasks")
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["field"] == [-10.0, -10.0, 10.0, 10.0] and body["block_m"] == 2.0
    assert body["covered"] == pytest.approx(4 / 100)
    assert [t["agent"] for t in body["tasks"]] == ["scout-1", "scout-2"]
    s1, s2 = body["tasks"]
    assert s1["reason"] == "frontier" and s1["online"] and s1["position"] == [2.0, 0.5]
    assert s1["path"][0] == [2.0, 0.5] and s1["path"][-1] == s1["target"]
    assert (s2["target"], s2["reason"], s2["online"], s2["path"]) == (None, "no_target", False, [])
    # the frontier: unknown blocks next to the four known ones, none of them known
    frontier = {tuple(p) for p in body["frontier"]}
    assert (9.0, 9.0) not in frontier and (-9.0, -1.0) in frontier and (1.0, -3.0) in frontier
    assert (-1.0, -1.0) not in frontier  # block (4, 4) is known
    assert client.get(f"{URL}/tasks").json() == body  # reading changes nothing


def test_an_override_wins_and_clearing_it_gives_the_scout_back_to_the_planner(client: TestClient) -> None:
    r = client.put(f"{URL}/tasks/scout-1", json={"target": [-6.0, 7.5]})
    assert r.status_code == 200, r.text
    view = r.json()
    assert (view["target"], view["reason"], view["override"]) == ([-6.0, 7.5], "operator", [-6.0, 7.5])
    assert view["path"][0] == [2.0, 0.5] and view["path"][-1] == [-6.0, 7.5]
    assert _task(client, "scout-1")["target"] == [-6.0, 7.5]
    r = client.put(f"{URL}/tasks/scout-1", json={"target": None})
    assert r.status_code == 200 and r.json()["reason"] == "frontier" and r.json()["override"] is None
    assert _task(client, "scout-1")["reason"] == "frontier"


def test_an_override_of_an_offline_scout_is_kept_but_it_gets_no_target(client: TestClient) -> None:
    r = client.put(f"{URL}/tasks/scout-2", json={"target": [1.0, 1.0]})
    assert r.status_code == 200 and r.json()["override"] == [1.0, 1.0] and r.json()["target"] is None


@pytest.mark.parametrize(("agent", "body", "status", "words"), [
    ("scout-1", {"target": [50.0, 0.0]}, 422, "outside the mission's field"),
    ("nobody", {"target": [1.0, 1.0]}, 404, "unknown agent 'nobody'"),
    ("scout-1", {"target": [1.0]}, 422, "target"),
    ("scout-1", {"target": [1.0, 1.0], "extra": 1}, 422, "extra"),
    ("scout-1", {}, 422, "target"),
    ("bad agent!", {"target": [1.0, 1.0]}, 422, "agent"),
])
def test_bad_overrides_get_a_4xx_naming_the_problem(client: TestClient, agent: str, body: dict[str, object],
                                                    status: int, words: str) -> None:
    r = client.put(f"{URL}/tasks/{agent}", json=body)
    assert r.status_code == status, r.text
    assert words in r.text
    assert _task(client, "scout-1")["reason"] == "frontier"  # nothing changed


def test_a_nan_target_is_a_422(client: TestClient) -> None:
    r = client.put(f"{URL}/tasks/scout-1", content=b'{"target": [NaN, 1.0]}',
                   headers={"content-type": "application/json"})
    assert r.status_code == 422, r.text
    assert "finite" in r.text.lower() or "nan" in r.text.lower()


def test_unknown_missions_are_404(client: TestClient) -> None:
    assert client.get("/api/v1/missions/ghost/tasks").status_code == 404
    assert client.put("/api/v1/missions/ghost/tasks/scout-1", json={"target": [0, 0]}).status_code == 404
    assert client.get("/api/v1/missions/ghost/coverage").status_code == 404


def test_coverage_per_layer_and_per_agent_in_2_m_blocks(client: TestClient) -> None:
    r = client.get(f"{URL}/coverage", params={"block_m": 2})
    assert r.status_code == 200, r.text
    c = r.json()
    assert (c["blocks"], c["blocks_x"], c["blocks_y"], c["block_m"]) == (100, 10, 10, 2.0)
    assert c["covered"] == pytest.approx(0.04)
    assert c["layers"] == pytest.approx({"elevation": 0.03, "cot": 0.01, "giim": 0.0, "giam": 0.0, "slip": 0.01})
    assert c["agents"] == pytest.approx({"scout-1": 0.03, "scout-2": 0.02})


def test_coverage_defaults_to_one_cell_blocks(client: TestClient) -> None:
    c = client.get(f"{URL}/coverage").json()
    assert (c["blocks"], c["block_m"]) == (80 * 80, 0.25) and c["covered"] == pytest.approx(4 / 6400)


@pytest.mark.parametrize(("value", "words"), [("0", "greater than 0"), ("nan", "finite"), ("-2", "greater"),
                                              ("0.001", "cell size"), ("5e-324", "cell size"), ("abc", "number")])
def test_bad_block_sizes_are_422(client: TestClient, value: str, words: str) -> None:
    r = client.get(f"{URL}/coverage", params={"block_m": value})
    assert r.status_code == 422, r.text
    assert words in r.text.lower()
