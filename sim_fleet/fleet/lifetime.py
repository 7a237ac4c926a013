"""Children that do not outlive the program that started them.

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
import sys
from collections.abc import Callable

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
