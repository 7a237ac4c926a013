"""The store thread: group commits, and what happens while the database is away.

Every ``interval_s`` it asks ``collect()`` (which copies under the registry lock) for what changed and
writes it in one transaction. A failed commit (database unreachable, disk full, a lock held too long)
keeps its rows: they are merged into the next attempt (one blob per contribution, the highest seq),
so nothing the in-memory map holds is lost, and the next attempts back off from ``interval_s``
doubling up to ``retry_max_s`` so a dead server is not hammered. A store that could not even be opened
is opened again by the next attempt. ``stop()`` runs a final commit.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from pathlib import Path

from fusion_server.store.base import PendingWrites, StoreBackend
from fusion_server.store.engines import open_store

StoreFactory = Callable[[], StoreBackend]
CommitHook = Callable[[int, float], None]
WrittenHook = Callable[[PendingWrites], None]


class StoreWriter:
    """The store thread (see the module docstring). ``store`` is a path, a ``postgresql://`` URL or a
    factory of :class:`StoreBackend` (tests inject failing ones)."""

    def __init__(self, store: Path | str | StoreFactory, collect: Callable[[], PendingWrites], interval_s: float,
                 on_commit: CommitHook, on_error: Callable[[Exception], None],
                 dead_letter_keep: int = 1000, retry_max_s: float = 5.0,
                 on_written: WrittenHook | None = None) -> None:
        if callable(store):
            self._factory: StoreFactory = store
        else:
            target = store
            self._factory = lambda: open_store(target, dead_letter_keep)
        self._collect = collect
        self._interval_s = interval_s
        self._retry_max_s = max(retry_max_s, interval_s)
        self._on_commit = on_commit
        self._on_error = on_error
        self._on_written = on_written
        self._keep = dead_letter_keep
        self._stop = threading.Event()
        self._flush = threading.Event()
        self._flushed = threading.Condition()
        self._commits = 0
        self._retry: PendingWrites | None = None
        self._store: StoreBackend | None = None
        self.failures = 0
        """Consecutive failed attempts (0 while the store is healthy)."""
        self.last_error: str | None = None
        self._thread = threading.Thread(target=self._run, name="fusion-store", daemon=True)

    @property
    def healthy(self) -> bool:
        return self.failures == 0

    @property
    def pending_rows(self) -> int:
        """Contributions held for the next attempt after a failure."""
        retry = self._retry
        return len(retry.contributions) if retry is not None else 0

    def start(self) -> None:
        self._thread.start()

    def flush(self, timeout_s: float = 5.0) -> bool:
        """Ask for a commit now and wait for the attempt (tests, graceful stop); True when one ran."""
        with self._flushed:
            target = self._commits + 1
            self._flush.set()
            return self._flushed.wait_for(lambda: self._commits >= target or not self._thread.is_alive(),
                                          timeout_s)

    def stop(self, timeout_s: float = 5.0) -> None:
        self._stop.set()
        self._flush.set()
        self._thread.join(timeout_s)

    def _wait_s(self) -> float:
        if self.failures == 0:
            return self._interval_s
        return min(self._interval_s * 2.0 ** self.failures, self._retry_max_s)

    def _run(self) -> None:
        try:
            while True:
                stopping = self._stop.is_set()
                self._commit()
                if stopping:
                    return
                self._flush.wait(self._wait_s())
                self._flush.clear()
        finally:
            if self._store is not None:
                self._store.close()

    def _commit(self) -> None:
        pending: PendingWrites | None = None
        try:
            pending = self._collect()
            if self._retry is not None:
                pending = self._retry.extended(pending)
                del pending.dead_letters[:-self._keep]  # the store keeps no more than these either
                self._retry = None
            if pending:
                if self._store is None:
                    self._store = self._factory()
                t0 = time.perf_counter()
                written = self._store.write(pending)
                self._on_commit(written, time.perf_counter() - t0)
                if self._on_written is not None:
                    self._on_written(pending)
            self.failures, self.last_error = 0, None
        except Exception as err:  # the next attempt retries what this one could not write
            self._retry = pending
            self.failures += 1
            self.last_error = str(err)
            self._on_error(err)
        with self._flushed:
            self._commits += 1
            self._flushed.notify_all()
