"""The terminal table of an exploration run (rich): coverage reached, distance, falls, tasks."""

from __future__ import annotations

from typing import Any

from rich.console import Console
from rich.table import Table

from sim_fleet.report import table_console


def print_exploration(figures: dict[str, Any], console: Console | None = None) -> None:
    """Team coverage of the field's blocks at the end and at a few mission times, with the totals."""
    final = figures["final"]
    table = Table(title=f"team exploration of {tuple(figures['field'])}: {figures['blocks']} blocks of "
                        f"{figures['block_m']:g} m")
    for name in ("mission s", "own grids", "footholds", "fused map"):
        table.add_column(name, justify="right", no_wrap=True)
    times, own, foot = figures["times_s"], figures["team_own"], figures["team_footprint"]
    fused = [(s["mission_t_s"], s["fused"]) for s in figures.get("fused_samples", [])
             if s.get("mission_t_s") is not None and s.get("fused") is not None]
    step = max(1, len(times) // 6)
    for i in sorted({*range(step, len(times), step), len(times) - 1}):
        near = [f for t, f in fused if t <= times[i] + 1e-9]
        table.add_row(f"{times[i]:.0f}", f"{100 * own[i]:.0f} %", f"{100 * foot[i]:.0f} %",
                      f"{100 * near[-1]:.0f} %" if near else "—")
    (console or table_console()).print(table)
    fused_final = "—" if final.get("fused") is None else f"{100 * final['fused']:.0f} %"
    tasks = final["tasks"]
    (console or table_console()).print(
        f"coverage at the end: fused map {fused_final}, own grids {100 * final['own']:.0f} %, footholds "
        f"{100 * final['footprint']:.0f} %; {final['distance_m']:.0f} m walked, {final['falls']} fall(s); "
        f"tasks taken {tasks['tasks_taken']}, reached {tasks['tasks_reached']}, abandoned {tasks['tasks_abandoned']}")
