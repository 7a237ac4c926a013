"""REST: health, /metrics (Prometheus text, read back with prometheus_client's parser), the dashboard mount,
OpenAPI."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from fastapi.testclient import TestClient
from prometheus_client.metrics_core import Metric
from prometheus_client.parser import text_string_to_metric_families

from fusion_server.app import WEB_DIR, create_app
from fusion_server.registry import Registry
from fusion_server.service import FusionService


def families(text: str) -> dict[str, Metric]:
    """Metric families by name as prometheus_client's own parser reads them (a counter's family name
    drops ``_total``; its samples keep it)."""
    assert text.endswith("\n")
    out: dict[str, Metric] = {}
    for fam in text_string_to_metric_families(text):
        assert fam.name not in out, f"family {fam.name} declared twice"
        out[fam.name] = fam
    return out


def samples(fam: Metric) -> dict[tuple[tuple[str, str], ...], float]:
    return {tuple(sorted(s.labels.items())): s.value for s in fam.samples}


def test_health(client: TestClient) -> None:
    body = client.get("/api/v1/health").json()
    assert body["status"] == "ok" and body["missions"] == 1 and body["uptime_s"] >= 0


def test_metrics_parse_as_prometheus_text(client: TestClient) -> None:
    client.get("/api/v1/missions/nope")  # one 404, counted
    r = client.get("/metrics")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/plain; version=0.0.4")
    f = families(r.text)
    assert f["scoutmap_missions"].type == "gauge" and samples(f["scoutmap_missions"]) == {(): 1.0}
    assert samples(f["scoutmap_mission_tiles"])[(("mission", "m1"),)] == 4.0
    assert samples(f["scoutmap_mission_agents_online"])[(("mission", "m1"),)] == 1.0
    deltas = f["scoutmap_agent_deltas"]
    assert deltas.type == "counter" and {s.name for s in deltas.samples} == {"scoutmap_agent_deltas_total"}
    assert samples(deltas)[(("agent", "scout-1"), ("mission", "m1"), ("outcome", "applied"))] == 3.0
    assert samples(f["scoutmap_http_errors"])[(("status", "404"),)] == 1.0
    assert samples(f["scoutmap_registry_events"])[(("counter", "missions_created"),)] == 1.0
    assert samples(f["scoutmap_ingest_queue_depth"]) == {(): 0.0}  # the service's gauges
    assert f["scoutmap_up"].type == "gauge" and f["scoutmap_uptime_seconds"].samples[0].value >= 0


def test_metric_types(client: TestClient) -> None:
    f = families(client.get("/metrics").text)
    counters = {"scoutmap_registry_events", "scoutmap_agent_deltas", "scoutmap_http_errors", "scoutmap_live_events"}
    gauges = {"scoutmap_up", "scoutmap_uptime_seconds", "scoutmap_missions", "scoutmap_mission_version",
              "scoutmap_mission_tiles", "scoutmap_mission_agents", "scoutmap_mission_agents_online",
              "scoutmap_live_clients", "scoutmap_ingest_queue_depth", "scoutmap_ingest_queue_capacity",
              "scoutmap_contributions", "scoutmap_tiles",
              "scoutmap_store_ok", "scoutmap_store_failures", "scoutmap_store_pending_rows"}
    assert {name: fam.type for name, fam in f.items()} == {**dict.fromkeys(counters, "counter"),
                                                           **dict.fromkeys(gauges, "gauge")}


def test_last_levels_are_gauges_not_counter_samples(client: TestClient, registry: Registry) -> None:
    """``store_commit_us_last`` is the duration of the last commit: it goes down as well as up."""
    with registry.lock:
        registry.counters["store_commits"] += 2
        registry.counters["store_commit_us_last"] = 1234
    f = families(client.get("/metrics").text)
    assert f["scoutmap_store_commit_us_last"].type == "gauge"
    assert samples(f["scoutmap_store_commit_us_last"]) == {(): 1234.0}
    events = samples(f["scoutmap_registry_events"])
    assert events[(("counter", "store_commits"),)] == 2.0
    assert (("counter", "store_commit_us_last"),) not in events


def test_metrics_follow_the_live_hub_and_the_map(client: TestClient, builder: Callable[..., Any],
                                                 feed: Callable[..., Any]) -> None:
    before = families(client.get("/metrics").text)
    b = builder("scout-3")
    b.stats(7, 7, "cot", 0.5)
    feed(b.deltas())
    with client.websocket_connect("/api/v1/missions/m1/live") as ws:
        ws.receive_json()
        after = families(client.get("/metrics").text)
    assert samples(after["scoutmap_live_clients"]) == {(): 1.0}
    assert samples(after["scoutmap_live_events"])[(("counter", "ws_connections"),)] == 1.0
    m1 = (("mission", "m1"),)
    assert samples(after["scoutmap_mission_version"])[m1] == samples(before["scoutmap_mission_version"])[m1] + 1
    assert samples(after["scoutmap_mission_agents"])[m1] == 3.0


def test_root_redirects_to_docs_without_a_dashboard(client: TestClient) -> None:
    r = client.get("/", follow_redirects=False)
    assert r.status_code in (302, 307) and r.headers["location"] == "/docs"
    assert client.get("/docs").status_code == 200


def test_dashboard_is_served_at_root(service: FusionService, tmp_path: Path) -> None:
    web = tmp_path / "web"
    web.mkdir()
    (web / "index.html").write_text("<html>scoutmap dashboard</html>")
    (web / "app.js").write_text("console.log('hi')")
    with TestClient(create_app(service.settings, service, web_dir=web)) as c:
        assert "scoutmap dashboard" in c.get("/").text
        assert c.get("/app.js").status_code == 200
        assert c.get("/api/v1/health").json()["status"] == "ok"  # the mount does not shadow the API
        assert c.get("/metrics").status_code == 200
        assert c.get("/docs").status_code == 200


def test_openapi_lists_every_endpoint(client: TestClient) -> None:
    paths = set(client.get("/openapi.json").json()["paths"])
    assert {"/api/v1/health", "/api/v1/missions", "/api/v1/missions/{m}", "/api/v1/missions/{m}/layers/{layer}",
            "/api/v1/missions/{m}/cell", "/api/v1/missions/{m}/paths/evaluate", "/api/v1/missions/{m}/paths/compare",
            "/api/v1/missions/{m}/paths/plan", "/api/v1/missions/{m}/agents", "/metrics"} <= paths


def test_default_app_serves_the_packaged_dashboard(service: FusionService) -> None:
    """Without ``web_dir`` the app serves the installed ``scoutmap_web`` package (web/ of the repository)."""
    assert WEB_DIR is not None and (WEB_DIR / "index.html").is_file()
    with TestClient(create_app(service.settings, service)) as c:
        page = c.get("/")
        assert page.status_code == 200 and "<title>ScoutMap · operator dashboard</title>" in page.text
        assert c.get("/js/api.js").status_code == 200
