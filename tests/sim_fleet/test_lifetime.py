"""A child started with ``die_with_parent_hook`` goes when its parent is SIGKILLed (no cleanup runs)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")

_PARENT = """
import subprocess, sys, time
from sim_fleet.fleet.lifetime import die_with_parent_hook
hook = die_with_parent_hook() if sys.argv[1] == "hook" else None
child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"], preexec_fn=hook)
print(child.pid, flush=True)
time.sleep(120)
"""


def _alive(pid: int) -> bool:
    """True while ``pid`` runs (a zombie awaiting its reaper counts as gone)."""
    try:
        with open(f"/proc/{pid}/stat") as stat:
            return stat.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def _child_after_parent_killed(mode: str) -> tuple[int, bool]:
    with subprocess.Popen([sys.executable, "-c", _PARENT, mode], stdout=subprocess.PIPE, text=True) as parent:
        assert parent.stdout is not None
        child_pid = int(parent.stdout.readline())
        parent.send_signal(signal.SIGKILL)
    deadline = time.monotonic() + 5.0
    while _alive(child_pid) and time.monotonic() < deadline:
        time.sleep(0.05)
    return child_pid, _alive(child_pid)


def test_child_dies_with_its_killed_parent() -> None:
    _, alive = _child_after_parent_killed("hook")
    assert not alive


def test_without_the_hook_the_child_outlives_its_parent() -> None:
    """The control: the test above can fail (an orphan survives a SIGKILLed parent)."""
    child_pid, alive = _child_after_parent_killed("none")
    try:
        assert alive
    finally:
        if alive:
            os.kill(child_pid, signal.SIGKILL)
