"""Quick looks at a terrain: a text summary and a hillshade PNG (matplotlib, Agg backend)."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np

from sim_fleet.terrains import grid
from sim_fleet.terrains.base import Terrain

CORRIDOR_WIDTH_M = 0.6
"""Width of a route corridor in the summaries: about a quadruped's stance width plus margin."""


def route_length_m(points: list[tuple[float, float]]) -> float:
    return float(sum(math.dist(a, b) for a, b in itertools.pairwise(points)))


def corridor_max_slope_deg(terrain: Terrain, points: list[tuple[float, float]],
                           width_m: float = CORRIDOR_WIDTH_M) -> float:
    """Steepest cell slope (degrees) among the cells whose centres lie within width/2 of the route."""
    return terrain.max_slope_deg(lambda x, y: grid.polyline_distance(x, y, points) <= 0.5 * width_m)


def describe(terrain: Terrain) -> str:
    h = terrain.heights_m
    xmin, ymin, xmax, ymax = terrain.bounds
    lines = [
        f"terrain {terrain.name}: {h.shape[1]}x{h.shape[0]} samples at {terrain.spacing_m:g} m over "
        f"x [{xmin:g}, {xmax:g}], y [{ymin:g}, {ymax:g}]; z [{h.min():.3f}, {h.max():.3f}] m; "
        f"steepest cell {terrain.max_slope_deg():.1f} deg",
    ]
    craters = terrain.features.get("craters", ())
    rocks = terrain.features.get("rocks", ())
    if craters or rocks:
        depths = [c.depth_m + c.rim_height_m for c in craters]
        if craters:
            diameters = [2 * c.radius_m for c in craters]
            lines.append(f"  {len(craters)} craters (diameter {min(diameters):.2f}-{max(diameters):.2f} m, "
                         f"crest-to-floor up to {max(depths):.2f} m), {len(rocks)} rocks")
        else:
            lines.append(f"  {len(rocks)} rocks")
    for name, pts in terrain.routes.items():
        if name.endswith("-reverse"):
            continue
        lines.append(f"  route {name}: {route_length_m(list(pts)):.1f} m, steepest in a {CORRIDOR_WIDTH_M} m "
                     f"corridor {corridor_max_slope_deg(terrain, list(pts)):.1f} deg")
    for p in terrain.patches:
        lines.append(f"  patch x [{p.xmin:g}, {p.xmax:g}] y [{p.ymin:g}, {p.ymax:g}] mu {p.mu:g}")
    return "\n".join(lines)


def render_png(terrain: Terrain, path: Path, dpi: int = 110) -> None:
    """Hillshaded colour relief, north up, with landmarks, routes, crater rims and friction patches."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import LightSource
    from matplotlib.patches import Circle, Rectangle

    h = terrain.heights_m
    xmin, ymin, xmax, ymax = terrain.bounds
    ls = LightSource(azdeg=315, altdeg=35)
    rgb = ls.shade(h, cmap=plt.get_cmap("gist_earth"), vert_exag=3.0, blend_mode="soft",
                   dx=terrain.spacing_m, dy=terrain.spacing_m)
    aspect = (ymax - ymin) / (xmax - xmin)
    fig, ax = plt.subplots(figsize=(8.0, max(3.0, 8.0 * aspect) + 0.6))
    ax.imshow(rgb, origin="lower", extent=(xmin, xmax, ymin, ymax), interpolation="bilinear")
    mappable = plt.cm.ScalarMappable(cmap="gist_earth", norm=plt.Normalize(h.min(), h.max()))
    fig.colorbar(mappable, ax=ax, label="height (m)", shrink=0.8)
    for c in terrain.features.get("craters", ()):
        ax.add_patch(Circle((c.x_m, c.y_m), c.radius_m, fill=False, ec="w", lw=0.6, alpha=0.7))
    for p in terrain.patches:
        ax.add_patch(Rectangle((p.xmin, p.ymin), p.xmax - p.xmin, p.ymax - p.ymin, fc=(0.2, 0.4, 1.0, 0.35),
                               ec="b", lw=1.0))
    colours = ["tab:red", "tab:orange", "tab:purple", "tab:cyan"]
    for colour, (name, pts) in zip(colours, [(n, p) for n, p in terrain.routes.items()
                                             if not n.endswith("-reverse")], strict=False):
        arr = np.asarray(pts)
        ax.plot(arr[:, 0], arr[:, 1], "--", color=colour, lw=1.4, label=f"route {name}")
    for name, (x, y) in terrain.landmarks.items():
        ax.plot(x, y, "o", ms=6, mfc="yellow", mec="k")
        ax.annotate(name, (x, y), xytext=(5, 5), textcoords="offset points", fontsize=9, color="k",
                    bbox={"boxstyle": "round,pad=0.15", "fc": "yellow", "alpha": 0.7})
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"{terrain.name}: z {h.min():.2f}..{h.max():.2f} m, steepest {terrain.max_slope_deg():.0f}°")
    if terrain.routes:
        ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
