"""REST roles (fusion_server/auth.py, docs/security.md): every route answers 401/403/2xx as the one role
table says, for no token, an unknown one and each role, on an app built from a real ``--auth`` file;
the routers' declared roles, the table, the OpenAPI schema and docs/security.md agree; the WebSocket takes
its token as a subprotocol; bodies over the limit get 413; CORS stays closed unless configured; no
secret leaks into answers, metrics, logs or the OpenAPI schema."""

from __future__ import annotations

import logging
import re
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi import FastAPI
from fastapi.routing import APIRoute, APIWebSocketRoute
from fastapi.testclient import TestClient
from starlette.routing import Mount, Route
from starlette.websockets import WebSocketDisconnect

from fusion_server.app import create_app
from fusion_server.auth import (
    ROUTE_ROLES,
    WS_CLOSE_UNAUTHORIZED,
    WS_SUBPROTOCOL,
    Access,
    Requirement,
    encode_ws_token,
)
from fusion_server.auth_file import ROLE_RANK, Role
from fusion_server.registry import Registry
from fusion_server.service import FusionService
from fusion_server.settings import FusionSettings

REPO = Path(__file__).resolve().parents[2]
TOKENS: dict[Role, str] = {"read": "r3ad-Tok3n-xyz", "write": "wr1te-Tok3n-xyz", "admin": "adm1n-Tok3n-xyz"}
UNKNOWN_TOKEN = "n0t-a-Tok3n-xyz"
PRESENTED: list[str | None] = [None, UNKNOWN_TOKEN, *TOKENS.values()]

# A request per route that succeeds on map m1 of conftest when the role check lets it through.
EXAMPLES: dict[tuple[str, str], dict[str, Any]] = {
    ("GET", "/api/v1/missions/{m}/layers/{layer}"): {"url": "/api/v1/missions/m1/layers/elevation"},
    ("GET", "/api/v1/missions/{m}/cell"): {"url": "/api/v1/missions/m1/cell", "params": {"x": 0, "y": 0}},
    ("POST", "/api/v1/missions/{m}/paths/evaluate"): {"json": {"points": [[0, 0], [1, 0]]}},
    ("POST", "/api/v1/missions/{m}/paths/compare"): {"json": {"paths": {"a": [[0, 0], [1, 0]]}}},
    ("POST", "/api/v1/missions/{m}/paths/plan"): {"json": {"start": [0, 0], "goal": [1, 0]}},
    ("GET", "/api/v1/missions/{m}/agents/{agent}"): {"url": "/api/v1/missions/m1/agents/scout-1"},
}
WRITE_BODY_UNKNOWN = {("PUT", "/api/v1/missions/{m}/tasks/{agent}")}
"""Routes whose valid body this test does not know (another module's): only "not refused" is checked."""


def auth_toml(public_read: bool = False) -> str:
    lines = ["[zenoh.users]", 'scout-1 = "pw-1"', "", "[rest]", f"public_read = {str(public_read).lower()}",
             "[rest.tokens]"]
    lines += [f'"{token}" = "{role}"' for role, token in TOKENS.items()]
    return "\n".join(lines) + "\n"


@pytest.fixture
def make_client(tmp_path: Path, service: FusionService, registry: Registry) -> Iterator[Callable[..., TestClient]]:
    """``make_client(public_read=False, auth=True, **settings)``: a TestClient of an app over map m1 of
    conftest (the never-started service) whose own settings name a real security file."""
    clients: list[TestClient] = []

    def make(public_read: bool = False, auth: bool = True, **settings: Any) -> TestClient:
        path = tmp_path / f"auth-{len(clients)}.toml"
        path.write_text(auth_toml(public_read))
        cfg = FusionSettings(db=tmp_path / "unused.sqlite", listen=["tcp/127.0.0.1:0"],
                             auth=path if auth else None, **settings)
        app = create_app(cfg, service, web_dir=tmp_path / "no-web")
        client = TestClient(app)
        client.__enter__()
        clients.append(client)
        return client

    yield make
    for c in clients:
        c.__exit__(None, None, None)


def request_of(key: tuple[str, str]) -> dict[str, Any]:
    method, template = key
    example = dict(EXAMPLES.get(key, {}))
    url = example.pop("url", template.replace("{m}", "m1").replace("{agent}", "scout-1"))
    return {"method": method, "url": url, **example}


def expected(need: Access, token: str | None, public_read: bool) -> int | None:
    """401, 403, or None for "let through"."""
    if need == "open":
        return None
    role = next((r for r, t in TOKENS.items() if t == token), None)
    if token is not None and role is None:
        return 401
    if role is None:
        return None if (need == "read" and public_read) else 401
    return 403 if ROLE_RANK[role] < ROLE_RANK[need] else None


def app_routes(app: FastAPI) -> dict[tuple[str, str], Access]:
    """Every route of the app with the role its own declaration gives it (no Requirement = open)."""
    out: dict[tuple[str, str], Access] = {}
    _collect(app.routes, [], out)
    return out


def _collect(routes: list[Any], inherited: list[Any], out: dict[tuple[str, str], Access]) -> None:
    """Walk routes and included routers (FastAPI >= 0.16x keeps an included router as one route holding
    ``original_router``, whose routes carry the prefix; older versions copy its routes with the router's
    dependencies merged in). The app includes its routers without an extra prefix."""
    for route in routes:
        router = getattr(route, "original_router", None)
        if router is not None:
            _collect(router.routes, inherited + list(router.dependencies), out)
            continue
        if isinstance(route, APIRoute | APIWebSocketRoute):
            calls = [d.dependency for d in inherited + list(route.dependencies)]
            calls += [d.call for d in _all_dependencies(route.dependant)]
            roles = [c.role for c in calls if isinstance(c, Requirement)]
            role: Access = max(roles, key=lambda r: ROLE_RANK.get(r, 0)) if roles else "open"  # type: ignore[arg-type]
            methods = ["WS"] if isinstance(route, APIWebSocketRoute) else sorted(route.methods - {"HEAD"})
            for method in methods:
                out[(method, route.path)] = role
        elif isinstance(route, Route):  # /docs, /redoc, /openapi.json, / (FastAPI's own, unguarded)
            for method in sorted((route.methods or {"GET"}) - {"HEAD"}):
                out[(method, route.path)] = "open"
        elif isinstance(route, Mount) and route.path == "":  # the dashboard's static files at /
            out[("GET", "/")] = "open"


def _all_dependencies(dependant: Any) -> Iterator[Any]:
    for dep in dependant.dependencies:
        yield dep
        yield from _all_dependencies(dep)


# ---- the table -------------------------------------------------------------------------------------

def test_every_route_declares_the_role_of_the_table(make_client: Callable[..., TestClient]) -> None:
    app = make_client().app
    declared = app_routes(app)  # type: ignore[arg-type]
    missing = sorted(set(declared) - set(ROUTE_ROLES))
    assert not missing, f"routes missing from fusion_server.auth.ROUTE_ROLES: {missing}"
    wrong = {k: (v, ROUTE_ROLES[k]) for k, v in declared.items() if ROUTE_ROLES[k] != v}
    assert not wrong, f"declared role != table role: {wrong}"


def test_every_openapi_operation_is_in_the_table(make_client: Callable[..., TestClient]) -> None:
    spec = make_client().get("/openapi.json").json()
    operations = {(method.upper(), path) for path, item in spec["paths"].items() for method in item}
    assert len(operations) >= 12
    assert not sorted(operations - set(ROUTE_ROLES)), "OpenAPI operations missing from ROUTE_ROLES"
    for method, path in operations:  # guarded operations document the bearer scheme and 401/403
        op = spec["paths"][path][method.lower()]
        guarded = ROUTE_ROLES[(method, path)] != "open"
        assert ("security" in op) == guarded, (method, path)
        if guarded:
            assert {"401", "403"} <= set(op["responses"]), (method, path)
    assert spec["components"]["securitySchemes"]["bearer"] == {
        "type": "http", "scheme": "bearer", "description": pytest.approx(spec["components"]["securitySchemes"]
                                                                          ["bearer"]["description"])}


def test_docs_security_md_shows_the_same_table() -> None:
    text = (REPO / "docs" / "security.md").read_text(encoding="utf-8")
    rows = re.findall(r"^\| `(GET|POST|PUT|DELETE|WS)` \| `([^`]+)` \| (open|read|write|admin) \|", text, re.M)
    assert {(m, p): r for m, p, r in rows} == ROUTE_ROLES
    assert len(rows) == len(ROUTE_ROLES), "a route is listed twice in docs/security.md"


# ---- the matrix: every route × no token, an unknown one, each role ----------------------------------

@pytest.mark.parametrize("public_read", [False, True], ids=["locked", "public-read"])
@pytest.mark.parametrize("key", sorted(k for k in ROUTE_ROLES if k[0] != "WS"), ids=" ".join)
def test_route_answers_as_the_table_says(make_client: Callable[..., TestClient], key: tuple[str, str],
                                         public_read: bool) -> None:
    client = make_client(public_read=public_read)
    if key not in app_routes(client.app):  # type: ignore[arg-type]
        pytest.skip(f"{key} is not in this app yet (routes of another module)")
    need = ROUTE_ROLES[key]
    for token in PRESENTED:  # the admin token last: a DELETE that goes through happens last
        headers = {"Authorization": f"Bearer {token}"} if token is not None else {}
        r = client.request(**request_of(key), headers=headers)
        want = expected(need, token, public_read)
        who = "no token" if token is None else next((f"{ro} token" for ro, t in TOKENS.items() if t == token),
                                                      "unknown token")
        if want is not None:
            assert r.status_code == want, (key, who, r.status_code, r.text[:200])
            body = r.json()
            assert body["error"] == ("Unauthorized" if want == 401 else "Forbidden")
            assert (r.headers.get("www-authenticate") == "Bearer") == (want == 401)
            if want == 403:
                assert repr(need) in body["detail"]
        elif key in WRITE_BODY_UNKNOWN:
            assert r.status_code not in (401, 403), (key, who, r.status_code, r.text[:200])
        else:
            assert 200 <= r.status_code < 300, (key, who, r.status_code, r.text[:200])


def test_without_auth_every_route_is_open(make_client: Callable[..., TestClient]) -> None:
    client = make_client(auth=False)
    for key in sorted(app_routes(client.app), key=lambda k: (k[0] == "DELETE", k)):  # type: ignore[arg-type]
        if key[0] == "WS" or key in WRITE_BODY_UNKNOWN:
            continue
        r = client.request(**request_of(key))
        assert 200 <= r.status_code < 300, (key, r.status_code, r.text[:200])


def test_a_malformed_authorization_header_is_a_401(make_client: Callable[..., TestClient]) -> None:
    client = make_client()
    for header in ("Basic dXNlcjpwYXNz", "Bearer", "Bearer   ", TOKENS["admin"]):
        r = client.get("/api/v1/missions", headers={"Authorization": header})
        assert r.status_code == 401 and "Bearer <token>" in r.json()["detail"], header
    r = client.get("/api/v1/missions", headers={"Authorization": f"bEaReR {TOKENS['read']}"})
    assert r.status_code == 200


def test_a_token_in_the_query_string_is_ignored(make_client: Callable[..., TestClient]) -> None:
    client = make_client()
    for name in ("token", "access_token", "bearer"):
        assert client.get("/api/v1/missions", params={name: TOKENS["admin"]}).status_code == 401


# ---- the WebSocket -----------------------------------------------------------------------------------

def test_live_takes_its_token_as_a_subprotocol(make_client: Callable[..., TestClient]) -> None:
    client = make_client()
    with client.websocket_connect("/api/v1/missions/m1/live",
                                  subprotocols=[WS_SUBPROTOCOL, encode_ws_token(TOKENS["read"])]) as ws:
        assert ws.accepted_subprotocol == WS_SUBPROTOCOL  # never the token entry
        hello = ws.receive_json()
        assert hello["type"] == "hello" and hello["exists"] is True
    with client.websocket_connect("/api/v1/missions/m1/live",
                                  headers={"Authorization": f"Bearer {TOKENS['admin']}"}) as ws:
        assert ws.receive_json()["type"] == "hello"


@pytest.mark.parametrize("how", ["none", "unknown", "query-string", "not-base64"])
def test_live_refuses_a_missing_or_bad_token(make_client: Callable[..., TestClient], how: str) -> None:
    client = make_client()
    url, protocols = "/api/v1/missions/m1/live", [WS_SUBPROTOCOL]
    if how == "unknown":
        protocols.append(encode_ws_token(UNKNOWN_TOKEN))
    elif how == "query-string":
        url += f"?token={TOKENS['read']}"
    elif how == "not-base64":
        protocols.append("bearer.%%%")
    with pytest.raises(WebSocketDisconnect) as err, client.websocket_connect(url, subprotocols=protocols) as ws:
        ws.receive_json()
    assert err.value.code == WS_CLOSE_UNAUTHORIZED
    assert TOKENS["read"] not in (err.value.reason or "")


def test_live_is_public_with_public_read(make_client: Callable[..., TestClient]) -> None:
    with make_client(public_read=True).websocket_connect("/api/v1/missions/m1/live") as ws:
        assert ws.receive_json()["type"] == "hello"


# ---- limits, CORS, bad JSON --------------------------------------------------------------------------

def test_a_body_over_the_limit_is_a_413(make_client: Callable[..., TestClient]) -> None:
    client = make_client(auth=False, max_body_bytes=4096)
    points = [[float(i), 0.0] for i in range(400)]  # ~5 kB of JSON
    r = client.post("/api/v1/missions/m1/paths/evaluate", json={"points": points})
    assert r.status_code == 413 and "4096" in r.json()["detail"]
    assert r.json()["error"] == "PayloadTooLarge"

    def chunks() -> Iterator[bytes]:  # no Content-Length: counted while it streams
        yield b'{"points": ['
        for i in range(400):
            yield f"[{i}.0, 0.0], ".encode()
        yield b"[0.0, 1.0]]}"

    r = client.post("/api/v1/missions/m1/paths/evaluate", content=chunks(),
                    headers={"Content-Type": "application/json"})
    assert r.status_code == 413
    small = client.post("/api/v1/missions/m1/paths/evaluate", json={"points": points[:20]})
    assert small.status_code == 200
    assert client.app.state.http_errors["413"] == 2  # type: ignore[attr-defined]


@pytest.mark.parametrize("raw", [b'{"points": [[0, 0], [1', b'{"points": [[0, 0], [1, 1]], "x": "\xff"}', b"\xff"])
def test_an_unparsable_json_body_is_a_documented_422(make_client: Callable[..., TestClient], raw: bytes) -> None:
    """Truncated JSON, and JSON that is not UTF-8 (FastAPI's own 400 before: the schemathesis finding)."""
    client = make_client(auth=False)
    r = client.post("/api/v1/missions/m1/paths/evaluate", content=raw, headers={"Content-Type": "application/json"})
    assert r.status_code == 422, r.text
    assert r.json()["error"] == "ValidationError" and r.json()["detail"]["errors"][0]["loc"][0] == "body"
    assert "422" in client.get("/openapi.json").json()["paths"]["/api/v1/missions/{m}/paths/evaluate"]["post"][
        "responses"]


def test_cors_is_closed_unless_configured(make_client: Callable[..., TestClient]) -> None:
    preflight = {"Origin": "https://planner.example", "Access-Control-Request-Method": "GET",
                 "Access-Control-Request-Headers": "authorization"}
    closed = make_client(auth=False)
    r = closed.options("/api/v1/missions", headers=preflight)
    assert "access-control-allow-origin" not in r.headers
    assert "access-control-allow-origin" not in closed.get("/api/v1/missions", headers={"Origin": "https://x"}).headers
    opened = make_client(cors_origins=["https://planner.example"])
    r = opened.options("/api/v1/missions", headers=preflight)
    assert r.status_code == 200 and r.headers["access-control-allow-origin"] == "https://planner.example"
    assert "authorization" in r.headers["access-control-allow-headers"].lower()
    other = opened.options("/api/v1/missions", headers={**preflight, "Origin": "https://evil.example"})
    assert other.headers.get("access-control-allow-origin") != "https://evil.example"


# ---- secrets -----------------------------------------------------------------------------------------

def test_no_secret_in_answers_metrics_openapi_or_logs(make_client: Callable[..., TestClient],
                                                     caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.DEBUG)
    client = make_client()
    texts = []
    for token in PRESENTED:
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        for key in sorted(k for k in ROUTE_ROLES if k[0] not in ("WS", "DELETE")):
            if key in app_routes(client.app):  # type: ignore[arg-type]
                texts.append(client.request(**request_of(key), headers=headers).text)
        texts.append(client.post("/api/v1/missions/m1/paths/evaluate", headers=headers, json={"points": [[0]]}).text)
    admin = {"Authorization": f"Bearer {TOKENS['admin']}"}
    texts += [client.get("/metrics", headers=admin).text, client.get("/openapi.json").text, caplog.text,
              repr(client.app.state.auth)]  # type: ignore[attr-defined]
    for secret in [*TOKENS.values(), UNKNOWN_TOKEN, "pw-1"]:
        assert not any(secret in t for t in texts), secret


# ---- the admin routes ----------------------------------------------------------------------------------

def test_dead_letters_lists_the_newest_first(make_client: Callable[..., TestClient], registry: Registry) -> None:
    for i in range(3):
        registry.add_dead_letter("bad_kind", f"scoutmap/m1/agent/scout-{i}/delta", bytes([i]) * 100, f"msg {i}",
                                 head_bytes=8, now=1000.0 + i)
    r = make_client(auth=False).get("/api/v1/dead-letters", params={"limit": 2})
    letters = r.json()["dead_letters"]
    assert [d["message"] for d in letters] == ["msg 2", "msg 1"]
    assert letters[0] == {"time": 1002.0, "reason": "bad_kind", "key": "scoutmap/m1/agent/scout-2/delta",
                          "head": "02" * 8, "size": 100, "message": "msg 2"}


def test_delete_mission_forgets_it_in_memory_and_in_the_store(tmp_path: Path, feed: Callable[..., Any],
                                                              builder: Callable[..., Any]) -> None:
    settings = FusionSettings(db=tmp_path / "del.sqlite", listen=["tcp/127.0.0.1:0"])
    with FusionService(settings) as service:
        b = builder("scout-9", mission="gone")
        b.stats(0, 0, "cot", 1.0).stats(40, 0, "cot", 2.0)
        with service.registry.lock:
            mm = service.registry.create_mission("gone", 0.25)
            for d in b.deltas():
                mm.apply_delta(d)
            keep = service.registry.create_mission("kept", 0.25)
            for d in builder("scout-9", mission="kept").stats(0, 0, "cot", 1.0).deltas():
                keep.apply_delta(d)
        assert service.flush()
        with TestClient(create_app(settings, service, web_dir=tmp_path / "no-web")) as client:
            r = client.delete("/api/v1/missions/gone")
            assert r.status_code == 200, r.text
            assert r.json() == {"mission": "gone", "tiles": 2, "agents": 1}
            assert client.get("/api/v1/missions/gone").status_code == 404
            assert client.delete("/api/v1/missions/gone").status_code == 404
            assert [m["mission"] for m in client.get("/api/v1/missions").json()["missions"]] == ["kept"]
        assert service.flush()
    again = FusionService(settings)
    again.rebuild()
    assert sorted(again.registry.missions) == ["kept"]


def test_a_bad_security_file_stops_the_server_with_exit_2(tmp_path: Path, caplog: pytest.LogCaptureFixture,
                                                           capsys: pytest.CaptureFixture[str]) -> None:
    """The file is read when the app is built (before Zenoh or the store open); the message names the
    entry, never the token."""
    from fusion_server.cli import EXIT_USAGE, main

    bad = tmp_path / "auth.toml"
    bad.write_text('[rest.tokens]\n"s3cret-Tok3n" = "root"\n')
    code = main(["--auth", str(bad), "--http", "127.0.0.1:0", "--listen", "tcp/127.0.0.1:0",
                 "--db", str(tmp_path / "x.sqlite")])
    assert code == EXIT_USAGE
    said = caplog.text + capsys.readouterr().err
    assert "rest.tokens.<token>" in said and "s3cret-Tok3n" not in said
