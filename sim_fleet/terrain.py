"""Terrain API of the simulated missions (the implementation lives in ``sim_fleet.terrains``).

    terrain = make_terrain("lunar:7", patches=[FrictionPatch(-2, -1, 0, 1, mu=0.1)])
    terrain.add_to_spec(spec)                        # MuJoCo height field + patch boxes
    route = terrain.route("via-a"); x, y, yaw = terrain.start_pose(route)
    terrain.export_truth(out_dir)                    # terrain_truth.npy + terrain_truth.json

Command line: ``python -m sim_fleet.terrain lunar:7 --png out.png`` renders a hillshade with the
landmarks, routes, craters and patches, and prints the terrain's numbers.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from sim_fleet.terrains import (
    TERRAINS,
    FrictionPatch,
    Route,
    Terrain,
    TerrainFactory,
    make_terrain,
    parse_route,
    register_terrain,
    terrain_choices,
)

__all__ = ["TERRAINS", "FrictionPatch", "Route", "Terrain", "TerrainFactory", "main", "make_terrain",
           "parse_route", "register_terrain", "terrain_choices"]


def _parse_patch(text: str) -> FrictionPatch:
    try:
        values = [float(v) for v in text.split(",")]
        return FrictionPatch(*values)
    except (TypeError, ValueError) as exc:
        raise argparse.ArgumentTypeError(f"bad patch {text!r} (xmin,ymin,xmax,ymax[,mu]): {exc}") from None


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m sim_fleet.terrain", description=__doc__.split("\n")[0])
    parser.add_argument("spec", help=f"terrain spec: {', '.join(terrain_choices())}")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--crater-wall-max-deg", type=float, default=30.0)
    parser.add_argument("--patch", type=_parse_patch, action="append", default=[],
                        help="friction patch xmin,ymin,xmax,ymax[,mu] (repeatable)")
    parser.add_argument("--png", type=Path, help="write a hillshade image here")
    parser.add_argument("--truth", type=Path, help="export the ground truth into this directory")
    parser.add_argument("--res", type=float, default=0.05, help="ground-truth resolution (m)")
    args = parser.parse_args(argv)
    try:
        terrain = make_terrain(args.spec, seed=args.seed, patches=args.patch,
                               crater_wall_max_deg=args.crater_wall_max_deg)
    except ValueError as exc:
        parser.error(str(exc))
    from sim_fleet.terrains.plot import describe, render_png

    print(describe(terrain))
    if args.png is not None:
        render_png(terrain, args.png)
        print(f"wrote {args.png}")
    if args.truth is not None:
        terrain.export_truth(args.truth, res_m=args.res)
        print(f"wrote {args.truth}/terrain_truth.npy, terrain_truth.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
