"""Every mission's fused map behind one lock, the counters, the dead letters and the event listeners.

The REST app reads through this object (``with registry.lock: registry.mission(m).fused_tile(...)``);
the ingest thread is its only writer. Listeners are called from the ingest thread after each merge batch
and per agent status, *outside* the lock, and must not block (hand the event to an asyncio loop with
``loop.call_soon_threadsafe``). A listener that raises is counted and otherwise ignored.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter, deque
from collections.abc import Callable
from typing import Any

from fusion_server.fused_map import AgentInfo, ApplyResult, MissionMap
from schemas.limits import GiaSupport

__all__ = ["AgentInfo", "ApplyResult", "MissionMap", "Registry"]

log = logging.getLogger(__name__)
Listener = Callable[[dict[str, Any]], None]


class Registry:
    """Missions by id, counters, dead letters, listeners (see the module docstring)."""

    def __init__(self, default_res_m: float = 0.25, default_gia_support: GiaSupport = "stride",
                 trail_len: int = 2000, dead_letter_keep: int = 1000) -> None:
        self.lock = threading.RLock()
        self.missions: dict[str, MissionMap] = {}
        self.counters: Counter[str] = Counter()
        self.default_res_m = float(default_res_m)
        self.default_gia_support = default_gia_support
        self.trail_len = trail_len
        self._listeners: list[Listener] = []
        self._dead: deque[dict[str, Any]] = deque(maxlen=dead_letter_keep)
        self._online: dict[tuple[str, str], bool] = {}

    # ---- missions -----------------------------------------------------------------------------

    def mission(self, m: str) -> MissionMap | None:
        return self.missions.get(m)

    def create_mission(self, m: str, res_m: float | None = None, gia_support: GiaSupport | None = None) -> MissionMap:
        """The mission ``m``, created with the defaults (or the given res/policy) when new."""
        with self.lock:
            mm = self.missions.get(m)
            if mm is None:
                mm = MissionMap(m, self.default_res_m if res_m is None else res_m,
                                gia_support or self.default_gia_support, trail_len=self.trail_len)
                self.missions[m] = mm
                for (mission, agent), online in self._online.items():
                    if mission == m:
                        mm.agent(agent).online = online
                self.counters["missions_created"] += 1
            return mm

    def remove_mission(self, m: str) -> MissionMap | None:
        """Forget mission ``m`` (``DELETE /api/v1/missions/{m}``); the map it had, None when unknown. A
        later delta for ``m`` creates it anew, like any new mission."""
        with self.lock:
            mm = self.missions.pop(m, None)
            if mm is not None:
                self.counters["missions_deleted"] += 1
            return mm

    # ---- presence -----------------------------------------------------------------------------

    def set_online(self, m: str, agent: str, online: bool) -> None:
        """Liveliness: remembered for missions that do not exist yet."""
        with self.lock:
            self._online[(m, agent)] = online
            mm = self.missions.get(m)
            if mm is not None:
                info = mm.agent(agent)
                info.online = online
                if online:
                    info.last_seen = time.time()

    def is_online(self, m: str, agent: str) -> bool:
        with self.lock:
            return self._online.get((m, agent), False)

    # ---- events -------------------------------------------------------------------------------

    def add_listener(self, fn: Listener) -> None:
        with self.lock:
            self._listeners.append(fn)

    def remove_listener(self, fn: Listener) -> None:
        with self.lock:
            if fn in self._listeners:
                self._listeners.remove(fn)

    def notify(self, event: dict[str, Any]) -> None:
        """Call every listener with ``event`` (from the ingest thread, outside the lock)."""
        with self.lock:
            listeners = list(self._listeners)
        for fn in listeners:
            try:
                fn(event)
            except Exception:  # a listener's bug must not stop the ingest
                self.counters["listener_errors"] += 1
                log.exception("fusion listener failed")

    # ---- dead letters -------------------------------------------------------------------------

    def add_dead_letter(self, reason: str, key: str, payload: bytes, message: str = "",
                        head_bytes: int = 64, now: float | None = None) -> dict[str, Any]:
        """Count a rejected message under ``rejected_<reason>`` and keep its first bytes."""
        letter = {"time": time.time() if now is None else now, "reason": reason, "key": str(key),
                  "head": bytes(payload[:head_bytes]).hex(), "size": len(payload), "message": message}
        with self.lock:
            self.counters[f"rejected_{reason}"] += 1
            self.counters["rejected"] += 1
            self._dead.append(letter)
        return letter

    def restore_dead_letters(self, letters: list[dict[str, Any]]) -> None:
        with self.lock:
            for letter in letters:
                self._dead.append(letter)

    def dead_letters(self, limit: int = 100) -> list[dict[str, Any]]:
        """The newest ``limit`` dead letters, newest first: time, reason, key, head (hex), size, message."""
        with self.lock:
            items = list(self._dead)
        return items[::-1][: max(0, int(limit))]
