"""Children that do not outlive the program that started them, and the start and stop of a fusion
server child (the demo's, the exploration bench's, the tests').

``sim-fleet demo`` starts the fusion server as a child process. When the demo ends normally it stops
the server itself, but a demo killed with SIGKILL (a test's timeout, the OOM killer, ``kill -9``) runs
no cleanup, and the server would keep the HTTP port and the Zenoh listener busy for whoever runs next.
Linux's ``PR_SET_PDEATHSIG`` asks the kernel to signal the child when its parent dies, which no
user-space cleanup can guarantee.
"""

from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from typing import Any

import httpx

_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def die_with_parent_hook(sig: signal.Signals = signal.SIGTERM) -> Callable[[], None] | None:
    """A ``preexec_fn`` for :class:`subprocess.Popen`: the child gets ``sig`` when its parent dies.

    Returns None off Linux (no such facility; the caller's own cleanup is all there is). The hook also
    closes the race where the parent dies between ``fork`` and ``prctl``: the child then exits at once.
    """
    if not sys.platform.startswith("linux"):
        return None
    parent_pid = os.getpid()

    def hook() -> None:
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.prctl(_PR_SET_PDEATHSIG, int(sig), 0, 0, 0) != 0:
            return  # prctl refused: run on, as without the hook
        if os.getppid() != parent_pid:
            os._exit(1)

    return hook


def wait_healthy(base: str, proc: subprocess.Popen[Any], timeout_s: float = 180.0) -> None:
    """Until ``base``/api/v1/health answers 200; RuntimeError if ``proc`` exits first or it never does."""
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


def stop_process(proc: subprocess.Popen[Any], timeout_s: float) -> None:
    """SIGINT (a server's graceful stop: its store flushed), then SIGKILL after ``timeout_s``; reaped."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
