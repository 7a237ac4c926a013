"""``sim-fleet``: help, clear errors (exit 2, no traceback), and an offline run's outputs."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

BIN = Path(sys.executable).parent / "sim-fleet"


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([str(BIN), *args], capture_output=True, text=True, timeout=180)


def test_help_lists_the_subcommands() -> None:
    proc = _run("--help")
    assert proc.returncode == 0
    for sub in ("run", "bench", "demo"):
        assert sub in proc.stdout


def test_bad_terrain_and_unreachable_router_are_clear_errors(tmp_path: Path) -> None:
    proc = _run("run", "--terrain", "moon-ish", "--no-publish", "--out", str(tmp_path / "a"))
    assert proc.returncode == 2 and "unknown terrain" in proc.stderr and "Traceback" not in proc.stderr
    proc = _run("run", "--terrain", "flat", "--duration", "1", "--no-progress", "--out", str(tmp_path / "b"),
                "--connect", "tcp/127.0.0.1:9")
    assert proc.returncode == 2 and "--no-publish" in proc.stderr and "Traceback" not in proc.stderr


def test_offline_run_writes_grid_truth_summary_and_picture(tmp_path: Path) -> None:
    out = tmp_path / "run"
    proc = _run("run", "--scouts", "2", "--terrain", "flat", "--duration", "4", "--no-publish", "--no-progress",
                "--route", "direct", "--route", "2,0;2,3", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((out / "run_summary.json").read_text())
    assert [s["agent"] for s in summary["scouts"]] == ["scout-1", "scout-2"]
    for agent in ("scout-1", "scout-2"):
        for name in ("grid.npz", "truth.npz", "summary.json", "detections.json"):
            assert (out / agent / name).exists(), (agent, name)
    assert (out / "terrain_truth.npy").exists() and (out / "layers.png").stat().st_size > 10_000
    assert all(s["distance_m"] > 0.3 and not s["fell"] for s in summary["scouts"])
