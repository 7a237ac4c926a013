"""Fixtures every test folder may use: PostgreSQL (tests/support/pg_fixture.py)."""

from pg_fixture import own_pg_cluster, pg_cluster, pg_url

__all__ = ["own_pg_cluster", "pg_cluster", "pg_url"]
