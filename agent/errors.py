"""Errors of the agent package: one tree, so the CLI can tell a bad setting from a bad input.

Input that arrives while the agent runs (a proprio batch, a log record, a state file) is counted and
skipped where it is met; these classes are what the code raises before it is counted::

    Exception
    └── AgentError
        ├── SettingsError     a setting or config file that cannot be used (exit code 2)
        ├── FrameError        a ProprioFrames batch this agent cannot use (wrong mission/agent/robot)
        ├── ProprioLogError   a log file that cannot be opened or read
        └── StateStoreError   a state directory that cannot be written or read

``agent.grid.GridError`` stays a ``ValueError`` of its own module (bad call arguments: a bug, not input).
"""

from __future__ import annotations


class AgentError(Exception):
    """Base of every error the agent raises on purpose."""


class SettingsError(AgentError):
    """A setting, command-line flag or TOML file that cannot be used; the message names it."""


class FrameError(AgentError):
    """A ProprioFrames batch that does not belong to this agent; ``reason`` is the counter it lands in."""

    def __init__(self, reason: str, message: str) -> None:
        self.reason = reason
        super().__init__(message)


class ProprioLogError(AgentError):
    """A proprio log file that cannot be opened or read."""


class StateStoreError(AgentError):
    """A state directory that cannot be created, written or listed."""


__all__ = ["AgentError", "FrameError", "ProprioLogError", "SettingsError", "StateStoreError"]
