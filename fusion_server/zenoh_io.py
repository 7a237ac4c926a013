"""The fusion server's Zenoh side: session, subscribers, queryables, fused updates, resync queries.

Zenoh's receive path must never stall (docs/design.md). Deltas — tens of thousands a second — go into
the subscriber's bounded :class:`zenoh.handlers.RingChannel` (Zenoh's side of it never blocks: when
full it drops the oldest sample, a gap that the resync heals) and the ingest thread drains it in bulk
(:meth:`ZenohIO.drain_deltas`): no Python callback runs per delta, so nothing competes with the
ingest for the GIL on every sample. Ring drops are not counted by Zenoh; they show up as
``deltas_gap`` and resyncs. The rare messages (statuses, liveliness) keep callbacks that only hand
``(kind, key, bytes)`` to :meth:`Ingest.offer`; the queryables read the registry under its lock
(a few ms at most) and drop the query at once. State queries (``session.get`` with consolidation
``NONE``, one reply per epoch the agent holds) run on :class:`Resyncer` worker threads, never on the
ingest thread, deduplicated per tile and rate-limited per tile; a request held back by either rule is
deferred, never dropped.
"""

from __future__ import annotations

import contextlib
import heapq
import logging
import math
import queue
import threading
import time
from collections.abc import Callable, Iterator

import zenoh

from fusion_server import task_io
from fusion_server.errors import SettingsError
from fusion_server.exploration.service import Exploration
from fusion_server.fused_map import MissionMap
from fusion_server.ingest import Ingest, Item
from fusion_server.registry import Registry
from fusion_server.settings import FusionSettings
from fusion_server.zenoh_acl import RouterAuth, embedded_router_auth
from schemas import codec, keys
from schemas.codec import TileHeader
from schemas.limits import GiaSupport
from schemas.messages import AppliedList, FusedUpdates, TileState
from schemas.tile import TileData
from schemas.zenoh_config import ZenohSecurityError, secured_config_json

log = logging.getLogger(__name__)

TileReq = tuple[str, str, int, int]
"""``(mission, agent, tx, ty)``."""


def session_config(settings: FusionSettings, router_auth: RouterAuth | None = None) -> zenoh.Config:
    """Router (listening) by default, client of ``connect`` routers when given (settings docstring); with
    ``router_auth`` the router checks its clients' passwords and applies the access-control policy. The
    server's own ``--zenoh-user`` / ``--zenoh-password-file`` and TLS files apply to every link."""
    mode = settings.zenoh_mode
    listen = settings.listen if mode != "client" else []
    try:
        text = secured_config_json(
            mode, settings, listen=listen, connect=settings.connect,
            users_file=router_auth.users_file if router_auth else None,
            access_control=router_auth.access_control if router_auth else None)
        return zenoh.Config.from_json5(text)
    except ZenohSecurityError as err:
        raise SettingsError(str(err)) from None


def open_session(settings: FusionSettings) -> zenoh.Session:
    """The server's session, opened. With ``--auth`` on a router, the users' dictionary exists only while
    the session opens (Zenoh reads it then): no password file outlives the start, even after a SIGKILL."""
    if settings.auth is None or settings.zenoh_mode == "client":
        if settings.auth is not None:
            log.info("--auth: the routers this client joins check the Zenoh users (their config: "
                     "python -m fusion_server.zenoh_acl)")
        return zenoh.open(session_config(settings))
    if settings.connect:
        log.warning("--auth on a router that also dials %d router(s): its default-deny policy has no subject "
                    "for them (a password identifies only the dialer), so what they send is refused; run the "
                    "server as their client instead (docs/security.md, 'Zenoh')", len(settings.connect))
    with embedded_router_auth(settings.auth, settings.zenoh_user) as router_auth:
        return zenoh.open(session_config(settings, router_auth))


class Resyncer:
    """Worker threads that ask agents for tile states and feed the replies to the ingest queue.

    A request is never forgotten (docs/design.md, "Gap resync"): one that arrives while the tile's query
    runs (whose reply may predate what is now asked for), within ``resync_min_interval_s`` of the last
    query, or when the queue is full is *deferred*: the tile is asked again once the running query has
    ended and the interval has passed, once however many requests came meanwhile. Dropping it instead
    left a gap unhealed until some later status happened to ask again, and an agent that had published
    its last status never did.
    """

    def __init__(self, session: zenoh.Session, ingest: Ingest, registry: Registry,
                 settings: FusionSettings) -> None:
        self._session = session
        self._ingest = ingest
        self._registry = registry
        self._settings = settings
        self._queue: queue.Queue[TileReq | None] = queue.Queue(maxsize=settings.resync_queue)
        self._lock = threading.Lock()
        self._wake = threading.Condition(self._lock)
        """Wakes the timer thread when a deferred request is added (or at stop)."""
        self._outstanding: set[TileReq] = set()
        self._again: set[TileReq] = set()
        """Outstanding tiles asked for again meanwhile: deferred when their query ends."""
        self._deferred: dict[TileReq, float] = {}
        """Deferred tile -> when (monotonic s) it may be asked; ``_heap`` orders the same entries."""
        self._heap: list[tuple[float, TileReq]] = []
        self._last_s: dict[TileReq, float] = {}
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=self._run, name=f"fusion-resync-{i}", daemon=True)
                         for i in range(settings.resync_workers)]
        self._threads.append(threading.Thread(target=self._run_timer, name="fusion-resync-timer", daemon=True))

    def start(self) -> None:
        for thread in self._threads:
            thread.start()

    def stop(self, timeout_s: float) -> None:
        self._stop.set()
        with self._wake:
            self._wake.notify_all()
        for _ in self._threads:
            with contextlib.suppress(queue.Full):
                self._queue.put_nowait(None)
        deadline = time.monotonic() + timeout_s
        for thread in self._threads:
            thread.join(max(0.0, deadline - time.monotonic()))

    @property
    def outstanding(self) -> int:
        """Tiles whose query is queued or running (a gauge)."""
        with self._lock:
            return len(self._outstanding)

    @property
    def deferred(self) -> int:
        """Tiles waiting to be asked again (a gauge)."""
        with self._lock:
            return len(self._deferred) + len(self._again)

    def request(self, mission: str, agent: str, tx: int, ty: int) -> bool:
        """Queue a state query now, or defer it (see the class docstring); True when queued now."""
        req = (mission, agent, int(tx), int(ty))
        counters = self._registry.counters
        now = time.monotonic()
        with self._lock:
            if req in self._outstanding:
                counters["resync_deduplicated"] += 1
                self._again.add(req)
                return False
            due_s = self._last_s.get(req, -math.inf) + self._settings.resync_min_interval_s
            if now < due_s:
                counters["resync_rate_limited"] += 1
                self._defer_locked(req, due_s)
                return False
            self._outstanding.add(req)
            self._last_s[req] = now
        return self._enqueue(req)

    def _enqueue(self, req: TileReq) -> bool:
        """Hand an outstanding request to the workers; a full queue defers it by the interval."""
        try:
            self._queue.put_nowait(req)
        except queue.Full:
            self._registry.counters["resync_dropped"] += 1
            with self._lock:
                self._outstanding.discard(req)
                self._defer_locked(req, time.monotonic() + max(self._settings.resync_min_interval_s, 0.05))
            return False
        self._registry.counters["resync_requests"] += 1
        return True

    def _defer_locked(self, req: TileReq, due_s: float) -> None:
        """Remember ``req`` until ``due_s`` (the earlier time wins when it is deferred already)."""
        if self._stop.is_set():
            return
        old = self._deferred.get(req)
        if old is not None and old <= due_s:
            return
        self._deferred[req] = due_s
        heapq.heappush(self._heap, (due_s, req))
        self._registry.counters["resync_deferred"] += 1
        self._wake.notify()

    def _run_timer(self) -> None:
        """Ask the deferred tiles when they are due (a tile outstanding by then waits for its query)."""
        with self._wake:
            while not self._stop.is_set():
                if not self._heap:
                    self._wake.wait()
                    continue
                due_s, req = self._heap[0]
                now = time.monotonic()
                if due_s > now:
                    self._wake.wait(due_s - now)
                    continue
                heapq.heappop(self._heap)
                if self._deferred.get(req) != due_s:
                    continue  # superseded by an earlier entry for the same tile
                del self._deferred[req]
                if req in self._outstanding:
                    self._again.add(req)
                    continue
                self._outstanding.add(req)
                self._last_s[req] = now
                self._registry.counters["resync_retried"] += 1
                self._wake.release()
                try:
                    self._enqueue(req)
                finally:
                    self._wake.acquire()

    def _run(self) -> None:
        while not self._stop.is_set():
            req = self._queue.get()
            if req is None:
                return
            try:
                self._query(req)
            except Exception:
                self._registry.counters["resync_errors"] += 1
                log.exception("state query %s failed", req)
            finally:
                with self._lock:
                    self._outstanding.discard(req)
                    now = self._last_s[req] = time.monotonic()
                    if req in self._again:
                        self._again.discard(req)
                        self._defer_locked(req, now + self._settings.resync_min_interval_s)

    def _query(self, req: TileReq) -> None:
        mission, agent, tx, ty = req
        replies = self._session.get(keys.state(mission, agent, tx, ty),
                                    consolidation=zenoh.ConsolidationMode.NONE,
                                    timeout=self._settings.resync_timeout_s)
        got = 0
        for reply in replies:
            sample = reply.ok
            if sample is None:
                self._registry.counters["resync_error_replies"] += 1
                continue
            got += 1
            self._ingest.put_reply(str(sample.key_expr), sample.payload.to_bytes())
        if not got:
            self._registry.counters["resync_unanswered"] += 1


def fused_header(mission: str, tx: int, ty: int, res_m: float, version: int, t: float,
                 gia_support: GiaSupport) -> TileHeader:
    """A fused tile's header on the wire: agent ``"fused"``, epoch 0, seq = the tile's version."""
    return TileHeader(mission, "fused", 0, (tx, ty), res_m, version, t, gia_support)


def fused_state(mission: str, tx: int, ty: int, res_m: float, version: int, t: float, gia_support: GiaSupport,
                tile: TileData) -> TileState:
    """A fused tile on the wire (the model of what the ``fused/tile`` queryable replies)."""
    return codec.tile_state(fused_header(mission, tx, ty, res_m, version, t, gia_support), tile)


class ZenohIO:
    """Everything the service declares on its session; the session lives in ``open()``'s ``with``."""

    def __init__(self, registry: Registry, ingest: Ingest, settings: FusionSettings) -> None:
        self.registry = registry
        self.ingest = ingest
        self.settings = settings
        self.session: zenoh.Session | None = None
        self.resyncer: Resyncer | None = None
        self._ke_cache: dict[str, zenoh.KeyExpr] = {}
        self._deltas: zenoh.handlers.Handler[zenoh.Sample] | None = None
        self.applied_of: Callable[[MissionMap, str], list[tuple[int, int, int, int]]] = MissionMap.applied
        """What ``fused/applied`` answers for ``(mission map, agent)``: the in-memory seqs by default;
        the service answers what its store holds (called under the registry lock)."""
        self.exploration: Exploration | None = None
        """Answers ``fused/task`` queries when set (FusionService sets it)."""

    @contextlib.contextmanager
    def open(self) -> Iterator[ZenohIO]:
        """Open the session and declare everything; leaving the block undeclares and closes it."""
        with open_session(self.settings) as session:
            self.session = session
            self.resyncer = Resyncer(session, self.ingest, self.registry, self.settings)
            self.resyncer.start()
            entities: list[zenoh.Subscriber[None] | zenoh.Queryable[None]] = []
            deltas: zenoh.Subscriber[zenoh.handlers.Handler[zenoh.Sample]] | None = None
            try:
                deltas = session.declare_subscriber(
                    keys.all_deltas(), zenoh.handlers.RingChannel(self.settings.ingest_queue))
                self._deltas = deltas.handler
                self.ingest.set_delta_source(self.drain_deltas)
                entities.append(session.declare_subscriber(keys.all_status(), self._on_status))
                entities.append(session.liveliness().declare_subscriber(
                    keys.all_agent_tokens(), self._on_token, history=True))
                entities.append(session.declare_queryable(keys.all_fused_applied(), self._on_applied))
                entities.append(session.declare_queryable(keys.all_fused_tiles(), self._on_tiles))
                if self.exploration is not None:
                    entities.append(task_io.declare_task_queryable(session, self.exploration, self.registry))
                yield self
            finally:
                self.ingest.set_delta_source(None)  # what the ring holds moves to the inbox first
                if deltas is not None:
                    with contextlib.suppress(Exception):
                        deltas.undeclare()
                self._deltas = None
                for entity in entities:
                    with contextlib.suppress(Exception):
                        entity.undeclare()
                self.resyncer.stop(self.settings.stop_timeout_s)
                self.session = None

    # ---- publishing ---------------------------------------------------------------------------

    def publish_updates(self, mission: str, version: int, tiles: list[tuple[int, int]]) -> None:
        session = self.session
        if session is None:
            return
        session.put(keys.fused_updates(mission), codec.encode(FusedUpdates(version=version, tiles=tiles)),
                    congestion_control=zenoh.CongestionControl.DROP)

    def request_resync(self, mission: str, agent: str, tx: int, ty: int) -> None:
        if self.resyncer is not None:
            self.resyncer.request(mission, agent, tx, ty)

    # ---- inputs: the delta ring (drained by the ingest thread), callbacks that only enqueue ---

    def drain_deltas(self, max_items: int) -> list[Item]:
        """Up to ``max_items`` deltas from the subscriber's ring, without waiting (ingest thread)."""
        handler = self._deltas
        if handler is None:
            return []
        try_recv = handler.try_recv
        out: list[Item] = []
        append = out.append
        try:
            for _ in range(max_items):
                sample = try_recv()
                if sample is None:
                    break
                append(("delta", str(sample.key_expr), sample.payload.to_bytes()))
        except zenoh.ZError:  # the subscriber was undeclared under us (closing): keep what we have
            pass
        return out

    def _on_status(self, sample: zenoh.Sample) -> None:
        self.ingest.offer("status", str(sample.key_expr), sample.payload.to_bytes())

    def _on_token(self, sample: zenoh.Sample) -> None:
        kind = "token_put" if sample.kind == zenoh.SampleKind.PUT else "token_delete"
        self.ingest.offer(kind, str(sample.key_expr), b"")

    # ---- queryables ---------------------------------------------------------------------------

    def _ke(self, key: str) -> zenoh.KeyExpr:
        ke = self._ke_cache.get(key)
        if ke is None:
            if len(self._ke_cache) > 100_000:
                self._ke_cache.clear()
            ke = self._ke_cache[key] = zenoh.KeyExpr(key)
        return ke

    def _missions_matching(self, query_ke: zenoh.KeyExpr, prefix_of: str) -> list[MissionMap]:
        return [mm for m, mm in self.registry.missions.items()
                if query_ke.intersects(self._ke(f"{keys.ROOT}/{m}/fused/{prefix_of}/**"))]

    def _on_applied(self, query: zenoh.Query) -> None:
        """``fused/applied/<agent>`` → AppliedList; an unknown agent or mission gets an empty list."""
        self._answer(query, "applied", self._applied_replies)

    def _on_tiles(self, query: zenoh.Query) -> None:
        """``fused/tile/<tx>/<ty>`` (or a wildcard) → fused TileState per tile (agent "fused", epoch 0,
        seq = the tile's version)."""
        self._answer(query, "tiles", self._tile_replies)

    def _answer(self, query: zenoh.Query, what: str,
                replies_of: Callable[[str], list[tuple[str, bytes]]]) -> None:
        """Count, compute the replies (a failure is counted and logged, never raised into Zenoh's
        thread), send them, and always drop the query (the get completes only then)."""
        try:
            self.registry.counters[f"queries_{what}"] += 1
            for key, payload in replies_of(str(query.key_expr)):
                query.reply(key, payload)
        except Exception:
            self.registry.counters["query_errors"] += 1
            log.exception("%s query %s failed", what, query.key_expr)
        finally:
            query.drop()

    def _applied_replies(self, selector: str) -> list[tuple[str, bytes]]:
        """AppliedList replies: one for a concrete ``fused/applied/<agent>`` key, one per known agent
        matching a wildcard."""
        replies: list[tuple[str, bytes]] = []
        try:
            parsed = keys.parse(selector)
        except keys.KeyExprError:
            parsed = None
        with self.registry.lock:
            if parsed is not None and parsed.kind == "fused_applied" and parsed.agent is not None:
                mm = self.registry.mission(parsed.mission)
                applied = self.applied_of(mm, parsed.agent) if mm is not None else []
                replies.append((selector, codec.encode(AppliedList(applied=applied))))
            else:
                query_ke = zenoh.KeyExpr(selector)
                for mm in self._missions_matching(query_ke, "applied"):
                    for agent in sorted(mm.agents):
                        key = keys.fused_applied(mm.mission, agent)
                        if query_ke.intersects(self._ke(key)):
                            replies.append((key, codec.encode(AppliedList(applied=self.applied_of(mm, agent)))))
        return replies

    def _tile_replies(self, selector: str) -> list[tuple[str, bytes]]:
        """Fused TileState replies of every tile matching the selector (read under the lock, encoded
        after it)."""
        query_ke = zenoh.KeyExpr(selector)
        found: list[tuple[str, TileHeader, TileData]] = []
        with self.registry.lock:
            for mm in self._missions_matching(query_ke, "tile"):
                for tx, ty in mm.tiles():
                    key = keys.fused_tile(mm.mission, tx, ty)
                    tile = mm.fused_tile(tx, ty) if query_ke.intersects(self._ke(key)) else None
                    if tile is not None:
                        header = fused_header(mm.mission, tx, ty, mm.res_m, mm.tile_version(tx, ty),
                                              mm.tile_t(tx, ty), mm.gia_support)
                        found.append((key, header, tile))
        return [(key, codec.encode_tile_state(header, tile)) for key, header, tile in found]
