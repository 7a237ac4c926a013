"""``/api/v1/health`` and ``/metrics`` (Prometheus text exposition format 0.0.4).

Metric families (all prefixed ``scoutmap_``)::

    up, uptime_seconds, missions                                gauges
    registry_events_total{counter}                              the registry's counters (ingest, rejects, …)
    mission_version{mission}, mission_tiles{mission},
    mission_agents{mission}, mission_agents_online{mission}     gauges per mission
    agent_deltas_total{mission, agent, outcome}                 applied / duplicated / resynced / gaps
    http_errors_total{status}                                   4xx/5xx answers of this app
    live_clients, live_events_total{counter}                    WebSocket fan-out
    ingest_queue_depth, ingest_queue_capacity, contributions,
    tiles                                                       FusionService.gauges()
"""

from __future__ import annotations

import re
import time
from collections.abc import Iterable
from importlib import metadata

from fastapi import APIRouter, Request
from fastapi.responses import PlainTextResponse

from fusion_server.api_models import Health
from fusion_server.routers import RegistryDep

router = APIRouter(tags=["meta"])
PROMETHEUS_CONTENT_TYPE = "text/plain; version=0.0.4; charset=utf-8"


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


def _metric_name(name: str) -> str:
    return re.sub(r"[^a-zA-Z0-9_]", "_", name)


def _escape(value: str) -> str:
    return value.replace("\\", "\\\\").replace("\n", "\\n").replace('"', '\\"')


def _labels(labels: dict[str, str]) -> str:
    if not labels:
        return ""
    return "{" + ",".join(f'{k}="{_escape(str(v))}"' for k, v in labels.items()) + "}"


class _Families:
    """Collects samples per family and writes HELP/TYPE once each."""

    def __init__(self) -> None:
        self._order: list[str] = []
        self._meta: dict[str, tuple[str, str]] = {}
        self._samples: dict[str, list[tuple[dict[str, str], float]]] = {}

    def add(self, name: str, kind: str, help_text: str, value: float, **labels: str) -> None:
        if name not in self._meta:
            self._order.append(name)
            self._meta[name] = (kind, help_text)
            self._samples[name] = []
        self._samples[name].append((labels, float(value)))

    def declare(self, name: str, kind: str, help_text: str) -> None:
        if name not in self._meta:
            self._order.append(name)
            self._meta[name] = (kind, help_text)
            self._samples[name] = []

    def lines(self) -> Iterable[str]:
        for name in self._order:
            kind, help_text = self._meta[name]
            yield f"# HELP {name} {help_text}"
            yield f"# TYPE {name} {kind}"
            for labels, value in self._samples[name]:
                text = str(int(value)) if value.is_integer() else repr(value)
                yield f"{name}{_labels(labels)} {text}"


@router.get("/metrics", response_class=PlainTextResponse, summary="Prometheus text format")
def metrics(request: Request, registry: RegistryDep) -> PlainTextResponse:
    f = _Families()
    state = request.app.state
    f.add("scoutmap_up", "gauge", "1 while the fusion server answers", 1)
    f.add("scoutmap_uptime_seconds", "gauge", "seconds since the app started",
          time.monotonic() - state.started_monotonic)
    with registry.lock:
        counters = dict(registry.counters)
        missions = [registry.missions[m] for m in sorted(registry.missions)]
        f.add("scoutmap_missions", "gauge", "missions in the fused map", len(missions))
        f.declare("scoutmap_registry_events_total", "counter", "registry counters by name")
        for name in sorted(counters):
            f.add("scoutmap_registry_events_total", "counter", "", counters[name], counter=name)
        for fam, help_text in (("scoutmap_mission_version", "map version of each mission"),
                               ("scoutmap_mission_tiles", "tiles of each mission"),
                               ("scoutmap_mission_agents", "agents known in each mission"),
                               ("scoutmap_mission_agents_online", "agents online in each mission")):
            f.declare(fam, "gauge", help_text)
        f.declare("scoutmap_agent_deltas_total", "counter", "deltas per agent by outcome")
        for mm in missions:
            f.add("scoutmap_mission_version", "gauge", "", mm.version, mission=mm.mission)
            f.add("scoutmap_mission_tiles", "gauge", "", len(mm.tiles()), mission=mm.mission)
            f.add("scoutmap_mission_agents", "gauge", "", len(mm.agents), mission=mm.mission)
            f.add("scoutmap_mission_agents_online", "gauge", "", sum(a.online for a in mm.agents.values()),
                  mission=mm.mission)
            for name in sorted(mm.agents):
                info = mm.agents[name]
                for outcome in ("applied", "duplicated", "resynced", "gaps"):
                    f.add("scoutmap_agent_deltas_total", "counter", "", getattr(info, outcome),
                          mission=mm.mission, agent=name, outcome=outcome)
    f.declare("scoutmap_http_errors_total", "counter", "error answers of the REST API by status")
    for status in sorted(state.http_errors):
        f.add("scoutmap_http_errors_total", "counter", "", state.http_errors[status], status=status)
    gauges = getattr(state.service, "gauges", None)
    if callable(gauges):
        for name, value in sorted(gauges().items()):
            if name not in ("missions", "uptime_s") and isinstance(value, int | float):
                f.add(f"scoutmap_{_metric_name(name)}", "gauge", f"fusion service level {name}", value)
    live = state.live
    f.add("scoutmap_live_clients", "gauge", "open WebSocket connections", live.clients())
    f.declare("scoutmap_live_events_total", "counter", "WebSocket fan-out counters")
    for name in sorted(live.counters):
        f.add("scoutmap_live_events_total", "counter", "", live.counters[name], counter=name)
    return PlainTextResponse("\n".join(f.lines()) + "\n", media_type=PROMETHEUS_CONTENT_TYPE)
