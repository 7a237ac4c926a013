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
"""

from __future__ import annotations

import contextvars
import json
import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import Field, field_validator
from pydantic_settings import (
    BaseSettings,
    NoDecode,
    PydanticBaseSettingsSource,
    SettingsConfigDict,
)

from fusion_server.errors import SettingsError
from schemas.limits import DEFAULT_RES_M

ZenohModeName = Literal["router", "peer", "client"]

_TOML_FILE: contextvars.ContextVar[Path | None] = contextvars.ContextVar("scoutmap_toml_file", default=None)


class _TomlSource(PydanticBaseSettingsSource):
    """The ``--config`` TOML file (chosen per :func:`load_settings` call through a context variable)."""

    def get_field_value(self, field: Any, field_name: str) -> tuple[Any, str, bool]:  # pragma: no cover
        return None, field_name, False

    def __call__(self) -> dict[str, Any]:
        path = _TOML_FILE.get()
        if path is None:
            return {}
        try:
            data = tomllib.loads(Path(path).read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise SettingsError(f"config file {path} does not exist") from None
        except tomllib.TOMLDecodeError as err:
            raise SettingsError(f"config file {path} is not valid TOML: {err}") from None
        table = data.get("fusion_server", data)
        unknown = sorted(set(table) - set(self.settings_cls.model_fields))
        if unknown:
            raise SettingsError(f"config file {path}: unknown keys {unknown}")
        return dict(table)


def _split_list(value: Any) -> Any:
    if isinstance(value, str):
        text = value.strip()
        if text.startswith("["):
            return json.loads(text)
        return [part.strip() for part in text.split(",") if part.strip()]
    return value


class FusionSettings(BaseSettings):
    """Every option of ``fusion-server`` (DESIGN.md "Processes"); units in the names."""

    model_config = SettingsConfigDict(env_prefix="SCOUTMAP_", extra="forbid", validate_default=True)

    # ---- Zenoh ----------------------------------------------------------------------------------
    listen: Annotated[list[str], NoDecode] = Field(
        default_factory=lambda: ["tcp/127.0.0.1:7447"], description="Zenoh endpoints the router listens on")
    connect: Annotated[list[str], NoDecode] = Field(
        default_factory=list, description="routers to join; when given, the server is a client by default")
    mode: ZenohModeName | None = Field(default=None, description="override the router/client choice")
    # ---- HTTP and storage -----------------------------------------------------------------------
    http: str = Field(default="127.0.0.1:8000", description="host:port of the REST/WebSocket server")
    db: Path = Field(default=Path("./scoutmap.sqlite"), description="SQLite file (WAL)")
    # ---- mission defaults -----------------------------------------------------------------------
    res: float = Field(default=DEFAULT_RES_M, gt=0, description="cell size (m) of new missions")
    gia_support: Literal["stride", "stance"] = Field(default="stride", description="GIA policy of new missions")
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
    log_level: str = Field(default="info", description="Python logging level name")

    @field_validator("listen", "connect", mode="before")
    @classmethod
    def _lists(cls, value: Any) -> Any:
        return _split_list(value)

    @classmethod
    def settings_customise_sources(
        cls,
        settings_cls: type[BaseSettings],
        init_settings: PydanticBaseSettingsSource,
        env_settings: PydanticBaseSettingsSource,
        dotenv_settings: PydanticBaseSettingsSource,
        file_secret_settings: PydanticBaseSettingsSource,
    ) -> tuple[PydanticBaseSettingsSource, ...]:
        return init_settings, env_settings, _TomlSource(settings_cls)

    # ---- derived --------------------------------------------------------------------------------

    @property
    def zenoh_mode(self) -> ZenohModeName:
        """The mode actually used (see the module docstring)."""
        if self.mode is not None:
            return self.mode
        return "client" if self.connect else "router"

    @property
    def http_host_port(self) -> tuple[str, int]:
        host, _, port = self.http.rpartition(":")
        if not host or not port.isdigit():
            raise SettingsError(f"http {self.http!r} must be host:port")
        return host, int(port)


def load_settings(config: Path | str | None = None, **overrides: Any) -> FusionSettings:
    """Settings from ``overrides`` > environment > TOML ``config`` > defaults.

    ``overrides`` whose value is ``None`` are ignored, so a CLI can pass every flag unconditionally.
    Raises :class:`SettingsError` for a bad file or value.
    """
    token = _TOML_FILE.set(Path(config) if config is not None else None)
    try:
        return FusionSettings(**{k: v for k, v in overrides.items() if v is not None})
    except SettingsError:
        raise
    except Exception as err:  # pydantic ValidationError, JSON errors of list variables
        raise SettingsError(f"invalid settings: {err}") from None
    finally:
        _TOML_FILE.reset(token)
