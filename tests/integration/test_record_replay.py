"""A log recorded by ``sim-fleet run --record`` and replayed through ``scout-agent`` yields the live run's grid.

Both runs are real programs in their own processes: the simulated scout (MuJoCo, the agent pipeline in
process) and the stand-alone agent reading the log file.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from agent.grid import LocalGrid
from schemas.testing import assert_tile_close

BIN = Path(sys.executable).parent


def _run(cmd: list[str]) -> subprocess.CompletedProcess[str]:
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return proc


def test_replayed_log_gives_the_live_grid(tmp_path: Path) -> None:
    out, rec, replay = tmp_path / "run", tmp_path / "rec", tmp_path / "replay"
    _run([str(BIN / "sim-fleet"), "run", "--scouts", "1", "--terrain", "ramp:10", "--duration", "8",
          "--no-publish", "--no-progress", "--mission", "rr", "--out", str(out), "--record", str(rec)])
    summary = json.loads((out / "scout-1" / "summary.json").read_text())
    assert not summary["fell"] and summary["distance_m"] > 1.0
    _run([str(BIN / "scout-agent"), "--mission", "rr", "--agent", "scout-1", "--no-publish",
          "--proprio", str(rec / "scout-1.proprio"), "--out", str(replay)])

    live, again = LocalGrid.load(out / "scout-1" / "grid.npz"), LocalGrid.load(replay / "grid.npz")
    assert live.tiles() == again.tiles() and live.tiles()
    footholds = 0
    for tile in live.tiles():
        a = live.tile_data(*tile)
        assert_tile_close(again.tile_data(*tile), a, where=str(tile))
        assert a is not None
        footholds += int(a.footholds.sum())
    assert footholds >= 20  # the scout really walked: several footholds per foot
    for layer in ("elevation", "cot", "giim", "giam"):
        assert np.isfinite(live.raster(layer).data).any(), layer
