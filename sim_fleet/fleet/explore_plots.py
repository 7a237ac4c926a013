"""The pictures of an exploration run: coverage over mission time, and the map the team built with the
scouts' true tracks and the field's blocks (matplotlib, Agg)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import httpx
import matplotlib.pyplot as plt
import numpy as np

from agent.grid import LocalGrid, merge_grids
from schemas.raster import rasterize


def plot_coverage(figures: dict[str, Any], out_png: Path) -> Path:
    """Team coverage (share of blocks) against mission time: own grids, true footprint, fused map."""
    fig, ax = plt.subplots(figsize=(6.4, 4.0), constrained_layout=True)
    t = figures["times_s"]
    ax.plot(t, figures["team_own"], label="scouts' own grids (union)")
    ax.plot(t, figures["team_footprint"], "--", label="true footholds (evaluation)")
    fused = [(s["mission_t_s"], s["fused"]) for s in figures.get("fused_samples", [])
             if s.get("mission_t_s") is not None and s.get("fused") is not None]
    if fused:
        ax.plot(*zip(*fused, strict=True), "o-", ms=3, label="fused map (server)")
    ax.set_xlabel("mission time (s)")
    ax.set_ylabel(f"share of {figures['block_m']:g} m blocks with elevation")
    ax.set_ylim(0, 1)
    ax.axhline(0.8, color="grey", lw=0.8, ls=":")
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right")
    fig.savefig(out_png, dpi=120)
    plt.close(fig)
    return out_png


def _elevation(out: Path, field: tuple[float, float, float, float], server_url: str | None,
               mission: str, token: str | None) -> tuple[np.ndarray, tuple[float, float], float, str]:
    """The fused elevation over the field from the server, else the merged own grids of the run folder."""
    if server_url:
        try:
            headers = {"Authorization": f"Bearer {token}"} if token else {}
            resp = httpx.get(f"{server_url}/api/v1/missions/{mission}/layers/elevation", headers=headers,
                             params={"bbox": ",".join(f"{v:g}" for v in field), "format": "json"}, timeout=10.0)
            if resp.status_code == 200:
                r = resp.json()
                data = np.array([[np.nan if v is None else v for v in row] for row in r["data"]], dtype=float)
                return data, (float(r["origin"][0]), float(r["origin"][1])), float(r["res"]), "fused map"
        except httpx.HTTPError:
            pass
    grids = [LocalGrid.load(p) for p in sorted(out.glob("*/grid.npz"))]
    if not grids:
        return np.full((0, 0), np.nan), (field[0], field[1]), 0.25, "no map"
    tiles = merge_grids(grids)
    raster = rasterize(lambda tx, ty: tiles.get((tx, ty)), "elevation", "mean", field, grids[0].res_m)
    return raster.data, raster.origin, raster.res, "scouts' own grids"


def plot_exploration(out: Path, figures: dict[str, Any], server_url: str | None, mission: str,
                     token: str | None = None) -> Path:
    """``out/exploration.png``: elevation over the field, covered blocks outlined, the true tracks."""
    field = tuple(figures["field"])
    block = float(figures["block_m"])
    data, (x0, y0), res, source = _elevation(out, field, server_url, mission, token)
    fig, ax = plt.subplots(figsize=(6.4, 6.0), constrained_layout=True)
    ax.set_facecolor("#2b2b2b")
    if data.size:
        ny, nx = data.shape
        image = ax.imshow(np.ma.masked_invalid(data), origin="lower", extent=(x0, x0 + nx * res, y0, y0 + ny * res),
                          cmap="cividis", interpolation="nearest")
        fig.colorbar(image, ax=ax, shrink=0.8, label="elevation (m)")
    xmin, ymin, xmax, ymax = field
    for x in np.arange(xmin, xmax + 1e-9, block):
        ax.axvline(x, color="white", lw=0.3, alpha=0.3)
    for y in np.arange(ymin, ymax + 1e-9, block):
        ax.axhline(y, color="white", lw=0.3, alpha=0.3)
    for path in sorted(out.glob("*/truth.npz")):
        with np.load(path) as truth:
            p = truth["base_p"][::50]
        line, = ax.plot(p[:, 0], p[:, 1], lw=1.0, label=path.parent.name)
        ax.plot(p[0, 0], p[0, 1], "o", color=line.get_color(), ms=4)
    final = figures["final"]
    share = final["fused"] if final.get("fused") is not None else final["own"]
    ax.set_title(f"{source}: {100 * share:.0f} % of {block:g} m blocks, {final['distance_m']:.0f} m walked, "
                 f"t = {final['mission_time_s']:.0f} s", fontsize=9)
    ax.set_xlim(xmin, xmax)
    ax.set_ylim(ymin, ymax)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend(loc="upper left", fontsize=7)
    out_png = out / "exploration.png"
    fig.savefig(out_png, dpi=120)
    plt.close(fig)
    return out_png
