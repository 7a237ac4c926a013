"""PostgreSQL for the tests: one throwaway cluster per session, one fresh database per test.

Without PostgreSQL's server binaries the tests that need it skip with the install hint; with ``CI``
set in the environment they fail instead, so a CI image that lost the package cannot pass quietly.
The outage tests stop and start a cluster, so they take their own (:func:`own_pg_cluster`).
"""

from __future__ import annotations

import os
import uuid
from collections.abc import Iterator

import pytest

from deploy.postgres import INSTALL_HINT, PostgresCluster, PostgresUnavailable, find_bin_dir


def require_postgres() -> None:
    """Skip (or, under CI, fail) when PostgreSQL's server is not installed."""
    try:
        find_bin_dir()
    except PostgresUnavailable:
        if os.environ.get("CI"):
            pytest.fail(f"CI needs PostgreSQL: {INSTALL_HINT}")
        pytest.skip(INSTALL_HINT)


@pytest.fixture(scope="session")
def pg_cluster() -> Iterator[PostgresCluster]:
    """A running cluster shared by the session (its folder removed at the end)."""
    require_postgres()
    with PostgresCluster.temporary() as cluster:
        yield cluster


@pytest.fixture
def pg_url(pg_cluster: PostgresCluster) -> str:
    """The URL of a new, empty database of the session's cluster."""
    return pg_cluster.create_database(f"t_{uuid.uuid4().hex[:12]}")


@pytest.fixture
def own_pg_cluster() -> Iterator[PostgresCluster]:
    """A cluster of this test alone (it may stop and start it)."""
    require_postgres()
    with PostgresCluster.temporary() as cluster:
        yield cluster
