"""The Zenoh side of a scout: delta publisher, status, liveliness token, state queryable, graceful flush.

Threads: the owner's thread (the CLI's main loop, or a simulated scout) calls :meth:`AgentNode.step` /
:meth:`AgentNode.poll` / :meth:`AgentNode.tick` and :meth:`AgentNode.shutdown`; Zenoh's threads call the
state queryable and the proprio subscriber. The grid is touched under :attr:`AgentNode.lock` by both
(the queryable only reads the *published* part of tiles, a snapshot at a delta boundary); the proprio
callback only enqueues bytes.

What goes on the wire (docs/design.md):

- every ``publish_period_s`` (wall clock): one TileDelta per dirty tile on ``keys.delta``, congestion
  control DROP, one priority for deltas and status (different priorities may be reordered);
- every ``status_period_s``: AgentStatus on ``keys.status`` (pose, twist, mission time, the live
  epoch's digest, ``held`` = earlier epochs on disk, counters);
- the queryable on ``keys.state_all`` answers a query with one TileState per (epoch held, tile whose
  ``keys.state`` key intersects the query's key expression), each on its tile's concrete key: the
  live epoch from the grid, earlier epochs byte for byte from the state store;
- a liveliness token on ``keys.agent_token``.

Shutdown (:meth:`AgentNode.shutdown`): close open footholds, publish the last deltas and a status, then
ask ``fused/applied/<agent>`` until the server holds every tile of the live epoch at its digest seq
(and every tile of the held epochs at theirs), publishing status meanwhile (the server resyncs
lagging tiles from the queryable), bounded by ``flush_timeout_s``. What is still missing is logged
(and stays on disk with ``--state-dir``).
"""

from __future__ import annotations

import contextlib
import logging
import math
import queue
import threading
import time
from collections.abc import Callable, Iterator
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np
import zenoh
from pydantic import BaseModel
from scipy.spatial.transform import Rotation

from agent.errors import FrameError, SettingsError
from agent.faults import FaultInjector
from agent.grid import GridError, LocalGrid
from agent.settings import AgentSettings
from agent.state_store import HeldEpochs, StateStore
from schemas import codec, keys, limits
from schemas.errors import WireError
from schemas.messages import AgentStatus, AppliedList, Pose, ProprioFrames, TileDelta, TileState, Twist
from schemas.zenoh_config import ZenohSecurityError, secured_config_json

if TYPE_CHECKING:
    from agent.pipeline import ScoutPipeline

log = logging.getLogger(__name__)

Reply = TypeVar("Reply", bound=BaseModel)


def decoded_replies(session: zenoh.Session, key: str, cls: type[Reply], timeout_s: float) -> Iterator[Reply]:
    """Every answer to a query of ``key`` from every fusion server (no consolidation) that decodes as a
    ``cls``. A bad answer is logged and skipped: one replica's bug must not stop a scout."""
    for reply in session.get(key, consolidation=zenoh.ConsolidationMode.NONE, timeout=timeout_s):
        sample = reply.ok
        if sample is None:
            continue
        try:
            yield codec.decode_as(sample.payload.to_bytes(), cls)
        except WireError as err:
            log.warning("bad %s answer from %s: %s", cls.__name__, sample.key_expr, err)


TileKey = tuple[int, int]
EpochTile = tuple[int, int, int]
"""``(epoch, tx, ty)``."""
Missing = list[tuple[int, int, int, int]]
"""``[(epoch, tx, ty, seq), ...]``: tile states the fusion server does not hold at that seq yet."""

_PRIORITY = zenoh.Priority.DATA
_LOG_FIRST_REJECTS = 10
"""Rejects of one reason logged as warnings; later ones at debug level (a bad driver must not flood)."""


def _rotate(q_xyzw: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``R(q) v`` for a quaternion (x, y, z, w): the base-frame angular rate in the mission frame.

    scipy normalises the quaternion; one it cannot normalise (zero, non-finite) leaves ``v`` as it is,
    so a status report never fails on a bad pose estimate. ``v`` is copied first: decoded frames are
    read-only arrays, and scipy's ``apply`` refuses a read-only buffer.
    """
    q = np.asarray(q_xyzw, dtype=np.float64)
    vec = np.array(v, dtype=np.float64)
    norm = float(np.linalg.norm(q))
    if not (math.isfinite(norm) and norm > 0):
        return vec
    return np.asarray(Rotation.from_quat(q).apply(vec), dtype=np.float64)


class AgentNode:
    """One scout's Zenoh presence; use as a context manager (``with AgentNode(...) as node:``) or
    :meth:`open` / :meth:`close`. With ``settings.publish`` False it opens no session: deltas are
    still taken (and stored with a state dir), nothing is sent, shutdown returns at once."""

    def __init__(
        self,
        settings: AgentSettings,
        source: ScoutPipeline | LocalGrid,
        *,
        store: StateStore | None = None,
        faults: FaultInjector | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.settings = settings
        self.pipeline: ScoutPipeline | None = None if isinstance(source, LocalGrid) else source
        self.grid: LocalGrid = source if isinstance(source, LocalGrid) else source.grid
        if (self.grid.mission, self.grid.agent) != (settings.mission, settings.agent):
            raise SettingsError(f"grid of {self.grid.mission}/{self.grid.agent} given to a node of "
                                f"{settings.mission}/{settings.agent}")
        self.mission, self.agent, self.epoch = settings.mission, settings.agent, self.grid.epoch
        if store is None and settings.state_dir is not None:
            store = StateStore(settings.state_dir, self.mission, self.agent)
        self.store = store
        self.held: HeldEpochs = store.load_held(exclude_epoch=self.epoch) if store else HeldEpochs()
        if faults is None and settings.fault_config().active:
            faults = FaultInjector(settings.fault_config())
        self.faults = faults
        self.clock = clock
        self.lock = threading.RLock()
        """Held while the grid is read or changed; hold it to mutate the grid from another thread."""
        self.counters: dict[str, int] = {
            "deltas_published": 0, "delta_puts": 0, "status_sent": 0, "queries": 0, "state_replies": 0,
            "query_errors": 0, "proprio_rejected": 0, "proprio_queue_full": 0, "flush_missing": 0,
            "state_bytes_written": 0, "state_write_errors": 0,
        }
        self._rejects: dict[str, int] = {}
        self._latest: ProprioFrames | None = None
        self._frames_seen = 0
        self._session: zenoh.Session | None = None
        self._stack = contextlib.ExitStack()
        self._publishers: dict[TileKey, zenoh.Publisher] = {}
        self._status_pub: zenoh.Publisher | None = None
        self._keyexprs: dict[TileKey, zenoh.KeyExpr] = {}
        now = clock()
        self._next_publish = now + settings.publish_period_s
        self._next_status = now
        self._closed = False
        if self.held.epochs:
            log.info("%s/%s: serving %d earlier epoch(s), %d tile state(s) from %s", self.mission, self.agent,
                     len(self.held.epochs), self.held.tile_count(), store.dir if store else None)

    # ---- lifecycle ------------------------------------------------------------------------------

    def open(self) -> AgentNode:
        """Open the Zenoh session (client mode) and declare the token, queryable and status publisher."""
        if not self.settings.publish or self._session is not None:
            return self
        try:  # the scout's user is its agent name (docs/design.md "Security")
            cfg = zenoh.Config.from_json5(secured_config_json("client", self.settings, connect=self.settings.connect,
                                                              default_user=self.agent))
        except ZenohSecurityError as err:
            raise SettingsError(str(err)) from None
        try:
            session = self._stack.enter_context(zenoh.open(cfg))
        except zenoh.ZError as err:
            who = (f" as zenoh user {self.settings.zenoh_user or self.agent} (a wrong password or an unknown "
                   "user is refused)" if self.settings.zenoh_password_file is not None else "")
            raise SettingsError(f"cannot connect to {self.settings.connect}{who}: {err}") from None
        self._session = session
        self._stack.enter_context(contextlib.closing(_Undeclare(
            session.liveliness().declare_token(keys.agent_token(self.mission, self.agent)))))
        queryable = session.declare_queryable(keys.state_all(self.mission, self.agent), self._on_query,
                                              complete=True)
        self._stack.enter_context(contextlib.closing(_Undeclare(queryable)))
        self._status_pub = session.declare_publisher(
            keys.status(self.mission, self.agent), congestion_control=zenoh.CongestionControl.DROP,
            priority=_PRIORITY,
        )
        log.info("%s/%s epoch %d connected to %s", self.mission, self.agent, self.epoch,
                 self.settings.connect)
        return self

    def close(self) -> None:
        """Undeclare everything and close the session (idempotent)."""
        if self._closed:
            return
        self._closed = True
        self._publishers.clear()
        self._status_pub = None
        self._session = None
        self._stack.close()

    def __enter__(self) -> AgentNode:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def session(self) -> zenoh.Session | None:
        return self._session

    # ---- input ----------------------------------------------------------------------------------

    def _reject(self, reason: str, message: str) -> None:
        self.counters["proprio_rejected"] += 1
        count = self._rejects[reason] = self._rejects.get(reason, 0) + 1
        level = logging.WARNING if count <= _LOG_FIRST_REJECTS else logging.DEBUG
        log.log(level, "proprio batch rejected (%s, #%d): %s", reason, count, message)

    def check_frames(self, frames: ProprioFrames) -> None:
        """Raise FrameError for a batch that is not this agent's."""
        if frames.mission != self.mission or frames.agent != self.agent:
            raise FrameError("mismatch", f"frames of {frames.mission}/{frames.agent}, "
                                         f"this is {self.mission}/{self.agent}")
        if frames.robot != self.settings.robot:
            raise FrameError("robot", f"frames of robot {frames.robot!r}, "
                                      f"this agent runs {self.settings.robot!r}")

    def step(self, frames: ProprioFrames) -> bool:
        """Run one batch through the pipeline (under the lock) and publish what is due.

        A batch the pipeline refuses is counted and logged, never raised; returns whether it was used.
        """
        if self.pipeline is None:
            raise SettingsError("step() needs a pipeline; with a bare grid use poll()")
        try:
            self.check_frames(frames)
            with self.lock:
                self.pipeline.step(frames)
        except FrameError as err:
            self._reject(err.reason, str(err))
            self.tick()
            return False
        except (ValueError, GridError) as err:  # PipelineError, GridError: frames this robot cannot use
            self._reject(type(err).__name__, str(err))
            self.tick()
            return False
        self.poll(frames)
        return True

    def feed(self, payload: bytes) -> bool:
        """Decode a raw proprio message (from Zenoh) and :meth:`step` it; bad bytes are counted."""
        try:
            frames = codec.decode_as(payload, ProprioFrames)
        except WireError as err:
            self._reject(err.reason, str(err))
            self.tick()
            return False
        return self.step(frames)

    def poll(self, frames: ProprioFrames | None = None) -> None:
        """Note the newest frames (pose, twist, mission time for the status) and publish what is due.

        For owners that step the pipeline themselves (e.g. a simulated scout).
        """
        if frames is not None:
            self._latest = frames
            self._frames_seen += int(frames.n)
        self.tick()

    def subscribe_proprio(self, into: queue.Queue[bytes]) -> None:
        """Subscribe to ``keys.proprio``; the callback only puts raw bytes into ``into`` (full: dropped)."""
        if self._session is None:
            raise SettingsError("--proprio zenoh needs a Zenoh session (not with --no-publish)")

        def on_sample(sample: zenoh.Sample) -> None:
            try:
                into.put_nowait(sample.payload.to_bytes())
            except queue.Full:
                self.counters["proprio_queue_full"] += 1

        self._stack.enter_context(contextlib.closing(_Undeclare(
            self._session.declare_subscriber(keys.proprio(self.mission, self.agent), on_sample))))

    # ---- publishing -----------------------------------------------------------------------------

    def tick(self) -> None:
        """Publish the deltas and the status if their wall-clock periods are due."""
        now = self.clock()
        if now >= self._next_publish:
            self.publish_deltas()
            self._next_publish = max(self._next_publish + self.settings.publish_period_s, now)
        if now >= self._next_status:
            self.publish_status()
            self._next_status = max(self._next_status + self.settings.status_period_s, now)

    def _publisher(self, tile: TileKey) -> zenoh.Publisher:
        pub = self._publishers.get(tile)
        if pub is None and self._session is not None:
            pub = self._publishers[tile] = self._session.declare_publisher(
                keys.delta(self.mission, self.agent, *tile),
                congestion_control=zenoh.CongestionControl.DROP, priority=_PRIORITY,
            )
        assert pub is not None
        return pub

    def publish_deltas(self, final: bool = False) -> list[TileDelta]:
        """Take one delta per dirty tile, put them (through the fault injector), store the new states.

        Returns the deltas taken (what the grid now counts as published), whatever the faults did.
        """
        with self.lock:
            deltas = self.grid.take_deltas()
            states = [self.grid.tile_state(*d.tile) for d in deltas] if self.store is not None else []
        puts = self.faults.route(deltas, final=final) if self.faults is not None else deltas
        if final and self.faults is not None:
            puts = puts + self.faults.release()
        if self._session is not None:
            for delta in puts:
                self._publisher((delta.tile[0], delta.tile[1])).put(codec.encode(delta))
            self.counters["delta_puts"] += len(puts)
        self.counters["deltas_published"] += len(deltas)
        if self.store is not None and states:
            try:
                self.counters["state_bytes_written"] += self.store.write(s for s in states if s is not None)
            except Exception as err:  # StateStoreError, disk full: the live epoch is still served
                self.counters["state_write_errors"] += 1
                log.error("state store write failed: %s", err)
        return deltas

    def status(self) -> AgentStatus:
        """The AgentStatus as of now (digest of the live epoch, held epochs from disk, counters)."""
        with self.lock:
            digest = self.grid.digest()
            counters = self._counters_locked()
        frames = self._latest
        if frames is not None:
            q = frames.base_q[-1]
            pose = Pose(p=tuple(float(x) for x in frames.base_p[-1]), q=tuple(float(x) for x in q))  # type: ignore[arg-type]
            w_mission = _rotate(q, frames.base_w[-1])
            twist = Twist(v=tuple(float(x) for x in frames.base_v[-1]), w=tuple(float(x) for x in w_mission))  # type: ignore[arg-type]
            t = float(frames.t[-1])
        else:
            pose = Pose(p=(0.0, 0.0, 0.0), q=(0.0, 0.0, 0.0, 1.0))
            twist = Twist(v=(0.0, 0.0, 0.0), w=(0.0, 0.0, 0.0))
            t = 0.0
        return AgentStatus(
            mission=self.mission, agent=self.agent, epoch=self.epoch, t=t, robot=self.settings.robot,
            pose=pose, twist=twist, digest=digest, held=self.held.held(), counters=counters,
        )

    def _counters_locked(self) -> dict[str, int]:
        out: dict[str, int] = {f"grid_{k}": int(v) for k, v in self.grid.counters.items()}
        out["frames"] = self._frames_seen
        if self.pipeline is not None:
            pc = self.pipeline.counters.as_dict()
            out.update({k: int(v) for k, v in pc.items()})
            out["slips"] = int(pc.get("slip_events", 0))
        out["deltas"] = int(self.grid.counters.get("deltas", 0))
        out.update(self.counters)
        out.update({f"proprio_rejected_{k}": v for k, v in self._rejects.items()})
        if self.faults is not None:
            out.update(self.faults.stats.as_counters())
        if self.store is not None:
            out.update({f"state_rejected_{k}": v for k, v in self.store.rejects.items()})
        return out

    def publish_status(self) -> AgentStatus:
        status = self.status()
        payload = codec.encode(status)
        if len(payload) > limits.MAX_STATUS_BYTES and status.held:
            # the live digest matters most: leave the oldest held epochs out until the status fits
            held = list(status.held)
            while held and len(payload) > limits.MAX_STATUS_BYTES:
                held.pop(0)
                status = status.model_copy(update={"held": held})
                payload = codec.encode(status)
            self.counters["status_held_truncated"] = self.counters.get("status_held_truncated", 0) + 1
        if self._status_pub is not None:
            self._status_pub.put(payload)
            self.counters["status_sent"] += 1
        return status

    # ---- state queryable ------------------------------------------------------------------------

    def _keyexpr(self, tile: TileKey) -> zenoh.KeyExpr:
        ke = self._keyexprs.get(tile)
        if ke is None:
            ke = self._keyexprs[tile] = zenoh.KeyExpr(keys.state(self.mission, self.agent, *tile))
        return ke

    def state_replies(self, selector: str) -> list[tuple[str, bytes]]:
        """``(key, TileState bytes)`` for every (epoch held, tile) whose state key intersects ``selector``.

        Live epoch first (from the grid), then earlier epochs oldest first (from the store).
        """
        try:
            parsed = keys.parse(selector)
            wanted: TileKey | None = parsed.tile if parsed.kind == "state" else None
            concrete = parsed.kind == "state"
        except keys.KeyExprError:
            wanted, concrete = None, False
        query_ke = None if concrete else zenoh.KeyExpr(selector)

        def matches(tile: TileKey) -> bool:
            if concrete:
                return tile == wanted
            assert query_ke is not None
            return bool(query_ke.intersects(self._keyexpr(tile)))

        live: list[TileState] = []
        with self.lock:
            for tx, ty, _seq in self.grid.digest():
                if matches((tx, ty)):
                    state = self.grid.tile_state(tx, ty)
                    if state is not None:
                        live.append(state)
        out = [(keys.state(self.mission, self.agent, *s.tile), codec.encode(s)) for s in live]
        for _epoch, tiles in sorted(self.held.epochs.items()):
            for tile, stored in sorted(tiles.items()):
                if matches(tile):
                    out.append((keys.state(self.mission, self.agent, *tile), stored.payload))
        return out

    def _on_query(self, query: zenoh.Query) -> None:
        """Reply, then drop the query at once (a held Query keeps the querier's get open)."""
        try:
            self.counters["queries"] += 1
            for key, payload in self.state_replies(str(query.key_expr)):
                query.reply(key, payload)
                self.counters["state_replies"] += 1
        except Exception:  # a Zenoh thread must never die of one bad query
            self.counters["query_errors"] += 1
            log.exception("state query %s failed", query.key_expr)
        finally:
            query.drop()

    # ---- graceful shutdown ----------------------------------------------------------------------

    def applied_on_server(self) -> dict[EpochTile, int] | None:
        """What the fusion server(s) hold of this agent, ``{(epoch, tx, ty): seq}``; None: no answer.

        Several servers (sharded fusion) may answer: the highest seq per tile wins.
        """
        if self._session is None:
            return None
        applied: dict[EpochTile, int] = {}
        answered = False
        for msg in decoded_replies(self._session, keys.fused_applied(self.mission, self.agent), AppliedList,
                                   self.settings.applied_query_timeout_s):
            answered = True
            for epoch, tx, ty, seq in msg.applied:
                key = (int(epoch), int(tx), int(ty))
                applied[key] = max(applied.get(key, 0), int(seq))
        return applied if answered else None

    def missing_on_server(self) -> Missing:
        """Tile states (live epoch first, then held epochs) the server does not hold at their newest seq.

        All of them when no server answers. Held epochs count too: a restarted agent waits until the
        server has healed what its previous epoch lost, not only its own epoch.
        """
        with self.lock:
            want = [(self.epoch, tx, ty, seq) for tx, ty, seq in self.grid.digest()]
        want += [(epoch, tx, ty, seq) for epoch, tiles in self.held.held() for tx, ty, seq in tiles]
        if not want:
            return []
        applied = self.applied_on_server()
        if applied is None:
            return want
        return [(e, tx, ty, seq) for e, tx, ty, seq in want if applied.get((e, tx, ty), 0) < seq]

    def shutdown(self, timeout_s: float | None = None, abort: threading.Event | None = None) -> Missing:
        """Flush: last deltas and status, then wait for the server to hold every tile (see module doc).

        Returns what is still missing at the end (empty: the server has everything). ``abort`` ends the
        wait early (a second SIGINT).
        """
        if self.pipeline is not None:
            with self.lock:
                self.pipeline.flush()  # open footholds are observations too
        self.publish_deltas(final=True)
        self.publish_status()
        self._next_status = self.clock() + self.settings.status_period_s
        if self._session is None:
            return []
        timeout_s = self.settings.flush_timeout_s if timeout_s is None else timeout_s
        deadline = self.clock() + timeout_s
        missing = self.missing_on_server()
        while missing and self.clock() < deadline and not (abort is not None and abort.is_set()):
            if self.clock() >= self._next_status:
                self.publish_status()
                self._next_status = self.clock() + self.settings.status_period_s
            time.sleep(min(0.05, max(0.0, deadline - self.clock())))
            missing = self.missing_on_server()
        self.counters["flush_missing"] = len(missing)
        if missing:
            where = f"kept in {self.store.dir}" if self.store else "lost with this epoch"
            log.warning("%s/%s: fusion server lacks %d tile(s) after %.1f s (%s): %s", self.mission,
                        self.agent, len(missing), timeout_s, where, missing[:20])
        else:
            log.info("%s/%s: fusion server holds every tile of epoch %d (and of %d held epoch(s))",
                     self.mission, self.agent, self.epoch, len(self.held.epochs))
        return missing


class _Undeclare:
    """Adapter so ``contextlib.closing`` undeclares a Zenoh entity when the node's stack unwinds."""

    def __init__(self, entity: Any) -> None:
        self.entity = entity

    def close(self) -> None:
        with contextlib.suppress(Exception):  # already gone with a closed session
            self.entity.undeclare()


__all__ = ["AgentNode"]
