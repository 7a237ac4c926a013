"""One mission's fused map: per-contribution tiles ``C`` with their last applied ``seq``, and the fused
tiles that are the CellStats merge of every contribution (docs/design.md "Fusion protocol").

A contribution is keyed by ``(agent, epoch, tx, ty)``. Deltas merge into ``C`` strictly in ``seq``
order (``seq == last+1``); older seqs are duplicates, newer ones are gaps that the caller heals with a
state query. A ``TileState`` (the cumulative merge of deltas ``1..seq``) replaces ``C`` when it is newer.

The hot path is :meth:`MissionMap.merge_columns`: many deltas at once, given as concatenated columns
(:class:`DeltaColumns`); the seq rules are applied here, the merge itself into the contributions'
rows of the mission's :class:`~fusion_server.tile_pool.TilePool` (one compiled pass per layer, entry
by entry in order, whatever the number of deltas).

Fused tiles are lazy: writes only merge into ``C`` and mark the tile stale; a read (``fused_tile``,
``bounds``) rebuilds a stale tile from its contributions and caches it until the next change. Writes
outnumber reads by orders of magnitude (every delta is a write, a dashboard reads a tile a second), so
merging each delta twice — into ``C`` and into the fused tile — cost the ingest a third of its time.

Not thread-safe on its own: the :class:`~fusion_server.registry.Registry` lock guards every call.
"""

from __future__ import annotations

import enum
import math
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from fusion_server.tile_pool import SLIP_FIELDS, STATS_FIELDS, IntArray, TilePool, overwrite
from schemas.geometry import CELLS_PER_TILE, TILE_CELLS
from schemas.limits import SLIP_LAYER, STATS_LAYERS, GiaSupport
from schemas.messages import AgentStatus, Pose, TileDelta, TileMessage, TileState, Twist
from schemas.tile import TileData
from schemas.tile_batch import TileBatch
from schemas.wire.layer_batch import segment_offsets

TileKey = tuple[int, int]
ContribKey = tuple[str, int, int, int]
"""``(agent, epoch, tx, ty)``."""


class ApplyResult(enum.Enum):
    APPLIED = "applied"
    DUPLICATE = "duplicate"
    GAP = "gap"


# ---- columns: the batch form of many deltas ------------------------------------------------------

@dataclass
class LayerColumns:
    """One layer's touched cells of many deltas, concatenated in segments: delta ``row[s]``'s cells
    are ``k[offsets[s]:offsets[s+1]]`` (the decoded batch's own form, :class:`LayerBatch`).

    ``values`` holds ``n, mean, m2, min, max`` for CellStats layers and ``footholds, events`` for the
    slip layer, in any numeric dtype (the wire's u4/f8/f4 as decoded: the merge widens them itself).
    """

    k: npt.NDArray[np.integer[Any]]
    row: IntArray
    offsets: IntArray
    values: dict[str, np.ndarray]


@dataclass
class DeltaColumns:
    """Header fields of N deltas of one mission (lists, index = delta) and their layers as columns."""

    agent: list[str] = field(default_factory=list)
    epoch: list[int] = field(default_factory=list)
    tile: list[TileKey] = field(default_factory=list)
    seq: list[int] = field(default_factory=list)
    t: list[float] = field(default_factory=list)
    layers: dict[str, LayerColumns] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.seq)


def columns_of(messages: Iterable[TileMessage]) -> DeltaColumns:
    """Columns of already-validated delta models (one list pass per field, one concatenate per array)."""
    msgs = list(messages)
    cols = DeltaColumns(
        agent=[m.agent for m in msgs], epoch=[int(m.epoch) for m in msgs],
        tile=[(int(m.tile[0]), int(m.tile[1])) for m in msgs], seq=[int(m.seq) for m in msgs],
        t=[float(m.t) for m in msgs])
    for name in (*STATS_LAYERS, SLIP_LAYER):
        owners: list[int] = []
        found: list[Any] = []
        for i, m in enumerate(msgs):
            layer = m.slip if name == SLIP_LAYER else m.layers.get(name)
            if layer is not None:
                owners.append(i)
                found.append(layer)
        if not found:
            continue
        ks = [layer.k for layer in found]
        lengths = np.fromiter((k.shape[0] for k in ks), np.int64, len(ks))
        names = SLIP_FIELDS if name == SLIP_LAYER else STATS_FIELDS
        cols.layers[name] = LayerColumns(
            k=np.concatenate(ks), row=np.asarray(owners, np.int64), offsets=segment_offsets(lengths),
            values={f: np.concatenate([getattr(layer, f) for layer in found]) for f in names})
    return cols


def columns_of_batch(batch: TileBatch) -> DeltaColumns:
    """Columns of a decoded batch (:func:`schemas.codec.decode_tile_batch`), sharing its arrays."""
    cols = DeltaColumns(agent=batch.agent, epoch=batch.epoch, tile=batch.tile, seq=batch.seq, t=batch.t)
    for name, layer in batch.layers.items():
        cols.layers[name] = LayerColumns(k=layer.k, row=layer.row, offsets=layer.offsets, values=layer.fields)
    return cols


# ---- agents -------------------------------------------------------------------------------------

@dataclass
class AgentInfo:
    """What the server knows about one agent of a mission (REST ``/agents``, dashboard)."""

    agent: str
    mission: str
    epoch: int = 0
    robot: str | None = None
    pose: Pose | None = None
    twist: Twist | None = None
    t: float | None = None
    """Mission time (s) of the newest status."""
    last_seen: float = 0.0
    """Wall time (``time.time()``) of the newest message from this agent."""
    online: bool = False
    trail: deque[tuple[float, float, float]] = field(default_factory=lambda: deque(maxlen=2000))
    """``(t, x, y)``: mission time (s) and position (m), decimated."""
    applied: int = 0
    duplicated: int = 0
    resynced: int = 0
    gaps: int = 0
    epochs: set[int] = field(default_factory=set)
    counters: dict[str, int] = field(default_factory=dict)
    task_target: tuple[float, float] | None = None
    """The exploration target the scout last reported walking to (its status), None without one."""
    task_state: str | None = None
    """Its task's state by its own account (``AgentStatus.task_state``)."""
    fallen: bool = False
    """The scout reported that it fell."""

    def observe_status(self, status: AgentStatus, now: float, min_dist_m: float, min_dt_s: float) -> None:
        """Take a status: pose, epoch, decimated trail (a point every ``min_dist_m`` or ``min_dt_s``)."""
        self.epoch = int(status.epoch)
        self.epochs.add(self.epoch)
        self.robot = status.robot
        self.pose = status.pose
        self.twist = status.twist
        self.t = float(status.t)
        self.last_seen = now
        self.counters = dict(status.counters)
        self.task_target = None if status.task_target is None else (
            float(status.task_target[0]), float(status.task_target[1]))
        self.task_state = status.task_state
        self.fallen = bool(status.fallen)
        x, y = float(status.pose.p[0]), float(status.pose.p[1])
        if self.trail:
            t0, x0, y0 = self.trail[-1]
            if math.hypot(x - x0, y - y0) < min_dist_m and abs(self.t - t0) < min_dt_s:
                return
        self.trail.append((self.t, x, y))


# ---- contributions and the mission map -----------------------------------------------------------

@dataclass
class Contribution:
    """``C`` of one ``(agent, epoch, tile)``: the merge of its deltas ``1..seq``."""

    data: TileData
    seq: int = 0
    t: float = 0.0
    """Mission time (s) of the newest observation in ``data``."""
    row: int = -1
    """``data``'s row in the mission's tile pool."""


@dataclass
class ContributionSnapshot:
    """A copy of one contribution, taken under the lock for the store."""

    agent: str
    epoch: int
    tx: int
    ty: int
    seq: int
    t: float
    data: TileData | None
    """None once ``blob`` holds the stored form (:meth:`MissionMap.take_dirty` with ``encode``)."""
    blob: bytes | None = None


class MissionMap:
    """The fused map of one mission (see the module docstring)."""

    def __init__(self, mission: str, res_m: float, gia_support: GiaSupport, trail_len: int = 2000) -> None:
        self.mission = mission
        self.res_m = float(res_m)
        self.gia_support = gia_support
        self.version = 0
        self.agents: dict[str, AgentInfo] = {}
        self._trail_len = trail_len
        self._contrib: dict[ContribKey, Contribution] = {}
        self._by_tile: dict[TileKey, list[ContribKey]] = {}
        self._pool = TilePool()
        self._fused: dict[TileKey, TileData] = {}
        """Cached fused tiles; a tile missing here (but in ``_by_tile``) is rebuilt on read."""
        self._extent: dict[TileKey, tuple[int, int, int, int] | None] = {}
        """Cached ``(ix0, iy0, ix1, iy1)`` (cells, exclusive upper) of each tile's known cells."""
        self._tile_version: dict[TileKey, int] = {}
        self._changed: set[TileKey] = set()
        self._dirty: set[ContribKey] = set()

    # ---- agents -------------------------------------------------------------------------------

    def agent(self, name: str) -> AgentInfo:
        """The AgentInfo of ``name``, created on first use."""
        info = self.agents.get(name)
        if info is None:
            info = self.agents[name] = AgentInfo(name, self.mission, trail=deque(maxlen=self._trail_len))
        return info

    # ---- writes (batch level: the ingest calls these, then finish_batch) ----------------------

    def merge_columns(self, cols: DeltaColumns) -> list[ApplyResult]:
        """Apply deltas in order (seq rules per contribution); merge every accepted one. The caller
        calls :meth:`finish_batch` afterwards."""
        results = [ApplyResult.APPLIED] * len(cols)
        keys = [(a, e, t[0], t[1]) for a, e, t in zip(cols.agent, cols.epoch, cols.tile, strict=True)]
        last_of: dict[ContribKey, int] = {}
        slot_index: dict[ContribKey, int] = {}
        slot_of = [-1] * len(cols)
        dropped: list[tuple[str, bool]] = []
        contrib_get = self._contrib.get
        for i, (key, seq) in enumerate(zip(keys, cols.seq, strict=True)):
            last = last_of.get(key)
            if last is None:
                contrib = contrib_get(key)
                last = contrib.seq if contrib is not None else 0
            if seq == last + 1:
                last_of[key] = seq
                slot = slot_index.get(key)
                if slot is None:
                    slot = slot_index[key] = len(slot_index)
                slot_of[i] = slot
                continue
            last_of[key] = last
            results[i] = ApplyResult.DUPLICATE if seq <= last else ApplyResult.GAP
            dropped.append((key[0], seq <= last))
        for agent, duplicate in dropped:
            info = self.agent(agent)
            if duplicate:
                info.duplicated += 1
            else:
                info.gaps += 1
        if slot_index:
            slots = list(slot_index)
            slot_arr = np.asarray(slot_of, np.int64)
            applied = slot_arr >= 0
            t_max = np.full(len(slots), -np.inf)
            np.maximum.at(t_max, slot_arr[applied], np.asarray(cols.t, np.float64)[applied])
            counts = np.bincount(slot_arr[applied], minlength=len(slots)).tolist()
            for key, count, t in zip(slots, counts, t_max.tolist(), strict=True):
                contrib = contrib_get(key) or self._new_contribution(key)
                contrib.seq = last_of[key]
                contrib.t = max(contrib.t, t)
                info = self.agent(key[0])
                info.applied += count
                info.epochs.add(key[1])
            self._merge_slots(cols, slot_arr, slots)
        return results

    def _merge_slots(self, cols: DeltaColumns, slot_of: IntArray, slots: list[ContribKey]) -> None:
        """Merge the accepted deltas (``slot_of[i]`` = the contribution of delta i, -1 = not applied)
        into their contributions: per layer, one compiled pass over the layer's segments into the
        contributions' pool rows. Their fused tiles only go stale (rebuilt when read)."""
        self._dirty.update(slots)
        tiles = {(key[2], key[3]) for key in slots}
        self._changed.update(tiles)
        self._stale(tiles)
        contrib = self._contrib
        contrib_rows = np.fromiter((contrib[key].row for key in slots), np.int64, len(slots))
        for name, layer in cols.layers.items():
            if layer.k.shape[0]:
                self._pool.merge(name, contrib_rows, slot_of[layer.row], layer.offsets, layer.k, layer.values)

    def _stale(self, tiles: Iterable[TileKey]) -> None:
        """Forget the cached fused tile and extent of ``tiles`` (they changed)."""
        fused, extent = self._fused, self._extent
        for tile in tiles:
            fused.pop(tile, None)
            extent.pop(tile, None)

    def merge_state(self, state: TileMessage) -> bool:
        """A resync reply, keyed by its own (agent, epoch, tile): replaces ``C`` when ``seq > last``."""
        tx, ty = int(state.tile[0]), int(state.tile[1])
        key = (state.agent, int(state.epoch), tx, ty)
        contrib = self._contrib.get(key)
        if contrib is not None and state.seq <= contrib.seq:
            return False
        if state.seq <= 0:
            return False
        if contrib is None:
            contrib = self._new_contribution(key)
        overwrite(contrib.data, TileData.from_message(state))
        contrib.seq = int(state.seq)
        contrib.t = float(state.t)
        info = self.agent(state.agent)
        info.resynced += 1
        info.epochs.add(key[1])
        self._stale([(tx, ty)])
        self._dirty.add(key)
        self._changed.add((tx, ty))
        return True

    def restore(self, contributions: Iterable[ContributionSnapshot]) -> int:
        """Load contributions from the store (no dirty marks), then rebuild the fused tiles."""
        tiles: set[TileKey] = set()
        count = 0
        for snap in contributions:
            key = (snap.agent, snap.epoch, snap.tx, snap.ty)
            if snap.data is None:
                raise ValueError(f"snapshot {key} carries no data to restore")
            contrib = self._contrib.get(key) or self._new_contribution(key)
            overwrite(contrib.data, snap.data)
            contrib.seq, contrib.t = snap.seq, snap.t
            self.agent(snap.agent).epochs.add(snap.epoch)
            tiles.add((snap.tx, snap.ty))
            count += 1
        self._stale(tiles)
        self._changed.update(tiles)
        return count

    def finish_batch(self) -> list[TileKey]:
        """End a merge batch: bump ``version`` once if anything changed; the changed tiles."""
        if not self._changed:
            return []
        self.version += 1
        tiles = sorted(self._changed)
        for tile in tiles:
            self._tile_version[tile] = self.version
        self._changed.clear()
        return tiles

    def take_dirty(self, encode: Callable[[ContributionSnapshot], bytes] | None = None
                   ) -> list[ContributionSnapshot]:
        """The contributions changed since the previous call (for a group commit): copies of their
        data, or with ``encode`` their stored form, computed right here from the live arrays (under
        the caller's lock) — which spares copying every changed tile first (~50 µs a full tile)."""
        keys_ = list(self._dirty)
        self._dirty.clear()
        contribs = [self._contrib[key] for key in keys_]
        if encode is not None:
            out = []
            for key, c in zip(keys_, contribs, strict=True):
                snap = ContributionSnapshot(key[0], key[1], key[2], key[3], c.seq, c.t, c.data)
                snap.blob, snap.data = encode(snap), None
                out.append(snap)
            return out
        copies = self._pool.copy_rows([c.row for c in contribs])
        return [ContributionSnapshot(key[0], key[1], key[2], key[3], c.seq, c.t, data)
                for key, c, data in zip(keys_, contribs, copies, strict=True)]

    def _new_contribution(self, key: ContribKey) -> Contribution:
        row, data = self._pool.new()
        contrib = self._contrib[key] = Contribution(data, row=row)
        self._by_tile.setdefault((key[2], key[3]), []).append(key)
        return contrib

    def _fused_of(self, tile: TileKey) -> TileData | None:
        """The fused tile (cached; rebuilt from the contributions when stale), None when unknown."""
        fused = self._fused.get(tile)
        if fused is None:
            keys_ = self._by_tile.get(tile)
            if not keys_:
                return None
            fused = TileData()
            for key in keys_:
                fused.merge(self._contrib[key].data)
            self._fused[tile] = fused
        return fused

    # ---- single-message API (tests, REST tools): each call is its own batch ------------------

    def apply_delta(self, d: TileDelta) -> ApplyResult:
        """Merge one delta (``seq == last+1``), or report it a duplicate or a gap (dropped)."""
        result = self.merge_columns(columns_of([d]))[0]
        self.finish_batch()
        return result

    def apply_state(self, s: TileState) -> bool:
        """Take one resync reply; True when it replaced its contribution."""
        changed = self.merge_state(s)
        self.finish_batch()
        return changed

    # ---- reads --------------------------------------------------------------------------------

    def fused_tile(self, tx: int, ty: int) -> TileData | None:
        """A copy of the fused tile (safe to use after the lock is released), None when unknown."""
        tile = self._fused_of((int(tx), int(ty)))
        return tile.copy() if tile is not None else None

    def tile_version(self, tx: int, ty: int) -> int:
        """The map version at which the tile last changed (0 = never)."""
        return self._tile_version.get((int(tx), int(ty)), 0)

    def tile_t(self, tx: int, ty: int) -> float:
        """Mission time (s) of the newest observation in the fused tile (0 when unknown)."""
        keys_ = self._by_tile.get((int(tx), int(ty)), [])
        return max((self._contrib[key].t for key in keys_), default=0.0)

    def tiles(self) -> list[TileKey]:
        return sorted(self._by_tile)

    def bounds(self) -> tuple[float, float, float, float] | None:
        """``(xmin, ymin, xmax, ymax)``: outer edges of the known cells, None when none is known."""
        extents = [e for e in map(self._extent_of, self._by_tile) if e is not None]
        if not extents:
            return None
        r = self.res_m
        return (min(e[0] for e in extents) * r, min(e[1] for e in extents) * r,
                max(e[2] for e in extents) * r, max(e[3] for e in extents) * r)

    def _extent_of(self, tile: TileKey) -> tuple[int, int, int, int] | None:
        """``(ix0, iy0, ix1, iy1)`` (cells, upper bounds exclusive) of the tile's known cells (cached):
        the union of its contributions' known cells, without merging them."""
        if tile in self._extent:
            return self._extent[tile]
        fused = self._fused.get(tile)
        if fused is not None:
            known = fused.known()
        else:
            known = np.zeros(CELLS_PER_TILE, np.bool_)
            for key in self._by_tile.get(tile, []):
                known |= self._contrib[key].data.known()
        k = np.flatnonzero(known)
        extent = None
        if k.size:
            tx, ty = tile
            ix = tx * TILE_CELLS + k % TILE_CELLS
            iy = ty * TILE_CELLS + k // TILE_CELLS
            extent = (int(ix.min()), int(iy.min()), int(ix.max()) + 1, int(iy.max()) + 1)
        self._extent[tile] = extent
        return extent

    def contributors(self, tx: int, ty: int, k: int) -> list[str]:
        """Agents with data in cell ``k`` of tile ``(tx, ty)`` in any layer (sorted, unique)."""
        if not 0 <= int(k) < CELLS_PER_TILE:
            return []
        names = set()
        for key in self._by_tile.get((int(tx), int(ty)), []):
            data = self._contrib[key].data
            if data.footholds[k] > 0 or data.events[k] > 0 or any(s.n[k] > 0 for s in data.stats.values()):
                names.add(key[0])
        return sorted(names)

    def agent_tile(self, agent: str, tx: int, ty: int) -> TileData | None:
        """The merge of ``agent``'s contributions (all its epochs) to one tile, None when it has none."""
        keys = [key for key in self._by_tile.get((int(tx), int(ty)), []) if key[0] == agent]
        if not keys:
            return None
        out = TileData()
        for key in keys:
            out.merge(self._contrib[key].data)
        return out

    def applied(self, agent: str) -> list[tuple[int, int, int, int]]:
        """``(epoch, tx, ty, seq)`` of every contribution of ``agent`` (sorted)."""
        return sorted((e, tx, ty, c.seq) for (a, e, tx, ty), c in self._contrib.items() if a == agent)

    def applied_seq(self, agent: str, epoch: int, tx: int, ty: int) -> int:
        c = self._contrib.get((agent, int(epoch), int(tx), int(ty)))
        return c.seq if c is not None else 0

    def lagging(self, status: AgentStatus) -> list[tuple[int, int, int]]:
        """``(epoch, tx, ty)`` whose applied seq is below the status's digest (its epoch) or held list."""
        out = []
        entries = [(int(status.epoch), status.digest), *[(int(e), d) for e, d in status.held]]
        for epoch, digest in entries:
            for tx, ty, seq in digest:
                if self.applied_seq(status.agent, epoch, tx, ty) < seq:
                    out.append((epoch, int(tx), int(ty)))
        return out

    def contribution_count(self) -> int:
        return len(self._contrib)


def merged_tiles(groups: Iterable[dict[TileKey, TileData]]) -> dict[TileKey, TileData]:
    """Offline merge of several tile maps (tests compare the fused map with it)."""
    out: dict[TileKey, TileData] = {}
    for tiles in groups:
        for key, data in tiles.items():
            out.setdefault(key, TileData()).merge(data)
    return out


__all__ = [
    "STATS_LAYERS", "AgentInfo", "ApplyResult", "Contribution", "ContributionSnapshot", "DeltaColumns",
    "LayerColumns", "MissionMap", "columns_of", "columns_of_batch", "merged_tiles",
]
