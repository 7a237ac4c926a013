"""Terminal tables of run summaries (rich)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from rich.console import Console
from rich.table import Table


def print_run_table(summaries: Sequence[dict[str, Any]], console: Console | None = None) -> None:
    """One row per scout: route, distance, mean speed, fell, goal, real-time factor."""
    table = Table(title="simulated scouts")
    for name in ("agent", "robot", "terrain", "route", "sim s", "distance m", "speed m/s", "fell", "goal", "RTF"):
        table.add_column(name, justify="right" if name not in ("agent", "robot", "terrain", "route") else "left")
    for s in summaries:
        table.add_row(
            s["agent"], s["robot"], s["terrain"], s["route"], f"{s['sim_time_s']:.1f}",
            f"{s['distance_m']:.2f}", f"{s['mean_speed_mps']:.3f}", "yes" if s["fell"] else "no",
            "yes" if s["reached_goal"] else "no", f"{s['real_time_factor']:.2f}",
        )
    (console or Console()).print(table)
