"""Pickup of other replicas' commits: a thread that polls :meth:`StoreBackend.changes_since`.

Why polling and not LISTEN/NOTIFY: a notification is lost while the listener's connection is down,
so a poll of the ``rev`` cursor would be needed anyway after every outage; polling alone (every
``poll_s``, 2 s by default) is one indexed query, and the agents' own deltas reach every replica
directly, so the pickup only closes what one replica missed. A failed poll is counted and retried at
the next period; the cursor only moves past rows the callback took.
"""

from __future__ import annotations

import threading
from collections.abc import Callable

from fusion_server.store.base import StoreBackend, StoredRow

BATCH_ROWS = 500
"""Rows read per query (a full tile's blob is ~133 KiB: at most ~65 MiB a query)."""


class StorePoller:
    """Calls ``on_rows(rows)`` with every batch of contributions other writers committed after
    ``cursor``; ``on_error(err)`` for a failed poll."""

    def __init__(self, factory: Callable[[], StoreBackend], cursor: int, poll_s: float,
                 on_rows: Callable[[list[StoredRow]], object], on_error: Callable[[Exception], None]) -> None:
        self._factory = factory
        self.cursor = cursor
        self._poll_s = poll_s
        self._on_rows = on_rows
        self._on_error = on_error
        self._store: StoreBackend | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="fusion-store-poll", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self, timeout_s: float = 5.0) -> None:
        self._stop.set()
        self._thread.join(timeout_s)

    def poll(self) -> int:
        """One round: every batch up to the newest commit; the number of rows handed over."""
        if self._store is None:
            self._store = self._factory()
        count = 0
        while True:
            rows, cursor = self._store.changes_since(self.cursor, BATCH_ROWS)
            if rows:
                self._on_rows(rows)
                count += len(rows)
            moved = cursor != self.cursor
            self.cursor = cursor
            if not moved:
                return count

    def _run(self) -> None:
        try:
            while not self._stop.wait(self._poll_s):
                try:
                    self.poll()
                except Exception as err:  # counted by the caller; the next period tries again
                    self._on_error(err)
        finally:
            if self._store is not None:
                self._store.close()
