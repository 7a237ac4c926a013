"""``sim-fleet demo`` end to end: server + embedded router + 3 scouts, ending with the route table."""

from __future__ import annotations

import socket
import subprocess
import sys
from pathlib import Path

import httpx

BIN = Path(sys.executable).parent


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_short_demo_prints_the_route_comparison(tmp_path: Path) -> None:
    http, zenoh_port = _free_port(), _free_port()
    proc = subprocess.run(
        [str(BIN / "sim-fleet"), "demo", "--duration", "12", "--http", f"127.0.0.1:{http}",
         "--listen", f"tcp/127.0.0.1:{zenoh_port}", "--mission", "demo-test", "--out", str(tmp_path)],
        capture_output=True, text=True, timeout=300, env={"PATH": str(BIN), "COLUMNS": "160"},
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    out = proc.stdout
    assert f"http://127.0.0.1:{http}/" in out
    assert "route comparison" in out and "total slip events" in out and "mean CoT" in out
    for route in ("direct", "via-a", "via-b"):
        assert route in out
    assert (tmp_path / "scoutmap.sqlite").exists() and (tmp_path / "terrain_truth.npy").exists()
    # the server was stopped at the end
    try:
        httpx.get(f"http://127.0.0.1:{http}/api/v1/health", timeout=1.0)
        raise AssertionError("the demo's fusion server still answers")
    except httpx.HTTPError:
        pass
