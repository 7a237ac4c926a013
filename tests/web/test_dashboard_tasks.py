"""The dashboard's exploration view in a real browser against a real fusion server (conftest.py): mission
``explore`` has a known 4 × 4 m patch around the origin (scout-1's deltas) and four scouts, published over
Zenoh like real ones: scout-1 and scout-2 online (liveliness tokens) at (0, 0) and (1, 1), scout-3 online
but fallen, scout-4 offline (a status, no token). The field is the default [-10, 10]²."""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from dashboard_kit import DeltaBuilder, Publisher, Server, agent_status, cell_values, open_dashboard, page_point, shot

from schemas import keys

pytestmark = pytest.mark.browser
M = "explore"


@pytest.fixture(scope="module")
def explore(server: Server, publisher: Publisher) -> Iterator[None]:
    b = DeltaBuilder(M, "scout-1")
    for ix in range(-8, 8):
        for iy in range(-8, 8):
            for name, values in cell_values(ix, iy).items():
                b.stats(ix, iy, name, values)
    publisher.deltas(b.deltas())
    with contextlib.ExitStack() as stack:
        for agent in ("scout-1", "scout-2", "scout-3"):
            stack.enter_context(publisher.session.liveliness().declare_token(keys.agent_token(M, agent)))
        for agent, x, y in (("scout-1", 0.0, 0.0), ("scout-2", 1.0, 1.0), ("scout-3", -1.0, 1.0),
                            ("scout-4", 1.0, -1.0)):
            status = agent_status(M, agent, x, y, 0.0, t=1.0)
            if agent == "scout-3":
                status = status.model_copy(update={"fallen": True})
            publisher.status(status)

        def ready() -> bool:
            tasks = {t["agent"]: t for t in server.get(f"missions/{M}/tasks")["tasks"]}
            return len(tasks) == 4 and tasks["scout-1"]["online"] and tasks["scout-2"]["target"] is not None

        _wait(ready)
        yield


def _wait(check: Any, timeout_s: float = 15.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not check():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.1)


def _rgb(page: Any, x: float, y: float) -> tuple[int, int, int]:
    rgb = page.evaluate(
        """([x, y]) => { const [sx, sy] = scoutmap.toScreen(x, y);
             const c = document.getElementById('map').getContext('2d');
             return Array.from(c.getImageData(Math.round(sx), Math.round(sy), 1, 1).data.slice(0, 3)); }""", [x, y])
    return int(rgb[0]), int(rgb[1]), int(rgb[2])


def _nearest(page: Any, x: float, y: float, rgb: tuple[int, int, int]) -> int:
    """Smallest L1 distance to ``rgb`` over the 7 × 7 pixels around mission point (x, y)."""
    return int(page.evaluate(
        """([x, y, want]) => { const [sx, sy] = scoutmap.toScreen(x, y);
             const d = document.getElementById('map').getContext('2d')
               .getImageData(Math.round(sx) - 3, Math.round(sy) - 3, 7, 7).data;
             let best = 1e9; for (let i = 0; i < d.length; i += 4) {
               const l1 = Math.abs(d[i] - want[0]) + Math.abs(d[i + 1] - want[1]) + Math.abs(d[i + 2] - want[2]);
               best = Math.min(best, l1); }
             return best; }""", [x, y, list(rgb)]))


def _show_field(page: Any) -> None:
    """Zoom out until the whole field (and a margin past x = 10 m) is on the canvas."""
    box = page.locator("#map").bounding_box()
    for _ in range(12):
        corners = (page_point(page, -10.6, -10.6), page_point(page, 10.6, 10.6))
        ok = all(box["x"] + 10 < px < box["x"] + box["width"] - 10
                 and box["y"] + 10 < py < box["y"] + box["height"] - 10 for px, py in corners)
        if ok:
            break
        page.get_by_test_id("zoom-out").click()
    _frame(page)


def _frame(page: Any) -> None:
    page.evaluate("() => new Promise(r => requestAnimationFrame(() => requestAnimationFrame(r)))")


def test_targets_paths_frontier_and_coverage_are_drawn(page: Any, server: Server, explore: None,
                                                       artifacts: Path) -> None:
    open_dashboard(page, server, M)
    page.wait_for_function("scoutmap.state.tasks && scoutmap.state.coverage")
    _show_field(page)
    shown = page.evaluate("scoutmap.state.tasks")
    rest = server.get(f"missions/{M}/tasks")
    assert [(t["agent"], t["target"]) for t in shown["tasks"]] == [(t["agent"], t["target"]) for t in rest["tasks"]]
    cov = server.get(f"missions/{M}/coverage", block_m=rest["block_m"])
    assert page.get_by_test_id("coverage-value").inner_text().startswith(f"{cov['covered'] * 100:.1f} %")
    assert page.get_by_test_id("contrib-scout-1").inner_text() == f"scout-1 {cov['agents']['scout-1'] * 100:.1f} %"
    # each online scout's target: its colour at the crosshair's centre
    for t in shown["tasks"][:2]:
        colour = page.evaluate("a => scoutmap.state.scouts.get(a).color", t["agent"])
        want = tuple(int(colour[i:i + 2], 16) for i in (1, 3, 5))
        assert _nearest(page, *t["target"], want) <= 30, t
    # a frontier block off the raster: the yellow tint over the dark background
    far = max(rest["frontier"], key=lambda p: abs(p[0]) + abs(p[1]))
    r, g, b = _rgb(page, far[0] + 0.3, far[1] + 0.3)
    assert r - b > 20 and g - b > 20, (far, (r, g, b))
    # the fallen and the offline scout are shown as such
    assert page.get_by_test_id("task-row-scout-3").get_attribute("data-state") == "fallen"
    assert page.get_by_test_id("task-row-scout-4").get_attribute("data-state") == "offline"
    assert "no target" in page.get_by_test_id("task-row-scout-4").inner_text()
    page.wait_for_function("scoutmap.state.coverageHistory.length >= 2")
    shot(page, artifacts, "20-exploration")


def test_a_map_click_sends_the_scout_and_the_tasks_route_follows(page: Any, server: Server, explore: None,
                                                                 artifacts: Path) -> None:
    open_dashboard(page, server, M)
    page.wait_for_function("scoutmap.state.tasks && scoutmap.state.tasks.tasks.length === 4")
    page.get_by_test_id("send-agent").select_option("scout-2")
    page.get_by_test_id("mode-send").check()
    page.mouse.click(*page_point(page, 1.5, -1.5))
    page.wait_for_function(
        "(() => { const t = scoutmap.state.tasks.tasks.find(t => t.agent === 'scout-2');"
        " return t.reason === 'operator'; })()")
    target = page.evaluate("scoutmap.state.tasks.tasks.find(t => t.agent === 'scout-2').target")
    assert target == pytest.approx([1.5, -1.5], abs=0.1)
    rest = {t["agent"]: t for t in server.get(f"missions/{M}/tasks")["tasks"]}
    assert rest["scout-2"]["target"] == target and rest["scout-2"]["override"] == target
    assert rest["scout-2"]["path"][0] == [1.0, 1.0] and rest["scout-2"]["path"][-1] == target
    assert "sent to" in page.get_by_test_id("task-status").inner_text()
    shot(page, artifacts, "21-send-scout")
    page.get_by_test_id("task-clear-scout-2").click()
    page.wait_for_function(
        "scoutmap.state.tasks.tasks.find(t => t.agent === 'scout-2').reason === 'frontier'")
    assert server.get(f"missions/{M}/tasks")["tasks"][1]["override"] is None


def test_a_click_outside_the_field_shows_the_servers_detail(page: Any, server: Server, explore: None,
                                                           page_errors: list[str]) -> None:
    open_dashboard(page, server, M)
    page.wait_for_function("scoutmap.state.tasks && scoutmap.state.tasks.tasks.length === 4")
    page.get_by_test_id("send-agent").select_option("scout-1")
    page.get_by_test_id("mode-send").check()
    _show_field(page)
    page.mouse.click(*page_point(page, 10.6, 0.0))
    page.wait_for_function("document.querySelector('[data-testid=task-status]').textContent.includes('outside')")
    page_errors[:] = [e for e in page_errors if "422" not in e]  # the refused PUT, on purpose
