"""The Zenoh side of team exploration: ask ``fused/task/<agent>`` and report the task in the status.

:func:`ask_task` sends one query and returns the first valid :class:`~schemas.messages.Task` (several
fusion replicas may answer; any one's answer is the mission's), or None when nobody answers in time.
:class:`TaskingNode` is an :class:`~agent.node.AgentNode` whose statuses carry the exploration fields
of an :class:`~agent.tasking.TaskFollower` (``task_target``, ``task_state``, ``fallen``): the server
infers arrival, abandonment and falls from them alone.
"""

from __future__ import annotations

import logging
from typing import Any

import zenoh

from agent.node import AgentNode, decoded_replies
from agent.tasking import TaskFollower
from schemas import keys
from schemas.messages import AgentStatus, Task

log = logging.getLogger(__name__)

ASK_TIMEOUT_S = 1.0
"""Longest wait for a task answer: the planner answers from memory in milliseconds; a server that is
away must not stall the scout's loop for long."""


def ask_task(session: zenoh.Session, mission: str, agent: str, timeout_s: float = ASK_TIMEOUT_S) -> Task | None:
    """The scout's current task from the fusion server(s); None without a valid answer.

    Bad answers are logged and skipped (one replica's bug must not stop a scout)."""
    for task in decoded_replies(session, keys.fused_task(mission, agent), Task, timeout_s):
        if (task.mission, task.agent) != (mission, agent):
            log.warning("task answer for %s/%s on %s/%s's key", task.mission, task.agent, mission, agent)
            continue
        return task
    return None


class TaskingNode(AgentNode):
    """An agent node whose statuses report ``follower``'s task (and which can ask for tasks)."""

    def __init__(self, *args: Any, follower: TaskFollower, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.follower = follower
        self.counters.update({"task_queries": 0, "task_answers": 0})

    def status(self) -> AgentStatus:
        """The node's status plus the exploration fields and the task counters."""
        status = super().status()
        report = self.follower.report()
        counters = {**status.counters, **self.follower.counters()}
        return status.model_copy(update={**report, "counters": counters})

    def ask(self) -> Task | None:
        """One task query (None offline or without an answer)."""
        if self.session is None:
            return None
        self.counters["task_queries"] += 1
        task = ask_task(self.session, self.mission, self.agent)
        if task is not None:
            self.counters["task_answers"] += 1
        return task
