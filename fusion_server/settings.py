"""The fusion server's one settings object, and the only place it reads the environment.

Precedence, highest first: explicit keyword arguments (the CLI's flags), environment variables
``SCOUTMAP_<FIELD>`` (e.g. ``SCOUTMAP_LISTEN``, ``SCOUTMAP_DB``), the TOML file given with ``--config``
(top-level keys named like the fields), then the defaults below.

Zenoh mode: with no ``connect`` endpoints the server *is* the router (``mode = "router"``, listening on
``listen``), which is what a single-machine mission needs. With ``connect`` endpoints and no explicit
``mode`` it joins those routers as a ``client`` — every sample then flows through a router, exactly
like the scouts' traffic, so the routers stay the one place that does routing and access control. An
explicit ``mode`` (``router``/``peer``/``client``) overrides that choice; ``listen`` is ignored in
client mode.

List-valued environment variables accept JSON (``["tcp/127.0.0.1:7447"]``) or comma-separated text.

The map defaults of new missions (``res_m``, ``gia_support``) are ``schemas.mission.MapParams``, the
same definitions the scouts use; ``res`` (flag ``--res``, ``SCOUTMAP_RES``, TOML ``res``) still names
``res_m``.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any, ClassVar, Literal

from pydantic import Field, field_validator

from fusion_server.errors import SettingsError
from fusion_server.exploration.field import Bbox, FieldError, parse_field
from fusion_server.exploration.planner import PlannerConfig
from schemas.mission import MapParams
from schemas.settings import (
    DEFAULT_ENDPOINT,
    Endpoints,
    LogLevel,
    ProgramSettings,
    SettingsFileError,
    load_program_settings,
)

ZenohModeName = Literal["router", "peer", "client"]
_PLAN = PlannerConfig()
"""The planner's defaults, the one source of the ``explore_*`` defaults."""


class FusionSettings(ProgramSettings, MapParams):
    """Every option of ``fusion-server`` (docs/design.md "Processes"); units in the names. ``res_m`` and
    ``gia_support`` (inherited) are the map parameters of missions the server creates."""

    model_config = ProgramSettings.model_config  # the settings behaviour, not the mixins' plain one
    TOML_TABLE: ClassVar[str | None] = "fusion_server"
    LEGACY_NAMES: ClassVar[Mapping[str, str]] = {"res": "res_m"}

    # ---- Zenoh ----------------------------------------------------------------------------------
    listen: Endpoints = Field(
        default_factory=lambda: [DEFAULT_ENDPOINT], description="Zenoh endpoints the router listens on")
    connect: Endpoints = Field(
        default_factory=list, description="routers to join; when given, the server is a client by default")
    mode: ZenohModeName | None = Field(default=None, description="override the router/client choice")
    # ---- HTTP and storage -----------------------------------------------------------------------
    http: str = Field(default="127.0.0.1:8000", description="host:port of the REST/WebSocket server")
    db: Path = Field(default=Path("./scoutmap.sqlite"), description="SQLite file (WAL)")
    # ---- security (docs/design.md "Security"; off without ``auth``) -----------------------------
    auth: Path | None = Field(default=None, description="security file (TOML): Zenoh users, REST tokens")
    # ---- ingest ---------------------------------------------------------------------------------
    ingest_queue: int = Field(default=65536, ge=16, description="bounded ingest queue (messages); full = drop")
    ingest_batch: int = Field(default=4096, ge=1, description="most messages merged in one batch")
    commit_interval_s: float = Field(default=0.2, gt=0, description="group-commit period of the store")
    resync_timeout_s: float = Field(default=2.0, gt=0, description="timeout of one state query")
    resync_min_interval_s: float = Field(default=0.5, ge=0, description="least time between two queries of a tile")
    resync_workers: int = Field(default=2, ge=1, le=16, description="threads issuing state queries")
    resync_queue: int = Field(default=8192, ge=16, description="bounded queue of outstanding resync requests")
    # ---- agents and diagnostics -----------------------------------------------------------------
    trail_len: int = Field(default=2000, ge=1, description="points kept per agent trail")
    trail_min_dist_m: float = Field(default=0.5, ge=0, description="trail decimation distance")
    trail_min_dt_s: float = Field(default=1.0, ge=0, description="trail decimation time (mission time)")
    dead_letter_keep: int = Field(default=1000, ge=1, description="dead letters kept in memory and on disk")
    dead_letter_head_bytes: int = Field(default=64, ge=1, le=4096, description="payload bytes kept per letter")
    stop_timeout_s: float = Field(default=5.0, gt=0, description="longest wait for a thread at stop")
    log_level: LogLevel = Field(default="INFO", description="Python logging level name (any case)")
    # ---- exploration (docs/design.md "Team exploration"; defaults from PlannerConfig) ------------
    field: str | None = Field(
        default=None, description="mission field xmin,ymin,xmax,ymax (m); default [-10, 10]² around the first scout")
    explore_block_m: float = Field(default=_PLAN.block_m, gt=0, description="side of a target block")
    explore_separation_m: float = Field(default=_PLAN.separation_m, ge=0, description="least distance between targets")
    explore_reach_m: float = Field(default=_PLAN.reach_m, gt=0, description="distance at which a target is reached")
    explore_abandon_after_s: float = Field(
        default=_PLAN.abandon_after_s, gt=0, description="mission time without progress before a target is given up")

    @field_validator("field")
    @classmethod
    def _check_field(cls, value: str | None) -> str | None:
        if value is not None:
            try:
                parse_field(value)
            except FieldError as err:
                raise ValueError(str(err)) from None
        return value

    # ---- derived --------------------------------------------------------------------------------

    @property
    def zenoh_mode(self) -> ZenohModeName:
        """The mode actually used (see the module docstring)."""
        if self.mode is not None:
            return self.mode
        return "client" if self.connect else "router"

    @property
    def field_bbox(self) -> Bbox | None:
        """``field`` as numbers, None when not set."""
        return None if self.field is None else parse_field(self.field)

    def planner_config(self) -> PlannerConfig:
        """The exploration planner's parameters from the ``explore_*`` fields."""
        return PlannerConfig(block_m=self.explore_block_m, separation_m=self.explore_separation_m,
                             reach_m=self.explore_reach_m, abandon_after_s=self.explore_abandon_after_s)

    @property
    def http_host_port(self) -> tuple[str, int]:
        host, _, port = self.http.rpartition(":")
        if not host or not port.isdigit():
            raise SettingsError(f"http {self.http!r} must be host:port")
        return host, int(port)


def load_settings(config: Path | str | None = None, **overrides: Any) -> FusionSettings:
    """Settings from ``overrides`` > environment > TOML ``config`` > defaults (``None`` overrides are
    ignored, so a CLI can pass every flag); raises :class:`SettingsError` for a bad file or value."""
    try:
        return load_program_settings(FusionSettings, config, **overrides)
    except SettingsFileError as err:
        raise SettingsError(str(err)) from None
