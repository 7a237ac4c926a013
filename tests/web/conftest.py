"""Fixtures of the dashboard's browser tests: a REAL fusion server fed with KNOWN data over Zenoh.

``server`` (module scope) runs ``fusion_server.app.create_app(settings)`` under uvicorn in a background
thread on a free loopback port; the app's lifespan starts the fusion service, whose Zenoh session is
the embedded router on another free port. ``publisher`` is a Zenoh client of that router: the tests
publish real ``TileDelta`` and ``AgentStatus`` messages (``schemas.codec.encode``, keys from
``schemas.keys``), exactly what scouts send, and wait until the REST API shows them.

Mission ``web`` (res 0.25 m, 48 × 32 cells over x ∈ [-6, 6), y ∈ [-4, 4), four tiles around the
origin so negative indices and tile borders are exercised):

- ``scout-1`` observes columns ix < 4, ``scout-2`` columns ix ≥ -4: the strip -4 ≤ ix < 4 is merged;
- every CellStats layer is a known smooth function of the cell centre (:func:`cell_values`);
- slip: 4 footholds everywhere, 1..3 events in the patch -10 ≤ ix < -5, -2 ≤ iy < 2;
- the block 8 ≤ ix < 14, -4 ≤ iy < 4 is unknown in every layer (a hole the page must hatch).

``browser`` launches Debian's Chromium (``/usr/bin/chromium``) through Playwright, headless, and skips
the module when it is not installed.
"""

from __future__ import annotations

import contextlib
import socket
import threading
import time
from collections import defaultdict
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import httpx
import numpy as np
import pytest
import uvicorn
import zenoh

from fusion_server.app import create_app
from fusion_server.settings import FusionSettings
from schemas import codec, keys
from schemas.geometry import flat_index, tile_of_cell
from schemas.messages import AgentStatus, Pose, SlipLayer, StatsLayer, TileDelta, Twist
from schemas.zenoh_config import zenoh_config_json

CHROMIUM = Path("/usr/bin/chromium")
ARTIFACTS = Path(__file__).resolve().parents[2] / "test-artifacts" / "web"
RES_M = 0.25
MISSION = "web"
IX_RANGE = range(-24, 24)
IY_RANGE = range(-16, 16)
HOLE = (range(8, 14), range(-4, 4))
SLIP_PATCH = (range(-10, -5), range(-2, 2))
EPOCH = 1_700_000_000_000_000_000


# ---- known data ------------------------------------------------------------------------------------

def cell_values(ix: int, iy: int) -> dict[str, tuple[int, float, float, float, float]]:
    """``layer -> (n, mean, m2, min, max)`` of one cell of mission ``web`` (one agent's share)."""
    x, y = (ix + 0.5) * RES_M, (iy + 0.5) * RES_M
    n = 1 + (ix + 3 * iy) % 3
    elev = 0.05 * x + 0.4 * np.exp(-((x - 1.0) ** 2 + (y - 0.5) ** 2) / 2.0)
    cot = 0.6 + 0.25 * np.sin(0.8 * x) * np.cos(0.6 * y)
    giim = 0.35 + 0.03 * y
    giam = 2.0 - 0.08 * abs(x)
    out = {}
    for name, mean in (("elevation", elev), ("cot", cot), ("giim", giim), ("giam", giam)):
        m2 = 0.0 if n == 1 else 0.001 * n
        out[name] = (n, float(mean), m2, float(mean) - 0.01 * (n - 1), float(mean) + 0.01 * (n - 1))
    return out


def slip_values(ix: int, iy: int) -> tuple[int, int]:
    """``(footholds, events)`` of one cell (one agent's share)."""
    events = 1 + (ix + iy) % 3 if ix in SLIP_PATCH[0] and iy in SLIP_PATCH[1] else 0
    return 4, events


def known(ix: int, iy: int) -> bool:
    return not (ix in HOLE[0] and iy in HOLE[1])


class DeltaBuilder:
    """Cells of one agent → one TileDelta per touched tile, seq 1, 2, … per tile across calls."""

    def __init__(self, mission: str, agent: str, epoch: int = EPOCH, res_m: float = RES_M) -> None:
        self.mission, self.agent, self.epoch, self.res_m = mission, agent, epoch, res_m
        self._stats: dict[tuple[int, int], dict[str, dict[int, tuple[int, float, float, float, float]]]] = (
            defaultdict(lambda: defaultdict(dict)))
        self._slip: dict[tuple[int, int], dict[int, tuple[int, int]]] = defaultdict(dict)
        self._seq: dict[tuple[int, int], int] = defaultdict(int)

    @staticmethod
    def _where(ix: int, iy: int) -> tuple[tuple[int, int], int]:
        tx, ty = (int(v) for v in tile_of_cell(ix, iy))
        return (tx, ty), int(flat_index(ix, iy))

    def stats(self, ix: int, iy: int, layer: str, values: tuple[int, float, float, float, float]) -> None:
        tile, k = self._where(ix, iy)
        self._stats[tile][layer][k] = values

    def slip(self, ix: int, iy: int, footholds: int, events: int) -> None:
        tile, k = self._where(ix, iy)
        self._slip[tile][k] = (footholds, events)

    def deltas(self, t: float = 1.0) -> list[TileDelta]:
        out = []
        for tile in sorted(set(self._stats) | set(self._slip)):
            layers = {}
            for name, cells in sorted(self._stats.get(tile, {}).items()):
                ks = sorted(cells)
                v = np.array([cells[k] for k in ks], dtype=np.float64)
                layers[name] = StatsLayer(k=np.array(ks, "<u2"), n=v[:, 0].astype("<u4"), mean=v[:, 1].astype("<f8"),
                                          m2=v[:, 2].astype("<f8"), min=v[:, 3].astype("<f4"),
                                          max=v[:, 4].astype("<f4"))
            slip = None
            if self._slip.get(tile):
                ks = sorted(self._slip[tile])
                sv = np.array([self._slip[tile][k] for k in ks], dtype=np.int64)
                slip = SlipLayer(k=np.array(ks, "<u2"), footholds=sv[:, 0].astype("<u4"),
                                 events=sv[:, 1].astype("<u4"))
            self._seq[tile] += 1
            out.append(TileDelta(mission=self.mission, agent=self.agent, epoch=self.epoch, tile=tile,
                                 res=self.res_m, seq=self._seq[tile], t=t, layers=layers, slip=slip))
        self._stats.clear()
        self._slip.clear()
        return out


def web_mission_deltas() -> list[TileDelta]:
    """Every delta of mission ``web`` (see the module docstring)."""
    out = []
    for agent, columns in (("scout-1", range(-24, 4)), ("scout-2", range(-4, 24))):
        b = DeltaBuilder(MISSION, agent)
        for ix in columns:
            for iy in IY_RANGE:
                if not known(ix, iy):
                    continue
                for name, values in cell_values(ix, iy).items():
                    b.stats(ix, iy, name, values)
                b.slip(ix, iy, *slip_values(ix, iy))
        out += b.deltas()
    return out


def agent_status(mission: str, agent: str, x: float, y: float, yaw_rad: float, t: float,
                 epoch: int = EPOCH) -> AgentStatus:
    q = (0.0, 0.0, float(np.sin(yaw_rad / 2)), float(np.cos(yaw_rad / 2)))
    return AgentStatus(mission=mission, agent=agent, epoch=epoch, t=t, robot="laikago",
                       pose=Pose(p=(x, y, 0.4), q=q), twist=Twist(v=(0.4, 0.0, 0.0), w=(0.0, 0.0, 0.0)),
                       counters={"frames": int(t * 100)})


# ---- the server --------------------------------------------------------------------------------------

def free_port() -> int:
    with contextlib.closing(socket.socket(socket.AF_INET, socket.SOCK_STREAM)) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class Server:
    url: str
    zenoh_endpoint: str
    http: httpx.Client

    def get(self, path: str, **params: Any) -> Any:
        resp = self.http.get(f"{self.url}/api/v1/{path}", params=params)
        resp.raise_for_status()
        return resp.json()

    def post(self, path: str, body: dict[str, Any]) -> Any:
        resp = self.http.post(f"{self.url}/api/v1/{path}", json=body)
        resp.raise_for_status()
        return resp.json()


def wait_for(what: str, check: Callable[[], bool], timeout_s: float = 10.0, every_s: float = 0.05) -> None:
    deadline = time.monotonic() + timeout_s
    while not check():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(every_s)


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    zport, hport = free_port(), free_port()
    settings = FusionSettings(db=tmp_path_factory.mktemp("fusion") / "web.sqlite",
                              listen=[f"tcp/127.0.0.1:{zport}"], http=f"127.0.0.1:{hport}",
                              trail_min_dist_m=0.1, trail_min_dt_s=0.0)
    app = create_app(settings)  # the lifespan starts the service: store, ingest, Zenoh router
    config = uvicorn.Config(app, host="127.0.0.1", port=hport, ws="websockets-sansio", log_level="warning",
                            lifespan="on")
    uv = uvicorn.Server(config)
    thread = threading.Thread(target=uv.run, name="uvicorn-web-tests", daemon=True)
    thread.start()
    try:
        wait_for("uvicorn to start", lambda: uv.started or not thread.is_alive(), timeout_s=20)
        assert thread.is_alive(), "uvicorn stopped at start-up (see the log above)"
        with httpx.Client(timeout=10) as http:
            yield Server(f"http://127.0.0.1:{hport}", f"tcp/127.0.0.1:{zport}", http)
    finally:
        uv.should_exit = True
        thread.join(15)


class Publisher:
    """Publishes like a scout does, and waits until the server has applied what was sent."""

    def __init__(self, session: zenoh.Session, server: Server) -> None:
        self.session, self.server = session, server
        self.sent: dict[tuple[str, str], int] = defaultdict(int)

    def deltas(self, deltas: list[TileDelta], timeout_s: float = 10.0) -> None:
        """Put every delta, re-putting until the server counts them applied (a put made before the
        router's subscription reached this client may be dropped; a re-put of a seq is a duplicate)."""
        for d in deltas:
            self.sent[(d.mission, d.agent)] += 1

        def applied() -> bool:
            for (mission, agent), count in self.sent.items():
                try:
                    info = self.server.get(f"missions/{mission}/agents/{agent}", trail_max=0)
                except httpx.HTTPStatusError:
                    return False
                if info["applied"] < count:
                    return False
            return True

        deadline = time.monotonic() + timeout_s
        while True:
            for d in deltas:
                self.session.put(keys.delta(d.mission, d.agent, d.tile[0], d.tile[1]), codec.encode(d))
            try:
                wait_for("the deltas to be applied", applied, timeout_s=1.0)
                return
            except AssertionError:
                if time.monotonic() > deadline:
                    raise

    def status(self, status: AgentStatus, timeout_s: float = 10.0) -> None:
        """Put a status until the server's agent view shows its mission time."""
        key = keys.status(status.mission, status.agent)
        path = f"missions/{status.mission}/agents/{status.agent}"

        def seen() -> bool:
            try:
                return self.server.get(path, trail_max=0)["t"] == status.t
            except httpx.HTTPStatusError:
                return False

        deadline = time.monotonic() + timeout_s
        while True:
            self.session.put(key, codec.encode(status))
            try:
                wait_for("the status to arrive", seen, timeout_s=1.0)
                return
            except AssertionError:
                if time.monotonic() > deadline:
                    raise


@pytest.fixture(scope="module")
def publisher(server: Server) -> Iterator[Publisher]:
    cfg = zenoh.Config.from_json5(zenoh_config_json("client", connect=[server.zenoh_endpoint]))
    with zenoh.open(cfg) as session:
        pub = Publisher(session, server)
        pub.deltas(web_mission_deltas())
        yield pub


# ---- the browser -------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    if not CHROMIUM.exists():
        pytest.skip(f"{CHROMIUM} not found: apt-get install chromium")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=["--no-sandbox"])
        try:
            yield b
        finally:
            b.close()


@pytest.fixture
def page_errors() -> list[str]:
    """Script errors and HTTP errors of the page; the ``page`` fixture fails the test on any left in it
    (a test that provokes one on purpose removes it)."""
    return []


@pytest.fixture
def page(browser: Any, server: Server, publisher: Publisher, page_errors: list[str]) -> Iterator[Any]:
    """A fresh 1280×800 page (device pixel ratio 1: one CSS pixel is one canvas pixel)."""
    context = browser.new_context(viewport={"width": 1280, "height": 800}, device_scale_factor=1,
                                  accept_downloads=True)
    pg = context.new_page()
    errors = page_errors
    pg.on("pageerror", lambda err: errors.append(str(err)))
    pg.on("response", lambda r: errors.append(f"HTTP {r.status} {r.url}") if r.status >= 400 else None)
    try:
        yield pg
    finally:
        context.close()
    assert not errors, f"the page logged errors: {errors}"


@pytest.fixture(scope="session")
def kit() -> SimpleNamespace:
    """The known-data helpers, for the tests (conftest modules are not imported by name)."""
    return SimpleNamespace(DeltaBuilder=DeltaBuilder, agent_status=agent_status, cell_values=cell_values,
                           slip_values=slip_values, wait_for=wait_for, MISSION=MISSION, RES_M=RES_M)


@pytest.fixture(scope="session")
def artifacts() -> Path:
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    return ARTIFACTS
