"""A throwaway PostgreSQL cluster in a folder: ``initdb`` + ``pg_ctl``, loopback only, trust auth.

PostgreSQL refuses to run as root, so when this process is root the cluster folder is handed to the
``postgres`` user and every server binary runs through ``runuser -u postgres``. On Debian the binaries
live in ``/usr/lib/postgresql/<version>/bin``, which is not always on PATH; :func:`find_bin_dir` looks
in both places.
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

INSTALL_HINT = "PostgreSQL's server is missing: apt-get install -y postgresql (needs initdb and pg_ctl)"
SERVICE_USER = "postgres"
DB_NAME = "scoutmap"


class PostgresUnavailable(RuntimeError):
    """No PostgreSQL server binaries on this machine (the message says how to install them)."""


def find_bin_dir() -> Path:
    """The folder holding ``initdb`` and ``pg_ctl``: PATH first, then the newest Debian version."""
    initdb = shutil.which("initdb")
    if initdb and shutil.which("pg_ctl"):
        return Path(os.path.realpath(initdb)).parent
    debian = sorted(Path("/usr/lib/postgresql").glob("*/bin/initdb"),
                    key=lambda p: int(p.parent.parent.name) if p.parent.parent.name.isdigit() else 0)
    if debian:
        return debian[-1].parent
    raise PostgresUnavailable(INSTALL_HINT)


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def _as_service_user(argv: list[str]) -> list[str]:
    """``argv`` run as the ``postgres`` user when this process is root, else unchanged."""
    if os.geteuid() != 0:
        return argv
    return ["runuser", "-u", SERVICE_USER, "--", *argv]


@dataclass
class PostgresCluster:
    """One cluster in ``root`` (created if missing) on ``port``; ``start``/``stop`` may repeat, which
    is how tests take the database away mid-run and bring it back with the same data."""

    root: Path
    port: int = field(default_factory=free_port)
    bin_dir: Path = field(default_factory=find_bin_dir)
    remove_at_exit: bool = False
    """Delete ``root`` when the ``with`` block ends (what :meth:`temporary` clusters do)."""

    @property
    def data_dir(self) -> Path:
        return self.root / "data"

    @property
    def socket_dir(self) -> Path:
        return self.root / "sock"

    @property
    def dsn(self) -> str:
        """The libpq URL of the mission database (what ``fusion-server --db`` takes)."""
        return f"postgresql://{SERVICE_USER}@127.0.0.1:{self.port}/{DB_NAME}"

    @classmethod
    def temporary(cls, prefix: str = "scoutmap-pg-") -> PostgresCluster:
        """A cluster in a new folder under the system temp dir, which the ``postgres`` user can reach
        (pytest's ``tmp_path`` sits under a root-only folder, so a cluster there would not start)."""
        return cls(Path(tempfile.mkdtemp(prefix=prefix)), remove_at_exit=True)

    def _run(self, tool: str, *args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
        argv = _as_service_user([str(self.bin_dir / tool), *args])
        done = subprocess.run(argv, check=False, capture_output=True, text=True, timeout=120)
        if check and done.returncode != 0:
            raise RuntimeError(f"{tool} failed ({done.returncode}): {done.stderr.strip() or done.stdout.strip()}")
        return done

    def init(self) -> None:
        """``initdb`` once (a folder that already holds a cluster is kept as it is)."""
        if (self.data_dir / "PG_VERSION").exists():
            return
        self.root.mkdir(parents=True, exist_ok=True)
        self.socket_dir.mkdir(exist_ok=True)
        if os.geteuid() == 0:
            shutil.chown(self.root, SERVICE_USER)
            shutil.chown(self.socket_dir, SERVICE_USER)
            self.root.chmod(0o700)
        self._run("initdb", "-D", str(self.data_dir), "-U", SERVICE_USER, "-A", "trust", "-E", "UTF8",
                  "--no-sync")

    def start(self) -> str:
        """Start the server (``initdb`` first if needed), create the database; return :attr:`dsn`."""
        self.init()
        options = (f"-p {self.port} -k {self.socket_dir} -c listen_addresses=127.0.0.1 "
                   "-c fsync=off -c max_connections=200")
        self._run("pg_ctl", "-D", str(self.data_dir), "-l", str(self.root / "server.log"), "-o", options,
                  "-w", "-t", "60", "start")
        exists = self._psql(f"SELECT 1 FROM pg_database WHERE datname = '{DB_NAME}'").strip() == "1"
        if not exists:
            self._psql(f"CREATE DATABASE {DB_NAME}")
        return self.dsn

    def _psql(self, sql: str) -> str:
        return self._run("psql", "-h", str(self.socket_dir), "-p", str(self.port), "-U", SERVICE_USER,
                         "-d", "postgres", "-tAc", sql).stdout

    def dsn_of(self, database: str) -> str:
        """The libpq URL of another database of this cluster."""
        return f"postgresql://{SERVICE_USER}@127.0.0.1:{self.port}/{database}"

    def create_database(self, database: str) -> str:
        """A new empty database (a lower-case identifier; tests take one each); its URL."""
        if not database.replace("_", "").isalnum() or database != database.lower():
            raise ValueError(f"database name {database!r} must be a lower-case identifier")
        self._psql(f"CREATE DATABASE {database}")
        return self.dsn_of(database)

    def stop(self, mode: str = "fast") -> None:
        """Stop the server (``fast``: roll back and disconnect; ``immediate``: like a crash)."""
        self._run("pg_ctl", "-D", str(self.data_dir), "-m", mode, "-w", "stop", check=False)

    def is_running(self) -> bool:
        return self._run("pg_ctl", "-D", str(self.data_dir), "status", check=False).returncode == 0

    def __enter__(self) -> PostgresCluster:
        self.start()
        return self

    def remove(self) -> None:
        """Delete the cluster folder (the server must be stopped)."""
        shutil.rmtree(self.root, ignore_errors=True)

    def __exit__(self, *exc: object) -> None:
        self.stop("immediate")
        if self.remove_at_exit:
            self.remove()
