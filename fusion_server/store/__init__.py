"""Persistence of the fused map: one interface (:class:`StoreBackend`), two engines.

``--db FILE`` is SQLite (:mod:`.sqlite`, the embedded default); ``--db postgresql://…`` is
PostgreSQL (:mod:`.postgres`, psycopg 3, imported only then), the engine for several replicas. The
schema is versioned (:mod:`.schema`), the group commits and their retries are :mod:`.writer`'s, the
pickup of other replicas' commits :mod:`.poller`'s.
"""

from __future__ import annotations

from fusion_server.store.base import (
    MissionRow,
    PendingWrites,
    StoreBackend,
    StoredRow,
    header_of_snapshot,
    state_blob,
    state_of,
)
from fusion_server.store.engines import is_postgres_url, masked_db, open_store
from fusion_server.store.sqlite import SqliteStore
from fusion_server.store.writer import StoreWriter

Store = SqliteStore
"""The SQLite store under its historical name."""

__all__ = ["MissionRow", "PendingWrites", "SqliteStore", "Store", "StoreBackend", "StoreWriter", "StoredRow",
           "header_of_snapshot", "is_postgres_url", "masked_db", "open_store", "state_blob", "state_of"]
