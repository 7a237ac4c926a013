"""The dashboard against a server run with ``--auth`` (real uvicorn, real Chromium): it asks for a token
when the server answers 401, keeps it in the tab's sessionStorage, sends it on every request and as the
live WebSocket's subprotocol (never in a URL), asks again when the token is refused, and a new tab (a
new session) asks again.

The map is fed straight into the server's registry the way the ingest thread writes it (under the lock,
then ``notify`` for the live channel): the subject here is the REST/WebSocket access, and this keeps the
test independent of the Zenoh side's own authentication.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
import uvicorn
from dashboard_kit import MISSION, DeltaBuilder, Server, free_port, wait_for, wait_settled, web_mission_deltas

from fusion_server.app import create_app
from fusion_server.registry import Registry
from fusion_server.settings import FusionSettings

pytestmark = pytest.mark.browser
READ_TOKEN = "dashboard-read-Tok3n"
ADMIN_TOKEN = "dashboard-admin-Tok3n"
ZENOH_USERS = '[zenoh.users]\nscout-1 = "zenoh-pw-1"\n\n'
"""A locked server's embedded router needs at least one Zenoh user (no scout joins in this test)."""


def feed(registry: Registry, deltas: list[Any]) -> None:
    """Merge like the ingest thread, then tell the live channel."""
    touched: dict[str, set[tuple[int, int]]] = {}
    with registry.lock:
        for d in deltas:
            mm = registry.create_mission(d.mission, d.res)
            mm.apply_delta(d)
            touched.setdefault(d.mission, set()).add((int(d.tile[0]), int(d.tile[1])))
        versions = {m: registry.missions[m].version for m in touched}
    for m, tiles in touched.items():
        registry.notify({"type": "tiles", "mission": m, "version": versions[m], "tiles": sorted(tiles)})


@pytest.fixture(scope="module")
def locked(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Server, Registry]]:
    folder = tmp_path_factory.mktemp("locked")
    (folder / "auth.toml").write_text(
        f'{ZENOH_USERS}[rest]\npublic_read = false\n[rest.tokens]\n'
        f'"{READ_TOKEN}" = "read"\n"{ADMIN_TOKEN}" = "admin"\n')
    hport = free_port()
    settings = FusionSettings(db=folder / "web.sqlite", listen=[f"tcp/127.0.0.1:{free_port()}"],
                              http=f"127.0.0.1:{hport}", auth=folder / "auth.toml")
    app = create_app(settings)
    uv = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=hport, ws="websockets-sansio",
                                       log_level="warning", lifespan="on"))
    thread = threading.Thread(target=uv.run, name="uvicorn-auth-tests", daemon=True)
    thread.start()
    try:
        wait_for("uvicorn to start", lambda: uv.started or not thread.is_alive(), timeout_s=20)
        assert thread.is_alive(), "uvicorn stopped at start-up (see the log above)"
        feed(app.state.registry, web_mission_deltas())
        with httpx.Client(timeout=10, headers={"Authorization": f"Bearer {ADMIN_TOKEN}"}) as http:
            yield Server(f"http://127.0.0.1:{hport}", settings.listen[0], http), app.state.registry
    finally:
        uv.should_exit = True
        thread.join(15)


class Tab:
    """A page in a fresh browser context (its own sessionStorage) that records what it sent and got."""

    def __init__(self, browser: Any) -> None:
        self.context = browser.new_context(viewport={"width": 1280, "height": 800}, device_scale_factor=1)
        self.page = self.context.new_page()
        self.errors: list[str] = []
        self.statuses: list[int] = []
        self.urls: list[str] = []
        self.ws_urls: list[str] = []
        self.page.on("pageerror", lambda err: self.errors.append(str(err)))
        self.page.on("response", self._response)
        self.page.on("request", lambda r: self.urls.append(r.url))
        self.page.on("websocket", lambda ws: self.ws_urls.append(ws.url))

    def _response(self, r: Any) -> None:
        self.statuses.append(r.status)
        if r.status >= 400 and r.status != 401:
            self.errors.append(f"HTTP {r.status} {r.url}")

    def enter(self, token: str) -> None:
        dialog = self.page.locator("[data-testid=auth-dialog]")
        dialog.wait_for(state="visible", timeout=10_000)
        self.page.fill("[data-testid=auth-token]", token)
        self.page.click("[data-testid=auth-submit]")

    def stored(self) -> str | None:
        value: str | None = self.page.evaluate("() => sessionStorage.getItem('scoutmap.token')")
        return value


def test_the_dashboard_asks_for_a_token_and_keeps_it_for_the_tab(
        browser: Any, locked: tuple[Server, Registry], artifacts: Path) -> None:
    server, registry = locked
    tab = Tab(browser)
    try:
        tab.page.goto(f"{server.url}/?mission={MISSION}")
        message = tab.page.locator("[data-testid=auth-message]")
        message.wait_for(state="visible", timeout=10_000)
        assert "bearer token" in message.inner_text()
        assert 401 in tab.statuses and tab.stored() is None

        tab.enter("not-the-token")  # refused: asked again, saying so
        tab.page.wait_for_function(
            "() => document.querySelector('[data-testid=auth-message]')?.textContent.includes('not accepted')")
        assert tab.stored() is None

        tab.enter(READ_TOKEN)
        wait_settled(tab.page)
        assert tab.page.locator("[data-testid=auth-dialog]").count() == 0
        assert tab.stored() == READ_TOKEN
        tab.page.wait_for_function("scoutmap.state.conn === 'connected'", timeout=15_000)
        tab.page.screenshot(path=str(artifacts / "auth_after_token.png"))

        # the live channel works with the token in its subprotocol: a new delta's event arrives
        events = tab.page.evaluate("scoutmap.state.counters.tileEvents")
        extra = DeltaBuilder(MISSION, "scout-9")
        extra.stats(0, 0, "elevation", (1, 0.5, 0.0, 0.5, 0.5))
        feed(registry, extra.deltas())
        tab.page.wait_for_function("n => scoutmap.state.counters.tileEvents > n", arg=events, timeout=10_000)
        # (connected at all proves the subprotocol carried the token: the server refuses a bare handshake)
        assert tab.ws_urls and not any(READ_TOKEN in u for u in tab.ws_urls), tab.ws_urls

        # a reload keeps the tab's session: no second prompt
        statuses_before = len(tab.statuses)
        tab.page.reload()
        wait_settled(tab.page)
        assert tab.page.locator("[data-testid=auth-dialog]").count() == 0
        assert 401 not in tab.statuses[statuses_before:]
        assert not any(READ_TOKEN in url for url in tab.urls), "a token in a URL"
        assert not tab.errors, tab.errors
    finally:
        tab.context.close()

    fresh = Tab(browser)  # another tab session: sessionStorage is empty, asked again
    try:
        fresh.page.goto(f"{server.url}/?mission={MISSION}")
        fresh.page.locator("[data-testid=auth-dialog]").wait_for(state="visible", timeout=10_000)
        assert fresh.stored() is None
    finally:
        fresh.context.close()


def test_no_prompt_when_the_server_reads_publicly(browser: Any, tmp_path: Path) -> None:
    """``public_read``: the map loads with no token and no prompt (the server never answers 401)."""
    (tmp_path / "auth.toml").write_text(
        f'{ZENOH_USERS}[rest]\npublic_read = true\n[rest.tokens]\n"{ADMIN_TOKEN}" = "admin"\n')
    hport = free_port()
    settings = FusionSettings(db=tmp_path / "web.sqlite", listen=[f"tcp/127.0.0.1:{free_port()}"],
                              http=f"127.0.0.1:{hport}", auth=tmp_path / "auth.toml")
    app = create_app(settings)
    uv = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=hport, ws="websockets-sansio",
                                       log_level="warning", lifespan="on"))
    thread = threading.Thread(target=uv.run, name="uvicorn-public-tests", daemon=True)
    thread.start()
    tab = Tab(browser)
    try:
        wait_for("uvicorn to start", lambda: uv.started or not thread.is_alive(), timeout_s=20)
        feed(app.state.registry, web_mission_deltas())
        tab.page.goto(f"http://127.0.0.1:{hport}/?mission={MISSION}")
        wait_settled(tab.page)
        tab.page.wait_for_function("scoutmap.state.conn === 'connected'", timeout=15_000)
        assert 401 not in tab.statuses and tab.page.locator("[data-testid=auth-dialog]").count() == 0
        assert not tab.errors, tab.errors
    finally:
        tab.context.close()
        uv.should_exit = True
        thread.join(15)
