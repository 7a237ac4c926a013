"""``/api/v1/missions``: the mission list, one mission's meta, layer rasters (json/npy/png), one cell."""

from __future__ import annotations

import io
import json
from typing import Annotated, Literal

import numpy as np
from fastapi import APIRouter, Depends, Path, Query
from fastapi.responses import Response

from fusion_server import colormap
from fusion_server.api_models import (
    MAX_ABS_COORD_M,
    MAX_RASTER_CELLS,
    MAX_SMOOTH_CELLS,
    CellInfo,
    LayerInfo,
    MissionList,
    MissionMeta,
    MissionSummary,
    RasterJson,
    SlipValues,
    StatsValues,
)
from fusion_server.auth import require
from fusion_server.errors import NotFoundError, RequestError
from fusion_server.fused_map import MissionMap
from fusion_server.registry import Registry
from fusion_server.routers import AUTH_ERRORS, ERRORS, MissionDep, RegistryDep, parse_bbox, tile_getter
from schemas.cellstats import CELLSTATS_STATS, SLIP_STATS
from schemas.geometry import TILE_CELLS, cell_of_position, flat_index, tile_of_cell
from schemas.limits import LAYER_UNITS, LAYERS, SLIP_LAYER, STATS_LAYERS
from schemas.raster import Raster, rasterize

router = APIRouter(prefix="/api/v1/missions", tags=["missions"], dependencies=[Depends(require("read"))],
                   responses=AUTH_ERRORS)


def _stats_of(layer: str) -> tuple[str, ...]:
    return SLIP_STATS if layer == SLIP_LAYER else CELLSTATS_STATS


def _bounds(mm: MissionMap) -> list[float] | None:
    b = mm.bounds()
    return list(b) if b is not None else None


def _summary(registry: Registry, mm: MissionMap) -> MissionSummary:
    with registry.lock:
        return MissionSummary(
            mission=mm.mission, res=mm.res_m, version=mm.version, tiles=len(mm.tiles()),
            agents=len(mm.agents), agents_online=sum(a.online for a in mm.agents.values()),
            bounds=_bounds(mm),
        )


@router.get("", response_model=MissionList, summary="mission ids with a summary each")
def list_missions(registry: RegistryDep) -> MissionList:
    with registry.lock:
        missions = [registry.missions[m] for m in sorted(registry.missions)]
    return MissionList(missions=[_summary(registry, mm) for mm in missions])


@router.get("/{m}", response_model=MissionMeta, responses=ERRORS, summary="one mission's grid, layers, bounds")
def mission_meta(mm: MissionDep, registry: RegistryDep) -> MissionMeta:
    with registry.lock:
        return MissionMeta(
            mission=mm.mission, res=mm.res_m, T=TILE_CELLS, gia_support=mm.gia_support, layers=list(LAYERS),
            layer_info={name: LayerInfo(unit=LAYER_UNITS[name], stats=list(_stats_of(name))) for name in LAYERS},
            bounds=_bounds(mm), tiles=len(mm.tiles()), agents=sorted(mm.agents),
            agents_online=sum(a.online for a in mm.agents.values()), version=mm.version,
        )


# ---- layers -------------------------------------------------------------------------------------

def _raster_json(raster: Raster, unit: str, smooth: float, agent: str | None, version: int) -> Response:
    """JSON written directly: pydantic over millions of floats is slow; ``repr`` floats keep full precision."""
    head = {
        "origin": [float(raster.origin[0]), float(raster.origin[1])], "res": raster.res,
        "shape": [int(raster.shape[0]), int(raster.shape[1])], "stat": raster.stat, "layer": raster.layer,
        "unit": unit, "smooth": smooth, "agent": agent, "version": version,
    }
    # json writes NaN as the bare token NaN, which never occurs inside a number: swap it for null.
    data = json.dumps(raster.data.tolist(), allow_nan=True).replace("NaN", "null")
    body = json.dumps(head)[:-1] + ', "data": ' + data + "}"
    return Response(content=body, media_type="application/json")


def _headers(raster: Raster, version: int) -> dict[str, str]:
    return {
        "X-Raster-Origin": f"{raster.origin[0]!r},{raster.origin[1]!r}", "X-Raster-Res": repr(raster.res),
        "X-Raster-Shape": f"{raster.shape[0]},{raster.shape[1]}", "X-Raster-Layer": raster.layer,
        "X-Raster-Stat": raster.stat, "X-Map-Version": str(version),
    }


Format = Literal["json", "npy", "png"]


@router.get(
    "/{m}/layers/{layer}",
    responses={**ERRORS, 200: {"model": RasterJson,
                               "content": {"application/octet-stream": {}, "image/png": {}},
                               "description": "json (RasterJson), npy (float32, NaN unknown) or png"}},
    summary="a raster of one statistic of one layer over a bbox",
)
def layer_raster(
    mm: MissionDep,
    registry: RegistryDep,
    layer: Annotated[str, Path(description=f"one of {', '.join(LAYERS)}")],
    bbox: Annotated[str | None, Query(description="xmin,ymin,xmax,ymax (m); cells whose centres lie inside. "
                                                   "Default: the map's bounds")] = None,
    stat: Annotated[str | None, Query(description="mean, n, std, min, max (CellStats layers; default mean) or "
                                                  "footholds, events, rate (slip; default rate)")] = None,
    smooth: Annotated[float, Query(ge=0, le=MAX_SMOOTH_CELLS, allow_inf_nan=False,
                                   description="Gaussian σ in cells (eq. 14, normalised over known cells)")] = 0.0,
    format: Annotated[Format, Query(description="json, npy or png")] = "json",
    agent: Annotated[str | None, Query(description="one agent's contributions instead of the fused map")] = None,
    vmin: Annotated[float | None, Query(allow_inf_nan=False, description="png colour range low")] = None,
    vmax: Annotated[float | None, Query(allow_inf_nan=False, description="png colour range high")] = None,
    cmap: Annotated[str, Query(description=f"png colour map: {', '.join(colormap.COLORMAPS)}")] = "viridis",
) -> Response:
    """docs/design.md's raster convention: ``ix0 = ceil(xmin/res - 0.5)``, ``ix1 = floor(xmax/res - 0.5)``;
    ``data[r][c]`` is cell ``(ix0 + c, iy0 + r)``, row 0 the lowest y; ``origin = (ix0·res, iy0·res)``.
    PNG images are north-up (first row = highest y), unknown cells transparent."""
    if layer not in LAYERS:
        raise NotFoundError(f"unknown layer {layer!r} (known: {', '.join(LAYERS)})")
    stat = stat if stat is not None else ("rate" if layer == SLIP_LAYER else "mean")
    if stat not in _stats_of(layer):
        raise RequestError(f"stat {stat!r} is not readable from layer {layer!r} "
                           f"(use one of {', '.join(_stats_of(layer))})")
    if format == "png" and cmap not in colormap.COLORMAPS:
        raise RequestError(f"unknown colour map {cmap!r} (known: {', '.join(colormap.COLORMAPS)})")
    with registry.lock:
        version = mm.version
        box = parse_bbox(bbox) if bbox is not None else mm.bounds()
    get_tile = tile_getter(registry, mm, agent)
    if box is None:  # nothing known yet: an empty raster
        raster = Raster((0.0, 0.0), mm.res_m, (0, 0), stat, layer, np.zeros((0, 0)))
    else:
        try:
            raster = rasterize(get_tile, layer, stat, box, mm.res_m, smooth_cells=smooth, max_cells=MAX_RASTER_CELLS)
        except ValueError as err:  # the size limit (named in the message), a bad bbox or sigma
            raise RequestError(str(err)) from None
    if format == "json":
        return _raster_json(raster, LAYER_UNITS[layer], smooth, agent, version)
    headers = _headers(raster, version)
    if format == "npy":
        buf = io.BytesIO()
        np.save(buf, raster.data.astype(np.float32), allow_pickle=False)
        return Response(content=buf.getvalue(), media_type="application/octet-stream", headers=headers)
    lo, hi = colormap.value_range(raster.data, vmin, vmax)
    body = colormap.png(raster.data, lo, hi, cmap)
    headers.update({"X-Colour-Range": f"{lo!r},{hi!r}", "X-Colour-Map": cmap})
    return Response(content=body, media_type="image/png", headers=headers)


# ---- one cell -----------------------------------------------------------------------------------

def _opt(value: float) -> float | None:
    return float(value) if np.isfinite(value) else None


@router.get("/{m}/cell", response_model=CellInfo, responses=ERRORS,
            summary="every layer's statistics at one point, with the contributing agents")
def cell(
    mm: MissionDep,
    registry: RegistryDep,
    x: Annotated[float, Query(allow_inf_nan=False, ge=-MAX_ABS_COORD_M, le=MAX_ABS_COORD_M, description="m")],
    y: Annotated[float, Query(allow_inf_nan=False, ge=-MAX_ABS_COORD_M, le=MAX_ABS_COORD_M, description="m")],
) -> CellInfo:
    res = mm.res_m
    ix_a, iy_a = cell_of_position(x, y, res)
    ix, iy = int(ix_a), int(iy_a)
    tx_a, ty_a = tile_of_cell(ix, iy)
    tx, ty = int(tx_a), int(ty_a)
    k = int(flat_index(ix, iy))
    with registry.lock:
        tile = mm.fused_tile(tx, ty)
        agents = mm.contributors(tx, ty, k)
        version = mm.version
    layers: dict[str, StatsValues] = {}
    for name in STATS_LAYERS:
        if tile is None:
            layers[name] = StatsValues(n=0, mean=None, std=None, min=None, max=None)
            continue
        layers[name] = StatsValues(
            n=int(tile.stats[name].n[k]), mean=_opt(tile.stat(name, "mean")[k]), std=_opt(tile.stat(name, "std")[k]),
            min=_opt(tile.stat(name, "min")[k]), max=_opt(tile.stat(name, "max")[k]),
        )
    if tile is None:
        slip = SlipValues(footholds=0, events=0, rate=None)
    else:
        slip = SlipValues(footholds=int(tile.footholds[k]), events=int(tile.events[k]),
                          rate=_opt(tile.stat(SLIP_LAYER, "rate")[k]))
    return CellInfo(
        mission=mm.mission, x=x, y=y, ix=ix, iy=iy, tile=[tx, ty], k=k,
        cell_bounds=[ix * res, iy * res, (ix + 1) * res, (iy + 1) * res],
        known=bool(tile is not None and tile.known()[k]), layers=layers, slip=slip,
        units=dict(LAYER_UNITS), agents=agents, version=version,
    )
