"""Zenoh key expressions of docs/design.md: the only module that builds or parses them."""

from __future__ import annotations

import operator
import re
from dataclasses import dataclass
from typing import Any

from schemas.limits import ID_PATTERN, MAX_TILE_COORD

ROOT = "scoutmap"
_ID = re.compile(ID_PATTERN)
_SEG = r"([A-Za-z0-9_-]{1,64})"
_INT = r"(0|-?[1-9][0-9]{0,18})"
"""Canonical signed decimal (no "+", "-0" or leading zeros): one key per tile."""


class KeyExprError(ValueError):
    """A key expression or id that does not follow docs/design.md."""


def check_id(value: str, what: str = "id") -> str:
    """``value`` if it is a valid mission/agent id (``fullmatch``: ``$`` would let a trailing newline in)."""
    if not isinstance(value, str) or not _ID.fullmatch(value):
        raise KeyExprError(f"{what} {value!r} must match {ID_PATTERN}")
    return value


def _coord(value: Any, what: str) -> int:
    """A tile coordinate: int or numpy integer (a float such as 1.7 would silently truncate)."""
    if isinstance(value, bool):
        raise KeyExprError(f"{what} must be an integer, got {value!r}")
    try:
        coord = operator.index(value)
    except TypeError:
        raise KeyExprError(f"{what} must be an integer, got {value!r}") from None
    if abs(coord) > MAX_TILE_COORD:
        raise KeyExprError(f"{what} = {coord} beyond ±{MAX_TILE_COORD}")
    return coord


def _tile(tx: Any, ty: Any) -> str:
    return f"{_coord(tx, 'tx')}/{_coord(ty, 'ty')}"


def _mission_or_wildcard(mission: str) -> str:
    return mission if mission == "*" else check_id(mission, "mission")


def _agent(mission: str, agent: str) -> str:
    return f"{ROOT}/{check_id(mission, 'mission')}/agent/{check_id(agent, 'agent')}"


def agent_token(mission: str, agent: str) -> str:
    """Liveliness token of an agent (presence)."""
    return _agent(mission, agent)


def delta(mission: str, agent: str, tx: int, ty: int) -> str:
    return f"{_agent(mission, agent)}/delta/{_tile(tx, ty)}"


def status(mission: str, agent: str) -> str:
    return f"{_agent(mission, agent)}/status"


def state(mission: str, agent: str, tx: int, ty: int) -> str:
    return f"{_agent(mission, agent)}/state/{_tile(tx, ty)}"


def state_all(mission: str, agent: str) -> str:
    """Selector for every tile state an agent holds."""
    return f"{_agent(mission, agent)}/state/**"


def proprio(mission: str, agent: str) -> str:
    return f"{_agent(mission, agent)}/proprio"


def fused_tile(mission: str, tx: int, ty: int) -> str:
    return f"{ROOT}/{check_id(mission, 'mission')}/fused/tile/{_tile(tx, ty)}"


def fused_tiles_all(mission: str) -> str:
    return f"{ROOT}/{check_id(mission, 'mission')}/fused/tile/**"


def fused_applied(mission: str, agent: str) -> str:
    return f"{ROOT}/{check_id(mission, 'mission')}/fused/applied/{check_id(agent, 'agent')}"


def fused_task(mission: str, agent: str) -> str:
    """Queryable of one scout's exploration task (docs/design.md "Team exploration")."""
    return f"{ROOT}/{check_id(mission, 'mission')}/fused/task/{check_id(agent, 'agent')}"


def fused_updates(mission: str) -> str:
    return f"{ROOT}/{check_id(mission, 'mission')}/fused/updates"


# ---- wildcard subscriptions of the fusion server ---------------------------------------------------

def all_deltas(mission: str = "*") -> str:
    return f"{ROOT}/{_mission_or_wildcard(mission)}/agent/*/delta/*/*"


def all_status(mission: str = "*") -> str:
    return f"{ROOT}/{_mission_or_wildcard(mission)}/agent/*/status"


def all_agent_tokens(mission: str = "*") -> str:
    return f"{ROOT}/{_mission_or_wildcard(mission)}/agent/*"


def all_fused_tiles(mission: str = "*") -> str:
    return f"{ROOT}/{_mission_or_wildcard(mission)}/fused/tile/**"


def all_fused_applied(mission: str = "*") -> str:
    return f"{ROOT}/{_mission_or_wildcard(mission)}/fused/applied/*"


def all_fused_tasks(mission: str = "*") -> str:
    return f"{ROOT}/{_mission_or_wildcard(mission)}/fused/task/*"


# ---- parsing --------------------------------------------------------------------------------------

@dataclass(frozen=True)
class ParsedKey:
    """What a key names: ``kind`` is ``delta``, ``state``, ``status``, ``proprio``, ``token``,
    ``fused_tile``, ``fused_applied``, ``fused_updates`` or ``fused_task``."""

    kind: str
    mission: str
    agent: str | None = None
    tile: tuple[int, int] | None = None


_PATTERNS: list[tuple[str, re.Pattern[str]]] = [
    ("delta", re.compile(rf"^{ROOT}/{_SEG}/agent/{_SEG}/delta/{_INT}/{_INT}$")),
    ("state", re.compile(rf"^{ROOT}/{_SEG}/agent/{_SEG}/state/{_INT}/{_INT}$")),
    ("status", re.compile(rf"^{ROOT}/{_SEG}/agent/{_SEG}/status$")),
    ("proprio", re.compile(rf"^{ROOT}/{_SEG}/agent/{_SEG}/proprio$")),
    ("token", re.compile(rf"^{ROOT}/{_SEG}/agent/{_SEG}$")),
    ("fused_tile", re.compile(rf"^{ROOT}/{_SEG}/fused/tile/{_INT}/{_INT}$")),
    ("fused_applied", re.compile(rf"^{ROOT}/{_SEG}/fused/applied/{_SEG}$")),
    ("fused_updates", re.compile(rf"^{ROOT}/{_SEG}/fused/updates$")),
    ("fused_task", re.compile(rf"^{ROOT}/{_SEG}/fused/task/{_SEG}$")),
]


def parse(key: str) -> ParsedKey:
    """Parse a concrete key expression; raises :class:`KeyExprError` for anything else."""
    for kind, pattern in _PATTERNS:
        m = pattern.fullmatch(str(key))
        if not m:
            continue
        groups = m.groups()
        if kind in ("delta", "state"):
            return ParsedKey(kind, groups[0], groups[1], _parsed_tile(key, groups[2], groups[3]))
        if kind in ("status", "proprio", "token", "fused_applied", "fused_task"):
            return ParsedKey(kind, groups[0], groups[1])
        if kind == "fused_tile":
            return ParsedKey(kind, groups[0], None, _parsed_tile(key, groups[1], groups[2]))
        return ParsedKey(kind, groups[0])
    raise KeyExprError(f"not a ScoutMap key expression: {key!r}")


def _parsed_tile(key: str, tx_text: str, ty_text: str) -> tuple[int, int]:
    tx, ty = int(tx_text), int(ty_text)
    if abs(tx) > MAX_TILE_COORD or abs(ty) > MAX_TILE_COORD:
        raise KeyExprError(f"tile ({tx}, {ty}) beyond ±{MAX_TILE_COORD} in {key!r}")
    return tx, ty
