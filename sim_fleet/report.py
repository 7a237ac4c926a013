"""Terminal tables of run summaries (rich)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from rich.console import Console
from rich.table import Table


def print_run_table(summaries: Sequence[dict[str, Any]], console: Console | None = None) -> None:
    """One row per scout: route, distance, mean speed, fell, goal, real-time factor."""
    robots = sorted({s["robot"] for s in summaries})
    terrains = sorted({s["terrain"] for s in summaries})
    table = Table(title=f"simulated scouts ({', '.join(robots)} on {', '.join(terrains)})")
    for name in ("agent", "route", "sim s", "dist m", "m/s", "fell", "goal", "RTF"):
        table.add_column(name, justify="left" if name in ("agent", "route") else "right", no_wrap=True)
    for s in summaries:
        table.add_row(
            s["agent"], s["route"], f"{s['sim_time_s']:.1f}", f"{s['distance_m']:.2f}",
            f"{s['mean_speed_mps']:.3f}", "yes" if s["fell"] else "no", "yes" if s["reached_goal"] else "no",
            f"{s['real_time_factor']:.2f}",
        )
    (console or Console()).print(table)
