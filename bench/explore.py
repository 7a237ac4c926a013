"""Team exploration coverage: N scouts explore a lunar field on the fusion server's tasks, one run per
terrain seed; prints JSON (per seed and the median) and leaves each run folder with its pictures.

    python bench/explore.py --seeds 0 1 2 --scouts 4 --duration 300 --out runs/explore-bench

Each run is a real ``fusion-server`` (embedded router, the planner, ``--field``) and ``sim-fleet explore``
unpaced (``--speedup 0``) with its defaults otherwise (onboard estimator, nominal sensors). The figure
the acceptance asks for is ``final.fused``: the share of the field's 2 m blocks holding elevation in the
fused map at the end, the median over the seeds, with the total distance walked and the falls.

``--jobs N`` runs N seeds at once (on a shared, loaded machine the runs then get a fairer share of the
CPU; on a quiet one they slow each other). While a run is under way its folder's ``progress.json`` is
rewritten every ``PROGRESS_PERIOD_S`` wall seconds from the live server (the fused coverage, each scout's
mission time, odometer estimate and fall), so a run stopped early still leaves measured figures.
"""

from __future__ import annotations

import argparse
import json
import signal
import socket
import statistics
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import httpx
from tqdm import tqdm

BIN = Path(sys.executable).parent
PROGRESS_PERIOD_S = 20.0
"""Wall seconds between two rewrites of a run's ``progress.json``."""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def live_progress(base: str, mission: str) -> dict[str, Any]:
    """What the live server says of the run now: the fused coverage and the ``/tasks`` answer (per scout
    its position estimate, fall, task). Missing fields where the server does not answer."""
    out: dict[str, Any] = {"wall_time": time.strftime("%H:%M:%S")}
    try:
        cov = httpx.get(f"{base}/api/v1/missions/{mission}/coverage", params={"block_m": 2.0}, timeout=10.0)
        if cov.status_code == 200:
            out["fused"] = cov.json().get("layers", {}).get("elevation")
            out["agents_coverage"] = cov.json().get("agents")
        resp = httpx.get(f"{base}/api/v1/missions/{mission}/tasks", timeout=10.0)
        if resp.status_code == 200:
            out["tasks"] = resp.json()
        resp = httpx.get(f"{base}/api/v1/missions/{mission}/agents", params={"trail_max": 0}, timeout=10.0)
        if resp.status_code == 200:
            body = resp.json()
            agents = body.get("agents", body) if isinstance(body, dict) else body
            rows = agents.values() if isinstance(agents, dict) else agents
            out["mission_t_s"] = {a.get("agent"): a.get("t") for a in rows if isinstance(a, dict)}
    except (httpx.HTTPError, ValueError):
        pass
    return out


def _watch_progress(base: str, mission: str, path: Path, stop: threading.Event) -> None:
    while not stop.wait(PROGRESS_PERIOD_S):
        path.write_text(json.dumps(live_progress(base, mission), indent=1))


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
        stop = threading.Event()
        watcher = threading.Thread(target=_watch_progress, args=(base, f"lunar-{seed}", out / "progress.json", stop),
                                   daemon=True)
        watcher.start()
        cmd = [str(BIN / "sim-fleet"), "explore", "--scouts", str(scouts), "--terrain", f"lunar:{seed}",
               f"--field={field}", "--duration", str(duration_s), "--speedup", "0", "--connect", endpoint,
               "--server-url", base, "--mission", f"lunar-{seed}", "--out", str(out / "run"), *extra]
        try:
            proc = subprocess.run(cmd, text=True, stdout=subprocess.PIPE, stderr=None)
        finally:
            stop.set()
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
    parser.add_argument("--jobs", type=int, default=1, help="seeds run at once")
    parser.add_argument("extra", nargs="*", help="more sim-fleet explore flags (after --)")
    args = parser.parse_args(argv)
    if args.jobs < 1:
        parser.error(f"--jobs must be >= 1, got {args.jobs}")

    def one(seed: int) -> dict[str, Any]:
        row = run_seed(seed, args.scouts, args.duration, args.field, args.out / f"lunar-{seed}", args.extra)
        print(json.dumps(row), file=sys.stderr, flush=True)
        return row

    with ThreadPoolExecutor(max_workers=args.jobs) as pool:
        rows = list(tqdm(pool.map(one, args.seeds), total=len(args.seeds), desc="seeds", unit="run"))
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
