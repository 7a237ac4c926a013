"""``/api/v1/health`` (open) and ``/metrics`` (role ``read``; Prometheus text exposition format 0.0.4;
the metric families are listed in :mod:`fusion_server.metrics`, whose collector ``app.state.metrics``
holds)."""

from __future__ import annotations

import time
from importlib import metadata
from typing import Any

from fastapi import APIRouter, Depends, Request
from fastapi.responses import PlainTextResponse, Response

from fusion_server.api_models import Health
from fusion_server.auth import require
from fusion_server.metrics import CONTENT_TYPE, exposition
from fusion_server.routers import AUTH_ERRORS, RegistryDep

router = APIRouter(tags=["meta"])


def _version() -> str:
    try:
        return metadata.version("scoutmap")
    except metadata.PackageNotFoundError:  # running from a source tree that is not installed
        return "unknown"


@router.get("/api/v1/health", response_model=Health, summary="liveness and a few numbers")
def health(request: Request, registry: RegistryDep) -> Health:
    with registry.lock:
        missions = len(registry.missions)
    return Health(missions=missions, uptime_s=time.monotonic() - request.app.state.started_monotonic,
                  version=_version())


_METRICS_RESPONSES: dict[int | str, dict[str, Any]] = {
    200: {"description": "Prometheus text exposition format 0.0.4",
          "content": {"text/plain": {"schema": {"type": "string"}}}},
    **AUTH_ERRORS,
}
"""The answers of ``/metrics``: text on success, the JSON error body of the role check (a route-wide
``response_class=PlainTextResponse`` would document the 401/403 bodies as text/plain as well)."""


@router.get("/metrics", response_class=Response, summary="Prometheus text format",
            dependencies=[Depends(require("read"))], responses=_METRICS_RESPONSES)
def metrics(request: Request) -> PlainTextResponse:
    return PlainTextResponse(exposition(request.app.state.metrics), media_type=CONTENT_TYPE)
