"""The ingest thread: drain the bounded queue in batches, decode, validate, merge, notify.

Zenoh callbacks only :meth:`Ingest.offer` ``(kind, key, payload)`` — a non-blocking put that drops and
counts when the queue is full (a dropped delta is a gap the resync heals; a stalled Zenoh callback
would make the router close our transport, which is far worse). Resync replies come from our own
worker threads and may wait a little for room (:meth:`Ingest.put_reply`).

One batch, in arrival order: every delta is decoded with :mod:`schemas.codec` and checked against its
key and its mission (``res``, ``gia_support``); runs of deltas merge together through
:meth:`MissionMap.merge_columns` (a state reply in between first flushes the run, so seq order is
kept). Statuses are looked at after the batch's merges, so the deltas ahead of them in the queue
count as applied before anti-entropy compares digests. Then, outside the lock: ``fused/updates`` per
changed mission, listener events, and resync requests for gaps and lagging digests.

Every rejected message is counted as ``rejected_<reason>`` and kept as a dead letter; nothing a peer
sends can stop this loop.
"""

from __future__ import annotations

import contextlib
import logging
import math
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import msgpack
import numpy as np

from fusion_server.errors import RejectedMessage
from fusion_server.fused_map import (
    SLIP_FIELDS,
    STATS_FIELDS,
    ApplyResult,
    DeltaColumns,
    LayerColumns,
    MissionMap,
)
from fusion_server.registry import Registry
from fusion_server.settings import FusionSettings
from schemas import codec, keys, limits
from schemas.errors import WireError
from schemas.messages import AgentStatus, TileDelta, TileState, _TileBase

log = logging.getLogger(__name__)

Item = tuple[str, str, bytes]
"""``(kind, key, payload)``; kind ∈ delta, status, state, token_put, token_delete."""
ResyncRequest = Callable[[str, str, int, int], None]
"""``(mission, agent, tx, ty)``: ask the agent for every epoch it holds of that tile."""
PublishUpdates = Callable[[str, int, list[tuple[int, int]]], None]

_MAX_DB_INT = 2**63 - 1
"""SQLite's INTEGER range; larger epochs/seqs could not be stored."""
_STOP = ("stop", "", b"")


@dataclass
class BatchOutcome:
    """What one batch did (returned for tests and the bench)."""

    updates: dict[str, tuple[int, list[tuple[int, int]]]] = field(default_factory=dict)
    events: list[dict[str, Any]] = field(default_factory=list)
    resync: set[tuple[str, str, int, int]] = field(default_factory=set)
    applied: int = 0
    rejected: int = 0


# ---- the hot path: deltas straight from msgpack into columns ---------------------------------------
#
# ``codec.decode`` builds pydantic models (tens of µs a delta); at tens of thousands of deltas per
# second that alone would exceed the budget. A well-formed delta is therefore read here straight into
# batch columns, with exactly the codec's checks, the array ones vectorised over the whole batch. The
# fast path only ever *accepts*: a delta it has any doubt about (wrong type, odd field, a bad value
# found by the batch checks) goes through ``codec.decode`` instead, which accepts it or raises the
# canonical WireError. So what is accepted is a subset of what the codec accepts, with the same values
# (tests/fusion_server/test_ingest.py checks both directions on mutated payloads).

_ALLOWED = frozenset({"v", "kind", "mission", "agent", "epoch", "tile", "res", "T", "seq", "t",
                      "gia_support", "layers"})
_REQUIRED = frozenset({"v", "kind", "mission", "agent", "epoch", "tile", "res", "seq", "t"})
_STATS_BYTES = {"k": 2, "n": 4, "mean": 8, "m2": 8, "min": 4, "max": 4}
_SLIP_BYTES = {"k": 2, "footholds": 4, "events": 4}
_STATS_KEYS = frozenset(_STATS_BYTES)
_SLIP_KEYS = frozenset(_SLIP_BYTES)
_WIRE_DTYPES = {"k": "<u2", "n": "<u4", "mean": "<f8", "m2": "<f8", "min": "<f4", "max": "<f4",
                "footholds": "<u4", "events": "<u4"}
_INTERNAL = {"n": np.int64, "footholds": np.int64, "events": np.int64}


@dataclass
class WireDelta:
    """One delta of a run: header fields and, per layer, its field buffers in wire dtypes."""

    key: str
    payload: bytes
    agent: str
    epoch: int
    tile: tuple[int, int]
    seq: int
    t: float
    layers: dict[str, dict[str, Any]]
    sizes: dict[str, int]
    checked: bool
    """True when the codec built it (arrays already validated)."""


def fast_delta(key: str, payload: bytes, parsed: keys.ParsedKey, res_m: float, gia: str) -> WireDelta | None:
    """A delta that passes every header and size check of the codec and the ingest, else None."""
    if len(payload) > limits.MAX_TILE_BYTES or parsed.kind != "delta" or parsed.tile is None:
        return None
    try:
        body = msgpack.unpackb(payload, raw=False, strict_map_key=True, use_list=True)
    except Exception:
        return None
    if type(body) is not dict or not (body.keys() <= _ALLOWED and body.keys() >= _REQUIRED):
        return None
    v, epoch, seq, tile, res, t = body["v"], body["epoch"], body["seq"], body["tile"], body["res"], body["t"]
    if (type(v) is not int or v != limits.SCHEMA_VERSION or body["kind"] != "tile_delta"
            or body["mission"] != parsed.mission or body["agent"] != parsed.agent  # key ids are valid ids
            or type(body["mission"]) is not str or type(body["agent"]) is not str or body["agent"] == "fused"
            or type(epoch) is not int or not 0 <= epoch <= _MAX_DB_INT
            or type(seq) is not int or not 1 <= seq <= _MAX_DB_INT
            or type(tile) is not list or len(tile) != 2 or type(tile[0]) is not int or type(tile[1]) is not int
            or (tile[0], tile[1]) != parsed.tile
            or abs(tile[0]) > limits.MAX_TILE_COORD or abs(tile[1]) > limits.MAX_TILE_COORD
            or type(res) is not float or res != res_m
            or type(t) is not float or not math.isfinite(t)):
        return None
    big_t = body.get("T", 32)
    if type(big_t) is not int or big_t != 32 or body.get("gia_support", "stride") != gia:
        return None
    layers = body.get("layers", {})
    if type(layers) is not dict:
        return None
    sizes: dict[str, int] = {}
    for name, raw in layers.items():
        if type(raw) is not dict:
            return None
        if name == limits.SLIP_LAYER:
            widths, names = _SLIP_BYTES, _SLIP_KEYS
        elif name in limits.STATS_LAYERS:
            widths, names = _STATS_BYTES, _STATS_KEYS
        else:
            return None
        if raw.keys() != names:
            return None
        k = raw["k"]
        if type(k) is not bytes or len(k) & 1:
            return None
        size = len(k) >> 1
        if not 1 <= size <= limits.MAX_CELLS_PER_LAYER:
            return None
        for field_name, width in widths.items():
            value = raw[field_name]
            if type(value) is not bytes or len(value) != width * size:
                return None
        sizes[name] = size
    return WireDelta(key, payload, parsed.agent or "", epoch, parsed.tile, seq, t, layers, sizes, False)


def wire_of_model(key: str, payload: bytes, d: TileDelta) -> WireDelta:
    """A codec-validated delta in the same form (its arrays are in wire dtypes already)."""
    layers: dict[str, dict[str, Any]] = {}
    sizes: dict[str, int] = {}
    for name, layer in d.layers.items():
        layers[name] = {f: np.ascontiguousarray(getattr(layer, f)) for f in _STATS_BYTES}
        sizes[name] = int(layer.k.shape[0])
    if d.slip is not None:
        layers[limits.SLIP_LAYER] = {f: np.ascontiguousarray(getattr(d.slip, f)) for f in _SLIP_BYTES}
        sizes[limits.SLIP_LAYER] = int(d.slip.k.shape[0])
    return WireDelta(key, payload, d.agent, int(d.epoch), (int(d.tile[0]), int(d.tile[1])), int(d.seq),
                     float(d.t), layers, sizes, True)


def build_columns(run: list[WireDelta]) -> tuple[DeltaColumns, set[int]]:
    """Columns of a run, and the indices of unchecked deltas whose arrays break the wire rules
    (k not strictly increasing or >= 1024, n < 1, non-finite floats): those must not be merged."""
    cols = DeltaColumns(agent=[d.agent for d in run], epoch=[d.epoch for d in run],
                        tile=[d.tile for d in run], seq=[d.seq for d in run], t=[d.t for d in run])
    bad: set[int] = set()
    for name in (*limits.STATS_LAYERS, limits.SLIP_LAYER):
        members = [i for i, d in enumerate(run) if name in d.layers]
        if not members:
            continue
        lengths = np.fromiter((run[i].sizes[name] for i in members), np.int64, len(members))
        owner = np.repeat(np.asarray(members, np.int64), lengths)
        names = ("k", *SLIP_FIELDS) if name == limits.SLIP_LAYER else ("k", *STATS_FIELDS)
        wire = {f: np.frombuffer(b"".join([run[i].layers[name][f] for i in members]), _WIRE_DTYPES[f])
                for f in names}
        k = wire["k"].astype(np.int64)
        starts = np.zeros(k.shape[0], dtype=bool)
        starts[np.cumsum(lengths[:-1])] = True
        starts[0] = True
        wrong = k >= limits.MAX_CELLS_PER_LAYER
        wrong[1:] |= (k[1:] <= k[:-1]) & ~starts[1:]
        if name != limits.SLIP_LAYER:
            wrong |= wire["n"] == 0
            for f in ("mean", "m2", "min", "max"):
                wrong |= ~np.isfinite(wire[f])
        if wrong.any():
            bad.update(int(i) for i in np.unique(owner[wrong]) if not run[int(i)].checked)
        cols.layers[name] = LayerColumns(
            k=k, owner=owner,
            values={f: wire[f].astype(_INTERNAL.get(f, np.float64)) for f in names if f != "k"})
    return cols, bad


class Ingest:
    """The bounded queue and the thread that drains it (see the module docstring)."""

    def __init__(self, registry: Registry, settings: FusionSettings,
                 publish_updates: PublishUpdates | None = None, request_resync: ResyncRequest | None = None
                 ) -> None:
        self.registry = registry
        self.settings = settings
        self.queue: queue.Queue[Item] = queue.Queue(maxsize=settings.ingest_queue)
        self._publish = publish_updates
        self._resync = request_resync
        self._thread: threading.Thread | None = None
        self._orphans: dict[tuple[str, str], AgentStatus] = {}
        self.pending_dead: list[dict[str, Any]] = []
        """Dead letters not yet written to the store (guarded by the registry lock)."""
        self.pending_agents: dict[tuple[str, str], tuple[dict[str, Any], float]] = {}
        """Newest status per agent not yet written to the store (guarded by the registry lock)."""
        self.idle = threading.Event()
        """Set while the queue is empty and no batch is running (tests wait for it)."""
        self.idle.set()

    def set_outputs(self, publish_updates: PublishUpdates | None, request_resync: ResyncRequest | None) -> None:
        """Where batch results go (the Zenoh side, created after the ingest)."""
        self._publish = publish_updates
        self._resync = request_resync

    # ---- producers ----------------------------------------------------------------------------

    def offer(self, kind: str, key: str, payload: bytes) -> bool:
        """Non-blocking enqueue from a Zenoh callback; False (counted) when the queue is full."""
        try:
            self.idle.clear()
            self.queue.put_nowait((kind, key, payload))
            return True
        except queue.Full:
            self.registry.counters["queue_dropped"] += 1
            self.registry.counters[f"queue_dropped_{kind}"] += 1
            return False

    def put_reply(self, key: str, payload: bytes, timeout_s: float = 1.0) -> bool:
        """Enqueue a resync reply, waiting up to ``timeout_s`` for room."""
        try:
            self.idle.clear()
            self.queue.put(("state", key, payload), timeout=timeout_s)
            return True
        except queue.Full:
            self.registry.counters["queue_dropped"] += 1
            self.registry.counters["queue_dropped_state"] += 1
            return False

    # ---- thread -------------------------------------------------------------------------------

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="fusion-ingest", daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float = 5.0) -> None:
        """Process what is queued, then end the thread."""
        if self._thread is None:
            return
        with contextlib.suppress(queue.Full):
            self.queue.put(_STOP, timeout=timeout_s)
        self._thread.join(timeout_s)
        self._thread = None

    def wait_idle(self, timeout_s: float) -> bool:
        """True once the queue is drained and the last batch finished (or False after the timeout)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.idle.wait(max(0.0, deadline - time.monotonic())) and self.queue.empty():
                return True
            time.sleep(0.005)
        return False

    def _run(self) -> None:
        batch_max = self.settings.ingest_batch
        while True:
            try:
                first = self.queue.get(timeout=0.2)
            except queue.Empty:
                if self.queue.empty():
                    self.idle.set()
                continue
            items = [first]
            while len(items) < batch_max:
                try:
                    items.append(self.queue.get_nowait())
                except queue.Empty:
                    break
            stop = any(item[0] == "stop" for item in items)
            try:
                self.process([item for item in items if item[0] != "stop"])
            except Exception:  # a bug must not end the ingest: count, log, go on
                self.registry.counters["ingest_errors"] += 1
                log.exception("ingest batch failed")
            if self.queue.empty():
                self.idle.set()
            if stop:
                return

    # ---- one batch ----------------------------------------------------------------------------

    def process(self, items: list[Item]) -> BatchOutcome:
        """Decode, validate and merge one batch; then publish, notify and ask for resyncs."""
        out = BatchOutcome()
        counters = self.registry.counters
        runs: dict[str, list[WireDelta]] = {}
        statuses: list[AgentStatus] = []
        gaps: list[tuple[str, str, int, int]] = []
        now = time.time()
        with self.registry.lock:
            counters["batches"] += 1
            touched: set[str] = set()
            for kind, key, payload in items:
                try:
                    if kind == "delta":
                        counters["deltas_received"] += 1
                        parsed = keys.parse(key)
                        wire = self._wire_delta(key, payload, parsed)  # raises before a run exists
                        runs.setdefault(parsed.mission, []).append(wire)
                    elif kind == "state":
                        counters["resync_replies"] += 1
                        s = self._checked_tile(key, payload, TileState, "state")
                        mm = self._mission_for(s)
                        self._flush_run(mm, runs.pop(s.mission, []), gaps, out, now)
                        touched.add(mm.mission)
                        if mm.merge_state(s):
                            counters["resync_applied"] += 1
                        else:
                            counters["resync_stale"] += 1
                    elif kind == "status":
                        counters["status_received"] += 1
                        statuses.append(self._checked_status(key, payload))
                    elif kind in ("token_put", "token_delete"):
                        parsed = keys.parse(key)
                        if parsed.kind == "token" and parsed.agent is not None:
                            self.registry.set_online(parsed.mission, parsed.agent, kind == "token_put")
                    else:
                        raise RejectedMessage("kind", f"unknown queue item kind {kind!r}")
                except (WireError, RejectedMessage, keys.KeyExprError) as err:
                    self._reject(key, payload, err, now, out)
            for mission, run in runs.items():
                if not run:
                    continue
                mm = self.registry.mission(mission) or self._create(mission)
                self._flush_run(mm, run, gaps, out, now)
                touched.add(mission)
            for status in statuses:
                self._take_status(status, now, out)
            self._adopt_orphans(now, out)
            for mission in sorted(touched):
                mm = self.registry.missions[mission]
                tiles = mm.finish_batch()
                if tiles:
                    out.updates[mission] = (mm.version, tiles)
            for m, a, tx, ty in gaps:
                out.resync.add((m, a, tx, ty))
        self._after_batch(out)
        return out

    def _reject(self, key: str, payload: bytes, err: Exception, now: float, out: BatchOutcome) -> None:
        out.rejected += 1
        reason = getattr(err, "reason", "invalid")
        message = getattr(err, "message", str(err))
        letter = self.registry.add_dead_letter(
            reason, key, payload, str(message), self.settings.dead_letter_head_bytes, now)
        self.pending_dead.append(letter)

    def _wire_delta(self, key: str, payload: bytes, parsed: keys.ParsedKey) -> WireDelta:
        """The fast path when it applies, else the codec (which accepts it or raises why not)."""
        mm = self.registry.mission(parsed.mission)
        res_m = mm.res_m if mm is not None else self.registry.default_res_m
        gia = mm.gia_support if mm is not None else self.registry.default_gia_support
        fast = fast_delta(key, payload, parsed, res_m, gia)
        if fast is not None:
            return fast
        self.registry.counters["deltas_slow_path"] += 1
        return wire_of_model(key, payload, self._checked_tile(key, payload, TileDelta, "delta"))

    def _after_batch(self, out: BatchOutcome) -> None:
        for mission, (version, tiles) in out.updates.items():
            if self._publish is not None:
                try:
                    self._publish(mission, version, tiles)
                except Exception:
                    self.registry.counters["publish_errors"] += 1
                    log.exception("publishing fused updates failed")
            self.registry.notify({"type": "tiles", "mission": mission, "version": version,
                                  "tiles": [[tx, ty] for tx, ty in tiles]})
        for event in out.events:
            self.registry.notify(event)
        if self._resync is not None:
            for m, a, tx, ty in sorted(out.resync):
                self._resync(m, a, tx, ty)

    # ---- validation ---------------------------------------------------------------------------

    def _checked_tile(self, key: str, payload: bytes, cls: type[_TileBase], key_kind: str) -> Any:
        parsed = keys.parse(key)
        if parsed.kind != key_kind:
            raise RejectedMessage("mismatch", f"a {cls.__name__} on a {parsed.kind} key")
        msg = codec.decode_as(payload, cls)
        if msg.mission != parsed.mission:
            raise RejectedMessage("mismatch", f"payload mission {msg.mission!r} != key's {parsed.mission!r}")
        if msg.agent != parsed.agent:
            raise RejectedMessage("mismatch", f"payload agent {msg.agent!r} != key's {parsed.agent!r}")
        if tuple(msg.tile) != parsed.tile:
            raise RejectedMessage("mismatch", f"payload tile {tuple(msg.tile)} != key's {parsed.tile}")
        if msg.epoch > _MAX_DB_INT or msg.seq > _MAX_DB_INT:
            raise RejectedMessage("limit", f"epoch/seq above {_MAX_DB_INT}")
        mm = self.registry.mission(msg.mission)
        res_m = mm.res_m if mm is not None else self.registry.default_res_m
        gia = mm.gia_support if mm is not None else self.registry.default_gia_support
        if msg.res != res_m:
            raise RejectedMessage("mismatch", f"res {msg.res} != the mission's {res_m}")
        if msg.gia_support != gia:
            raise RejectedMessage("mismatch", f"gia_support {msg.gia_support!r} != the mission's {gia!r}")
        return msg

    def _checked_status(self, key: str, payload: bytes) -> AgentStatus:
        parsed = keys.parse(key)
        if parsed.kind != "status":
            raise RejectedMessage("mismatch", f"a status on a {parsed.kind} key")
        status = codec.decode_as(payload, AgentStatus)
        if status.mission != parsed.mission or status.agent != parsed.agent:
            raise RejectedMessage(
                "mismatch", f"payload {status.mission}/{status.agent} != key's {parsed.mission}/{parsed.agent}")
        return status

    # ---- merging ------------------------------------------------------------------------------

    def _create(self, mission: str) -> MissionMap:
        return self.registry.create_mission(mission)

    def _mission_for(self, msg: _TileBase) -> MissionMap:
        return self.registry.mission(msg.mission) or self._create(msg.mission)

    def _flush_run(self, mm: MissionMap, run: list[WireDelta], gaps: list[tuple[str, str, int, int]],
                   out: BatchOutcome, now: float) -> None:
        if not run:
            return
        counters = self.registry.counters
        cols, bad = build_columns(run)
        if bad:  # the codec decides about those: a WireError (dead letter) or, if valid, a model
            kept: list[WireDelta] = []
            for i, d in enumerate(run):
                if i not in bad:
                    kept.append(d)
                    continue
                counters["deltas_slow_path"] += 1
                try:
                    kept.append(wire_of_model(d.key, d.payload,
                                              self._checked_tile(d.key, d.payload, TileDelta, "delta")))
                except (WireError, RejectedMessage, keys.KeyExprError) as err:
                    self._reject(d.key, d.payload, err, now, out)
            run = kept
            if not run:
                return
            cols, _ = build_columns(run)
        results = mm.merge_columns(cols)
        for d, result in zip(run, results, strict=True):
            if result is ApplyResult.APPLIED:
                counters["deltas_applied"] += 1
                out.applied += 1
            elif result is ApplyResult.DUPLICATE:
                counters["deltas_duplicate"] += 1
            else:
                counters["deltas_gap"] += 1
                gaps.append((mm.mission, d.agent, d.tile[0], d.tile[1]))
        for agent in {d.agent for d in run}:
            mm.agent(agent).last_seen = now

    def _take_status(self, status: AgentStatus, now: float, out: BatchOutcome) -> None:
        mm = self.registry.mission(status.mission)
        if mm is None:
            # No valid delta yet (or a restarted server with an empty store): remember the status and
            # fetch what its digest lists; the replies create the mission.
            self._orphans[(status.mission, status.agent)] = status
            for epoch_digest in [status.digest, *[d for _, d in status.held]]:
                for tx, ty, _seq in epoch_digest:
                    out.resync.add((status.mission, status.agent, int(tx), int(ty)))
            return
        info = mm.agent(status.agent)
        info.observe_status(status, now, self.settings.trail_min_dist_m, self.settings.trail_min_dt_s)
        for _epoch, tx, ty in mm.lagging(status):
            out.resync.add((status.mission, status.agent, tx, ty))
        self.pending_agents[(status.mission, status.agent)] = (
            codec_json(status), now)
        out.events.append({
            "type": "agent", "mission": status.mission, "agent": status.agent, "epoch": int(status.epoch),
            "t": float(status.t), "pose": {"p": list(status.pose.p), "q": list(status.pose.q)},
            "twist": {"v": list(status.twist.v), "w": list(status.twist.w)}})

    def _adopt_orphans(self, now: float, out: BatchOutcome) -> None:
        for key in [k for k in self._orphans if k[0] in self.registry.missions]:
            self._take_status(self._orphans.pop(key), now, out)


def codec_json(status: AgentStatus) -> dict[str, Any]:
    """A status as JSON-able data (the store's ``agents`` row)."""
    return status.model_dump(mode="json")
