"""The shared store: PostgreSQL through psycopg 3 (``--db postgresql://user@host:port/db``).

Several fusion-server replicas write the same database. Contribution upserts are idempotent (a row
gives way only to a strictly higher seq) and every group commit holds one transaction-level advisory
lock (:data:`~fusion_server.store.schema.COMMIT_LOCK_ID`), so the ``rev`` numbers a commit draws from
the ``contributions_rev`` sequence grow in commit order: a replica that polls ``rev > cursor``
(:meth:`PostgresStore.changes_since`) sees every row another replica committed, exactly once, and
skips its own (column ``writer``). The lock costs little: commits are a few per second per replica.

A lost connection (server stopped, network) is dropped and opened again by the next call; each call
that fails raises :class:`~fusion_server.errors.StoreError` naming the database (password masked),
and the caller (the store thread) retries with a backoff.
"""

from __future__ import annotations

import json
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from typing import Any, TypeVar
from urllib.parse import urlsplit, urlunsplit

import psycopg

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
from fusion_server.store.schema import (
    COMMIT_LOCK_ID,
    MIGRATION_LOCK_ID,
    MIGRATIONS,
    MIGRATIONS_TABLE,
    PLANNER_LOCK_NAMESPACE,
)

CONNECT_TIMEOUT_S = 3
"""libpq ``connect_timeout``: an unreachable server fails a call within this, not after minutes."""
T = TypeVar("T")


def masked_url(url: str) -> str:
    """``url`` with its password (if any) replaced by ``***``: what logs and errors show."""
    parts = urlsplit(url)
    if parts.password is None:
        return url
    host = parts.netloc.rpartition("@")[2]
    return urlunsplit(parts._replace(netloc=f"{parts.username}:***@{host}"))


class PostgresStore(StoreBackend):
    """One PostgreSQL connection (plus one for the planner lock), serialised by a lock."""

    def __init__(self, url: str, dead_letter_keep: int = 1000, writer_id: str | None = None) -> None:
        self._dsn = url
        self.url = masked_url(url)
        self.dead_letter_keep = dead_letter_keep
        self.writer_id = writer_id or uuid.uuid4().hex[:12]
        self._lock = threading.RLock()
        self._conn: psycopg.Connection[Any] | None = None
        self._planner_lock = threading.Lock()
        self._planner_conn: psycopg.Connection[Any] | None = None
        self._planning: set[str] = set()
        self._call("open", self._migrate)

    # ---- connection handling ------------------------------------------------------------------

    def _connect(self, autocommit: bool = False) -> psycopg.Connection[Any]:
        return psycopg.connect(self._dsn, autocommit=autocommit, connect_timeout=CONNECT_TIMEOUT_S,
                               application_name=f"fusion-server-{self.writer_id}")

    def _call(self, what: str, fn: Callable[[psycopg.Connection[Any]], T]) -> T:
        """``fn(conn)`` in one transaction; a failure drops a broken connection and raises StoreError."""
        with self._lock:
            try:
                if self._conn is None or self._conn.closed:
                    self._conn = self._connect()
                with self._conn.transaction():
                    return fn(self._conn)
            except psycopg.Error as err:
                if self._conn is not None and (self._conn.broken or self._conn.closed):
                    self._conn.close()
                    self._conn = None
                message = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
                raise StoreError(f"store {what} failed ({self.url}): {message}") from None

    def close(self) -> None:
        with self._lock:
            if self._conn is not None:
                self._conn.close()
                self._conn = None
        with self._planner_lock:
            if self._planner_conn is not None:
                self._planner_conn.close()
                self._planner_conn = None
            self._planning.clear()

    def __enter__(self) -> PostgresStore:
        return self

    # ---- schema -------------------------------------------------------------------------------

    @staticmethod
    def _migrate(conn: psycopg.Connection[Any]) -> None:
        conn.execute("SELECT pg_advisory_xact_lock(%s)", (MIGRATION_LOCK_ID,))
        conn.execute(f"CREATE TABLE IF NOT EXISTS {MIGRATIONS_TABLE} (version INTEGER PRIMARY KEY, "
                     "description TEXT NOT NULL, applied_at DOUBLE PRECISION NOT NULL)")
        done = {v for (v,) in conn.execute(f"SELECT version FROM {MIGRATIONS_TABLE}")}
        for migration in MIGRATIONS:
            if migration.version not in done:
                conn.execute(migration.postgres.encode())
                conn.execute(f"INSERT INTO {MIGRATIONS_TABLE} VALUES (%s, %s, %s)",
                             (migration.version, migration.description, time.time()))

    def schema_version(self) -> int:
        return int(self._call("read", lambda c: c.execute(
            f"SELECT COALESCE(MAX(version), 0) FROM {MIGRATIONS_TABLE}").fetchone()[0]))  # type: ignore[index]

    # ---- writes -------------------------------------------------------------------------------

    def write(self, pending: PendingWrites) -> int:
        rows = [(*row, self.writer_id) for row in contribution_rows(pending)]

        def run(conn: psycopg.Connection[Any]) -> int:
            conn.execute("SELECT pg_advisory_xact_lock(%s)", (COMMIT_LOCK_ID,))
            with conn.cursor() as cur:
                if pending.missions:
                    cur.executemany(
                        "INSERT INTO missions (id, res, gia_support) VALUES (%s, %s, %s) ON CONFLICT (id) DO NOTHING",
                        [(m.mission, m.res_m, m.gia_support) for m in pending.missions])
                if rows:
                    cur.executemany(
                        "INSERT INTO contributions (mission, agent, epoch, tx, ty, seq, blob, writer) "
                        "VALUES (%s, %s, %s, %s, %s, %s, %s, %s) ON CONFLICT (mission, agent, epoch, tx, ty) "
                        "DO UPDATE SET seq = EXCLUDED.seq, blob = EXCLUDED.blob, writer = EXCLUDED.writer, "
                        "rev = nextval('contributions_rev') WHERE EXCLUDED.seq > contributions.seq",
                        rows)
                if pending.agents:
                    cur.executemany(
                        "INSERT INTO agents (mission, agent, status, last_seen) VALUES (%s, %s, %s, %s) "
                        "ON CONFLICT (mission, agent) DO UPDATE SET status = EXCLUDED.status, "
                        "last_seen = EXCLUDED.last_seen WHERE EXCLUDED.last_seen >= agents.last_seen",
                        [(m, a, json.dumps(s), seen) for m, a, s, seen in pending.agents])
                if pending.dead_letters:
                    cur.executemany(
                        "INSERT INTO dead_letters (time, reason, key, head, size, message) "
                        "VALUES (%s, %s, %s, %s, %s, %s)",
                        [(d["time"], d["reason"], d["key"], bytes.fromhex(d["head"]), d["size"], d["message"])
                         for d in pending.dead_letters])
                    cur.execute("DELETE FROM dead_letters WHERE id <= (SELECT MAX(id) FROM dead_letters) - %s",
                                (self.dead_letter_keep,))
            return len(rows)

        return self._call("write", run)

    # ---- reads --------------------------------------------------------------------------------

    def _select(self, sql: str, args: tuple[Any, ...] = ()) -> list[Any]:
        return self._call("read", lambda c: c.execute(sql, args).fetchall())

    def missions(self) -> list[MissionRow]:
        return [MissionRow(m, float(r), g) for m, r, g in
                self._select("SELECT id, res, gia_support FROM missions ORDER BY id")]

    def contributions(self, mission: str, on_error: Callable[[str, str], None] | None = None
                      ) -> Iterator[ContributionSnapshot]:
        rows = self._select("SELECT agent, epoch, tx, ty, seq, blob FROM contributions WHERE mission = %s",
                            (mission,))
        for agent, epoch, tx, ty, seq, blob in rows:
            snap = snapshot_of_blob(mission, agent, epoch, tx, ty, seq, blob, on_error)
            if snap is not None:
                yield snap

    def agents(self, mission: str) -> list[tuple[str, dict[str, Any], float]]:
        return [(a, json.loads(s), float(seen)) for a, s, seen in self._select(
            "SELECT agent, status, last_seen FROM agents WHERE mission = %s ORDER BY agent", (mission,))]

    def dead_letters(self, limit: int) -> list[dict[str, Any]]:
        rows = self._select(
            "SELECT time, reason, key, head, size, message FROM dead_letters ORDER BY id DESC LIMIT %s", (limit,))
        return [{"time": t, "reason": r, "key": k, "head": bytes(h).hex(), "size": s, "message": m}
                for t, r, k, h, s, m in reversed(rows)]

    def change_cursor(self) -> int:
        return int(self._select("SELECT COALESCE(MAX(rev), 0) FROM contributions")[0][0])

    def changes_since(self, cursor: int, limit: int = 2000) -> tuple[list[StoredRow], int]:
        rows = self._select(
            "SELECT c.rev, c.mission, m.res, m.gia_support, c.agent, c.epoch, c.tx, c.ty, c.seq, "
            "CASE WHEN c.writer <> %s THEN c.blob END FROM contributions c JOIN missions m ON m.id = c.mission "
            "WHERE c.rev > %s ORDER BY c.rev LIMIT %s", (self.writer_id, cursor, limit))
        out = [StoredRow(mission, float(res), gia, agent, int(epoch), int(tx), int(ty), int(seq), bytes(blob))
               for _rev, mission, res, gia, agent, epoch, tx, ty, seq, blob in rows if blob is not None]
        return out, (int(rows[-1][0]) if rows else cursor)

    # ---- administration and exploration --------------------------------------------------------

    def delete_mission(self, mission: str) -> None:
        def run(conn: psycopg.Connection[Any]) -> None:
            for table in ("contributions", "agents", "task_overrides"):
                conn.execute(f"DELETE FROM {table} WHERE mission = %s", (mission,))
            conn.execute("DELETE FROM missions WHERE id = %s", (mission,))
        self._call("delete", run)

    def planner_lock(self, mission: str) -> bool:
        """``pg_try_advisory_lock`` on the planner connection; True while it is held. A lost
        connection loses the lock (the server frees it), so this re-checks the connection and tries
        again; a database that cannot be reached means False (plan nothing rather than twice)."""
        with self._planner_lock:
            for _ in range(2):
                try:
                    if self._planner_conn is None or self._planner_conn.closed:
                        self._planning.clear()
                        self._planner_conn = self._connect(autocommit=True)
                    conn = self._planner_conn
                    if mission in self._planning:
                        conn.execute("SELECT 1")
                        return True
                    row = conn.execute("SELECT pg_try_advisory_lock(%s, hashtext(%s))",
                                       (PLANNER_LOCK_NAMESPACE, mission)).fetchone()
                    if row is not None and row[0]:
                        self._planning.add(mission)
                        return True
                    return False
                except psycopg.Error:
                    if self._planner_conn is not None:
                        self._planner_conn.close()
                    self._planner_conn = None
                    self._planning.clear()
            return False

    def save_task_override(self, mission: str, agent: str, x_m: float, y_m: float, t: float) -> None:
        self._call("write", lambda c: c.execute(
            "INSERT INTO task_overrides (mission, agent, x, y, t) VALUES (%s, %s, %s, %s, %s) "
            "ON CONFLICT (mission, agent) DO UPDATE SET x = EXCLUDED.x, y = EXCLUDED.y, t = EXCLUDED.t",
            (mission, agent, float(x_m), float(y_m), float(t))))

    def clear_task_override(self, mission: str, agent: str) -> None:
        self._call("write", lambda c: c.execute(
            "DELETE FROM task_overrides WHERE mission = %s AND agent = %s", (mission, agent)))

    def task_overrides(self, mission: str) -> dict[str, tuple[float, float]]:
        return {a: (float(x), float(y)) for a, x, y in self._select(
            "SELECT agent, x, y FROM task_overrides WHERE mission = %s ORDER BY agent", (mission,))}
