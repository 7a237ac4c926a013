"""The ``fused/task/<agent>`` queryable: a scout asks where to go next (docs/design.md "Team exploration").

Declared from :meth:`fusion_server.zenoh_io.ZenohIO.open` on ``scoutmap/*/fused/task/*``. A concrete key
gets one :class:`~schemas.messages.Task` reply on that key (an unknown mission or agent gets a task with
reason ``unknown_agent``, never silence, so a scout can tell "no server" from "not known yet"); a
wildcard gets one reply per known agent of the matching missions. Answering reads the registry and may
step the mission's planner when its inputs changed (a few ms on a 20 m field); the query itself changes
nothing: arrival, abandonment and falls come from the agent's own statuses.
"""

from __future__ import annotations

import logging

import zenoh

from fusion_server.exploration.service import Exploration
from fusion_server.registry import Registry
from schemas import codec, keys

log = logging.getLogger(__name__)


def task_replies(exploration: Exploration, registry: Registry, selector: str) -> list[tuple[str, bytes]]:
    """``(key, Task bytes)`` replies to a query on ``selector``."""
    try:
        parsed = keys.parse(selector)
    except keys.KeyExprError:
        parsed = None
    if parsed is not None and parsed.kind == "fused_task" and parsed.agent is not None:
        task = exploration.task(parsed.mission, parsed.agent)
        return [(selector, codec.encode(task))]
    query_ke = zenoh.KeyExpr(selector)
    with registry.lock:
        agents = [(m, a) for m, mm in registry.missions.items() for a in sorted(mm.agents)]
    out = []
    for m, a in agents:
        key = keys.fused_task(m, a)
        if query_ke.intersects(zenoh.KeyExpr(key)):
            out.append((key, codec.encode(exploration.task(m, a))))
    return out


def declare_task_queryable(session: zenoh.Session, exploration: Exploration,
                           registry: Registry) -> zenoh.Queryable[None]:
    """The queryable; every failure is counted (``query_errors``) and logged, never raised into Zenoh."""

    def on_query(query: zenoh.Query) -> None:
        try:
            registry.counters["queries_tasks"] += 1
            for key, payload in task_replies(exploration, registry, str(query.key_expr)):
                query.reply(key, payload)
        except Exception:
            registry.counters["query_errors"] += 1
            log.exception("task query %s failed", query.key_expr)
        finally:
            query.drop()

    return session.declare_queryable(keys.all_fused_tasks(), on_query)
