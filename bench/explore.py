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
mission time, position estimate, task and fall), so a run stopped early still leaves measured figures;
touching ``snapshot.request`` in a run's folder makes the next rewrite also draw ``snapshot.png``.
"""

from __future__ import annotations

import argparse
import json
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

from sim_fleet.fleet.lifetime import stop_process, wait_healthy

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


def snapshot_png(base: str, mission: str, seed: int, field: str, out_png: Path) -> Path | None:
    """A picture of the live run: the fused elevation over the field, the scouts' trails (their own
    estimates, as the server holds them; a cross where a scout fell) and, for scoring only, the terrain's
    craters (dashed). None when the server does not answer."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from sim_fleet.terrains.registry import make_terrain

    bbox = [float(v) for v in field.split(",")]
    try:
        raster = httpx.get(f"{base}/api/v1/missions/{mission}/layers/elevation",
                           params={"bbox": field, "format": "json"}, timeout=30.0).json()
        agents = httpx.get(f"{base}/api/v1/missions/{mission}/agents", params={"trail_max": 5000},
                           timeout=30.0).json()
        tasks = httpx.get(f"{base}/api/v1/missions/{mission}/tasks", timeout=30.0).json()
        cov = httpx.get(f"{base}/api/v1/missions/{mission}/coverage", params={"block_m": 2.0}, timeout=30.0).json()
    except (httpx.HTTPError, ValueError):
        return None
    data = np.array([[np.nan if v is None else v for v in row] for row in raster["data"]], dtype=float)
    x0, y0 = raster["origin"]
    res = float(raster["res"])
    fig, ax = plt.subplots(figsize=(6.4, 6.0), constrained_layout=True)
    ax.set_facecolor("#2b2b2b")
    if data.size:
        ny, nx = data.shape
        image = ax.imshow(np.ma.masked_invalid(data), origin="lower", cmap="cividis", interpolation="nearest",
                          extent=(x0, x0 + nx * res, y0, y0 + ny * res))
        fig.colorbar(image, ax=ax, shrink=0.8, label="elevation (m)")
    for x in np.arange(bbox[0], bbox[2] + 1e-9, 2.0):
        ax.axvline(x, color="white", lw=0.3, alpha=0.3)
    for y in np.arange(bbox[1], bbox[3] + 1e-9, 2.0):
        ax.axhline(y, color="white", lw=0.3, alpha=0.3)
    for c in make_terrain(f"lunar:{seed}").features["craters"]:
        ax.add_patch(plt.Circle((c.x_m, c.y_m), c.radius_m, fill=False, ls="--", color="tomato", lw=0.8))
    rows = agents.get("agents", agents) if isinstance(agents, dict) else agents
    rows = rows.values() if isinstance(rows, dict) else rows
    fallen = {t["agent"]: t["fallen"] for t in tasks.get("tasks", [])}
    times = []
    for a in sorted(rows, key=lambda r: r.get("agent", "")):
        trail = np.array([p[1:3] for p in a.get("trail", [])], dtype=float).reshape(-1, 2)
        times.append(float(a.get("t") or 0.0))
        if len(trail):
            line, = ax.plot(trail[:, 0], trail[:, 1], lw=1.0, label=a.get("agent"))
            ax.plot(trail[0, 0], trail[0, 1], "o", color=line.get_color(), ms=4)
            if fallen.get(a.get("agent")):
                ax.plot(trail[-1, 0], trail[-1, 1], "x", color=line.get_color(), ms=9, mew=2)
    share = cov.get("layers", {}).get("elevation", cov.get("covered", 0.0))
    ax.set_title(f"lunar:{seed}, fused map: {100 * share:.0f} % of 2 m blocks, t = {min(times, default=0):.0f} s "
                 f"(craters dashed)", fontsize=9)
    ax.set_xlim(bbox[0], bbox[2])
    ax.set_ylim(bbox[1], bbox[3])
    ax.set_aspect("equal")
    ax.legend(loc="upper left", fontsize=7)
    fig.savefig(out_png, dpi=110)
    plt.close(fig)
    return out_png


def _watch_progress(base: str, mission: str, path: Path, stop: threading.Event, seed: int, field: str) -> None:
    while not stop.wait(PROGRESS_PERIOD_S):
        path.write_text(json.dumps(live_progress(base, mission), indent=1))
        if (path.parent / "snapshot.request").exists():  # touch it to get a picture of the live run
            (path.parent / "snapshot.request").unlink()
            snapshot_png(base, mission, seed, field, path.parent / "snapshot.png")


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
        try:
            wait_healthy(base, server, timeout_s=120.0)
        except RuntimeError as err:
            raise RuntimeError(f"{err}: {(out / 'fusion-server.log').read_text()[-2000:]}") from None
        wall0 = time.monotonic()
        stop = threading.Event()
        watcher = threading.Thread(target=_watch_progress, daemon=True,
                                   args=(base, f"lunar-{seed}", out / "progress.json", stop, seed, field))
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
        stop_process(server, timeout_s=30.0)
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
