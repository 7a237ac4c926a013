"""The fusion server without its HTTP face: store rebuild, Zenoh session, ingest and store threads.

``FusionService(settings)`` owns one :class:`Registry` from construction on (the REST app may hold it
before ``start``). ``start()`` rebuilds the fused map from the store (SQLite file or PostgreSQL),
starts the store and ingest threads (and, on PostgreSQL, the pickup of other replicas' commits), then
opens Zenoh (router mode by default) and declares subscribers and queryables; what the store had not
committed before a crash comes back through the agents' digests (anti-entropy). ``stop()`` closes
Zenoh first (no new input), drains the ingest queue, runs a final group commit; every wait is bounded
by ``stop_timeout_s`` so it cannot hang.

``fused/applied/<agent>`` answers what the store holds (:meth:`FusionService.committed_applied`): the
seqs this replica committed, rows it picked up from other replicas and what it loaded at start. So an
agent that stops on that answer loses nothing even if this replica dies right after, and while the
database is away the answer stays behind (the agents keep their tiles) although the in-memory map,
which keeps serving, is ahead.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import threading
import time
import uuid
from collections.abc import Iterable, Iterator
from typing import Any

from fusion_server.errors import FusionError, StoreError
from fusion_server.fused_map import ContributionSnapshot, MissionMap
from fusion_server.ingest import Ingest
from fusion_server.registry import Registry
from fusion_server.settings import FusionSettings
from fusion_server.store import (
    MissionRow,
    PendingWrites,
    StoreBackend,
    StoredRow,
    StoreWriter,
    is_postgres_url,
    masked_db,
    open_store,
    state_blob,
)
from fusion_server.store.poller import StorePoller
from fusion_server.zenoh_io import ZenohIO
from schemas import codec
from schemas.errors import WireError
from schemas.limits import GiaSupport
from schemas.messages import AgentStatus, TileState

STORE_ERROR_LOG_EVERY = 10
"""While the store keeps failing, one failed attempt in this many is logged at ERROR (the rest at DEBUG)."""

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
        self.ingest.set_outputs(self.io.publish_updates, self.io.request_resync)
        self.io.applied_of = self.committed_applied
        self._writer: StoreWriter | None = None
        self._poller: StorePoller | None = None
        self.store: StoreBackend | None = None
        """The service's own store connection (admin and exploration calls, any thread), open while
        running; the store thread and the pickup have their own."""
        self.writer_id = uuid.uuid4().hex[:12]
        """This replica's name in the PostgreSQL ``writer`` column (its own rows are not picked up)."""
        self._stack: contextlib.ExitStack | None = None
        self._persisted_missions: set[str] = set()
        self._committed: dict[tuple[str, str], dict[tuple[int, int, int], int]] = {}
        """``(mission, agent) -> {(epoch, tx, ty): seq}`` that the store holds."""
        self._committed_lock = threading.Lock()
        self.started_at: float | None = None

    # ---- lifecycle ----------------------------------------------------------------------------

    def start(self) -> None:
        if self._stack is not None:
            raise FusionError("the fusion service is already started")
        self.store = self._open_store()
        stack = contextlib.ExitStack()
        stack.callback(self._close_store)
        try:
            cursor = self.store.change_cursor()  # before the rebuild reads: later rows are picked up
            self.rebuild(self.store)
            self._writer = StoreWriter(self._open_store, self._collect, self.settings.commit_interval_s,
                                       self._on_commit, self._on_store_error, self.settings.dead_letter_keep,
                                       retry_max_s=self.settings.store_retry_max_s, on_written=self._on_written)
            self._writer.start()
            stack.callback(self._stop_writer)
            if is_postgres_url(self.settings.db):
                self._poller = StorePoller(self._open_store, cursor, self.settings.store_poll_s,
                                           self.pickup, self._on_poll_error)
                self._poller.start()
                stack.callback(self._stop_poller)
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
                 masked_db(self.settings.db))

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

    def _stop_poller(self) -> None:
        if self._poller is not None:
            self._poller.stop(self.settings.stop_timeout_s)
            self._poller = None

    def _close_store(self) -> None:
        if self.store is not None:
            self.store.close()
            self.store = None

    # ---- store --------------------------------------------------------------------------------

    def _open_store(self) -> StoreBackend:
        return open_store(self.settings.db, self.settings.dead_letter_keep, self.writer_id)

    def _bad_blob(self, where: str, message: str) -> None:
        self.registry.counters["store_bad_blobs"] += 1
        log.warning("store: contribution %s no longer decodes (%s); it will be resynced", where, message)

    def _recording(self, mission: str, snaps: Iterable[ContributionSnapshot]) -> Iterator[ContributionSnapshot]:
        """``snaps`` unchanged, each one noted as committed (what the store holds)."""
        for snap in snaps:
            self._mark_committed(mission, snap.agent, snap.epoch, snap.tx, snap.ty, snap.seq)
            yield snap

    def rebuild(self, store: StoreBackend | None = None) -> int:
        """Load every mission, contribution, agent status and dead letter from the store (``store``,
        or a connection opened for this call)."""
        with contextlib.ExitStack() as stack:
            if store is None:
                store = stack.enter_context(self._open_store())
            return self._rebuild_from(store)

    def _rebuild_from(self, store: StoreBackend) -> int:
        count = 0
        missions = store.missions()
        with self.registry.lock:
            for row in missions:
                mm = self.registry.create_mission(row.mission, row.res_m, row.gia_support)
                self._persisted_missions.add(row.mission)
                count += mm.restore(self._recording(row.mission, store.contributions(row.mission, self._bad_blob)))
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
        writer = self._writer
        if writer is not None and writer.failures:
            counters["store_retries"] += 1
            counters["store_recoveries"] += 1
            log.warning("store %s is back after %d failed commits; %d contributions written",
                        masked_db(self.settings.db), writer.failures, rows)

    def _on_written(self, pending: PendingWrites) -> None:
        for mission, snap, _res, _gia in pending.contributions:
            self._mark_committed(mission, snap.agent, snap.epoch, snap.tx, snap.ty, snap.seq)

    def _on_store_error(self, err: Exception) -> None:
        counters = self.registry.counters
        counters["store_errors"] += 1
        writer = self._writer
        failures = writer.failures if writer is not None else 1
        if failures > 1:
            counters["store_retries"] += 1
        if not isinstance(err, StoreError):
            log.critical("group commit failed (retried): %s", err, exc_info=True)
            return
        held = writer.pending_rows if writer is not None else 0
        level = logging.ERROR if failures % STORE_ERROR_LOG_EVERY == 1 else logging.DEBUG
        wait_s = min(self.settings.commit_interval_s * 2.0 ** failures, self.settings.store_retry_max_s)
        log.log(level, "group commit failed (attempt %d): %s; retrying in %.1f s, %d contributions kept in memory",
                failures, err, wait_s, held)

    def _on_poll_error(self, err: Exception) -> None:
        self.registry.counters["store_poll_errors"] += 1
        log.warning("store pickup failed (next poll in %.1f s): %s", self.settings.store_poll_s, err)

    # ---- committed seqs and other replicas' rows ----------------------------------------------

    def _mark_committed(self, mission: str, agent: str, epoch: int, tx: int, ty: int, seq: int) -> None:
        with self._committed_lock:
            per_agent = self._committed.setdefault((mission, agent), {})
            key = (int(epoch), int(tx), int(ty))
            if per_agent.get(key, 0) < seq:
                per_agent[key] = int(seq)

    def committed_applied(self, mm: MissionMap, agent: str) -> list[tuple[int, int, int, int]]:
        """``(epoch, tx, ty, seq)`` of every contribution of ``agent`` the store holds (sorted): the
        ``fused/applied`` answer."""
        with self._committed_lock:
            per_agent = dict(self._committed.get((mm.mission, agent), {}))
        return sorted((e, tx, ty, seq) for (e, tx, ty), seq in per_agent.items())

    def pickup(self, rows: list[StoredRow]) -> int:
        """Merge contributions another replica committed: each replaces this replica's ``C`` when its
        seq is higher (the resync rule), then the changed tiles are published like any batch's.
        Returns how many were newer than what this replica held."""
        counters = self.registry.counters
        decoded: list[tuple[StoredRow, TileState]] = []
        for row in rows:
            try:
                decoded.append((row, codec.decode_as(row.blob, TileState)))
            except WireError as err:
                self._bad_blob(f"{row.mission}/{row.agent}/{row.epoch}/{row.tx}/{row.ty}", str(err))
        applied = 0
        updates: dict[str, tuple[int, list[tuple[int, int]]]] = {}
        with self.registry.lock:
            touched: set[str] = set()
            for row, state in decoded:
                mm = self.registry.mission(row.mission)
                if mm is None:
                    mm = self.registry.create_mission(row.mission, row.res_m, row.gia_support)
                    self._persisted_missions.add(row.mission)
                if mm.res_m != row.res_m or (state.agent, state.epoch, tuple(state.tile), state.seq) != (
                        row.agent, row.epoch, (row.tx, row.ty), row.seq):
                    self._bad_blob(f"{row.mission}/{row.agent}/{row.epoch}/{row.tx}/{row.ty}",
                                   "the stored state disagrees with its row or its mission")
                    continue
                if mm.merge_state(state):
                    applied += 1
                touched.add(row.mission)
            for mission in sorted(touched):
                mm = self.registry.missions[mission]
                tiles = mm.finish_batch()
                if tiles:
                    updates[mission] = (mm.version, tiles)
            counters["store_pickup_rows"] += len(rows)
            counters["store_pickup_applied"] += applied
        for row, _state in decoded:
            self._mark_committed(row.mission, row.agent, row.epoch, row.tx, row.ty, row.seq)
        for mission, (version, tiles) in updates.items():
            try:
                self.io.publish_updates(mission, version, tiles)
            except Exception:
                counters["publish_errors"] += 1
                log.exception("publishing fused updates failed")
            self.registry.notify({"type": "tiles", "mission": mission, "version": version,
                                  "tiles": [[tx, ty] for tx, ty in tiles]})
        return applied

    def delete_mission_rows(self, mission: str) -> None:
        """Delete ``mission`` from the store and forget its committed seqs (the admin route also drops
        it from the registry). Raises StoreError when the store cannot do it."""
        if self.store is None:
            raise StoreError("the fusion service is not running")
        self.store.delete_mission(mission)
        with self.registry.lock:
            self._persisted_missions.discard(mission)  # recreated later: its mission row is written again
        with self._committed_lock:
            for key in [k for k in self._committed if k[0] == mission]:
                del self._committed[key]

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
                **self.store_health(),
            }

    def store_health(self) -> dict[str, int]:
        """``store_ok`` (1 while the last group commit succeeded), ``store_failures`` (consecutive failed
        commits) and ``store_pending_rows`` (contributions held in memory for the next attempt)."""
        writer = self._writer
        if writer is None:
            return {"store_ok": 0, "store_failures": 0, "store_pending_rows": 0}
        return {"store_ok": int(writer.healthy), "store_failures": writer.failures,
                "store_pending_rows": writer.pending_rows}
