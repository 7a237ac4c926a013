"""Request and response models of the REST API (docs/design.md's field names), and the API's size limits.

Every number a client sends is a :data:`Finite` float: JSON as Python parses it accepts ``NaN`` and
``Infinity``, and a NaN that reached the planner would poison every sum it touched. The defaults written
here are the ones ``/docs`` shows.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from fusion_server.paths import Weights
from schemas.limits import GiaSupport

Finite = Annotated[float, Field(allow_inf_nan=False)]
"""A float that is neither NaN nor ±inf."""
MAX_ABS_COORD_M = 1e9
"""Largest |coordinate| (m) a request may name: far beyond any map (±2^20 tiles), small enough that
index arithmetic never overflows."""
Coord = Annotated[Finite, Field(ge=-MAX_ABS_COORD_M, le=MAX_ABS_COORD_M)]
XY = tuple[Coord, Coord]
"""A mission-frame position ``[x, y]`` in metres."""

MAX_RASTER_CELLS = 4_000_000
"""Cells of one raster (after padding for smoothing): larger bboxes get a 422 naming the limit."""
MAX_SMOOTH_CELLS = 50.0
"""Largest Gaussian σ (cells) of a raster view."""
MAX_PATH_POINTS = 10_000
MAX_COMPARE_PATHS = 64
MAX_COMPARE_POINTS = 4 * MAX_PATH_POINTS
"""Points summed over the paths of one compare request."""
MAX_WIDTH_M = 50.0
MAX_PLAN_MARGIN_M = 100.0
MAX_TRAIL_POINTS = 100_000

_DEFAULT_WEIGHTS = Weights()


class _In(BaseModel):
    model_config = ConfigDict(extra="forbid")


# ---- meta -----------------------------------------------------------------------------------------

class Health(BaseModel):
    status: Literal["ok"] = "ok"
    missions: int
    uptime_s: float
    version: str = Field(description="scoutmap package version")


class MissionSummary(BaseModel):
    mission: str
    res: float = Field(description="cell side, metres")
    version: int = Field(description="map version: grows with every merge batch that changes a tile")
    tiles: int
    agents: int
    agents_online: int
    bounds: list[float] | None = Field(description="[xmin, ymin, xmax, ymax], outer cell edges (m)")


class MissionList(BaseModel):
    missions: list[MissionSummary]


class LayerInfo(BaseModel):
    unit: str
    stats: list[str] = Field(description="values of the `stat` parameter this layer accepts")


class MissionMeta(BaseModel):
    mission: str
    res: float = Field(description="cell side, metres")
    T: int = Field(description="cells along a tile side")
    gia_support: GiaSupport
    layers: list[str] = Field(description="layer names")
    layer_info: dict[str, LayerInfo] = Field(description="per layer: unit and readable statistics")
    bounds: list[float] | None = Field(description="[xmin, ymin, xmax, ymax], outer cell edges (m); null when empty")
    tiles: int
    agents: list[str]
    agents_online: int
    version: int


class RasterJson(BaseModel):
    """``format=json`` body. ``data[r][c]`` is cell ``(ix0 + c, iy0 + r)``, row 0 the lowest y."""

    origin: list[float] = Field(description="[x0, y0]: outer corner of the first cell, = (ix0·res, iy0·res)")
    res: float
    shape: list[int] = Field(description="[ny, nx]")
    stat: str
    layer: str
    unit: str
    smooth: float
    agent: str | None = Field(description="the per-agent view, or null for the fused map")
    version: int
    data: list[list[float | None]] = Field(description="full float64 precision, null = unknown")


# ---- cell -----------------------------------------------------------------------------------------

class StatsValues(BaseModel):
    n: int
    mean: float | None
    std: float | None = Field(description="sqrt(m2/(n-1)); null when n < 2")
    min: float | None
    max: float | None


class SlipValues(BaseModel):
    footholds: int
    events: int
    rate: float | None = Field(description="events / footholds; null without footholds")


class CellInfo(BaseModel):
    mission: str
    x: float
    y: float
    ix: int
    iy: int
    tile: list[int] = Field(description="[tx, ty]")
    k: int = Field(description="in-tile flat index (iy - ty·T)·T + (ix - tx·T)")
    cell_bounds: list[float] = Field(description="[xmin, ymin, xmax, ymax] of the cell (m)")
    known: bool
    layers: dict[str, StatsValues]
    slip: SlipValues
    units: dict[str, str]
    agents: list[str] = Field(description="agents whose contributions hold this cell")
    version: int


# ---- paths ----------------------------------------------------------------------------------------

class CostWeights(_In):
    """Cell cost per metre: ``length + cot·CoT + slip·rate - giim·GIIM - giam·GIAM``, clipped at 0.05;
    cells known in no layer cost ``unknown``; a term whose layer a known cell lacks uses the mission-wide
    mean of that layer."""

    length: Finite = Field(default=_DEFAULT_WEIGHTS.length, ge=0, description="per metre travelled")
    cot: Finite = Field(default=_DEFAULT_WEIGHTS.cot, ge=0, description="× cost of transport (1)")
    slip: Finite = Field(default=_DEFAULT_WEIGHTS.slip, ge=0, description="× slip rate (events per foothold)")
    giim: Finite = Field(default=_DEFAULT_WEIGHTS.giim, ge=0, description="× GIA inclination margin (rad), subtracted")
    giam: Finite = Field(default=_DEFAULT_WEIGHTS.giam, ge=0, description="× GIA acceleration margin, subtracted")
    unknown: Finite = Field(default=_DEFAULT_WEIGHTS.unknown, ge=0, description="cost per metre of an unknown cell")

    def weights(self) -> Weights:
        return Weights(**self.model_dump())


PathPoints = Annotated[list[XY], Field(min_length=2, max_length=MAX_PATH_POINTS)]
Width = Annotated[Finite, Field(gt=0, le=MAX_WIDTH_M, description="corridor width (m)")]


class EvaluateRequest(_In):
    points: PathPoints = Field(description="polyline [[x, y], ...] in metres, at least 2 points")
    width: Width = 0.5
    weights: CostWeights = Field(default_factory=lambda: CostWeights())


class CompareRequest(_In):
    paths: dict[str, PathPoints] = Field(min_length=1, max_length=MAX_COMPARE_PATHS,
                                         description="name → polyline")
    width: Width = 0.5
    weights: CostWeights = Field(default_factory=lambda: CostWeights())


class PlanRequest(_In):
    start: XY
    goal: XY
    weights: CostWeights = Field(default_factory=lambda: CostWeights())
    width: Width = Field(default=0.5, description="corridor width (m) of the returned path's evaluation")
    margin: Annotated[Finite, Field(ge=0, le=MAX_PLAN_MARGIN_M)] = Field(
        default=2.0, description="metres of unknown ground added around the map bounds and both end points: "
                         "start/goal may lie off the map, the plan may leave it")


class ProfileSample(BaseModel):
    s: float = Field(description="arc length (m)")
    x: float
    y: float
    elevation: float | None
    cot: float | None
    giim: float | None
    giam: float | None
    slip: float | None = Field(description="slip rate")
    cost: float = Field(description="cell cost per metre")


class Evaluation(BaseModel):
    length: float = Field(description="polyline length (m)")
    slip_events: int = Field(description="Σ events over the corridor cells")
    slip_rate: float | None = Field(description="Σ events / Σ footholds; null without footholds")
    cot_mean: float | None = Field(description="mean of the known corridor cells' means")
    giim_mean: float | None
    giam_mean: float | None
    giim_min: float | None = Field(description="min of the corridor cells' min")
    giam_min: float | None
    coverage: float = Field(description="share of corridor cells known in any layer")
    cost: float = Field(description="line integral of the cell cost along the polyline")
    corridor_cells: int
    known_cells: int
    profile: list[ProfileSample] = Field(description="samples every res along the polyline, and the end")


class RankedEvaluation(Evaluation):
    name: str
    rank: int = Field(description="1 = cheapest")


class CompareResponse(BaseModel):
    paths: list[RankedEvaluation] = Field(description="ranked by cost, cheapest first")


class PlanResponse(BaseModel):
    points: list[list[float]] = Field(description="start, cell centres where the path turns, goal")
    evaluation: Evaluation
    grid_cells: int = Field(description="cells of the planning grid")
    region: list[float] = Field(description="planning area [xmin, ymin, xmax, ymax]")


# ---- agents ---------------------------------------------------------------------------------------

class AgentView(BaseModel):
    agent: str
    mission: str
    epoch: int
    epochs: list[int]
    robot: str | None
    online: bool
    t: float | None = Field(description="mission time (s) of the newest status")
    last_seen: float | None = Field(description="wall clock (unix s) of the last message")
    age_s: float | None = Field(description="seconds since last_seen")
    pose: dict[str, list[float]] | None = Field(description='{"p": [x, y, z], "q": [qx, qy, qz, qw]}')
    twist: dict[str, list[float]] | None
    trail: list[list[float]] = Field(description="[[t, x, y], ...], oldest first")
    applied: int
    duplicated: int
    resynced: int
    gaps: int
    counters: dict[str, int] = Field(description="the agent's own counters from its newest status")


class AgentList(BaseModel):
    mission: str
    agents: list[AgentView]


class ErrorBody(BaseModel):
    """Every 4xx: the problem in words, and its class."""

    error: str
    detail: Any


# ---- admin ----------------------------------------------------------------------------------------

MAX_DEAD_LETTERS = 10_000
"""Most dead letters one request returns (the server keeps ``dead_letter_keep`` of them)."""


class DeadLetter(BaseModel):
    """A wire message the ingest refused, kept for inspection (its first bytes only)."""

    time: float = Field(description="wall clock (unix s) of the refusal")
    reason: str = Field(description="the counter name: rejected_<reason> in /metrics")
    key: str = Field(description="the Zenoh key it arrived on")
    head: str = Field(description="its first bytes, hex")
    size: int = Field(description="its full size (bytes)")
    message: str = Field(description="why it was refused")


class DeadLetterList(BaseModel):
    dead_letters: list[DeadLetter] = Field(description="newest first")


class MissionDeleted(BaseModel):
    mission: str
    tiles: int = Field(description="fused tiles the mission had")
    agents: int = Field(description="agents the mission had")
