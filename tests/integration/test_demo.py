"""``sim-fleet demo`` end to end: server + embedded router + exploring scouts, then the route table.

1. ``--exit-when-done``: the team explores, the run and exploration tables and the route comparison
   (Table I from the fused map) are printed, and the server is stopped at the end.
2. Without it (the default): the scouts are paced to the wall clock (``--speedup 1``: mission time
   follows wall time, never ahead of it), the dashboard is still served after the table, and Ctrl-C
   stops everything cleanly: exit 0 or 130, no process of the demo left.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest
from polling import wait_for

pytestmark = pytest.mark.slow

BIN = Path(sys.executable).parent


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _children(pid: int) -> set[int]:
    """Every live descendant of ``pid`` (read from /proc)."""
    parents: dict[int, int] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            parents[int(entry.name)] = int(fields[1])
    out: set[int] = set()
    frontier = {pid}
    while frontier:
        frontier = {p for p, pp in parents.items() if pp in frontier} - out
        out |= frontier
    return out


def _alive(pid: int) -> bool:
    try:
        state = (Path("/proc") / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _default_sigint() -> None:
    """In the child: SIGINT as in a terminal's foreground job (a background runner such as ``nohup ... &``
    starts its jobs with SIGINT ignored, and Python then installs no KeyboardInterrupt handler)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def test_short_demo_prints_the_route_comparison(tmp_path: Path) -> None:
    http, zenoh_port = _free_port(), _free_port()
    proc = subprocess.run(
        [str(BIN / "sim-fleet"), "demo", "--duration", "12", "--http", f"127.0.0.1:{http}",
         "--listen", f"tcp/127.0.0.1:{zenoh_port}", "--mission", "demo-test", "--out", str(tmp_path),
         "--exit-when-done"],
        capture_output=True, text=True, timeout=900, env={"PATH": str(BIN), "COLUMNS": "160"},
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    out = proc.stdout
    assert f"http://127.0.0.1:{http}/" in out
    assert "team exploration" in out and "coverage at the end" in out
    assert "route comparison" in out and "total slip events" in out and "mean CoT" in out
    for route in ("direct", "via-a", "via-b"):
        assert route in out
    assert (tmp_path / "scoutmap.sqlite").exists() and (tmp_path / "terrain_truth.npy").exists()
    figures = json.loads((tmp_path / "exploration.json").read_text())
    assert figures["field"] == [-10.0, -10.0, 10.0, 10.0] and figures["final"]["fused"] > 0
    summary = json.loads((tmp_path / "run_summary.json").read_text())
    assert len(summary["scouts"]) == 3  # the demo's team
    assert all(s["exploration"]["tasks"]["tasks_taken"] >= 1 for s in summary["scouts"])
    # the server was stopped at the end
    try:
        httpx.get(f"http://127.0.0.1:{http}/api/v1/health", timeout=1.0)
        raise AssertionError("the demo's fusion server still answers")
    except httpx.HTTPError:
        pass


def test_the_demo_is_paced_keeps_serving_and_stops_cleanly_on_ctrl_c(tmp_path: Path) -> None:
    http, zenoh_port = _free_port(), _free_port()
    base, mission = f"http://127.0.0.1:{http}", "demo-paced"
    log = (tmp_path / "demo.log").open("w")
    proc = subprocess.Popen(
        [str(BIN / "sim-fleet"), "demo", "--scouts", "1", "--duration", "25", "--http", f"127.0.0.1:{http}",
         "--listen", f"tcp/127.0.0.1:{zenoh_port}", "--mission", mission, "--out", str(tmp_path / "out")],
        stdout=log, stderr=subprocess.STDOUT, env={**os.environ, "COLUMNS": "160"},
        preexec_fn=_default_sigint,
    )
    try:
        def mission_t() -> float | None:
            try:
                resp = httpx.get(f"{base}/api/v1/missions/{mission}/agents/scout-1", params={"trail_max": 0},
                                 timeout=2.0)
            except httpx.HTTPError:
                return None
            return float(resp.json()["t"]) if resp.status_code == 200 else None

        assert wait_for(lambda: (mission_t() or 0.0) > 2.0, timeout_s=300, every_s=0.2), \
            (tmp_path / "demo.log").read_text()[-3000:]
        wall0, t0 = time.monotonic(), mission_t()
        time.sleep(15.0)
        wall, t = time.monotonic() - wall0, mission_t()
        assert t0 is not None and t is not None
        advance = t - t0
        # paced at 1x: never ahead of the wall clock (statuses lag by a period), and keeping up
        assert advance <= wall + 1.0, f"mission time ran ahead: {advance:.1f} s in {wall:.1f} s of wall time"
        assert advance >= 0.6 * wall, f"mission time fell behind: {advance:.1f} s in {wall:.1f} s of wall time"
        # the table is printed, and the dashboard is still served after it
        assert wait_for(lambda: "still serving" in (tmp_path / "demo.log").read_text(), timeout_s=300, every_s=0.5), \
            (tmp_path / "demo.log").read_text()[-3000:]
        text = (tmp_path / "demo.log").read_text()
        assert "route comparison" in text
        assert httpx.get(f"{base}/", timeout=5.0).status_code == 200
        assert httpx.get(f"{base}/api/v1/missions/{mission}", timeout=5.0).status_code == 200
        children = _children(proc.pid)
        assert children, "the demo's server should be a child process"
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=60) in (0, 130)
        assert wait_for(lambda: not any(_alive(p) for p in children), timeout_s=20.0), \
            f"stray processes: {[p for p in children if _alive(p)]}"
        with pytest.raises(httpx.HTTPError):
            httpx.get(f"{base}/api/v1/health", timeout=1.0)
    finally:
        if proc.poll() is None:  # a failed assertion: stop the demo and its server, leave nothing behind
            left = _children(proc.pid)
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            for pid in left:
                if _alive(pid):
                    os.kill(pid, signal.SIGKILL)
        log.close()
