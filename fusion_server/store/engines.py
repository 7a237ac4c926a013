"""Which engine ``--db`` names: a ``postgresql://`` URL is PostgreSQL, anything else a SQLite file.
psycopg is imported only for a URL, so SQLite deployments never load it."""

from __future__ import annotations

from pathlib import Path

from fusion_server.store.base import StoreBackend
from fusion_server.store.sqlite import SqliteStore


def is_postgres_url(db: Path | str) -> bool:
    """True for a ``postgresql://`` (or ``postgres://``) URL, False for a file path."""
    return isinstance(db, str) and db.startswith(("postgresql://", "postgres://"))


def masked_db(db: Path | str) -> str:
    """``db`` as logs may show it (a PostgreSQL password masked)."""
    if is_postgres_url(db):
        from fusion_server.store.postgres import masked_url

        return masked_url(str(db))
    return str(db)


def open_store(db: Path | str, dead_letter_keep: int = 1000, writer_id: str | None = None) -> StoreBackend:
    """The backend ``db`` names: PostgreSQL for a URL, SQLite for a path (raises StoreError)."""
    if is_postgres_url(db):
        from fusion_server.store.postgres import PostgresStore

        return PostgresStore(str(db), dead_letter_keep, writer_id)
    return SqliteStore(db, dead_letter_keep)
