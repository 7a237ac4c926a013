"""``sim-fleet demo``: the team mission in one command.

Starts the fusion server (with its embedded Zenoh router) as a child process, prints the dashboard URL,
runs the exploring team (``sim_fleet.fleet.explore``: one process per scout, paced to the wall clock by
``--speedup``), then compares the lunar field's routes through ``paths/compare`` on the map the team
built (the paper's Table I from the fused map), and keeps serving the dashboard until Ctrl-C
(``--exit-when-done``: stop after the table). Ctrl-C at any point stops the scouts and the server.

``--secure`` locks the run (docs/security.md "Zenoh"): a per-run ``auth.toml`` (random passwords, one
Zenoh user per scout, an admin REST token) and the scouts' ``zenoh-passwords`` file are written into the
run folder, readable by their owner only; the server starts with ``--auth`` (password authentication
and the default-deny policy on its router) and the scouts authenticate with their agent names. No secret
is printed: the console names the files.
"""

from __future__ import annotations

import secrets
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
from sim_fleet.fleet.explore import run_explore
from sim_fleet.fleet.explore_report import print_exploration
from sim_fleet.fleet.lifetime import die_with_parent_hook, stop_process, wait_healthy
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
           "--res", str(settings.res_m), "--gia-support", settings.gia_support,
           f"--field={settings.field}", "--explore-block-m", str(settings.block_m)]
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
    return subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, preexec_fn=die_with_parent_hook())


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


def _serve_until_interrupted(server: subprocess.Popen[bytes], base: str, console: Console) -> None:
    """Keep the dashboard up until Ctrl-C (or until the server exits by itself)."""
    console.print(f"[bold]mission done[/bold]; still serving {base}/ (the map the team built) — Ctrl-C to stop")
    try:
        while server.poll() is None:
            time.sleep(0.5)
    except KeyboardInterrupt:
        console.print("stopping")


def main(settings: SimSettings, exit_when_done: bool = False, out: Path | None = None, secure: bool = False) -> int:
    """Server, the exploring team (paced by ``settings.speedup``), the tables; then the dashboard stays up
    until Ctrl-C unless ``exit_when_done``. The server is stopped on the way out whatever happens. ``secure``: a
    per-run auth file (module docstring)."""
    console = Console(width=None if sys.stdout.isatty() else 120)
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
        wait_healthy(base, server)
        token = locked.rest_token if locked else None
        pace = "as fast as possible" if settings.speedup == 0 else f"{settings.speedup:g}x real time"
        console.print(f"[bold]dashboard:[/bold] {base}/   (API docs {base}/docs)   log {out}/fusion-server.log")
        console.print(f"team mission: {settings.scouts} scouts explore {settings.field} on {settings.terrain} "
                      f"for {settings.duration_s:g} s of mission time, {pace}")
        summaries, figures = run_explore(settings.model_copy(update={"publish": True}), terrain, out,
                                         list(settings.listen), server_url=base, state_dir=out / "agent-state",
                                         token=token)
        print_run_table(summaries, console)
        print_exploration(figures, console)
        routes = {name: terrain.route(name) for name in DEMO_ROUTES if name in terrain.routes}
        if routes:
            print_comparison(compare_routes(base, settings.mission, routes, token=token), console)
        console.print(f"pictures: {', '.join(figures['pictures'])}")
        if not exit_when_done:
            _serve_until_interrupted(server, base, console)
    finally:
        stop_process(server, timeout_s=15.0)
    return 0
