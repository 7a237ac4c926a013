"""One child process of a deployment: started with its output in a log file, stopped politely, killed,
frozen or resumed by its own pid.

``make cluster`` and the integration tests run routers, fusion replicas and scouts as plain processes;
they all need the same few moves, and faults (SIGKILL, SIGSTOP) must hit exactly the process meant,
never a name pattern. Output goes to a file rather than a pipe, so a chatty child can never block on
a full pipe that nobody reads.
"""

from __future__ import annotations

import os
import signal
import subprocess
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path


class ProcessFailed(RuntimeError):
    """A child exited when it should have been running, or did not come up (the message quotes its log)."""


def log_tail(path: Path, chars: int = 3000) -> str:
    """The end of a log file (empty when it does not exist yet), for error messages."""
    try:
        return path.read_text(errors="replace")[-chars:]
    except FileNotFoundError:
        return ""


@dataclass
class ManagedProcess:
    """``argv`` run with ``env`` (None: this process's environment), stdout and stderr appended to
    ``log_path``. ``start`` may be called again after the process ended: a restart, with a new pid."""

    name: str
    argv: Sequence[str]
    log_path: Path
    env: Mapping[str, str] | None = None
    cwd: Path | None = None
    new_session: bool = False
    """Run in a session of its own, so a Ctrl-C at the terminal reaches only the parent, which then
    stops its children in order (``make cluster``)."""
    proc: subprocess.Popen[bytes] | None = field(default=None, init=False, repr=False)

    def start(self) -> ManagedProcess:
        if self.running:
            raise ProcessFailed(f"{self.name} is already running (pid {self.pid})")
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        with self.log_path.open("ab") as sink:
            self.proc = subprocess.Popen(list(self.argv), stdout=sink, stderr=subprocess.STDOUT,
                                         env=dict(self.env) if self.env is not None else None, cwd=self.cwd,
                                         stdin=subprocess.DEVNULL, start_new_session=self.new_session)
        return self

    @property
    def pid(self) -> int:
        if self.proc is None:
            raise ProcessFailed(f"{self.name} was never started")
        return self.proc.pid

    @property
    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    @property
    def returncode(self) -> int | None:
        return None if self.proc is None else self.proc.poll()

    def check_running(self) -> None:
        """Raise :class:`ProcessFailed` with the log's tail when the process has exited."""
        if not self.running:
            raise ProcessFailed(f"{self.name} exited with code {self.returncode}:\n{log_tail(self.log_path)}")

    def send(self, sig: signal.Signals) -> None:
        """Send ``sig`` to this process only (its pid, never a pattern)."""
        if self.running:
            os.kill(self.pid, sig)

    def freeze(self) -> None:
        """SIGSTOP: the process keeps its sockets but runs nothing, like a stalled host."""
        self.send(signal.SIGSTOP)

    def resume(self) -> None:
        self.send(signal.SIGCONT)

    def wait(self, timeout_s: float) -> int:
        """Wait for the exit; its code (raises ``subprocess.TimeoutExpired`` after ``timeout_s``)."""
        if self.proc is None:
            raise ProcessFailed(f"{self.name} was never started")
        return self.proc.wait(timeout_s)

    def stop(self, timeout_s: float = 15.0, sig: signal.Signals = signal.SIGTERM) -> int | None:
        """``sig`` (a resumed process first, so a frozen one can act on it), then SIGKILL after
        ``timeout_s``; the exit code, None when never started."""
        if self.proc is None:
            return None
        if self.running:
            self.resume()
            self.proc.send_signal(sig)
            try:
                return self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                pass
        return self.kill()

    def kill(self) -> int | None:
        """SIGKILL, without warning (a crash); the exit code."""
        if self.proc is None:
            return None
        if self.proc.poll() is None:
            self.proc.kill()
        return self.proc.wait(30)
