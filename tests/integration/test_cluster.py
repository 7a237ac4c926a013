"""``make cluster`` for real, briefly: two meshed zenohd, PostgreSQL, two fusion replicas and two
simulated scouts as plain processes. Once the scouts are done, both replicas serve the same map (equal
REST rasters of every layer, equal fused tiles through the core router) and it is the offline merge of
the scouts' grids; Ctrl-C (SIGINT to the cluster) then stops everything, exit code 0."""

from __future__ import annotations

import os
import re
import signal
import subprocess
from pathlib import Path

import httpx
import pytest
from fusion_kit import assert_every_replica_holds, assert_tiles_equal, fused_by_replier, offline_merge
from pg_fixture import require_postgres
from zenohd_fixture import require_zenohd

from deploy.topology import TOPOLOGY
from schemas.cellstats import CELLSTATS_STATS
from schemas.limits import LAYERS, SLIP_LAYER

pytestmark = pytest.mark.slow
ROOT = Path(__file__).resolve().parents[2]
MISSION = TOPOLOGY.fleet.mission


def read_until(proc: subprocess.Popen[str], pattern: str, seen: list[str]) -> re.Match[str]:
    """Lines of the cluster's output up to the first matching ``pattern`` (all kept in ``seen``)."""
    assert proc.stdout is not None
    for line in proc.stdout:
        seen.append(line)
        if match := re.search(pattern, line):
            return match
    raise AssertionError(f"cluster ended (code {proc.wait()}) before {pattern!r}:\n{''.join(seen)[-4000:]}")


def rasters(url: str) -> dict[str, object]:
    """Every layer's every statistic over the map's bounds, as the REST API serves them (JSON)."""
    out: dict[str, object] = {}
    for layer in LAYERS:
        for stat in (("footholds", "events") if layer == SLIP_LAYER else CELLSTATS_STATS):
            resp = httpx.get(f"{url}/api/v1/missions/{MISSION}/layers/{layer}", params={"stat": stat}, timeout=30.0)
            assert resp.status_code == 200, resp.text
            out[f"{layer}.{stat}"] = resp.json()["data"]
    return out


def test_make_cluster_serves_one_map_on_both_replicas(tmp_path: Path) -> None:
    require_zenohd()
    require_postgres()
    args = f"--duration-s 600 --scouts 2 --sim-duration-s 3 --free-ports --out {tmp_path}"
    proc = subprocess.Popen(["make", "--no-print-directory", "cluster", f"CLUSTER_ARGS={args}"], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    seen: list[str] = []
    pid = None
    try:
        pid = int(read_until(proc, r"cluster ready \(pid (\d+)\)", seen)[1])
        text = "".join(seen)
        urls = dict(re.findall(r"^(fusion-\d): (http://\S+)/ ", text, re.M))
        core = re.search(rf"^{TOPOLOGY.routers[0].name}: (tcp/\S+)", text, re.M)
        assert set(urls) == {r.name for r in TOPOLOGY.replicas} and core, text
        assert "postgresql://" in text
        assert read_until(proc, r"fleet finished \(exit (\d+)\)", seen)[1] == "0", "".join(seen)
        want = offline_merge(tmp_path / "fleet", ["scout-1", "scout-2"])
        assert_every_replica_holds(core[1], MISSION, want, 2)
        first, second = (rasters(url) for url in urls.values())
        assert first == second
        tiles = list(fused_by_replier(core[1], MISSION).values())
        assert_tiles_equal(tiles[0], tiles[1])  # replica against replica
        os.kill(pid, signal.SIGINT)  # Ctrl-C
        read_until(proc, r"cluster stopped", seen)
        assert proc.wait(120) == 0, "".join(seen)[-4000:]
        for url in urls.values():
            with pytest.raises(httpx.HTTPError):
                httpx.get(f"{url}/api/v1/health", timeout=1.0)
    finally:
        if proc.poll() is None:
            if pid is not None:
                os.kill(pid, signal.SIGTERM)  # the cluster stops its processes on SIGTERM too
            try:
                proc.wait(120)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(10)
        if proc.stdout is not None:
            proc.stdout.close()
