"""REST: mission list, mission meta and one cell (map ``m1`` of conftest)."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient

from fusion_server.registry import Registry
from schemas.limits import LAYER_UNITS, LAYERS


def test_missions_lists_ids_with_summary(client: TestClient) -> None:
    body = client.get("/api/v1/missions").json()
    assert [m["mission"] for m in body["missions"]] == ["m1"]
    m1 = body["missions"][0]
    assert m1["tiles"] == 4 and m1["agents"] == 2 and m1["agents_online"] == 1
    assert m1["bounds"] == [-10.0, -0.25, 0.25, 1.0]


def test_mission_meta(client: TestClient, registry: Registry) -> None:
    meta = client.get("/api/v1/missions/m1").json()
    assert meta["res"] == 0.25 and meta["T"] == 32 and meta["gia_support"] == "stride"
    assert meta["layers"] == list(LAYERS)
    assert {k: v["unit"] for k, v in meta["layer_info"].items()} == LAYER_UNITS
    assert meta["layer_info"]["slip"]["stats"] == ["footholds", "events", "rate"]
    assert meta["layer_info"]["cot"]["stats"] == ["mean", "n", "std", "min", "max"]
    # bounds are outer cell edges: cells -40..0 in x, -1..3 in y at 0.25 m
    assert meta["bounds"] == [-10.0, -0.25, 0.25, 1.0]
    assert meta["tiles"] == 4
    assert meta["agents"] == ["scout-1", "scout-2"]
    assert meta["version"] == registry.missions["m1"].version > 0


@pytest.mark.parametrize("path", ["/api/v1/missions/nope", "/api/v1/missions/nope/cell?x=0&y=0",
                                  "/api/v1/missions/nope/layers/elevation", "/api/v1/missions/nope/agents"])
def test_unknown_mission_is_a_404_naming_it(client: TestClient, path: str) -> None:
    r = client.get(path)
    assert r.status_code == 404
    assert "nope" in r.json()["detail"]


def test_bad_mission_id_is_a_422(client: TestClient) -> None:
    assert client.get("/api/v1/missions/bad.id").status_code == 422


def test_cell_at_negative_coordinates(client: TestClient) -> None:
    cell = client.get("/api/v1/missions/m1/cell", params={"x": -0.1, "y": -0.2}).json()
    assert (cell["ix"], cell["iy"], cell["tile"], cell["k"]) == (-1, -1, [-1, -1], 1023)
    assert cell["cell_bounds"] == [-0.25, -0.25, 0.0, 0.0]
    elev = cell["layers"]["elevation"]
    assert elev == {"n": 2, "mean": 1.5, "std": pytest.approx((0.125 / 1) ** 0.5), "min": 1.25, "max": 1.75}
    assert cell["layers"]["cot"]["n"] == 1 and cell["layers"]["cot"]["mean"] == 0.8
    assert cell["layers"]["giim"] == {"n": 0, "mean": None, "std": None, "min": None, "max": None}
    assert cell["agents"] == ["scout-1", "scout-2"]
    assert cell["known"] is True
    assert cell["units"]["giam"] == "m/s²"


def test_cell_slip_and_an_unknown_cell(client: TestClient) -> None:
    cell = client.get("/api/v1/missions/m1/cell", params={"x": 0.1, "y": -0.1}).json()
    assert cell["slip"] == {"footholds": 4, "events": 1, "rate": 0.25}
    assert cell["agents"] == ["scout-2"]
    far = client.get("/api/v1/missions/m1/cell", params={"x": 500.0, "y": 500.0}).json()
    assert far["known"] is False and far["agents"] == [] and far["slip"]["rate"] is None


@pytest.mark.parametrize("query", ["x=nan&y=0", "x=0&y=inf", "x=0", "x=abc&y=0", "x=1e300&y=0"])
def test_cell_rejects_bad_coordinates(client: TestClient, query: str) -> None:
    r = client.get(f"/api/v1/missions/m1/cell?{query}")
    assert r.status_code == 422
    assert r.json()["detail"]["errors"][0]["loc"][0] == "query"
