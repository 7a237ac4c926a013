"""The embedded store: one SQLite file in WAL mode (the default ``--db``).

Each :class:`SqliteStore` owns one connection, shared by the threads that call it under its own lock
(``check_same_thread`` off for that reason): the store thread's instance does the group commits, the
service's second instance serves admin calls. WAL with ``synchronous=NORMAL``: a commit survives a
process kill (SIGKILL), a power loss may lose the newest commits, which the agents' digests then
resync. One server per file: :meth:`changes_since` has nothing from other writers to report.
"""

from __future__ import annotations

import json
import sqlite3
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from fusion_server.errors import StoreError
from fusion_server.fused_map import ContributionSnapshot
from fusion_server.store.base import (
    MissionRow,
    PendingWrites,
    StoreBackend,
    StoredRow,
    contribution_rows,
    snapshot_of_blob,
)
from fusion_server.store.schema import MIGRATIONS, MIGRATIONS_TABLE

BUSY_TIMEOUT_S = 2.0
"""How long a write waits for another connection's lock before it fails (and the writer retries)."""


class SqliteStore(StoreBackend):
    """One SQLite connection, serialised by a lock (see the module docstring)."""

    def __init__(self, path: Path | str, dead_letter_keep: int = 1000) -> None:
        self.path = Path(path)
        self.url = str(self.path)
        self.dead_letter_keep = dead_letter_keep
        self._lock = threading.RLock()
        try:
            if self.path.parent and not self.path.parent.exists():
                self.path.parent.mkdir(parents=True, exist_ok=True)
            self._db = sqlite3.connect(self.path, timeout=BUSY_TIMEOUT_S, check_same_thread=False)
            # for a new file only (an existing one keeps its own): a full tile's blob (~133 KiB) then
            # spans 9 pages instead of 33, ~30 % less CPU per group commit
            self._db.execute("PRAGMA page_size=16384")
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute("PRAGMA synchronous=NORMAL")
            self._migrate()
        except (sqlite3.Error, OSError) as err:
            raise StoreError(f"cannot open store {self.path}: {err}") from None

    def _migrate(self) -> None:
        with self._db:
            self._db.execute(f"CREATE TABLE IF NOT EXISTS {MIGRATIONS_TABLE} "
                             "(version INTEGER PRIMARY KEY, description TEXT NOT NULL, applied_at REAL NOT NULL)")
        done = {v for (v,) in self._db.execute(f"SELECT version FROM {MIGRATIONS_TABLE}")}
        for migration in MIGRATIONS:
            if migration.version in done:
                continue
            self._db.executescript(f"BEGIN;\n{migration.sqlite}\n"
                                   f"INSERT INTO {MIGRATIONS_TABLE} VALUES ({migration.version}, "
                                   f"'{migration.description}', {time.time()});\nCOMMIT;")

    def close(self) -> None:
        with self._lock:
            self._db.close()

    def __enter__(self) -> SqliteStore:
        return self

    def schema_version(self) -> int:
        with self._lock:
            (version,) = self._db.execute(f"SELECT COALESCE(MAX(version), 0) FROM {MIGRATIONS_TABLE}").fetchone()
        return int(version)

    # ---- writes -------------------------------------------------------------------------------

    def write(self, pending: PendingWrites) -> int:
        rows = contribution_rows(pending)
        try:
            with self._lock, self._db:
                self._db.executemany(
                    "INSERT INTO missions (id, res, gia_support) VALUES (?, ?, ?) ON CONFLICT(id) DO NOTHING",
                    [(m.mission, m.res_m, m.gia_support) for m in pending.missions])
                self._db.executemany(
                    "INSERT INTO contributions (mission, agent, epoch, tx, ty, seq, blob) "
                    "VALUES (?, ?, ?, ?, ?, ?, ?) ON CONFLICT(mission, agent, epoch, tx, ty) "
                    "DO UPDATE SET seq = excluded.seq, blob = excluded.blob WHERE excluded.seq > seq",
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
            raise StoreError(f"store write failed ({self.path}): {err}") from None
        return len(rows)

    # ---- reads --------------------------------------------------------------------------------

    def _select(self, sql: str, args: tuple[Any, ...] = ()) -> list[Any]:
        try:
            with self._lock:
                return self._db.execute(sql, args).fetchall()
        except sqlite3.Error as err:
            raise StoreError(f"store read failed ({self.path}): {err}") from None

    def missions(self) -> list[MissionRow]:
        rows = self._select("SELECT id, res, gia_support FROM missions ORDER BY id")
        return [MissionRow(m, r, g) for m, r, g in rows]

    def contributions(self, mission: str, on_error: Callable[[str, str], None] | None = None
                      ) -> Iterator[ContributionSnapshot]:
        rows = self._select("SELECT agent, epoch, tx, ty, seq, blob FROM contributions WHERE mission = ?", (mission,))
        for agent, epoch, tx, ty, seq, blob in rows:
            snap = snapshot_of_blob(mission, agent, epoch, tx, ty, seq, blob, on_error)
            if snap is not None:
                yield snap

    def agents(self, mission: str) -> list[tuple[str, dict[str, Any], float]]:
        return [(a, json.loads(s), seen) for a, s, seen in self._select(
            "SELECT agent, status, last_seen FROM agents WHERE mission = ? ORDER BY agent", (mission,))]

    def dead_letters(self, limit: int) -> list[dict[str, Any]]:
        rows = self._select(
            "SELECT time, reason, key, head, size, message FROM dead_letters ORDER BY id DESC LIMIT ?", (limit,))
        return [{"time": t, "reason": r, "key": k, "head": bytes(h).hex(), "size": s, "message": m}
                for t, r, k, h, s, m in reversed(rows)]

    def change_cursor(self) -> int:
        return 0

    def changes_since(self, cursor: int, limit: int = 2000) -> tuple[list[StoredRow], int]:
        return [], cursor

    # ---- administration and exploration --------------------------------------------------------

    def _execute(self, sql: str, args: tuple[Any, ...]) -> None:
        try:
            with self._lock, self._db:
                self._db.execute(sql, args)
        except sqlite3.Error as err:
            raise StoreError(f"store write failed ({self.path}): {err}") from None

    def delete_mission(self, mission: str) -> None:
        try:
            with self._lock, self._db:
                for table in ("contributions", "agents", "task_overrides"):
                    self._db.execute(f"DELETE FROM {table} WHERE mission = ?", (mission,))
                self._db.execute("DELETE FROM missions WHERE id = ?", (mission,))
        except sqlite3.Error as err:
            raise StoreError(f"deleting mission {mission!r} failed ({self.path}): {err}") from None

    def planner_lock(self, mission: str) -> bool:
        return True

    def save_task_override(self, mission: str, agent: str, x_m: float, y_m: float, t: float) -> None:
        self._execute("INSERT INTO task_overrides (mission, agent, x, y, t) VALUES (?, ?, ?, ?, ?) "
                      "ON CONFLICT(mission, agent) DO UPDATE SET x = excluded.x, y = excluded.y, t = excluded.t",
                      (mission, agent, float(x_m), float(y_m), float(t)))

    def clear_task_override(self, mission: str, agent: str) -> None:
        self._execute("DELETE FROM task_overrides WHERE mission = ? AND agent = ?", (mission, agent))

    def task_overrides(self, mission: str) -> dict[str, tuple[float, float]]:
        return {a: (float(x), float(y)) for a, x, y in self._select(
            "SELECT agent, x, y FROM task_overrides WHERE mission = ? ORDER BY agent", (mission,))}
