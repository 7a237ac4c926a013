"""Team exploration coverage: N scouts explore a lunar field on the fusion server's tasks, one run per
terrain seed; prints JSON (per seed and the median) and leaves each run folder with its pictures.

    python bench/explore.py --seeds 0 1 2 --scouts 4 --duration 300 --out runs/explore-bench

Each run is a real ``fusion-server`` (embedded router, the planner, ``--field``) and ``sim-fleet explore``
unpaced (``--speedup 0``) with its defaults otherwise (onboard estimator, nominal sensors). The figure
the acceptance asks for is ``final.fused``: the share of the field's 2 m blocks holding elevation in the
fused map at the end, the median over the seeds, with the total distance walked and the falls.
"""

from __future__ import annotations

import argparse
import json
import signal
import socket
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import httpx
from tqdm import tqdm

BIN = Path(sys.executable).parent


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def run_seed(seed: int, scouts: int, duration_s: float, field: str, out: Path, extra: list[str]) -> dict[str, Any]:
    """One exploration of ``lunar:<seed>``: the run's ``exploration.json`` figures."""
    out.mkdir(parents=True, exist_ok=True)
    http, zport = _free_port(), _free_port()
    endpoint, base = f"tcp/127.0.0.1:{zport}", f"http://127.0.0.1:{http}"
    log = (out / "fusion-server.log").open("wb")
    server = subprocess.Popen([str(BIN / "fusion-server"), "--http", f"127.0.0.1:{http}", "--listen", endpoint,
                               "--db", str(out / "scoutmap.sqlite"), f"--field={field}"],
                              stdout=log, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 120
        while True:
            try:
                if httpx.get(f"{base}/api/v1/health", timeout=1.0).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            if time.monotonic() > deadline or server.poll() is not None:
                raise RuntimeError(f"fusion server not up: {(out / 'fusion-server.log').read_text()[-2000:]}")
            time.sleep(0.5)
        wall0 = time.monotonic()
        cmd = [str(BIN / "sim-fleet"), "explore", "--scouts", str(scouts), "--terrain", f"lunar:{seed}",
               f"--field={field}", "--duration", str(duration_s), "--speedup", "0", "--connect", endpoint,
               "--server-url", base, "--mission", f"lunar-{seed}", "--out", str(out / "run"), *extra]
        proc = subprocess.run(cmd, text=True, stdout=subprocess.PIPE, stderr=None)
        (out / "explore.log").write_text(proc.stdout)
        figures = json.loads((out / "run" / "exploration.json").read_text())
        return {"seed": seed, "exit_code": proc.returncode, "wall_s": time.monotonic() - wall0,
                **figures["final"], "pictures": [str(out / "run" / n) for n in ("coverage.png", "exploration.png")]}
    finally:
        server.send_signal(signal.SIGINT)
        try:
            server.wait(timeout=30)
        except subprocess.TimeoutExpired:
            server.kill()
        log.close()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--scouts", type=int, default=4)
    parser.add_argument("--duration", type=float, default=300.0, help="mission seconds")
    parser.add_argument("--field", default="-10,-10,10,10")
    parser.add_argument("--out", type=Path, default=Path("runs/explore-bench"))
    parser.add_argument("extra", nargs="*", help="more sim-fleet explore flags (after --)")
    args = parser.parse_args(argv)
    rows = []
    for seed in tqdm(args.seeds, desc="seeds", unit="run"):
        rows.append(run_seed(seed, args.scouts, args.duration, args.field, args.out / f"lunar-{seed}", args.extra))
        print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
    fused = [r["fused"] for r in rows if r.get("fused") is not None]
    print(json.dumps({
        "bench": "explore", "scouts": args.scouts, "duration_s": args.duration, "field": args.field,
        "machine": "2 vCPU VM, 24 GiB", "date": time.strftime("%Y-%m-%d"),
        "median_fused": statistics.median(fused) if fused else None,
        "max_distance_m": max(r["distance_m"] for r in rows), "falls": sum(r["falls"] for r in rows),
        "runs": rows,
    }, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
