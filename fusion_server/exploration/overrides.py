"""Where operator overrides live and which replica plans: a tiny protocol and its in-memory form.

With one server the :class:`MemoryTaskStore` is all there is. With several replicas on one PostgreSQL,
the store implements the same four methods (overrides in a table, so any replica serves them; the planner
lock an advisory lock, so one replica plans at a time); the exploration service only sees this protocol.
:class:`ServiceTaskStore` is what the fusion service hands it: the service's open store, or memory.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Protocol

from fusion_server.errors import StoreError


class TaskStore(Protocol):
    """Operator overrides per (mission, agent) and the planner lock."""

    def planner_lock(self, mission: str) -> bool:
        """True when this process may plan ``mission`` now (it holds, or just took, the lock)."""
        ...

    def save_task_override(self, mission: str, agent: str, x_m: float, y_m: float, t: float) -> None:
        """Send ``agent`` to ``(x_m, y_m)``; ``t`` is the wall time of the request (s)."""
        ...

    def clear_task_override(self, mission: str, agent: str) -> None:
        """Remove ``agent``'s override (nothing when it has none)."""
        ...

    def task_overrides(self, mission: str) -> dict[str, tuple[float, float]]:
        """Every override of ``mission``: agent → target (m)."""
        ...


class MemoryTaskStore:
    """:class:`TaskStore` in memory, for a single server: the planner lock is always free."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._overrides: dict[str, dict[str, tuple[float, float]]] = {}

    def planner_lock(self, mission: str) -> bool:
        return True

    def save_task_override(self, mission: str, agent: str, x_m: float, y_m: float, t: float) -> None:
        with self._lock:
            self._overrides.setdefault(mission, {})[agent] = (float(x_m), float(y_m))

    def clear_task_override(self, mission: str, agent: str) -> None:
        with self._lock:
            self._overrides.get(mission, {}).pop(agent, None)

    def task_overrides(self, mission: str) -> dict[str, tuple[float, float]]:
        with self._lock:
            return dict(self._overrides.get(mission, {}))


class ServiceTaskStore:
    """:class:`TaskStore` over the fusion service's store connection while it is open (``current()``),
    its own :class:`MemoryTaskStore` while there is none (a service not started, in tests).

    Reads the planner makes on every step survive a failing database: ``task_overrides`` answers what it
    last read, ``planner_lock`` answers False (plan nothing rather than twice). Writes raise, so an
    operator's PUT gets the store's error (503) instead of a silent loss.
    """

    def __init__(self, current: Callable[[], TaskStore | None]) -> None:
        self._current = current
        self._memory = MemoryTaskStore()
        self._last: dict[str, dict[str, tuple[float, float]]] = {}

    def _store(self) -> TaskStore:
        store = self._current()
        return self._memory if store is None else store

    def planner_lock(self, mission: str) -> bool:
        try:
            return self._store().planner_lock(mission)
        except StoreError:
            return False

    def save_task_override(self, mission: str, agent: str, x_m: float, y_m: float, t: float) -> None:
        self._store().save_task_override(mission, agent, x_m, y_m, t)

    def clear_task_override(self, mission: str, agent: str) -> None:
        self._store().clear_task_override(mission, agent)

    def task_overrides(self, mission: str) -> dict[str, tuple[float, float]]:
        try:
            got = self._store().task_overrides(mission)
        except StoreError:
            return dict(self._last.get(mission, {}))
        self._last[mission] = dict(got)
        return got
