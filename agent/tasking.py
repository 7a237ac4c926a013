"""A scout's side of team exploration, pure logic: when to ask for a task, which answer to follow, and
how the task stands (docs/design.md "Team exploration").

The fusion server answers ``fused/task/<agent>`` with a :class:`~schemas.messages.Task` (a target and
a path from the scout's last reported position). Asking has no side effect: the server learns how the
task went only from the scout's statuses, so the scout reports ``task_target`` and ``task_state``:

- ``idle``: no target (none given yet, or the server has nothing to do);
- ``en_route``: following the path to the target;
- ``reached``: within ``arrive_radius_m`` of the target (the navigator's own arrival counts too);
- ``abandoned``: no progress along the path for ``stall_window_s`` (blocked, slipping in place), the
  scout backed off steep ground (``hazard``: its navigator's retreat), or it fell.

Until the server has seen a ``reached`` / ``abandoned`` report it may still answer with the same
target: such an answer is ignored for ``reoffer_grace_s`` (the scout holds still and asks again), then
taken as a deliberate new order. Times are the scout's mission time (s), positions the mission frame
(m), from the scout's own estimate: the scout never steers on anything it could not know.

No Zenoh here (``agent.task_client`` asks over Zenoh); no simulator either.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from schemas.messages import Task, TaskState

XY = tuple[float, float]


@dataclass(frozen=True)
class TaskingConfig:
    """How a scout follows tasks; every number with its reason."""

    ask_period_s: float = 3.0
    """Mission seconds between requests while en route or idle: the planner re-plans when other scouts
    arrive, and an operator's override should reach the scout within a few seconds."""
    retry_period_s: float = 1.0
    """Mission seconds between requests after arriving or abandoning: the server needs one status
    (0.5 s wall clock) to re-plan, so asking much faster only returns the old target."""
    arrive_radius_m: float = 0.5
    """Closer than this to the target counts as arrived (about the half-width a scout maps around
    itself, so a target that close is observed)."""
    stall_window_s: float = 20.0
    """No progress over this much mission time abandons the task (a trot takes a few seconds to turn
    round at the start of a path; slipping in place or a wall ahead shows as no progress)."""
    stall_progress_m: float = 0.3
    """Progress that counts within the window: the remaining path must shrink by at least this."""
    reoffer_grace_s: float = 5.0
    """How long a finished target sent again is taken for the server's not having seen the report."""
    same_target_m: float = 0.05
    """Targets closer than this are the same target (the wire carries float32-exact values)."""

    def __post_init__(self) -> None:
        for name in ("ask_period_s", "retry_period_s", "arrive_radius_m", "stall_window_s", "stall_progress_m",
                     "reoffer_grace_s", "same_target_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"TaskingConfig.{name} must be finite and > 0, got {value!r}")


def remaining_path_m(path: list[XY], xy: XY) -> float:
    """Length (m) of ``path`` from the point nearest ``xy`` to its end, plus the distance to that point.

    The nearest point is taken over every segment, so a path that bends away from the target still
    shows progress as the scout walks it.
    """
    if not path:
        return 0.0
    p = np.asarray(path, dtype=float)
    q = np.asarray(xy, dtype=float)
    if len(p) == 1:
        return float(np.hypot(*(p[0] - q)))
    a, b = p[:-1], p[1:]
    ab = b - a
    seg = np.hypot(ab[:, 0], ab[:, 1])
    ll = np.maximum(seg * seg, 1e-18)
    u = np.clip(((q - a) * ab).sum(axis=1) / ll, 0.0, 1.0)
    foot = a + u[:, None] * ab
    d = np.hypot(*(foot - q).T)
    i = int(np.argmin(d))
    after = float(seg[i + 1:].sum()) + (1.0 - float(u[i])) * float(seg[i])
    return float(d[i]) + after


class TaskFollower:
    """The task state machine of one scout; call :meth:`due`, :meth:`offer` and :meth:`update`.

    ``offer`` returns the path the navigator is to follow when the scout takes a new task, or ``[]``
    when it is to stop (no target); ``None`` when nothing changes.
    """

    def __init__(self, config: TaskingConfig | None = None) -> None:
        self.config = config or TaskingConfig()
        self.state: TaskState = "idle"
        self.target: XY | None = None
        self.path: list[XY] = []
        self.covered = False
        """The server said the field is covered (reason ``covered``): nothing left to explore."""
        self.fallen = False
        self.tasks_taken = 0
        self.tasks_reached = 0
        self.tasks_abandoned = 0
        self.hazards = 0
        """Tasks given up because the scout backed off steep ground."""
        self._next_ask_s = -math.inf
        self._finished: XY | None = None
        self._finished_at_s = -math.inf
        self._progress: deque[tuple[float, float]] = deque()
        """``(t_s, remaining_m)`` of the current task over the stall window."""

    # ---- asking ---------------------------------------------------------------------------------

    def due(self, t_s: float) -> bool:
        """Whether the scout should ask for its task now (it then calls :meth:`offer` or :meth:`no_answer`)."""
        return not self.fallen and t_s >= self._next_ask_s

    def _asked(self, t_s: float) -> None:
        period = self.config.retry_period_s if self.state in ("reached", "abandoned", "idle") \
            else self.config.ask_period_s
        self._next_ask_s = t_s + period

    def no_answer(self, t_s: float) -> None:
        """No server answered: keep doing what the scout does, ask again later."""
        self._asked(t_s)

    def _same(self, a: XY | None, b: XY | None) -> bool:
        if a is None or b is None:
            return a is b
        return math.hypot(a[0] - b[0], a[1] - b[1]) < self.config.same_target_m

    def offer(self, task: Task, t_s: float, xy: XY) -> list[XY] | None:
        """The server's answer at mission time ``t_s``, the scout at ``xy``: the new path to follow
        (``[]``: stop), or None to carry on."""
        path = self._take(task, t_s, xy)
        self._asked(t_s)  # after the state changed: the period depends on it
        return path

    def _take(self, task: Task, t_s: float, xy: XY) -> list[XY] | None:
        if self.fallen:
            return None
        target = None if task.target is None else (float(task.target[0]), float(task.target[1]))
        if target is None:
            self.covered = task.reason == "covered"
            if self.state == "en_route":
                self.state, self.target, self.path = "idle", None, []
                return []
            if self.state not in ("reached", "abandoned"):
                self.state, self.target, self.path = "idle", None, []
            return None
        self.covered = False
        if self.state == "en_route" and self._same(target, self.target):
            return None  # the same task: the path the scout follows stays
        if (self._same(target, self._finished) and t_s - self._finished_at_s < self.config.reoffer_grace_s):
            return None  # the server has not seen the report yet
        path = [(float(x), float(y)) for x, y in task.path] or [target]
        if not self._same(path[-1], target):
            path.append(target)
        self.state, self.target, self.path = "en_route", target, path
        self.tasks_taken += 1
        self._progress.clear()
        self._progress.append((t_s, remaining_path_m(path, xy)))
        self._finished = None
        return path

    # ---- progress -------------------------------------------------------------------------------

    def _finish(self, state: TaskState, t_s: float) -> None:
        self.state = state
        self._finished, self._finished_at_s = self.target, t_s
        self._next_ask_s = t_s  # ask at once for the next task
        if state == "reached":
            self.tasks_reached += 1
        else:
            self.tasks_abandoned += 1

    def update(self, t_s: float, xy: XY, arrived: bool = False, fallen: bool = False,
               hazard: bool = False) -> TaskState:
        """Advance with the scout's estimate at ``t_s`` (``arrived``: its navigator reached the path's
        end; ``fallen``: it fell; ``hazard``: it backed off steep ground and stands still); returns the
        state to report."""
        if fallen and not self.fallen:
            self.fallen = True
            if self.state == "en_route":
                self._finish("abandoned", t_s)
        if self.state != "en_route" or self.target is None:
            return self.state
        if hazard:
            self.hazards += 1
            self._finish("abandoned", t_s)
            return self.state
        cfg = self.config
        if arrived or math.hypot(xy[0] - self.target[0], xy[1] - self.target[1]) < cfg.arrive_radius_m:
            self._finish("reached", t_s)
            return self.state
        remaining = remaining_path_m(self.path, xy)
        window = self._progress
        window.append((t_s, remaining))
        while len(window) > 1 and window[1][0] <= t_s - cfg.stall_window_s:
            window.popleft()
        t0, r0 = window[0]
        if t_s - t0 >= cfg.stall_window_s and r0 - min(r for _, r in window) < cfg.stall_progress_m:
            self._finish("abandoned", t_s)
        return self.state

    def report(self) -> dict[str, object]:
        """The ``AgentStatus`` exploration fields as of now."""
        return {"task_target": self.target, "task_state": self.state, "fallen": self.fallen}

    def counters(self) -> dict[str, int]:
        return {"tasks_taken": self.tasks_taken, "tasks_reached": self.tasks_reached,
                "tasks_abandoned": self.tasks_abandoned, "hazards": self.hazards}
