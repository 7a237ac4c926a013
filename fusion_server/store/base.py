"""What every store backend shares: the rows one group commit writes, the blob form of a contribution,
and :class:`StoreBackend`, the one interface of the SQLite and PostgreSQL stores.

Why contributions and not fused tiles: the fused tile is a pure function of its contributions, and
the resync protocol reasons per ``(agent, epoch, tile)`` (last applied seq). Storing ``C`` with its seq
lets a restarted server tell every live agent exactly what it still lacks, and lets any number of
replicas write the same rows in any order: a row gives way only to a strictly higher seq.
"""

from __future__ import annotations

import abc
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

from fusion_server.fused_map import ContributionSnapshot
from schemas import codec
from schemas.codec import TileHeader
from schemas.errors import WireError
from schemas.limits import GiaSupport
from schemas.messages import TileState
from schemas.tile import TileData

ContribId = tuple[str, str, int, int, int]
"""``(mission, agent, epoch, tx, ty)``: the identity of a stored contribution."""


@dataclass
class MissionRow:
    mission: str
    res_m: float
    gia_support: GiaSupport


@dataclass
class PendingWrites:
    """Everything one group commit writes."""

    missions: list[MissionRow]
    contributions: list[tuple[str, ContributionSnapshot, float, GiaSupport]]
    """``(mission, snapshot, res_m, gia_support)``."""
    agents: list[tuple[str, str, dict[str, Any], float]]
    """``(mission, agent, status as JSON-able dict, last_seen)``."""
    dead_letters: list[dict[str, Any]]

    def extended(self, newer: PendingWrites) -> PendingWrites:
        """This (older, failed) batch followed by ``newer``, each contribution and agent once: the
        highest seq, the newest status. So a long outage holds at most one blob per contribution
        instead of one per failed commit."""
        contribs: dict[ContribId, tuple[str, ContributionSnapshot, float, GiaSupport]] = {}
        for row in self.contributions + newer.contributions:
            snap = row[1]
            key: ContribId = (row[0], snap.agent, snap.epoch, snap.tx, snap.ty)
            old = contribs.get(key)
            if old is None or snap.seq >= old[1].seq:
                contribs[key] = row
        agents = {(m, a): (m, a, s, seen) for m, a, s, seen in self.agents + newer.agents}
        missions = {m.mission: m for m in self.missions + newer.missions}
        return PendingWrites(list(missions.values()), list(contribs.values()), list(agents.values()),
                             self.dead_letters + newer.dead_letters)

    def __bool__(self) -> bool:
        return bool(self.missions or self.contributions or self.agents or self.dead_letters)


@dataclass
class StoredRow:
    """A contribution as another replica committed it (what :meth:`StoreBackend.changes_since` yields)."""

    mission: str
    res_m: float
    gia_support: GiaSupport
    agent: str
    epoch: int
    tx: int
    ty: int
    seq: int
    blob: bytes


def header_of_snapshot(mission: str, snap: ContributionSnapshot, res_m: float, gia_support: GiaSupport
                       ) -> TileHeader:
    """The TileState header of a contribution: its agent, epoch, tile, seq and time, the mission's res
    and policy."""
    return TileHeader(mission, snap.agent, snap.epoch, (snap.tx, snap.ty), res_m, snap.seq, snap.t, gia_support)


def state_of(mission: str, snap: ContributionSnapshot, res_m: float, gia_support: GiaSupport) -> TileState:
    """The contribution as the wire's cumulative TileState (what the store keeps as its blob)."""
    if snap.data is None:
        raise ValueError("a snapshot without data has only its blob")
    return codec.tile_state(header_of_snapshot(mission, snap, res_m, gia_support), snap.data)


def state_blob(mission: str, snap: ContributionSnapshot, res_m: float, gia_support: GiaSupport) -> bytes:
    """``codec.encode(state_of(...))``, byte for byte, straight from the dense arrays
    (:func:`schemas.codec.encode_tile_state`: the store thread must not validate every array again)."""
    if snap.data is None:
        raise ValueError("a snapshot without data has only its blob")
    return codec.encode_tile_state(header_of_snapshot(mission, snap, res_m, gia_support), snap.data)


def contribution_rows(pending: PendingWrites) -> list[tuple[str, str, int, int, int, int, bytes]]:
    """``(mission, agent, epoch, tx, ty, seq, blob)`` of every pending contribution (blobs encoded here
    when the snapshot still holds arrays)."""
    rows = []
    for mission, snap, res_m, gia in pending.contributions:
        blob = snap.blob if snap.blob is not None else state_blob(mission, snap, res_m, gia)
        rows.append((mission, snap.agent, snap.epoch, snap.tx, snap.ty, snap.seq, blob))
    return rows


def snapshot_of_blob(mission: str, agent: str, epoch: int, tx: int, ty: int, seq: int, blob: bytes,
                     on_error: Callable[[str, str], None] | None) -> ContributionSnapshot | None:
    """A stored row back as a snapshot with data; None (reported) when the blob no longer decodes."""
    try:
        state = codec.decode_as(bytes(blob), TileState)
    except WireError as err:
        if on_error is not None:
            on_error(f"{mission}/{agent}/{epoch}/{tx}/{ty}", str(err))
        return None
    return ContributionSnapshot(agent, int(epoch), int(tx), int(ty), int(seq), float(state.t),
                                TileData.from_message(state))


class StoreBackend(abc.ABC):
    """One connection to the mission database; every method may be called from any thread (each
    backend serialises its own calls). Failures raise :class:`~fusion_server.errors.StoreError`."""

    url: str
    """Where the store lives, safe to log (a PostgreSQL password is masked)."""

    @abc.abstractmethod
    def close(self) -> None: ...

    def __enter__(self) -> StoreBackend:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---- schema -------------------------------------------------------------------------------

    @abc.abstractmethod
    def schema_version(self) -> int:
        """The newest migration applied (:mod:`fusion_server.store.schema`)."""

    # ---- the group commit ---------------------------------------------------------------------

    @abc.abstractmethod
    def write(self, pending: PendingWrites) -> int:
        """One transaction for everything pending; returns the number of contributions written.
        Idempotent per contribution: a stored row is replaced only by a strictly higher seq."""

    # ---- reads (rebuild at start, pickup of other replicas' commits) ---------------------------

    @abc.abstractmethod
    def missions(self) -> list[MissionRow]: ...

    @abc.abstractmethod
    def contributions(self, mission: str, on_error: Callable[[str, str], None] | None = None
                      ) -> Iterator[ContributionSnapshot]:
        """Every stored contribution of a mission; a blob that no longer decodes is reported and skipped."""

    @abc.abstractmethod
    def agents(self, mission: str) -> list[tuple[str, dict[str, Any], float]]: ...

    @abc.abstractmethod
    def dead_letters(self, limit: int) -> list[dict[str, Any]]: ...

    @abc.abstractmethod
    def change_cursor(self) -> int:
        """The position after every contribution committed so far (read it *before* a rebuild)."""

    @abc.abstractmethod
    def changes_since(self, cursor: int, limit: int = 2000) -> tuple[list[StoredRow], int]:
        """Contributions other writers committed after ``cursor`` (oldest first, at most ``limit``)
        and the new cursor. SQLite has one writer per file, so it returns none."""

    # ---- administration and exploration --------------------------------------------------------

    @abc.abstractmethod
    def delete_mission(self, mission: str) -> None:
        """Remove a mission with its contributions, agents and task overrides (the in-memory map is
        the caller's)."""

    @abc.abstractmethod
    def planner_lock(self, mission: str) -> bool:
        """True while this process may plan exploration targets of ``mission``: PostgreSQL holds an
        advisory lock on a dedicated connection (released when the process or connection ends);
        SQLite, one server per file, always True."""

    @abc.abstractmethod
    def save_task_override(self, mission: str, agent: str, x_m: float, y_m: float, t: float) -> None:
        """Persist an operator's target for ``agent`` (replaces the previous one)."""

    @abc.abstractmethod
    def clear_task_override(self, mission: str, agent: str) -> None: ...

    @abc.abstractmethod
    def task_overrides(self, mission: str) -> dict[str, tuple[float, float]]:
        """``agent -> (x_m, y_m)`` of every stored override of ``mission``."""
