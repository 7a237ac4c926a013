"""Many agents on one server, through the deployment bench (``bench/agents500.py``, a smaller fleet):
each agent its own Zenoh session in spawned processes, 10 % of the deltas dropped on purpose; the fused
map must equal the offline merge of every agent's grid before the agents flush, and their graceful flush
must then find nothing missing. The agents send no status after their last round, so a resync the server held
back (rate limit) must be retried by the server itself (this test failed about one run in two while such a
request was dropped). The 500-agent figures are in docs/PERFORMANCE.md."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from zenohd_fixture import require_zenohd

pytestmark = pytest.mark.slow

BENCH = Path(__file__).resolve().parents[2] / "bench" / "agents500.py"


@pytest.mark.parametrize("router", ["embedded", "zenohd"])
def test_a_lossy_fleet_settles_to_the_offline_merge(tmp_path: Path, router: str) -> None:
    """The server's own router, and a real zenohd that the agents and the server join as clients (how
    500 agents are served, docs/PERFORMANCE.md)."""
    if router == "zenohd":
        require_zenohd()
    cmd = [sys.executable, str(BENCH), "--agents", "24", "--procs", "3", "--rounds", "3", "--period-s", "0.5",
           "--fault-drop", "0.1", "--settle-timeout-s", "120", "--router", router]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=900, cwd=tmp_path)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]  # the JSON says what did not settle
    result = json.loads(proc.stdout)
    assert result["router"] == router
    assert result["matched_offline_merge"] is True and result["lagging_at_settle_end"] == []
    assert result["missing_after_flush"] == 0
    counters = result["server_counters"]
    assert result["contributions"] >= result["tiles"] > 0
    assert counters["deltas_received"] < result["deltas_published"]  # the drops happened
    assert counters.get("resync_applied", 0) > 0  # and the resyncs healed them
