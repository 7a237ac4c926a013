"""One APIRouter per resource, and the dependencies they share (registry, mission, tile look-ups).

Each router declares the role its routes need (``dependencies=[Depends(require(...))]``, see
:mod:`fusion_server.auth`) and documents the 401/403 answers with :data:`AUTH_ERRORS`.

Reading rule: the ingest thread is the only writer of the registry; handlers read under
``registry.lock``, one tile at a time (:func:`tile_getter`), so a large raster never stalls the ingest
for longer than one tile copy. Handlers are plain ``def`` functions: FastAPI runs them in its thread
pool, which keeps numpy work off the event loop that serves the WebSockets.
"""

from __future__ import annotations

import math
from typing import Annotated

from fastapi import Depends, Path, Request

from fusion_server.api_models import MAX_ABS_COORD_M, ErrorBody
from fusion_server.errors import NotFoundError, RequestError
from fusion_server.fused_map import MissionMap
from fusion_server.paths import Prior, mission_prior
from fusion_server.registry import Registry
from schemas.limits import ID_PATTERN
from schemas.raster import Bbox, GetTile
from schemas.tile import TileData

ERRORS: dict[int | str, dict[str, object]] = {404: {"model": ErrorBody}, 422: {"model": ErrorBody}}
"""The error responses every resource documents in OpenAPI (one body shape, see http_errors)."""
AUTH_ERRORS: dict[int | str, dict[str, object]] = {
    401: {"model": ErrorBody, "description": "no bearer token where one is needed, or an unknown one"},
    403: {"model": ErrorBody, "description": "the token's role is too weak for this route"},
}
"""The answers of the role check, documented on every router that declares a role."""
BODY_ERRORS: dict[int | str, dict[str, object]] = {413: {"model": ErrorBody, "description": "body too large"}}
"""The answer of routes with a request body to one over ``max_body_bytes``."""


def get_registry(request: Request) -> Registry:
    registry: Registry = request.app.state.registry
    return registry


RegistryDep = Annotated[Registry, Depends(get_registry)]
MissionId = Annotated[str, Path(description="mission id", pattern=ID_PATTERN)]


def get_mission(m: MissionId, registry: RegistryDep) -> MissionMap:
    """The mission ``m`` or a 404 naming it."""
    with registry.lock:
        mm = registry.mission(m)
        known = sorted(registry.missions)
    if mm is None:
        shown = ", ".join(known[:20]) + (" …" if len(known) > 20 else "")
        raise NotFoundError(f"unknown mission {m!r} (known: {shown or 'none yet'})")
    return mm


MissionDep = Annotated[MissionMap, Depends(get_mission)]


def tile_getter(registry: Registry, mm: MissionMap, agent: str | None = None) -> GetTile:
    """``get_tile(tx, ty)`` over the fused map (or one agent's view), taking the lock per tile."""
    with registry.lock:
        present = set(mm.tiles())
        if agent is not None and agent not in mm.agents:
            raise NotFoundError(f"unknown agent {agent!r} in mission {mm.mission!r} "
                                f"(known: {', '.join(sorted(mm.agents)) or 'none'})")

    def get_tile(tx: int, ty: int) -> TileData | None:
        if (tx, ty) not in present:
            return None
        with registry.lock:
            return mm.fused_tile(tx, ty) if agent is None else mm.agent_tile(agent, tx, ty)

    return get_tile


def prior_of(request: Request, registry: Registry, mm: MissionMap) -> Prior:
    """Mission-wide layer means (the cost of a missing term), cached per map version."""
    cache: dict[str, tuple[int, Prior]] = request.app.state.prior_cache
    with registry.lock:
        version = mm.version
        tiles = mm.tiles()
    hit = cache.get(mm.mission)
    if hit is not None and hit[0] == version:
        return hit[1]
    prior = mission_prior(tile_getter(registry, mm), tiles)
    cache[mm.mission] = (version, prior)
    return prior


def parse_bbox(text: str) -> Bbox:
    """``"xmin,ymin,xmax,ymax"`` → four finite floats with min <= max, or a RequestError naming why."""
    parts = text.split(",")
    if len(parts) != 4:
        raise RequestError(f"bbox must be xmin,ymin,xmax,ymax (4 numbers), got {len(parts)} values: {text!r}")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise RequestError(f"bbox must be 4 numbers, got {text!r}") from None
    if not all(math.isfinite(v) for v in values):
        raise RequestError(f"bbox values must be finite (no NaN or inf), got {text!r}")
    if any(abs(v) > MAX_ABS_COORD_M for v in values):
        raise RequestError(f"bbox values must lie within ±{MAX_ABS_COORD_M:g} m, got {text!r}")
    xmin, ymin, xmax, ymax = values
    if xmin > xmax or ymin > ymax:
        raise RequestError(f"bbox is inverted (xmin > xmax or ymin > ymax): {text!r}")
    return xmin, ymin, xmax, ymax
