"""``fusion-server``: help, option precedence, and a real process answering /health, stopped by signal."""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

from fusion_server.cli import build_parser, main, settings_from_args, warn_if_open_beyond_loopback
from fusion_server.settings import FusionSettings, load_settings
from schemas.settings_cli import env_names, field_paths, flag_name

SCRIPT = Path(sys.executable).parent / "fusion-server"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _env() -> dict[str, str]:
    return {k: v for k, v in os.environ.items() if not k.startswith("SCOUTMAP_")}


def test_help_names_every_flag() -> None:
    out = subprocess.run([str(SCRIPT), "--help"], capture_output=True, text=True, timeout=60, env=_env())
    assert out.returncode == 0
    for flag in ("--listen", "--connect", "--http", "--db", "--res", "--gia-support", "--config"):
        assert flag in out.stdout


def test_flags_override_env_override_toml(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    for key in [k for k in os.environ if k.startswith("SCOUTMAP_")]:
        monkeypatch.delenv(key)
    toml = tmp_path / "fusion.toml"
    toml.write_text('res = 0.5\nhttp = "127.0.0.1:9001"\ndb = "from-toml.sqlite"\ngia_support = "stance"\n')
    monkeypatch.setenv("SCOUTMAP_HTTP", "127.0.0.1:9002")
    monkeypatch.setenv("SCOUTMAP_DB", "from-env.sqlite")
    args = build_parser().parse_args(["--config", str(toml), "--db", "from-flag.sqlite",
                                      "--listen", "tcp/127.0.0.1:1", "--listen", "tcp/127.0.0.1:2"])
    s = settings_from_args(args)
    assert s.db == Path("from-flag.sqlite")  # flag > env
    assert s.http == "127.0.0.1:9002"  # env > toml
    assert (s.res_m, s.gia_support) == (0.5, "stance")  # toml (old key "res") > default
    assert s.listen == ["tcp/127.0.0.1:1", "tcp/127.0.0.1:2"]


@pytest.mark.parametrize("argv", [["--http", "nonsense"], ["--res", "-1"], ["--config", "/no/such.toml"],
                                  ["--log-level", "loud"]])
def test_bad_options_exit_2_with_a_message(argv: list[str], capsys: pytest.CaptureFixture[str],
                                           monkeypatch: pytest.MonkeyPatch) -> None:
    for key in [k for k in os.environ if k.startswith("SCOUTMAP_")]:
        monkeypatch.delenv(key)
    assert main(argv) == 2
    assert "fusion-server:" in capsys.readouterr().err


def _wait_health(url: str, proc: subprocess.Popen[bytes], timeout_s: float) -> dict[str, object]:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        assert proc.poll() is None, proc.communicate()[1].decode(errors="replace")[-3000:]
        try:
            r = httpx.get(url, timeout=1.0)
            if r.status_code == 200:
                return dict(r.json())
        except httpx.HTTPError:
            pass
        time.sleep(0.2)
    raise AssertionError(f"{url} did not answer within {timeout_s} s")


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_server_process_answers_health_and_exits_0_on_signal(tmp_path: Path, sig: signal.Signals) -> None:
    zport, hport = _free_port(), _free_port()
    proc = subprocess.Popen(
        [str(SCRIPT), "--listen", f"tcp/127.0.0.1:{zport}", "--http", f"127.0.0.1:{hport}",
         "--db", str(tmp_path / "store.sqlite")],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=_env(), cwd=tmp_path,
    )
    try:
        health = _wait_health(f"http://127.0.0.1:{hport}/api/v1/health", proc, timeout_s=60)
        assert health["status"] == "ok"
        assert httpx.get(f"http://127.0.0.1:{hport}/metrics", timeout=5).status_code == 200
        proc.send_signal(sig)
        t0 = time.monotonic()
        _, err = proc.communicate(timeout=15)
        assert proc.returncode == 0, err.decode(errors="replace")[-3000:]
        assert time.monotonic() - t0 < 10
        assert (tmp_path / "store.sqlite").exists()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()


def test_busy_http_port_fails_fast(tmp_path: Path) -> None:
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        out = subprocess.run(
            [str(SCRIPT), "--listen", f"tcp/127.0.0.1:{_free_port()}", "--http", f"127.0.0.1:{port}",
             "--db", str(tmp_path / "s.sqlite")], capture_output=True, text=True, timeout=60, env=_env())
    assert out.returncode == 3
    assert "cannot listen" in out.stderr


# ---- flags and environment names generated from FusionSettings ------------------------------------------

OLD_FLAGS: list[tuple[list[str], str, object]] = [
    (["--listen", "tcp/127.0.0.1:1", "--listen", "tcp/127.0.0.1:2"], "listen", ["tcp/127.0.0.1:1", "tcp/127.0.0.1:2"]),
    (["--connect", "tcp/127.0.0.1:3"], "connect", ["tcp/127.0.0.1:3"]),
    (["--mode", "peer"], "mode", "peer"),
    (["--http", "127.0.0.1:9"], "http", "127.0.0.1:9"),
    (["--db", "x.sqlite"], "db", Path("x.sqlite")),
    (["--res", "0.5"], "res_m", 0.5),
    (["--gia-support", "stance"], "gia_support", "stance"),
    (["--log-level", "debug"], "log_level", "DEBUG"),
]
"""Every flag fusion-server had before its parser was generated."""

OLD_ENV: list[tuple[str, str, str, object]] = [
    ("SCOUTMAP_LISTEN", "tcp/127.0.0.1:1,tcp/127.0.0.1:2", "listen", ["tcp/127.0.0.1:1", "tcp/127.0.0.1:2"]),
    ("SCOUTMAP_CONNECT", '["tcp/127.0.0.1:3"]', "connect", ["tcp/127.0.0.1:3"]),
    ("SCOUTMAP_MODE", "client", "mode", "client"), ("SCOUTMAP_HTTP", "127.0.0.1:9", "http", "127.0.0.1:9"),
    ("SCOUTMAP_DB", "x.sqlite", "db", Path("x.sqlite")), ("SCOUTMAP_RES", "0.5", "res_m", 0.5),
    ("SCOUTMAP_GIA_SUPPORT", "stance", "gia_support", "stance"),
    ("SCOUTMAP_INGEST_QUEUE", "1024", "ingest_queue", 1024), ("SCOUTMAP_INGEST_BATCH", "16", "ingest_batch", 16),
    ("SCOUTMAP_COMMIT_INTERVAL_S", "0.5", "commit_interval_s", 0.5),
    ("SCOUTMAP_RESYNC_TIMEOUT_S", "3", "resync_timeout_s", 3.0),
    ("SCOUTMAP_RESYNC_MIN_INTERVAL_S", "1", "resync_min_interval_s", 1.0),
    ("SCOUTMAP_RESYNC_WORKERS", "4", "resync_workers", 4), ("SCOUTMAP_RESYNC_QUEUE", "64", "resync_queue", 64),
    ("SCOUTMAP_TRAIL_LEN", "10", "trail_len", 10), ("SCOUTMAP_TRAIL_MIN_DIST_M", "2", "trail_min_dist_m", 2.0),
    ("SCOUTMAP_TRAIL_MIN_DT_S", "3", "trail_min_dt_s", 3.0),
    ("SCOUTMAP_DEAD_LETTER_KEEP", "5", "dead_letter_keep", 5),
    ("SCOUTMAP_DEAD_LETTER_HEAD_BYTES", "8", "dead_letter_head_bytes", 8),
    ("SCOUTMAP_STOP_TIMEOUT_S", "2", "stop_timeout_s", 2.0), ("SCOUTMAP_LOG_LEVEL", "debug", "log_level", "DEBUG"),
]
"""Every ``SCOUTMAP_*`` name fusion-server read before the redesign (``SCOUTMAP_RES`` now names ``res_m``)."""


@pytest.fixture
def no_env(monkeypatch: pytest.MonkeyPatch) -> pytest.MonkeyPatch:
    for key in [k for k in os.environ if k.startswith("SCOUTMAP_")]:
        monkeypatch.delenv(key)
    return monkeypatch


@pytest.mark.parametrize(("argv", "field", "expected"), OLD_FLAGS, ids=[a[0] for a, _, _ in OLD_FLAGS])
def test_every_old_flag_still_sets_its_field(argv: list[str], field: str, expected: object,
                                             no_env: pytest.MonkeyPatch) -> None:
    assert getattr(settings_from_args(build_parser().parse_args(argv)), field) == expected
    assert getattr(FusionSettings(), field) != expected


@pytest.mark.parametrize(("name", "raw", "field", "expected"), OLD_ENV, ids=[e[0] for e in OLD_ENV])
def test_every_old_environment_name_still_sets_its_field(name: str, raw: str, field: str, expected: object,
                                                         no_env: pytest.MonkeyPatch) -> None:
    no_env.setenv(name, raw)
    assert getattr(load_settings(), field) == expected
    assert name in env_names(FusionSettings, field)


def test_help_lists_every_settings_field() -> None:
    text = build_parser().format_help()
    for path, _ in field_paths(FusionSettings):
        assert flag_name(path) in re.findall(r"--[\w.-]+", text) and env_names(FusionSettings, path)[0] in text, path


def test_a_bad_value_from_the_environment_exits_2_naming_the_field(no_env: pytest.MonkeyPatch,
                                                                   capsys: pytest.CaptureFixture[str]) -> None:
    no_env.setenv("SCOUTMAP_RESYNC_WORKERS", "99")
    assert main([]) == 2
    assert "fusion-server: resync_workers" in capsys.readouterr().err


@pytest.mark.parametrize(("http", "listen", "auth", "warns"), [
    ("127.0.0.1:8000", ["tcp/127.0.0.1:7447"], None, False),
    ("localhost:8000", ["tcp/[::1]:7447"], None, False),
    ("0.0.0.0:8000", ["tcp/127.0.0.1:7447"], None, True),
    ("127.0.0.1:8000", ["tcp/10.0.0.5:7447"], None, True),
    ("0.0.0.0:8000", ["tcp/0.0.0.0:7447"], "auth.toml", False),
])
def test_an_open_server_beyond_loopback_is_warned_about(http: str, listen: list[str], auth: str | None,
                                                        warns: bool, caplog: pytest.LogCaptureFixture) -> None:
    settings = FusionSettings(http=http, listen=listen, auth=auth)
    with caplog.at_level("WARNING"):
        assert warn_if_open_beyond_loopback(settings) is warns
    assert ("no --auth" in caplog.text) is warns
