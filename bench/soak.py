"""Soak: one fusion server, 20 scouts and a dashboard-like reader for 10 minutes; does the server's
memory or file-descriptor count grow once warmed up? (Not a test: run it by hand, figures go to
docs/PERFORMANCE.md "Soak".)

- The server is the real program (``python -m fusion_server.cli``) in its own process, run with
  ``--auth`` (a temporary security file with a ``read`` token and one Zenoh user per scout: the REST
  traffic crosses the role check, each scout's session authenticates and is held to its own keys by the
  router's access-control policy) unless ``--no-auth``.
- The scouts are one spawned process (one Zenoh client session each when locked), speaking the wire protocol as
  ``scout-agent`` does: each of the ``--agents`` scouts walks a circle inside its own 2 × 2 tiles
  (neighbouring scouts share a row of tiles, so tiles are merged from several agents), puts a
  ``TileDelta`` of the cells it crossed every ``--period-s`` (seq 1, 2, ... per tile) and an
  ``AgentStatus``. They patrol the same ground, so the map stops growing after the first laps: any
  growth after the warm-up is the server's, not the map's. (Real scout agents would need proprio
  frames, i.e. 20 MuJoCo robots: not on a 2-core machine.)
- The reader (this process) does what an open dashboard and a planner do: mission list, one layer as
  npy, the agents, a path evaluation, once a second each; ``/metrics`` every 5 s; a live WebSocket
  (token as subprotocol) that is closed and reopened every 30 s; a fresh HTTP connection every 50
  requests (connection churn is where descriptor leaks show).
- Every ``--sample-s`` the server's RSS (``/proc/<pid>/status`` VmRSS) and open descriptors
  (``/proc/<pid>/fd``) are sampled. Growth = (median of the last minute) / (median of the minute after
  ``--warmup-s``) - 1; the budget is 5 %.

Prints one JSON object (figures, growth, counters, request outcomes) and writes the plot
(``--plot``, default docs/img/soak.png).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import multiprocessing as mp
import os
import secrets
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import zenoh
from tqdm import tqdm

from schemas import codec, keys
from schemas.geometry import TILE_CELLS, cell_of_position, flat_index, tile_of_cell
from schemas.limits import STATS_LAYERS
from schemas.messages import AgentStatus, Pose, SlipLayer, StatsLayer, TileDelta, Twist
from schemas.zenoh_config import Credentials, zenoh_config_json

MISSION = "soak"
RES_M = 0.25
TILE_M = TILE_CELLS * RES_M
GROWTH_BUDGET = 0.05
REPO = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with contextlib.closing(socket.socket()) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


# ---- the scouts (a spawned process) -----------------------------------------------------------------

def scout_position(agent: int, t_s: float) -> tuple[float, float, float]:
    """Where scout ``agent`` is at ``t_s``: a circle inside its 2 × 2 tiles (x, y, heading)."""
    cx = (agent % 5) * 1.5 * TILE_M + TILE_M
    cy = (agent // 5) * 1.5 * TILE_M + TILE_M
    r = 0.8 * TILE_M
    omega = 0.5 / r  # 0.5 m/s
    a = omega * t_s + agent
    return cx + r * math.cos(a), cy + r * math.sin(a), a + math.pi / 2


def delta_of(agent: int, epoch: int, tile: tuple[int, int], seq: int, t_s: float,
             cells: list[int], rng: np.random.Generator) -> TileDelta:
    k = np.array(sorted(set(cells)), "<u2")
    layers = {}
    for name in STATS_LAYERS:
        mean = rng.normal(size=k.size)
        layers[name] = StatsLayer(k=k, n=np.ones(k.size, "<u4"), mean=mean.astype("<f8"),
                                  m2=np.zeros(k.size, "<f8"), min=mean.astype("<f4"), max=mean.astype("<f4"))
    slip = SlipLayer(k=k, footholds=np.ones(k.size, "<u4"), events=(rng.random(k.size) < 0.05).astype("<u4"))
    return TileDelta(mission=MISSION, agent=scout_name(agent), epoch=epoch, tile=tile, res=RES_M, seq=seq,
                     t=t_s, layers=layers, slip=slip)


def scout_name(index: int) -> str:
    return f"scout-{index:02d}"


def scouts_main(endpoint: str, agents: int, period_s: float, stop: Any, sent: Any,
                passwords: dict[str, str] | None = None) -> None:
    """Every ``period_s``: each scout's delta of the cells it crossed since the last one, and its status.
    With ``passwords`` (a locked server) each scout has its own authenticated session."""
    rng = np.random.default_rng(7)
    epochs = [time.time_ns() + i for i in range(agents)]
    seqs: dict[tuple[int, tuple[int, int]], int] = Counter()

    def config(index: int) -> zenoh.Config:
        name = scout_name(index)
        credentials = Credentials(name, passwords[name]) if passwords else None
        return zenoh.Config.from_json5(zenoh_config_json("client", connect=[endpoint], credentials=credentials))

    with contextlib.ExitStack() as stack:
        sessions = [stack.enter_context(zenoh.open(config(a if passwords else 0)))
                    for a in range(agents if passwords else 1)]
        t0 = time.monotonic()
        tick = 0
        while not stop.is_set():
            tick += 1
            t_s = tick * period_s
            for a in range(agents):
                touched: dict[tuple[int, int], list[int]] = {}
                for sub in range(10):  # the path since the last tick, sampled every period/10
                    x, y, _ = scout_position(a, t_s - period_s + (sub + 1) * period_s / 10)
                    ix, iy = (int(v) for v in cell_of_position(x, y, RES_M))
                    for dx in (-1, 0, 1):  # the body's footprint: 3 × 3 cells
                        for dy in (-1, 0, 1):
                            tx, ty = (int(v) for v in tile_of_cell(ix + dx, iy + dy))
                            touched.setdefault((tx, ty), []).append(int(flat_index(ix + dx, iy + dy)))
                for tile, cells in touched.items():
                    seqs[(a, tile)] += 1
                    d = delta_of(a, epochs[a], tile, seqs[(a, tile)], t_s, cells, rng)
                    sessions[a % len(sessions)].put(keys.delta(MISSION, d.agent, *tile), codec.encode(d))
                    sent.value += 1
                x, y, yaw = scout_position(a, t_s)
                status = AgentStatus(mission=MISSION, agent=scout_name(a), epoch=epochs[a], t=t_s, robot="laikago",
                                     pose=Pose(p=(x, y, 0.4), q=(0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))),
                                     twist=Twist(v=(0.5 * math.cos(yaw), 0.5 * math.sin(yaw), 0.0), w=(0.0, 0.0, 0.0)),
                                     counters={"ticks": tick})
                sessions[a % len(sessions)].put(keys.status(MISSION, status.agent), codec.encode(status))
            delay = t0 + tick * period_s - time.monotonic()
            if delay > 0:
                time.sleep(delay)


# ---- the reader (threads of this process) -------------------------------------------------------------

class Reader:
    """Dashboard- and planner-like REST traffic plus a live WebSocket, counting outcomes."""

    def __init__(self, base: str, token: str, stop: threading.Event) -> None:
        self.base, self.token, self.stop = base, token, stop
        self.outcomes: Counter[str] = Counter()
        self.ws_events = 0
        self.ws_connections = 0

    def _client(self) -> httpx.Client:
        return httpx.Client(base_url=self.base, timeout=30, headers={"Authorization": f"Bearer {self.token}"})

    def rest(self) -> None:
        client = self._client()
        n = 0
        try:
            while not self.stop.is_set():
                started = time.monotonic()
                calls: list[tuple[str, str, dict[str, Any]]] = [
                    ("GET", "/api/v1/missions", {}),
                    ("GET", f"/api/v1/missions/{MISSION}/layers/elevation", {"params": {"format": "npy"}}),
                    ("GET", f"/api/v1/missions/{MISSION}/agents", {"params": {"trail_max": 200}}),
                    ("POST", f"/api/v1/missions/{MISSION}/paths/evaluate",
                     {"json": {"points": [[1.0, 1.0], [30.0, 20.0]], "width": 1.0}}),
                ]
                if n % 5 == 0:
                    calls.append(("GET", "/metrics", {}))
                for method, path, kw in calls:
                    try:
                        r = client.request(method, path, **kw)
                        self.outcomes[str(r.status_code)] += 1
                    except httpx.HTTPError as err:
                        self.outcomes[type(err).__name__] += 1
                n += 1
                if n % 12 == 0:  # ~every 50 requests: a fresh connection
                    client.close()
                    client = self._client()
                self.stop.wait(max(0.0, 1.0 - (time.monotonic() - started)))
        finally:
            client.close()

    def live(self) -> None:
        from websockets.exceptions import WebSocketException
        from websockets.sync.client import connect

        from fusion_server.auth import WS_SUBPROTOCOL, encode_ws_token

        url = self.base.replace("http://", "ws://") + f"/api/v1/missions/{MISSION}/live"
        while not self.stop.is_set():
            until = time.monotonic() + 30
            try:
                with connect(url, subprotocols=[WS_SUBPROTOCOL, encode_ws_token(self.token)],  # type: ignore[list-item]
                             open_timeout=10) as ws:
                    self.ws_connections += 1
                    while time.monotonic() < until and not self.stop.is_set():
                        with contextlib.suppress(TimeoutError):
                            ws.recv(timeout=1.0)
                            self.ws_events += 1
            except (OSError, WebSocketException):
                self.outcomes["ws_error"] += 1
                self.stop.wait(1.0)


# ---- sampling and the run ----------------------------------------------------------------------------

def sample(pid: int) -> tuple[float, int]:
    """RSS (MiB) and open descriptors of process ``pid``."""
    with open(f"/proc/{pid}/status", encoding="ascii") as f:
        rss_kib = next(int(line.split()[1]) for line in f if line.startswith("VmRSS:"))
    return rss_kib / 1024.0, len(os.listdir(f"/proc/{pid}/fd"))


def growth(samples: list[tuple[float, float, int]], warmup_s: float, window_s: float = 60.0) -> dict[str, float]:
    """Relative growth of RSS and descriptors: median of the last window over the window after warm-up."""
    end = samples[-1][0]
    first = [s for s in samples if warmup_s <= s[0] < warmup_s + window_s]
    last = [s for s in samples if s[0] >= end - window_s]
    if not first or not last:
        raise SystemExit("run too short for the warm-up and the two windows (see --duration-s, --warmup-s)")
    rss0, rss1 = statistics.median(s[1] for s in first), statistics.median(s[1] for s in last)
    fd0, fd1 = statistics.median(s[2] for s in first), statistics.median(s[2] for s in last)
    return {"rss_mib_after_warmup": rss0, "rss_mib_end": rss1, "rss_growth": rss1 / rss0 - 1,
            "fds_after_warmup": fd0, "fds_end": fd1, "fds_growth": fd1 / fd0 - 1,
            "rss_mib_max": max(s[1] for s in samples), "fds_max": max(s[2] for s in samples)}


def plot(samples: list[tuple[float, float, int]], warmup_s: float, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = [s[0] / 60 for s in samples]
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    ax1.plot(t, [s[1] for s in samples], color="tab:blue")
    ax1.set_ylabel("RSS (MiB)")
    ax2.plot(t, [s[2] for s in samples], color="tab:orange")
    ax2.set_ylabel("open descriptors")
    ax2.set_xlabel("minutes")
    for ax in (ax1, ax2):
        ax.axvspan(0, warmup_s / 60, color="0.9", label="warm-up")
        ax.grid(alpha=0.3)
    ax1.legend(loc="lower right")
    ax1.set_title(title)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def run(agents: int, duration_s: float, warmup_s: float, sample_s: float, period_s: float,
        plot_path: Path | None, samples_path: Path | None = None, locked: bool = True) -> dict[str, Any]:
    token = secrets.token_urlsafe(24)
    zport, hport = free_port(), free_port()
    with tempfile.TemporaryDirectory(prefix="scoutmap-soak-") as tmp:
        auth = Path(tmp) / "auth.toml"
        passwords = {scout_name(a): secrets.token_urlsafe(16) for a in range(agents)}
        users = "".join(f'"{name}" = "{pw}"\n' for name, pw in passwords.items())
        auth.write_text(f'[zenoh.users]\n{users}[rest]\npublic_read = false\n[rest.tokens]\n"{token}" = "read"\n',
                        encoding="utf-8")
        auth.chmod(0o600)
        server = subprocess.Popen(
            [sys.executable, "-m", "fusion_server.cli", "--listen", f"tcp/127.0.0.1:{zport}",
             "--http", f"127.0.0.1:{hport}", "--db", str(Path(tmp) / "soak.sqlite"),
             *(["--auth", str(auth)] if locked else []), "--log-level", "WARNING"], cwd=REPO)
        base = f"http://127.0.0.1:{hport}"
        stop_scouts = mp.get_context("spawn").Event()
        sent = mp.get_context("spawn").Value("q", 0)
        scouts = mp.get_context("spawn").Process(
            target=scouts_main, args=(f"tcp/127.0.0.1:{zport}", agents, period_s, stop_scouts, sent,
                                     passwords if locked else None), daemon=True)
        stop = threading.Event()
        reader = Reader(base, token, stop)
        threads = [threading.Thread(target=reader.rest, daemon=True), threading.Thread(target=reader.live, daemon=True)]
        samples: list[tuple[float, float, int]] = []
        try:
            deadline = time.monotonic() + 60
            while True:
                with contextlib.suppress(httpx.HTTPError):
                    if httpx.get(f"{base}/api/v1/health", timeout=2).status_code == 200:
                        break
                if server.poll() is not None or time.monotonic() > deadline:
                    raise SystemExit("the fusion server did not start")
                time.sleep(0.2)
            scouts.start()
            for th in threads:
                th.start()
            t0 = time.monotonic()
            with tqdm(total=int(duration_s), unit="s", desc="soak") as bar:
                while (elapsed := time.monotonic() - t0) < duration_s:
                    if server.poll() is not None:
                        raise SystemExit(f"the fusion server died (exit {server.returncode})")
                    rss, fds = sample(server.pid)
                    samples.append((elapsed, rss, fds))
                    if samples_path is not None:  # kept as it goes: a failure late in the run loses nothing
                        samples_path.write_text(json.dumps(samples))
                    bar.set_postfix(rss_mib=f"{rss:.0f}", fds=fds, sent=sent.value)
                    bar.update(int(elapsed) - bar.n)
                    time.sleep(max(0.0, t0 + len(samples) * sample_s - time.monotonic()))
            stop.set()
            stop_scouts.set()
            scouts.join(10)
            for th in threads:
                th.join(35)
            with httpx.Client(base_url=base, headers={"Authorization": f"Bearer {token}"}, timeout=60) as client:
                final_agents = client.get(f"/api/v1/missions/{MISSION}/agents", params={"trail_max": 0})
                final_meta = client.get(f"/api/v1/missions/{MISSION}")
            agents_view, meta = final_agents.json(), final_meta.json()
            if final_agents.status_code != 200 or final_meta.status_code != 200:
                print(f"final reads failed: {final_agents.status_code} {final_agents.text[:300]} / "
                      f"{final_meta.status_code} {final_meta.text[:300]}", file=sys.stderr)
        finally:
            stop.set()
            stop_scouts.set()
            if scouts.is_alive():
                scouts.terminate()
            server.terminate()
            try:
                server.wait(30)
            except subprocess.TimeoutExpired:
                server.kill()
    g = growth(samples, warmup_s)
    result: dict[str, Any] = {
        "bench": "soak", "locked": locked, "agents": agents, "duration_s": duration_s, "warmup_s": warmup_s,
        "sample_s": sample_s, "samples": len(samples), **{k: round(v, 4) for k, v in g.items()},
        "growth_budget": GROWTH_BUDGET,
        "within_budget": g["rss_growth"] <= GROWTH_BUDGET and g["fds_growth"] <= GROWTH_BUDGET,
        "deltas_sent": int(sent.value),
        "deltas_applied": sum(a["applied"] for a in agents_view.get("agents", [])),
        "gaps": sum(a["gaps"] for a in agents_view.get("agents", [])), "tiles": meta.get("tiles"),
        "map_version": meta.get("version"), "http": dict(sorted(reader.outcomes.items())),
        "ws_connections": reader.ws_connections, "ws_events": reader.ws_events,
        "server_exit_code": server.returncode,
    }
    if plot_path is not None:
        plot(samples, warmup_s, plot_path, f"soak: {agents} scouts, {duration_s / 60:.0f} min, one fusion server")
        result["plot"] = str(plot_path.relative_to(REPO)) if plot_path.is_relative_to(REPO) else str(plot_path)
    return result


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0] if __doc__ else None)
    p.add_argument("--agents", type=int, default=20)
    p.add_argument("--duration-s", type=float, default=600.0)
    p.add_argument("--warmup-s", type=float, default=120.0)
    p.add_argument("--sample-s", type=float, default=5.0)
    p.add_argument("--period-s", type=float, default=0.5, help="each scout's delta and status period")
    p.add_argument("--plot", type=Path, default=REPO / "docs" / "img" / "soak.png")
    p.add_argument("--no-plot", action="store_true")
    p.add_argument("--no-auth", action="store_true", help="run the server without --auth (every route open)")
    p.add_argument("--samples", type=Path, default=None, help="also write the samples [[t_s, rss_mib, fds], ...] here")
    args = p.parse_args(argv)
    result = run(args.agents, args.duration_s, args.warmup_s, args.sample_s, args.period_s,
                 None if args.no_plot else args.plot, args.samples, locked=not args.no_auth)
    print(json.dumps(result, indent=2))
    return 0 if result["within_budget"] else 1

if __name__ == "__main__":
    sys.exit(main())
