"""The fusion server's exception tree (one per package: docs/architecture.md, Conventions)::

    Exception
    └── FusionError                 anything the fusion server raises on purpose
        ├── SettingsError           a bad option, environment variable or TOML file
        ├── StoreError              the store (SQLite or PostgreSQL) cannot be opened, read or written
        ├── NotFoundError           a mission, tile, agent or layer that does not exist (HTTP 404)
        ├── RequestError            a request that breaks the API's rules (HTTP 400/422)
        └── RejectedMessage         a wire message the ingest refuses; ``reason`` is its counter name

Wire decoding errors stay :class:`schemas.errors.WireError`; the ingest turns them into dead letters
with the same ``reason`` names, so one counter family (``rejected_<reason>``) covers both.
"""

from __future__ import annotations


class FusionError(Exception):
    """Base of every error the fusion server raises on purpose."""


class SettingsError(FusionError):
    """A bad option, environment variable or TOML file."""


class StoreError(FusionError):
    """The store (SQLite file or PostgreSQL) cannot be opened, read or written."""


class NotFoundError(FusionError):
    """A mission, tile, agent or layer that does not exist."""


class RequestError(FusionError):
    """A request that breaks the API's rules."""


class RejectedMessage(FusionError):
    """A wire message the ingest refuses; ``reason`` is one of ``schemas.errors.REASONS``."""

    def __init__(self, reason: str, message: str) -> None:
        self.reason = reason
        self.message = message
        super().__init__(f"{reason}: {message}")
