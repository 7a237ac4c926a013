"""REST: health, /metrics (Prometheus text), the dashboard mount, OpenAPI."""

from __future__ import annotations

import re
from pathlib import Path

from fastapi.testclient import TestClient

from fusion_server.app import create_app
from fusion_server.service import FusionService

_NAME = r"[a-zA-Z_:][a-zA-Z0-9_:]*"
_LABEL = r'[a-zA-Z_][a-zA-Z0-9_]*="(?:[^"\\\n]|\\.)*"'
_VALUE = r"-?(?:[0-9]+(?:\.[0-9]*)?(?:[eE][-+]?[0-9]+)?|NaN|\+Inf|-Inf)"
_SAMPLE = re.compile(rf"^({_NAME})(\{{{_LABEL}(?:,{_LABEL})*\}})? ({_VALUE})$")


def parse_prometheus(text: str) -> dict[str, list[tuple[str, float]]]:
    """Samples by family of a text exposition (format 0.0.4); AssertionError on any malformed line."""
    assert text.endswith("\n")
    types: dict[str, str] = {}
    samples: dict[str, list[tuple[str, float]]] = {}
    for line in text.splitlines():
        if line.startswith("# HELP "):
            continue
        if line.startswith("# TYPE "):
            _, _, name, kind = line.split(" ")
            assert kind in ("counter", "gauge", "histogram", "summary", "untyped")
            assert name not in types, f"family {name} declared twice"
            types[name] = kind
            continue
        m = _SAMPLE.match(line)
        assert m, f"not a Prometheus sample line: {line!r}"
        name, labels, value = m.group(1), m.group(2) or "", float(m.group(3))
        assert name in types, f"sample {name} before its TYPE line"
        samples.setdefault(name, []).append((labels, value))
    return samples


def test_health(client: TestClient) -> None:
    body = client.get("/api/v1/health").json()
    assert body["status"] == "ok" and body["missions"] == 1 and body["uptime_s"] >= 0


def test_metrics_parse_as_prometheus_text(client: TestClient) -> None:
    client.get("/api/v1/missions/nope")  # one 404, counted
    r = client.get("/metrics")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/plain; version=0.0.4")
    samples = parse_prometheus(r.text)
    assert samples["scoutmap_missions"] == [("", 1.0)]
    assert ('{mission="m1"}', 4.0) in samples["scoutmap_mission_tiles"]
    assert ('{mission="m1"}', 1.0) in samples["scoutmap_mission_agents_online"]
    assert ('{mission="m1",agent="scout-1",outcome="applied"}', 3.0) in samples["scoutmap_agent_deltas_total"]
    assert ('{status="404"}', 1.0) in samples["scoutmap_http_errors_total"]
    assert dict(samples["scoutmap_registry_events_total"])['{counter="missions_created"}'] == 1.0
    assert samples["scoutmap_ingest_queue_depth"] == [("", 0.0)]  # the service's gauges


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
