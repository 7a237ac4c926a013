"""What the benchmarks share (they run as scripts, ``python bench/NAME.py``: this folder is on the path)."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any


def pin_one_core() -> bool:
    """Restrict the process to one core (Linux), so the figure is a per-core rate."""
    if hasattr(os, "sched_setaffinity"):
        try:
            os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
            return True
        except OSError:
            return False
    return False


def free_port() -> int:
    """A TCP port free on the loopback interface (for the servers a bench starts)."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def rss_bytes(pid: int) -> int:
    """Resident memory of a process (Linux ``/proc``), 0 when unknown."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 0


def start_server(db: str, log_dir: Path, *extra: str) -> tuple[subprocess.Popen[bytes], str, str]:
    """A ``fusion-server`` process on free ports (its stderr in ``log_dir``); returns it, its base URL
    and its Zenoh endpoint once it answers ``/api/v1/health`` (it loads its store before that)."""
    import httpx

    port = free_port()
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    cmd = [sys.executable, "-m", "fusion_server.cli", "--db", db, "--http", f"127.0.0.1:{port}",
           "--listen", endpoint, "--log-level", "warning", *extra]
    log_path = log_dir / f"server-{port}.log"
    with open(log_path, "wb") as log:  # the child keeps its own copy of the descriptor
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=log)
    base = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 600
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"fusion-server exited with {proc.returncode}: see {log_path}")
        try:
            if httpx.get(f"{base}/api/v1/health", timeout=2.0).status_code == 200:
                return proc, base, endpoint
        except httpx.HTTPError:
            pass
        time.sleep(0.2)
    proc.kill()
    raise RuntimeError(f"fusion-server did not answer: see {log_path}")


def stop_server(proc: subprocess.Popen[bytes]) -> None:
    """SIGTERM (the server flushes its store and exits), SIGKILL after 30 s."""
    proc.terminate()
    try:
        proc.wait(30)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(10)


def percentiles_ms(seconds: Sequence[float], *qs: float) -> dict[str, float]:
    """``{"p50_ms": ..., ...}`` of latencies given in seconds (empty: no keys)."""
    import numpy as np

    if not len(seconds):
        return {}
    ms = np.asarray(seconds, np.float64) * 1e3
    return {f"p{q:g}_ms": round(float(np.percentile(ms, q)), 2) for q in qs}


def postgres_cluster() -> Any:
    """A throwaway PostgreSQL cluster (``deploy/postgres.py``; ``start()`` gives its URL, ``stop()`` and
    ``remove()`` end it). ``deploy/`` is a folder beside the packages, not an installed package."""
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
    from deploy.postgres import PostgresCluster

    return PostgresCluster.temporary()
