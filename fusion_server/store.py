"""SQLite persistence of the fused map: contributions, missions, agents' last status, dead letters.

Why contributions and not fused tiles: the fused tile is a pure function of its contributions, and
the resync protocol reasons per ``(agent, epoch, tile)`` (last applied seq). Storing ``C`` with its seq
lets a restarted server tell every live agent exactly what it still lacks.

Only the thread that opened a :class:`Store` touches its connection (``check_same_thread`` stays on):
:class:`StoreWriter` owns one on its own thread and group-commits every ``commit_interval_s``; reading
for the rebuild at start happens before that thread starts, on a connection closed right after.
WAL with ``synchronous=NORMAL``: a commit survives a process kill (SIGKILL), a power loss may lose the
newest commits, which the agents' digests then resync.
"""

from __future__ import annotations

import json
import logging
import sqlite3
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fusion_server.errors import StoreError
from fusion_server.fused_map import ContributionSnapshot
from schemas import codec
from schemas.codec import TileHeader
from schemas.errors import WireError
from schemas.limits import GiaSupport
from schemas.messages import TileState
from schemas.tile import TileData

log = logging.getLogger(__name__)

SCHEMA = """
CREATE TABLE IF NOT EXISTS missions (
    id TEXT PRIMARY KEY, res REAL NOT NULL, gia_support TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS contributions (
    mission TEXT NOT NULL, agent TEXT NOT NULL, epoch INTEGER NOT NULL, tx INTEGER NOT NULL,
    ty INTEGER NOT NULL, seq INTEGER NOT NULL, blob BLOB NOT NULL,
    PRIMARY KEY (mission, agent, epoch, tx, ty));
CREATE TABLE IF NOT EXISTS agents (
    mission TEXT NOT NULL, agent TEXT NOT NULL, status TEXT NOT NULL, last_seen REAL NOT NULL,
    PRIMARY KEY (mission, agent));
CREATE TABLE IF NOT EXISTS dead_letters (
    id INTEGER PRIMARY KEY AUTOINCREMENT, time REAL NOT NULL, reason TEXT NOT NULL, key TEXT NOT NULL,
    head BLOB NOT NULL, size INTEGER NOT NULL, message TEXT NOT NULL);
"""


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
        """This (older, failed) batch followed by ``newer``; the upsert keeps the highest seq."""
        return PendingWrites(self.missions + newer.missions, self.contributions + newer.contributions,
                             self.agents + newer.agents, self.dead_letters + newer.dead_letters)

    def __bool__(self) -> bool:
        return bool(self.missions or self.contributions or self.agents or self.dead_letters)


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


class Store:
    """One SQLite connection (use it on one thread only)."""

    def __init__(self, path: Path | str, dead_letter_keep: int = 1000) -> None:
        self.path = Path(path)
        self.dead_letter_keep = dead_letter_keep
        try:
            if self.path.parent and not self.path.parent.exists():
                self.path.parent.mkdir(parents=True, exist_ok=True)
            self._db = sqlite3.connect(self.path, timeout=10.0)
            # for a new file only (an existing one keeps its own): a full tile's blob (~133 KiB) then
            # spans 9 pages instead of 33, ~30 % less CPU per group commit
            self._db.execute("PRAGMA page_size=16384")
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute("PRAGMA synchronous=NORMAL")
            self._db.executescript(SCHEMA)
            self._db.commit()
        except (sqlite3.Error, OSError) as err:
            raise StoreError(f"cannot open store {self.path}: {err}") from None

    def close(self) -> None:
        self._db.close()

    def __enter__(self) -> Store:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---- writes -------------------------------------------------------------------------------

    def write(self, pending: PendingWrites) -> int:
        """One transaction for everything pending; returns the number of contributions written."""
        rows = []
        for mission, snap, res_m, gia in pending.contributions:
            blob = snap.blob if snap.blob is not None else state_blob(mission, snap, res_m, gia)
            rows.append((mission, snap.agent, snap.epoch, snap.tx, snap.ty, snap.seq, blob))
        try:
            with self._db:
                self._db.executemany(
                    "INSERT INTO missions (id, res, gia_support) VALUES (?, ?, ?) ON CONFLICT(id) DO NOTHING",
                    [(m.mission, m.res_m, m.gia_support) for m in pending.missions])
                self._db.executemany(
                    "INSERT INTO contributions (mission, agent, epoch, tx, ty, seq, blob) "
                    "VALUES (?, ?, ?, ?, ?, ?, ?) ON CONFLICT(mission, agent, epoch, tx, ty) "
                    "DO UPDATE SET seq = excluded.seq, blob = excluded.blob WHERE excluded.seq >= seq",
                    rows)
                self._db.executemany(
                    "INSERT INTO agents (mission, agent, status, last_seen) VALUES (?, ?, ?, ?) "
                    "ON CONFLICT(mission, agent) DO UPDATE SET status = excluded.status, "
                    "last_seen = excluded.last_seen",
                    [(m, a, json.dumps(s), seen) for m, a, s, seen in pending.agents])
                if pending.dead_letters:
                    self._db.executemany(
                        "INSERT INTO dead_letters (time, reason, key, head, size, message) "
                        "VALUES (?, ?, ?, ?, ?, ?)",
                        [(d["time"], d["reason"], d["key"], bytes.fromhex(d["head"]), d["size"], d["message"])
                         for d in pending.dead_letters])
                    self._db.execute(
                        "DELETE FROM dead_letters WHERE id <= (SELECT MAX(id) FROM dead_letters) - ?",
                        (self.dead_letter_keep,))
        except sqlite3.Error as err:
            raise StoreError(f"store write failed: {err}") from None
        return len(rows)

    # ---- reads (rebuild at start) -------------------------------------------------------------

    def missions(self) -> list[MissionRow]:
        return [MissionRow(m, r, g) for m, r, g in
                self._db.execute("SELECT id, res, gia_support FROM missions ORDER BY id")]

    def contributions(self, mission: str, on_error: Callable[[str, str], None] | None = None
                      ) -> Iterator[ContributionSnapshot]:
        """Every stored contribution of a mission; a blob that no longer decodes is reported and skipped."""
        cursor = self._db.execute(
            "SELECT agent, epoch, tx, ty, seq, blob FROM contributions WHERE mission = ?", (mission,))
        for agent, epoch, tx, ty, seq, blob in cursor:
            try:
                state = codec.decode_as(blob, TileState)
            except WireError as err:
                if on_error is not None:
                    on_error(f"{mission}/{agent}/{epoch}/{tx}/{ty}", str(err))
                continue
            yield ContributionSnapshot(agent, int(epoch), int(tx), int(ty), int(seq), float(state.t),
                                       TileData.from_message(state))

    def agents(self, mission: str) -> list[tuple[str, dict[str, Any], float]]:
        return [(a, json.loads(s), seen) for a, s, seen in self._db.execute(
            "SELECT agent, status, last_seen FROM agents WHERE mission = ? ORDER BY agent", (mission,))]

    def dead_letters(self, limit: int) -> list[dict[str, Any]]:
        rows = self._db.execute(
            "SELECT time, reason, key, head, size, message FROM dead_letters ORDER BY id DESC LIMIT ?",
            (limit,)).fetchall()
        return [{"time": t, "reason": r, "key": k, "head": bytes(h).hex(), "size": s, "message": m}
                for t, r, k, h, s, m in reversed(rows)]

    # ---- deleting a mission (DELETE /api/v1/missions/{m}) -------------------------------------

    def delete_mission(self, mission: str) -> int:
        """Remove the mission, its contributions and its agents in one transaction; the number of
        contributions removed."""
        try:
            with self._db:
                removed = self._db.execute("DELETE FROM contributions WHERE mission = ?", (mission,)).rowcount
                self._db.execute("DELETE FROM agents WHERE mission = ?", (mission,))
                self._db.execute("DELETE FROM missions WHERE id = ?", (mission,))
        except sqlite3.Error as err:
            raise StoreError(f"cannot delete mission {mission!r}: {err}") from None
        return int(removed)


class StoreWriter:
    """The store thread: every ``interval_s`` it asks ``collect()`` (which copies under the registry
    lock) for what changed and writes it in one transaction. ``stop()`` runs a final commit."""

    def __init__(self, path: Path, collect: Callable[[], PendingWrites], interval_s: float,
                 on_commit: Callable[[int, float], None], on_error: Callable[[Exception], None],
                 dead_letter_keep: int = 1000) -> None:
        self._path = path
        self._collect = collect
        self._interval_s = interval_s
        self._on_commit = on_commit
        self._on_error = on_error
        self._keep = dead_letter_keep
        self._stop = threading.Event()
        self._flush = threading.Event()
        self._flushed = threading.Condition()
        self._commits = 0
        self._retry: PendingWrites | None = None
        self._thread = threading.Thread(target=self._run, name="fusion-store", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def flush(self, timeout_s: float = 5.0) -> bool:
        """Ask for a commit now and wait for it (tests, graceful stop)."""
        with self._flushed:
            target = self._commits + 1
            self._flush.set()
            return self._flushed.wait_for(lambda: self._commits >= target or not self._thread.is_alive(),
                                          timeout_s)

    def stop(self, timeout_s: float = 5.0) -> None:
        self._stop.set()
        self._flush.set()
        self._thread.join(timeout_s)

    def _run(self) -> None:
        store = Store(self._path, self._keep)
        try:
            while True:
                stopping = self._stop.is_set()
                self._commit(store)
                if stopping:
                    return
                self._flush.wait(self._interval_s)
                self._flush.clear()
        finally:
            store.close()

    def _commit(self, store: Store) -> None:
        pending: PendingWrites | None = None
        try:
            pending = self._collect()
            if self._retry is not None:
                pending = self._retry.extended(pending)
                self._retry = None
            if pending:
                t0 = time.perf_counter()
                written = store.write(pending)
                self._on_commit(written, time.perf_counter() - t0)
        except Exception as err:  # the next commit retries what this one could not write
            self._retry = pending
            self._on_error(err)
        with self._flushed:
            self._commits += 1
            self._flushed.notify_all()
