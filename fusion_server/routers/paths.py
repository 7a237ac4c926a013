"""``/api/v1/missions/{m}/paths``: evaluate a polyline, compare several, plan one (see fusion_server.paths)."""

from __future__ import annotations

from fastapi import APIRouter, Depends, Request

from fusion_server import paths
from fusion_server.api_models import (
    MAX_COMPARE_POINTS,
    MAX_PATH_POINTS,
    CompareRequest,
    CompareResponse,
    EvaluateRequest,
    Evaluation,
    PlanRequest,
    PlanResponse,
    RankedEvaluation,
)
from fusion_server.auth import require
from fusion_server.errors import RequestError
from fusion_server.routers import AUTH_ERRORS, BODY_ERRORS, ERRORS, MissionDep, RegistryDep, prior_of, tile_getter

router = APIRouter(prefix="/api/v1/missions/{m}/paths", tags=["paths"], dependencies=[Depends(require("read"))],
                   responses={**AUTH_ERRORS, **BODY_ERRORS})


def _model(ev: paths.Evaluation) -> Evaluation:
    return Evaluation.model_validate(ev, from_attributes=True)


@router.post("/evaluate", response_model=Evaluation, responses=ERRORS,
             summary="corridor statistics, cost and profile of one polyline")
def evaluate(body: EvaluateRequest, mm: MissionDep, registry: RegistryDep, request: Request) -> Evaluation:
    """The corridor is the set of cells whose centres lie within ``width/2`` of the polyline, each counted
    once; ``cost`` is the line integral of the plan's cell cost along the polyline."""
    prior = prior_of(request, registry, mm)
    ev = paths.evaluate(tile_getter(registry, mm), mm.res_m, body.points, body.width, body.weights.weights(),
                        prior, max_points=MAX_PATH_POINTS)
    return _model(ev)


@router.post("/compare", response_model=CompareResponse, responses=ERRORS,
             summary="evaluate several polylines, ranked by cost (cheapest first)")
def compare(body: CompareRequest, mm: MissionDep, registry: RegistryDep, request: Request) -> CompareResponse:
    total = sum(len(pts) for pts in body.paths.values())
    if total > MAX_COMPARE_POINTS:
        raise RequestError(f"{total} points over all paths exceed the limit of {MAX_COMPARE_POINTS}")
    prior = prior_of(request, registry, mm)
    get_tile = tile_getter(registry, mm)
    weights = body.weights.weights()
    evals = {name: paths.evaluate(get_tile, mm.res_m, pts, body.width, weights, prior, max_points=MAX_PATH_POINTS)
             for name, pts in body.paths.items()}
    order = sorted(evals, key=lambda name: (evals[name].cost, name))
    ranked = [RankedEvaluation(name=name, rank=i + 1, **_model(evals[name]).model_dump())
              for i, name in enumerate(order)]
    return CompareResponse(paths=ranked)


@router.post("/plan", response_model=PlanResponse, responses=ERRORS,
             summary="the cheapest path from start to goal over the fused map, and its evaluation")
def plan(body: PlanRequest, mm: MissionDep, registry: RegistryDep, request: Request) -> PlanResponse:
    """Optimal on the 8-connected grid of cell centres (Dijkstra). The grid covers the map bounds and
    both end points plus ``margin`` metres; start or goal off the map is allowed (that ground is unknown
    and costs ``unknown`` per metre). A grid over the cell limit is a 422 naming the limit."""
    with registry.lock:
        bounds = mm.bounds()
    prior = prior_of(request, registry, mm)
    get_tile = tile_getter(registry, mm)
    weights = body.weights.weights()
    start = (float(body.start[0]), float(body.start[1]))
    goal = (float(body.goal[0]), float(body.goal[1]))
    region = paths.plan_region(bounds, start, goal, body.margin)
    result = paths.plan(get_tile, mm.res_m, start, goal, region, weights, prior)
    ev = paths.evaluate(get_tile, mm.res_m, result.points, body.width, weights, prior,
                        max_points=max(MAX_PATH_POINTS, len(result.points)))
    return PlanResponse(points=[[x, y] for x, y in result.points], evaluation=_model(ev),
                        grid_cells=result.grid_cells, region=list(region))
