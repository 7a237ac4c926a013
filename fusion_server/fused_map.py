"""One mission's fused map: per-contribution tiles ``C`` with their last applied ``seq``, and the fused
tiles that are the CellStats merge of every contribution (DESIGN.md "Fusion protocol").

A contribution is keyed by ``(agent, epoch, tx, ty)``. Deltas merge into ``C`` strictly in ``seq``
order (``seq == last+1``); older seqs are duplicates, newer ones are gaps that the caller heals with a
state query. A ``TileState`` (the cumulative merge of deltas ``1..seq``) replaces ``C`` when it is newer.

The hot path is :meth:`MissionMap.merge_columns`: many deltas at once, given as concatenated columns
(:class:`DeltaColumns`). Every delta accepted in a batch is grouped by ``(contribution, k)`` with one
sort and ``reduceat``s (the parallel CellStats merge, exact and order-free), and each touched
contribution and fused tile then takes one vectorised ``merge_at`` per layer, whatever the number of
deltas — which is what lets the server keep up with tens of thousands of deltas per second.

Not thread-safe on its own: the :class:`~fusion_server.registry.Registry` lock guards every call.
"""

from __future__ import annotations

import enum
import math
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from schemas.cellstats import CellStats
from schemas.geometry import CELLS_PER_TILE, TILE_CELLS
from schemas.limits import SLIP_LAYER, STATS_LAYERS
from schemas.messages import AgentStatus, Pose, TileDelta, TileState, Twist, _TileBase
from schemas.tile import TileData

TileKey = tuple[int, int]
ContribKey = tuple[str, int, int, int]
"""``(agent, epoch, tx, ty)``."""
STATS_FIELDS = ("n", "mean", "m2", "min", "max")
SLIP_FIELDS = ("footholds", "events")
IntArray = npt.NDArray[np.int64]


class ApplyResult(enum.Enum):
    APPLIED = "applied"
    DUPLICATE = "duplicate"
    GAP = "gap"


# ---- columns: the batch form of many deltas ------------------------------------------------------

@dataclass
class LayerColumns:
    """One layer's touched cells of many deltas, concatenated; ``owner[j]`` is the delta of element j.

    ``values`` holds ``n, mean, m2, min, max`` (int64 / float64) for CellStats layers and
    ``footholds, events`` (int64) for the slip layer.
    """

    k: IntArray
    owner: IntArray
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


def columns_of(messages: Iterable[_TileBase]) -> DeltaColumns:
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
            k=np.concatenate(ks).astype(np.int64),
            owner=np.repeat(np.asarray(owners, np.int64), lengths),
            values={f: _as_internal(f, np.concatenate([getattr(layer, f) for layer in found])) for f in names},
        )
    return cols


def _as_internal(name: str, values: np.ndarray) -> np.ndarray:
    """Wire dtypes (u4 counts, f4 extremes) to the CellStats dtypes (int64, float64)."""
    return values.astype(np.int64 if name in ("n", "footholds", "events") else np.float64)


def _accumulate(g: IntArray, values: dict[str, np.ndarray], size: int, slip: bool
                ) -> tuple[IntArray, dict[str, np.ndarray]]:
    """Merge entries that share a flat index ``g`` (0 <= g < size) with dense bincounts: the touched
    indices (sorted) and one merged entry each. CellStats use the parallel update in closed form
    (``mean = Σ n·mean / Σ n``, ``m2 = Σ m2 + Σ n·(mean - M)²``); slip counters add. O(entries + size),
    no sort."""
    if slip:
        fh = np.bincount(g, weights=values["footholds"], minlength=size)
        ev = np.bincount(g, weights=values["events"], minlength=size)
        touched = np.flatnonzero((fh > 0) | (ev > 0) | (np.bincount(g, minlength=size) > 0))
        return touched, {"footholds": fh[touched].astype(np.int64), "events": ev[touched].astype(np.int64)}
    n_e = values["n"]
    n = np.bincount(g, weights=n_e, minlength=size)
    touched = np.flatnonzero(n)
    n_t = n[touched]
    mean_full = np.zeros(size)
    mean_full[touched] = np.bincount(g, weights=n_e * values["mean"], minlength=size)[touched] / n_t
    dev = values["mean"] - mean_full[g]
    m2 = np.bincount(g, weights=values["m2"] + n_e * dev * dev, minlength=size)[touched]
    vmin = np.full(size, np.inf)
    vmax = np.full(size, -np.inf)
    np.minimum.at(vmin, g, values["min"])
    np.maximum.at(vmax, g, values["max"])
    return touched, {"n": n_t.astype(np.int64), "mean": mean_full[touched], "m2": m2,
                     "min": vmin[touched], "max": vmax[touched]}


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


@dataclass
class ContributionSnapshot:
    """A copy of one contribution, taken under the lock for the store."""

    agent: str
    epoch: int
    tx: int
    ty: int
    seq: int
    t: float
    data: TileData


class MissionMap:
    """The fused map of one mission (see the module docstring)."""

    def __init__(self, mission: str, res_m: float, gia_support: str, trail_len: int = 2000) -> None:
        self.mission = mission
        self.res_m = float(res_m)
        self.gia_support = gia_support
        self.version = 0
        self.agents: dict[str, AgentInfo] = {}
        self._trail_len = trail_len
        self._contrib: dict[ContribKey, Contribution] = {}
        self._by_tile: dict[TileKey, list[ContribKey]] = {}
        self._fused: dict[TileKey, TileData] = {}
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
        results: list[ApplyResult] = []
        slot_of = np.full(len(cols), -1, np.int64)
        slots: list[ContribKey] = []
        slot_index: dict[ContribKey, int] = {}
        for i in range(len(cols)):
            tx, ty = cols.tile[i]
            key = (cols.agent[i], cols.epoch[i], tx, ty)
            contrib = self._contrib.get(key)
            last = contrib.seq if contrib is not None else 0
            seq = cols.seq[i]
            info = self.agent(key[0])
            if seq <= last:
                results.append(ApplyResult.DUPLICATE)
                info.duplicated += 1
                continue
            if seq > last + 1:
                results.append(ApplyResult.GAP)
                info.gaps += 1
                continue
            if contrib is None:
                contrib = self._new_contribution(key)
            contrib.seq = seq
            contrib.t = max(contrib.t, cols.t[i])
            info.applied += 1
            info.epochs.add(key[1])
            slot = slot_index.get(key)
            if slot is None:
                slot = slot_index[key] = len(slots)
                slots.append(key)
            slot_of[i] = slot
            results.append(ApplyResult.APPLIED)
        if slots:
            self._merge_slots(cols, slot_of, slots)
        return results

    def _merge_slots(self, cols: DeltaColumns, slot_of: IntArray, slots: list[ContribKey]) -> None:
        for key in slots:
            self._dirty.add(key)
            self._changed.add((key[2], key[3]))
        size = len(slots) * CELLS_PER_TILE
        targets = [(self._contrib[key].data, self._fused[(key[2], key[3])]) for key in slots]
        for name, layer in cols.layers.items():
            elem_slot = slot_of[layer.owner]
            keep = elem_slot >= 0
            if keep.all():
                values = layer.values
                g = elem_slot * CELLS_PER_TILE + layer.k
            else:
                values = {f: v[keep] for f, v in layer.values.items()}
                g = elem_slot[keep] * CELLS_PER_TILE + layer.k[keep]
            if g.shape[0] == 0:
                continue
            touched, agg = _accumulate(g, values, size, slip=name == SLIP_LAYER)
            bounds = np.searchsorted(touched, np.arange(len(slots) + 1) * CELLS_PER_TILE)
            k_all = touched % CELLS_PER_TILE
            for s, (data, fused) in enumerate(targets):
                lo, hi = int(bounds[s]), int(bounds[s + 1])
                if lo == hi:
                    continue
                idx = k_all[lo:hi]
                if name == SLIP_LAYER:
                    fh, ev = agg["footholds"][lo:hi], agg["events"][lo:hi]
                    data.footholds[idx] += fh
                    data.events[idx] += ev
                    fused.footholds[idx] += fh
                    fused.events[idx] += ev
                else:
                    stats = CellStats(agg["n"][lo:hi], agg["mean"][lo:hi], agg["m2"][lo:hi],
                                      agg["min"][lo:hi], agg["max"][lo:hi])
                    data.stats[name].merge_at(idx, stats)
                    fused.stats[name].merge_at(idx, stats)

    def merge_state(self, state: _TileBase) -> bool:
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
        contrib.data = TileData.from_message(state)
        contrib.seq = int(state.seq)
        contrib.t = float(state.t)
        info = self.agent(state.agent)
        info.resynced += 1
        info.epochs.add(key[1])
        self._recompute_fused((tx, ty))
        self._dirty.add(key)
        self._changed.add((tx, ty))
        return True

    def restore(self, contributions: Iterable[ContributionSnapshot]) -> int:
        """Load contributions from the store (no dirty marks), then rebuild the fused tiles."""
        tiles: set[TileKey] = set()
        count = 0
        for snap in contributions:
            key = (snap.agent, snap.epoch, snap.tx, snap.ty)
            contrib = self._contrib.get(key) or self._new_contribution(key)
            contrib.data, contrib.seq, contrib.t = snap.data, snap.seq, snap.t
            self.agent(snap.agent).epochs.add(snap.epoch)
            tiles.add((snap.tx, snap.ty))
            count += 1
        for tile in tiles:
            self._recompute_fused(tile)
            self._changed.add(tile)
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

    def take_dirty(self) -> list[ContributionSnapshot]:
        """Copies of the contributions changed since the previous call (for a group commit)."""
        out = []
        for key in self._dirty:
            c = self._contrib[key]
            out.append(ContributionSnapshot(key[0], key[1], key[2], key[3], c.seq, c.t, c.data.copy()))
        self._dirty.clear()
        return out

    def _new_contribution(self, key: ContribKey) -> Contribution:
        contrib = self._contrib[key] = Contribution(TileData())
        tile = (key[2], key[3])
        self._by_tile.setdefault(tile, []).append(key)
        self._fused.setdefault(tile, TileData())
        return contrib

    def _recompute_fused(self, tile: TileKey) -> None:
        fused = TileData()
        for key in self._by_tile.get(tile, []):
            fused.merge(self._contrib[key].data)
        self._fused[tile] = fused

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
        tile = self._fused.get((int(tx), int(ty)))
        return tile.copy() if tile is not None else None

    def tile_version(self, tx: int, ty: int) -> int:
        """The map version at which the tile last changed (0 = never)."""
        return self._tile_version.get((int(tx), int(ty)), 0)

    def tile_t(self, tx: int, ty: int) -> float:
        """Mission time (s) of the newest observation in the fused tile (0 when unknown)."""
        keys_ = self._by_tile.get((int(tx), int(ty)), [])
        return max((self._contrib[key].t for key in keys_), default=0.0)

    def tiles(self) -> list[TileKey]:
        return sorted(self._fused)

    def bounds(self) -> tuple[float, float, float, float] | None:
        """``(xmin, ymin, xmax, ymax)``: outer edges of the known cells, None when none is known."""
        lo_x = lo_y = math.inf
        hi_x = hi_y = -math.inf
        for (tx, ty), tile in self._fused.items():
            k = np.flatnonzero(tile.known())
            if k.size == 0:
                continue
            ix = tx * TILE_CELLS + k % TILE_CELLS
            iy = ty * TILE_CELLS + k // TILE_CELLS
            lo_x, hi_x = min(lo_x, int(ix.min())), max(hi_x, int(ix.max()) + 1)
            lo_y, hi_y = min(lo_y, int(iy.min())), max(hi_y, int(iy.max()) + 1)
        if lo_x == math.inf:
            return None
        r = self.res_m
        return lo_x * r, lo_y * r, hi_x * r, hi_y * r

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
    "LayerColumns", "MissionMap", "columns_of", "merged_tiles",
]
