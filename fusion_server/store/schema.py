"""The store's schema as numbered migrations, one text per dialect; ``schema_migrations`` records
which ones a database has.

A database is brought up to date when a store opens it: every migration newer than the recorded
version runs in its own transaction, in order, and inserts its row. SQLite files written before
versioning hold exactly migration 1 (its ``CREATE TABLE IF NOT EXISTS`` leaves them as they are).
PostgreSQL runs them under a transaction-level advisory lock, so replicas starting together migrate
once. A new migration is appended here; an applied one is never edited.

PostgreSQL keeps the blobs with ``STORAGE EXTERNAL`` (out of line, not compressed): a TileState of
float arrays hardly compresses, and pglz on every ~30-130 KiB blob cost about two thirds of a group
commit's time (``bench/store.py``).
"""

from __future__ import annotations

from dataclasses import dataclass

MIGRATIONS_TABLE = "schema_migrations"
MIGRATION_LOCK_ID = 0x5C0_7A4_0001
"""``pg_advisory_xact_lock`` key held while PostgreSQL migrates."""
COMMIT_LOCK_ID = 0x5C0_7A4_0002
"""``pg_advisory_xact_lock`` key every PostgreSQL group commit holds: commits of several replicas then
take their ``rev`` numbers in commit order, so polling ``rev > cursor`` never skips a row."""
PLANNER_LOCK_NAMESPACE = 0x5C07
"""First key of the two-key ``pg_try_advisory_lock(namespace, hashtext(mission))`` of the planner."""


@dataclass(frozen=True)
class Migration:
    version: int
    description: str
    sqlite: str
    postgres: str


MIGRATIONS: tuple[Migration, ...] = (
    Migration(1, "missions, contributions, agents, dead letters", sqlite="""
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
""", postgres="""
CREATE TABLE IF NOT EXISTS missions (
    id TEXT PRIMARY KEY, res DOUBLE PRECISION NOT NULL, gia_support TEXT NOT NULL);
CREATE SEQUENCE IF NOT EXISTS contributions_rev;
CREATE TABLE IF NOT EXISTS contributions (
    mission TEXT NOT NULL, agent TEXT NOT NULL, epoch BIGINT NOT NULL, tx INTEGER NOT NULL,
    ty INTEGER NOT NULL, seq BIGINT NOT NULL, blob BYTEA NOT NULL,
    rev BIGINT NOT NULL DEFAULT nextval('contributions_rev'), writer TEXT NOT NULL DEFAULT '',
    PRIMARY KEY (mission, agent, epoch, tx, ty));
CREATE INDEX IF NOT EXISTS contributions_by_rev ON contributions (rev);
ALTER TABLE contributions ALTER COLUMN blob SET STORAGE EXTERNAL;
CREATE TABLE IF NOT EXISTS agents (
    mission TEXT NOT NULL, agent TEXT NOT NULL, status TEXT NOT NULL, last_seen DOUBLE PRECISION NOT NULL,
    PRIMARY KEY (mission, agent));
CREATE TABLE IF NOT EXISTS dead_letters (
    id BIGSERIAL PRIMARY KEY, time DOUBLE PRECISION NOT NULL, reason TEXT NOT NULL, key TEXT NOT NULL,
    head BYTEA NOT NULL, size INTEGER NOT NULL, message TEXT NOT NULL);
"""),
    Migration(2, "operator task overrides", sqlite="""
CREATE TABLE IF NOT EXISTS task_overrides (
    mission TEXT NOT NULL, agent TEXT NOT NULL, x REAL NOT NULL, y REAL NOT NULL, t REAL NOT NULL,
    PRIMARY KEY (mission, agent));
""", postgres="""
CREATE TABLE IF NOT EXISTS task_overrides (
    mission TEXT NOT NULL, agent TEXT NOT NULL, x DOUBLE PRECISION NOT NULL, y DOUBLE PRECISION NOT NULL,
    t DOUBLE PRECISION NOT NULL, PRIMARY KEY (mission, agent));
"""),
)

LATEST_VERSION = MIGRATIONS[-1].version
