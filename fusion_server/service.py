"""The fusion server without its HTTP face: store rebuild, Zenoh session, ingest and store threads.

``FusionService(settings)`` owns one :class:`Registry` from construction on (the REST app may hold it
before ``start``). ``start()`` rebuilds the fused map from the SQLite store, starts the store and ingest
threads, then opens Zenoh (router mode by default) and declares subscribers and queryables; what the
store had not committed before a crash comes back through the agents' digests (anti-entropy).
``stop()`` closes Zenoh first (no new input), drains the ingest queue, runs a final group commit; every
wait is bounded by ``stop_timeout_s`` so it cannot hang.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import time
from typing import Any

from fusion_server.errors import FusionError, StoreError
from fusion_server.exploration.service import Exploration
from fusion_server.fused_map import ContributionSnapshot
from fusion_server.ingest import Ingest
from fusion_server.registry import Registry
from fusion_server.settings import FusionSettings
from fusion_server.store import MissionRow, PendingWrites, Store, StoreWriter, state_blob
from fusion_server.zenoh_io import ZenohIO
from schemas.errors import WireError
from schemas.limits import GiaSupport
from schemas.messages import AgentStatus

log = logging.getLogger(__name__)


def _blob(mission: str, res_m: float, gia_support: GiaSupport, snap: ContributionSnapshot) -> bytes:
    return state_blob(mission, snap, res_m, gia_support)


class FusionService:
    """Start/stop the fusion server's core (see the module docstring)."""

    def __init__(self, settings: FusionSettings) -> None:
        self.settings = settings
        self.registry = Registry(settings.res_m, settings.gia_support, trail_len=settings.trail_len,
                                 dead_letter_keep=settings.dead_letter_keep)
        self.ingest = Ingest(self.registry, settings)
        self.io = ZenohIO(self.registry, self.ingest, settings)
        self.exploration = Exploration(self.registry, settings.field_bbox, settings.planner_config())
        self.io.exploration = self.exploration
        self.ingest.set_outputs(self.io.publish_updates, self.io.request_resync)
        self._writer: StoreWriter | None = None
        self._stack: contextlib.ExitStack | None = None
        self._persisted_missions: set[str] = set()
        self.started_at: float | None = None

    # ---- lifecycle ----------------------------------------------------------------------------

    def start(self) -> None:
        if self._stack is not None:
            raise FusionError("the fusion service is already started")
        self.rebuild()
        stack = contextlib.ExitStack()
        try:
            self._writer = StoreWriter(self.settings.db, self._collect, self.settings.commit_interval_s,
                                       self._on_commit, self._on_store_error, self.settings.dead_letter_keep)
            self._writer.start()
            stack.callback(self._stop_writer)
            self.ingest.start()
            stack.callback(self.ingest.stop, self.settings.stop_timeout_s)
            stack.enter_context(self.io.open())
        except BaseException:
            stack.close()
            raise
        self._stack = stack
        self.started_at = time.time()
        log.info("fusion service up: zenoh %s %s, db %s", self.settings.zenoh_mode,
                 self.settings.listen if self.settings.zenoh_mode != "client" else self.settings.connect,
                 self.settings.db)

    def stop(self) -> None:
        """Close Zenoh, drain the ingest, final group commit (idempotent)."""
        stack, self._stack = self._stack, None
        if stack is not None:
            stack.close()

    def __enter__(self) -> FusionService:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def running(self) -> bool:
        return self._stack is not None

    def _stop_writer(self) -> None:
        if self._writer is not None:
            self._writer.stop(self.settings.stop_timeout_s)
            self._writer = None

    # ---- store --------------------------------------------------------------------------------

    def rebuild(self) -> int:
        """Load every mission, contribution, agent status and dead letter from the store."""
        count = 0

        def bad_blob(where: str, message: str) -> None:
            self.registry.counters["store_bad_blobs"] += 1
            log.warning("store: contribution %s no longer decodes (%s); it will be resynced", where, message)

        with Store(self.settings.db, self.settings.dead_letter_keep) as store, self.registry.lock:
            for row in store.missions():
                mm = self.registry.create_mission(row.mission, row.res_m, row.gia_support)
                self._persisted_missions.add(row.mission)
                count += mm.restore(store.contributions(row.mission, bad_blob))
                mm.finish_batch()
                for agent, status, last_seen in store.agents(row.mission):
                    try:
                        parsed = AgentStatus(**status)
                    except (WireError, ValueError, TypeError):
                        continue
                    info = mm.agent(agent)
                    info.observe_status(parsed, last_seen, self.settings.trail_min_dist_m,
                                        self.settings.trail_min_dt_s)
                    info.online = self.registry.is_online(row.mission, agent)
            self.registry.restore_dead_letters(store.dead_letters(self.settings.dead_letter_keep))
        self.registry.counters["store_restored"] += count
        return count

    def _collect(self) -> PendingWrites:
        """What changed since the previous commit (called by the store thread): the changed contributions
        encoded under the lock straight from the live tiles (a few ms a commit at most), the rest copied."""
        with self.registry.lock:
            missions = []
            contributions: list[tuple[str, ContributionSnapshot, float, GiaSupport]] = []
            for m, mm in self.registry.missions.items():
                if m not in self._persisted_missions:
                    missions.append(MissionRow(m, mm.res_m, mm.gia_support))
                    self._persisted_missions.add(m)
                snaps = mm.take_dirty(functools.partial(_blob, m, mm.res_m, mm.gia_support))
                contributions.extend((m, snap, mm.res_m, mm.gia_support) for snap in snaps)
            agents = [(m, a, status, seen) for (m, a), (status, seen) in self.ingest.pending_agents.items()]
            self.ingest.pending_agents = {}
            dead, self.ingest.pending_dead = self.ingest.pending_dead, []
        return PendingWrites(missions, contributions, agents, dead)

    def _on_commit(self, rows: int, seconds: float) -> None:
        counters = self.registry.counters
        counters["store_commits"] += 1
        counters["store_rows"] += rows
        counters["store_commit_us_last"] = int(seconds * 1e6)

    def _on_store_error(self, err: Exception) -> None:
        self.registry.counters["store_errors"] += 1
        level = logging.ERROR if isinstance(err, StoreError) else logging.CRITICAL
        log.log(level, "group commit failed (retried next time): %s", err, exc_info=not isinstance(err, StoreError))

    # ---- helpers for tests, the CLI and /metrics ----------------------------------------------

    def flush(self, timeout_s: float = 5.0) -> bool:
        """Wait until the ingest queue is drained, then for one group commit. True when both happened."""
        idle = self.ingest.wait_idle(timeout_s)
        committed = self._writer.flush(timeout_s) if self._writer is not None else False
        return idle and committed

    def gauges(self) -> dict[str, Any]:
        """Current levels (not counters): queue depth, missions, contributions, tiles."""
        with self.registry.lock:
            return {
                "ingest_queue_depth": self.ingest.queue.qsize(),
                "ingest_queue_capacity": self.settings.ingest_queue,
                "missions": len(self.registry.missions),
                "contributions": sum(mm.contribution_count() for mm in self.registry.missions.values()),
                "tiles": sum(len(mm.tiles()) for mm in self.registry.missions.values()),
                "uptime_s": time.time() - self.started_at if self.started_at else 0.0,
            }
