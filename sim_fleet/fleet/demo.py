"""``sim-fleet demo``: the embedded default in one command.

Starts the fusion server (with its embedded Zenoh router) as a child process, runs the scouts (one
process each, publishing over Zenoh), prints the dashboard URL, and at the end compares the scouts'
routes through ``paths/compare``: the paper's Table I, computed from the fused map.

``--secure`` locks the run (docs/security-zenoh.md): a per-run ``auth.toml`` (random passwords, one
Zenoh user per scout, an admin REST token) and the scouts' ``zenoh-passwords`` file are written into the
run folder, readable by their owner only; the server starts with ``--auth`` (password authentication
and the default-deny policy on its router) and the scouts authenticate with their agent names. No secret
is printed: the console names the files.
"""

from __future__ import annotations

import secrets
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
from rich.console import Console
from rich.table import Table

from schemas.zenoh_config import write_private
from sim_fleet.fleet.job import ScoutJob
from sim_fleet.fleet.pool import run_fleet, write_summary
from sim_fleet.plots import plot_run
from sim_fleet.report import print_run_table
from sim_fleet.settings import SimSettings, scout_agent
from sim_fleet.terrains.friction import field_params
from sim_fleet.terrains.registry import make_terrain

DEMO_ROUTES = ("direct", "via-a", "via-b")


SERVER_TLS_FLAGS = {"tls_cert": "--tls-cert", "tls_key": "--tls-key", "tls_ca": "--tls-ca"}
"""The demo's TLS files go to its server too (the scouts' router is the server)."""


@dataclass(frozen=True)
class DemoSecrets:
    """The files of a ``--secure`` run (the secrets stay in them; only paths are passed around)."""

    auth_file: Path
    """The server's ``--auth`` file: one Zenoh user per scout, an admin REST token."""
    password_file: Path
    """The scouts' ``user:password`` lines (their ``zenoh_password_file``)."""
    rest_token: str = field(repr=False)


def write_demo_secrets(out: Path, agents: list[str]) -> DemoSecrets:
    """Random passwords for ``agents`` and an admin REST token, in ``out`` (0600 files)."""
    passwords = {agent: secrets.token_urlsafe(24) for agent in agents}
    token = secrets.token_urlsafe(32)
    users = "".join(f'"{agent}" = "{pw}"\n' for agent, pw in passwords.items())
    auth = write_private(out / "auth.toml", f"[zenoh.users]\n{users}\n[rest]\npublic_read = false\n"
                                       f'[rest.tokens]\n"{token}" = "admin"\n')
    lines = write_private(out / "zenoh-passwords", "".join(f"{a}:{pw}\n" for a, pw in passwords.items()))
    return DemoSecrets(auth, lines, token)


def _start_server(settings: SimSettings, db: Path, log_path: Path,
                  auth_file: Path | None = None) -> subprocess.Popen[bytes]:
    cmd = [sys.executable, "-m", "fusion_server.cli", "--http", settings.http, "--db", str(db),
           "--res", str(settings.res_m), "--gia-support", settings.gia_support]
    for endpoint in settings.listen:
        cmd += ["--listen", endpoint]
    for name, flag in SERVER_TLS_FLAGS.items():
        if getattr(settings, name) is not None:
            cmd += [flag, str(getattr(settings, name))]
    if settings.tls_mtls:
        cmd += ["--tls-mtls"]
    if auth_file is not None:
        cmd += ["--auth", str(auth_file)]
    log = log_path.open("wb")
    return subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT)


def _wait_healthy(base: str, proc: subprocess.Popen[bytes], timeout_s: float = 30.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"fusion server exited with code {proc.returncode}")
        try:
            if httpx.get(f"{base}/api/v1/health", timeout=1.0).status_code == 200:
                return
        except httpx.HTTPError:
            pass
        time.sleep(0.2)
    raise RuntimeError(f"fusion server not healthy at {base} after {timeout_s} s")


def _stop(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def compare_routes(base: str, mission: str, routes: dict[str, list[tuple[float, float]]],
                   width_m: float = 0.5, token: str | None = None) -> dict[str, Any]:
    """``POST paths/compare`` with the scouts' routes (with ``token`` as the bearer when locked)."""
    body = {"paths": {name: [list(p) for p in pts] for name, pts in routes.items()}, "width": width_m}
    headers = {"Authorization": f"Bearer {token}"} if token else {}
    resp = httpx.post(f"{base}/api/v1/missions/{mission}/paths/compare", json=body, timeout=30.0,
                      headers=headers)
    resp.raise_for_status()
    return resp.json()


def print_comparison(result: dict[str, Any], console: Console) -> None:
    """The paper's Table I from the fused map: one column per route."""
    ranked = result.get("ranked") or result.get("paths") or []
    evaluations = {row["name"]: row for row in ranked} if isinstance(ranked, list) else ranked
    table = Table(title="route comparison from the fused map (paper Table I)")
    table.add_column("metric")
    for name in evaluations:
        table.add_column(name, justify="right")
    rows = [("total slip events", "slip_events", "{:.0f}"), ("slip rate", "slip_rate", "{:.3f}"),
            ("mean CoT", "cot_mean", "{:.2f}"), ("mean GIIM (rad)", "giim_mean", "{:.3f}"),
            ("mean GIAM (m/s²)", "giam_mean", "{:.3f}"), ("min GIIM (rad)", "giim_min", "{:.3f}"),
            ("coverage", "coverage", "{:.2f}"), ("length (m)", "length", "{:.1f}"), ("cost", "cost", "{:.1f}")]
    for label, key, fmt in rows:
        cells = []
        for ev in evaluations.values():
            value = ev.get(key)
            cells.append("—" if value is None else fmt.format(value))
        table.add_row(label, *cells)
    console.print(table)


def main(settings: SimSettings, keep_serving: bool = False, out: Path | None = None, secure: bool = False) -> int:
    """Server, scouts, tables; the server is stopped on the way out whatever happens. ``secure``: a
    per-run auth file (module docstring)."""
    console = Console()
    out = out or Path("runs") / f"demo-{time.strftime('%Y%m%d-%H%M%S')}"
    out.mkdir(parents=True, exist_ok=True)
    base = f"http://{settings.http}"
    terrain = make_terrain(settings.terrain, friction_field=field_params(settings.friction_field))
    terrain.export_truth(out)
    locked: DemoSecrets | None = None
    if secure:
        locked = write_demo_secrets(out, [scout_agent(i) for i in range(settings.scouts)])
        settings = settings.model_copy(update={"zenoh_password_file": locked.password_file})
        console.print(f"[bold]secure:[/bold] Zenoh users and the admin REST token in {locked.auth_file} "
                      f"(the scouts' passwords in {locked.password_file})")
    server = _start_server(settings, out / "scoutmap.sqlite", out / "fusion-server.log",
                           locked.auth_file if locked else None)
    try:
        _wait_healthy(base, server)
        console.print(f"[bold]dashboard:[/bold] {base}/   (API docs {base}/docs)   log {out}/fusion-server.log")
        jobs = []
        for i in range(settings.scouts):
            name = DEMO_ROUTES[i % len(DEMO_ROUTES)]
            jobs.append(ScoutJob(**{
                **settings.scout_job_fields(i), "route": terrain.route(name), "route_name": name,
                "out_dir": str(out), "publish": True, "connect": list(settings.listen),
                "state_dir": str(out / "agent-state"),
            }))
        summaries = run_fleet(jobs)
        write_summary(out, summaries, {"settings": settings.model_dump()})
        print_run_table(summaries, console)
        routes = {f"{j.agent} {j.route_name}": j.route for j in jobs}
        token = locked.rest_token if locked else None
        print_comparison(compare_routes(base, settings.mission, routes, token=token), console)
        console.print(f"layers of the scouts' grids: {plot_run(out)}")
        if keep_serving:
            console.print(f"serving {base}/ — Ctrl-C to stop")
            while server.poll() is None:
                time.sleep(1.0)
    finally:
        _stop(server)
    return 0

