"""The FastAPI app: wiring only (routers, error handlers, lifespan, static dashboard).

``create_app(settings, service)``: with no ``service`` it builds a
:class:`~fusion_server.service.FusionService` from ``settings`` (which opens nothing yet) and the lifespan
starts it (store, ingest, Zenoh session) and stops it at shutdown; a ``service`` passed in (tests,
``sim-fleet demo``) is used as is and its owner starts and stops it. Handlers find everything on
``app.state``: ``settings``, ``service``, ``registry``, ``live`` (the WebSocket fan-out), ``http_errors``,
``prior_cache``, ``exploration`` (the planner), ``metrics`` (the prometheus_client registry ``/metrics`` writes).

The dashboard is served at ``/`` from the installed package ``scoutmap_web`` (the repository's ``web/``
folder, shipped as package data, see setup.py), found through ``importlib.resources`` so it works from a
wheel as from a source checkout; without it (or its ``index.html``) ``/`` redirects to the API docs.
"""

from __future__ import annotations

import time
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from importlib import resources
from pathlib import Path

from fastapi import FastAPI
from fastapi.responses import RedirectResponse
from fastapi.staticfiles import StaticFiles

from fusion_server import http_errors, metrics
from fusion_server.routers import agents, live, meta, missions, paths, tasks
from fusion_server.service import FusionService
from fusion_server.settings import FusionSettings

WEB_PACKAGE = "scoutmap_web"
"""The package holding the dashboard's static files (``web/`` in the repository)."""


def packaged_web_dir() -> Path | None:
    """The installed dashboard's folder, or None when ``scoutmap_web`` is not installed (or not on a file
    system, which StaticFiles needs)."""
    try:
        root = resources.files(WEB_PACKAGE)
    except ModuleNotFoundError:
        return None
    return root if isinstance(root, Path) else None


WEB_DIR = packaged_web_dir()


def create_app(settings: FusionSettings | None = None, service: FusionService | None = None,
               web_dir: Path | None = WEB_DIR) -> FastAPI:
    """The fusion server's ASGI app (see the module docstring)."""
    owned = service is None
    if service is None:
        settings = settings or FusionSettings()
        service = FusionService(settings)  # builds its registry; opens nothing until start()
    else:
        settings = settings or service.settings
    svc = service

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        if owned:
            svc.start()
        registry = app.state.registry
        registry.add_listener(app.state.live.on_event)
        try:
            yield
        finally:
            registry.remove_listener(app.state.live.on_event)
            if owned:
                svc.stop()

    app = FastAPI(
        title="ScoutMap fusion server",
        summary="Fused proprioceptive terrain maps of a team of quadruped scouts",
        version="1",
        lifespan=lifespan,
    )
    app.state.settings = settings
    app.state.service = service
    app.state.registry = service.registry
    app.state.exploration = service.exploration
    app.state.live = live.LiveHub()
    app.state.prior_cache = {}
    app.state.started_monotonic = time.monotonic()
    app.state.metrics = metrics.metrics_registry(app.state)
    http_errors.install(app)
    for module in (meta, missions, paths, agents, tasks, live):
        app.include_router(module.router)
    _mount_web(app, web_dir)
    return app


def _mount_web(app: FastAPI, web_dir: Path | None) -> None:
    if web_dir is not None and (web_dir / "index.html").is_file():
        app.mount("/", StaticFiles(directory=web_dir, html=True), name="web")
        return

    @app.get("/", include_in_schema=False)
    def _root() -> RedirectResponse:
        return RedirectResponse("/docs")
