"""The ingest thread: drain its inputs in batches and hand each to the batch processor.

Deltas, the bulk of the input, come from a *delta source* (:meth:`Ingest.set_delta_source`): the Zenoh
side hands over a function that empties the delta subscriber's bounded ring channel (Zenoh drops the
oldest sample when it is full: a gap the resync heals, where a stalled receive path would make the
router close our transport, which is far worse). The ingest thread pulls from it in bulk, so no
Python callback thread competes with it for the GIL per delta. Everything else (statuses, liveliness,
and deltas offered directly, e.g. by tests) goes through the bounded inbox: :meth:`Ingest.offer` is a
non-blocking append that drops and counts when full; resync replies come from our own worker threads
and may wait a little for room (:meth:`Ingest.put_reply`). Each round takes the inbox first, then the
delta source, so a status is looked at after the deltas that arrived before it.

What one batch does (decode, validate, merge, notify) is :mod:`fusion_server.ingest_batch`; an
:class:`Ingest` is a :class:`~fusion_server.ingest_batch.BatchProcessor` with the inbox and the thread.
"""

from __future__ import annotations

import gc
import threading
import time
from collections import deque
from collections.abc import Callable

from fusion_server.ingest_batch import BatchOutcome, BatchProcessor, Item, PublishUpdates, ResyncRequest, log
from fusion_server.registry import Registry
from fusion_server.settings import FusionSettings

__all__ = ["BatchOutcome", "DeltaSource", "Inbox", "Ingest", "Item", "PublishUpdates", "ResyncRequest"]

_STOP = ("stop", "", b"")
DeltaSource = Callable[[int], list[Item]]
"""``drain(max_items)``: up to ``max_items`` queued ``("delta", key, payload)`` items, at once."""
_POLL_MIN_S = 0.0005
_POLL_MAX_S = 0.005
"""While idle the ingest thread polls the delta source with a backoff between these waits (any inbox
item wakes it at once): a few hundred cheap wake-ups a second at most, and at most 5 ms added latency."""


_heap_frozen = False


def _freeze_startup_heap() -> None:
    """Once per process, move every object alive at the first ingest start (modules, numba's and
    pydantic's machinery: some 180 000 containers) out of the cyclic collector's reach (``gc.freeze``).
    A batch allocates tens of thousands of tuples, which runs full collections now and then; each one
    walked that whole startup heap while holding the GIL, 50-110 ms, a tenth of a second's ingest.
    Once only: objects of a later start may die (tests start many services) and must stay collectable."""
    global _heap_frozen
    if not _heap_frozen:
        _heap_frozen = True
        gc.freeze()


class Inbox:
    """The bounded FIFO between Zenoh's callback threads and the ingest thread.

    A deque (``append`` and ``popleft`` are atomic under the GIL) and an Event that wakes the
    consumer: well under a µs per message on the callback thread, where ``queue.Queue``'s lock and
    condition cost several (and the callback thread shares the GIL with the ingest). The bound is
    approximate by at most the number of concurrent producers.
    """

    def __init__(self, maxsize: int) -> None:
        self.maxsize = maxsize
        self._items: deque[Item] = deque()
        self._ready = threading.Event()

    def put_nowait(self, item: Item) -> bool:
        if len(self._items) >= self.maxsize:
            return False
        self._items.append(item)
        if not self._ready.is_set():
            self._ready.set()
        return True

    def put(self, item: Item, timeout_s: float) -> bool:
        """Append, waiting up to ``timeout_s`` for room."""
        deadline = time.monotonic() + timeout_s
        while not self.put_nowait(item):
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.001)
        return True

    def take(self, max_items: int, timeout_s: float) -> list[Item]:
        """Up to ``max_items`` in arrival order, waiting up to ``timeout_s`` for the first."""
        items = self._items
        if not items and timeout_s > 0:
            self.wait(timeout_s)
        popleft = items.popleft
        return [popleft() for _ in range(min(len(items), max_items))]

    def wait(self, timeout_s: float) -> None:
        """Until an item arrives (or :meth:`wake`), at most ``timeout_s``."""
        if not self._items:
            self._ready.clear()
            if not self._items:  # a producer that appended before the clear is seen here, one after it sets
                self._ready.wait(timeout_s)

    def wake(self) -> None:
        """End a :meth:`wait` early (the delta source changed)."""
        self._ready.set()

    def qsize(self) -> int:
        return len(self._items)

    def empty(self) -> bool:
        return not self._items


class Ingest(BatchProcessor):
    """The bounded queue and the thread that drains it (see the module docstring)."""

    def __init__(self, registry: Registry, settings: FusionSettings,
                 publish_updates: PublishUpdates | None = None, request_resync: ResyncRequest | None = None
                 ) -> None:
        super().__init__(registry, settings, publish_updates, request_resync)
        self.queue = Inbox(settings.ingest_queue)
        self._thread: threading.Thread | None = None
        self.idle = threading.Event()
        """Set while the queue is empty and no batch is running (tests wait for it)."""
        self.idle.set()
        self._source: DeltaSource | None = None
        self._source_lock = threading.Lock()
        """Held while the delta source is drained (so a detach cannot reorder deltas)."""
        self._idle_rounds = 0
        """Rounds that found nothing to do (:meth:`wait_idle` waits for two that began after it)."""
        self._idle_cond = threading.Condition()

    def set_delta_source(self, source: DeltaSource | None) -> None:
        """Pull deltas from ``source`` (None detaches it). On detach, what it still holds moves to the
        inbox, behind anything the ingest thread already took (so seq order holds)."""
        with self._source_lock:
            old, self._source = self._source, source
            if old is not None and source is None:
                for item in old(self.settings.ingest_queue):
                    if not self.queue.put(item, 0.5):
                        self.registry.counters["queue_dropped"] += 1
                        self.registry.counters["queue_dropped_delta"] += 1
        self._wake()

    def _wake(self) -> None:
        if self.idle.is_set():
            self.idle.clear()
        self.queue.wake()

    # ---- producers ----------------------------------------------------------------------------

    def offer(self, kind: str, key: str, payload: bytes) -> bool:
        """Non-blocking enqueue from a Zenoh callback; False (counted) when the inbox is full."""
        if self.idle.is_set():
            self.idle.clear()
        if self.queue.put_nowait((kind, key, payload)):
            return True
        self.registry.counters["queue_dropped"] += 1
        self.registry.counters[f"queue_dropped_{kind}"] += 1
        return False

    def put_reply(self, key: str, payload: bytes, timeout_s: float = 1.0) -> bool:
        """Enqueue a resync reply, waiting up to ``timeout_s`` for room."""
        self.idle.clear()
        if self.queue.put(("state", key, payload), timeout_s):
            return True
        self.registry.counters["queue_dropped"] += 1
        self.registry.counters["queue_dropped_state"] += 1
        return False

    # ---- thread -------------------------------------------------------------------------------

    def start(self) -> None:
        """Start the thread, once the compiled decode and merge are loaded (so that the first delta
        does not wait for them; the time is logged and counted as ``ingest_jit_warm_ms``)."""
        from fusion_server import kernels  # numba (seconds to import): only once there is an ingest to run

        warm_s = kernels.warm()
        _freeze_startup_heap()
        self.registry.counters["ingest_jit_warm_ms"] += int(1000 * warm_s)
        log.info("compiled decode and merge ready in %.2f s", warm_s)
        self._thread = threading.Thread(target=self._run, name="fusion-ingest", daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float = 5.0) -> None:
        """Process what is queued, then end the thread."""
        if self._thread is None:
            return
        self.queue.put(_STOP, timeout_s)
        self._thread.join(timeout_s)
        self._thread = None

    @property
    def thread_id(self) -> int | None:
        """The ingest thread's ident (for per-thread CPU clocks), None when not running."""
        return self._thread.ident if self._thread is not None else None

    def wait_idle(self, timeout_s: float) -> bool:
        """True once everything queued before this call is merged (or False after the timeout).

        With a delta source attached, that is two rounds of the ingest thread that found nothing to
        do: the second one began after this call, so it saw whatever the source held at the call
        (the source cannot be peeked). Without one, the inbox being empty and no batch running."""
        deadline = time.monotonic() + timeout_s
        if self._thread is not None and self._source is not None:
            with self._idle_cond:
                target = self._idle_rounds + 2
                return self._idle_cond.wait_for(lambda: self._idle_rounds >= target or self._thread is None,
                                                timeout_s)
        while time.monotonic() < deadline:
            if self.idle.wait(max(0.0, deadline - time.monotonic())) and self.queue.empty():
                return True
            time.sleep(0.005)
        return False

    def _take(self, batch_max: int) -> list[Item]:
        """The inbox's items, then the delta source's, up to ``batch_max`` (the inbox may exceed it by
        what fits; a STOP is always taken)."""
        items = self.queue.take(batch_max, 0.0)
        room = batch_max - len(items)
        if room > 0 and self._source is not None:
            with self._source_lock:
                source = self._source
                if source is not None:
                    items.extend(source(room))
        return items

    def _run(self) -> None:
        batch_max = self.settings.ingest_batch
        wait_s = _POLL_MIN_S
        while True:
            items = self._take(batch_max)
            if not items:
                if self.queue.empty():
                    self.idle.set()
                with self._idle_cond:
                    self._idle_rounds += 1
                    self._idle_cond.notify_all()
                self.queue.wait(wait_s if self._source is not None else 0.2)
                wait_s = min(2 * wait_s, _POLL_MAX_S)
                continue
            wait_s = _POLL_MIN_S
            if self.idle.is_set():
                self.idle.clear()
            stop = _STOP in items
            try:
                self.process([item for item in items if item is not _STOP] if stop else items)
            except Exception:  # a bug must not end the ingest: count, log, go on
                self.registry.counters["ingest_errors"] += 1
                log.exception("ingest batch failed")
            if stop:
                self.idle.set()
                with self._idle_cond:
                    self._idle_rounds += 1
                    self._idle_cond.notify_all()
                return
