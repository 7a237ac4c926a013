"""Where operator overrides live and which replica plans: a tiny protocol and its in-memory form.

With one server the :class:`MemoryTaskStore` is all there is. With several replicas on one PostgreSQL,
the store implements the same four methods (overrides in a table, so any replica serves them; the planner
lock an advisory lock, so one replica plans at a time); the exploration service only sees this protocol.
"""

from __future__ import annotations

import threading
from typing import Protocol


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
