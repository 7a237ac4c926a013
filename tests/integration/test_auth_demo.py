"""``sim-fleet demo --secure``: a per-run auth file, the server locked with it, the simulated scouts
authenticated as themselves; the map fills through the locked router and no secret reaches the console
or the server's log. Also the pieces without a simulator: the secrets files, the scouts' settings."""

from __future__ import annotations

import socket
import sqlite3
import stat
import subprocess
import sys
from contextlib import closing
from pathlib import Path

import pytest

from fusion_server.auth_file import load_auth_file
from schemas.zenoh_config import read_password
from sim_fleet.fleet.demo import write_demo_secrets
from sim_fleet.settings import SimSettings

BIN = Path(sys.executable).parent


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_demo_secrets_are_private_and_consistent(tmp_path: Path) -> None:
    locked = write_demo_secrets(tmp_path, ["scout-1", "scout-2"])
    for path in (locked.auth_file, locked.password_file):
        assert stat.S_IMODE(path.stat().st_mode) == 0o600
    auth = load_auth_file(locked.auth_file)
    assert sorted(auth.zenoh.users) == ["scout-1", "scout-2"]
    for user, secret in auth.zenoh.users.items():
        assert read_password(locked.password_file, user) == secret.get_secret_value()
    assert auth.role_of(locked.rest_token) == "admin"
    assert locked.rest_token not in repr(locked)
    other = write_demo_secrets(tmp_path, ["scout-1"])
    assert other.rest_token != locked.rest_token  # per run


def test_simulated_scouts_authenticate_as_themselves(tmp_path: Path) -> None:
    pw = tmp_path / "pw"
    pw.write_text("scout-1:a\nscout-2:b\n", encoding="utf-8")
    settings = SimSettings.explicit(scouts=2, zenoh_password_file=pw)
    jobs = [settings.scout_job_fields(i) for i in range(2)]
    assert [j["agent"] for j in jobs] == ["scout-1", "scout-2"]
    assert all(j["zenoh_password_file"] == pw and j["zenoh_user"] is None for j in jobs)
    with pytest.raises(ValueError, match="authenticates with its agent name"):
        SimSettings.explicit(scouts=2, zenoh_user="scout-1")


@pytest.mark.slow
def test_secure_demo_maps_through_the_locked_router(tmp_path: Path) -> None:
    http, zenoh_port = _free_port(), _free_port()
    proc = subprocess.run(
        [str(BIN / "sim-fleet"), "demo", "--secure", "--exit-when-done", "--speedup", "0", "--scouts", "1",
         "--duration", "8", "--http", f"127.0.0.1:{http}", "--listen", f"tcp/127.0.0.1:{zenoh_port}",
         "--mission", "demo-secure", "--out", str(tmp_path)],
        capture_output=True, text=True, timeout=300, env={"PATH": str(BIN), "COLUMNS": "160"},
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "secure:" in proc.stdout and "auth.toml" in proc.stdout
    auth = load_auth_file(tmp_path / "auth.toml")
    secrets = [pw.get_secret_value() for pw in auth.zenoh.users.values()]
    secrets += [token.get_secret_value() for token in auth.rest.tokens]
    shown = proc.stdout + proc.stderr + (tmp_path / "fusion-server.log").read_text(encoding="utf-8")
    assert secrets and not any(secret in shown for secret in secrets)
    with closing(sqlite3.connect(tmp_path / "scoutmap.sqlite")) as db:
        agents = {row[0] for row in db.execute("SELECT DISTINCT agent FROM contributions")}
    assert agents == {"scout-1"}
