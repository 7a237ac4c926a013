"""Settings of one ``scout-agent`` process: the only place the agent reads the environment.

Precedence (highest first): command-line flags (passed in as keyword arguments), environment
variables ``SCOUTMAP_<FIELD>`` (e.g. ``SCOUTMAP_STATE_DIR``, ``SCOUTMAP_FAULT_DROP``), the TOML file
given with ``--config`` (keys named like the fields, or a ``[scout_agent]`` table), the defaults below.
List fields (``connect``) read from the environment as a JSON list or a comma-separated string.

The mission and identity fields come from ``schemas.mission``, the estimator thresholds from
``agent.config.EstimatorParams``: ``[scout_agent.slip] eps_p_m = 0.01`` in the TOML file or
``SCOUTMAP_SLIP__EPS_P_M=0.01`` in the environment, validated by ``SlipConfig`` itself.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any, ClassVar

from pydantic import Field, field_validator, model_validator
from pydantic_settings import SettingsConfigDict

from agent.config import AgentConfig, EstimatorParams
from agent.errors import SettingsError
from agent.faults import FaultConfig
from schemas.mission import AgentIdentity, MissionParams
from schemas.settings import (
    DEFAULT_ENDPOINT,
    Endpoints,
    LogLevel,
    ProgramSettings,
    SettingsFileError,
    load_program_settings,
)
from schemas.zenoh_config import ZenohSecurity


class AgentSettings(ProgramSettings, MissionParams, AgentIdentity, EstimatorParams, ZenohSecurity):
    """Everything a scout process needs to know: mission, identity and estimator thresholds (inherited),
    Zenoh (its credentials and TLS files inherited from ``ZenohSecurity``), input, storage, faults."""

    model_config = SettingsConfigDict(**{**ProgramSettings.model_config, "frozen": True})
    TOML_TABLE: ClassVar[str | None] = "scout_agent"
    LEGACY_NAMES: ClassVar[Mapping[str, str]] = {"res": "res_m"}
    """``SCOUTMAP_RES`` / ``res`` name the resolution for all three programs (docs/api.md)."""

    # ---- Zenoh --------------------------------------------------------------------------------
    connect: Endpoints = Field(default_factory=lambda: [DEFAULT_ENDPOINT])
    """Router endpoints this client connects to (repeatable ``--connect``)."""
    publish: bool = True
    """False (``--no-publish``): run offline, no Zenoh session at all."""
    publish_period_s: float = Field(default=0.5, gt=0)
    """Wall-clock period of the delta batches (one TileDelta per dirty tile each period)."""
    status_period_s: float = Field(default=0.5, gt=0)
    """Wall-clock period of AgentStatus (2 Hz)."""
    flush_timeout_s: float = Field(default=10.0, ge=0)
    """Graceful shutdown: how long to wait for the fusion server to hold every tile's newest seq."""
    applied_query_timeout_s: float = Field(default=1.0, gt=0)
    """Timeout of one ``fused/applied/<agent>`` query during the flush."""

    # ---- input and output ---------------------------------------------------------------------
    proprio: str = "zenoh"
    """``zenoh``: subscribe to ``.../proprio``; anything else: the path of a proprio log to replay."""
    realtime: bool = False
    """Replay a log paced by its mission time instead of as fast as possible."""
    proprio_queue: int = Field(default=64, ge=1)
    """Bounded queue between the Zenoh proprio callback and the main thread (batches; full = dropped)."""
    state_dir: Path | None = None
    """Per-epoch tile states on disk (``<state_dir>/<mission>/<agent>/<epoch>/``); None: live epoch only."""
    out: Path | None = None
    """Save the local grid at exit as ``<out>/grid.npz`` (LocalGrid.save)."""
    estimate_state: bool = False
    """Re-estimate ``base_*`` of every batch from the raw IMU, joints and contacts before the pipeline
    (``agent.state_estimation``; start pose from the first frame), for streams or logs whose pose is not
    the robot's own estimate."""
    log_level: LogLevel = "INFO"
    """Python logging level of the process."""

    # ---- fault injection (tests only) ---------------------------------------------------------
    fault_drop: float = Field(default=0.0, ge=0, le=1)
    """Fraction of deltas dropped before they are sent (fault injection, tests only)."""
    fault_duplicate: float = Field(default=0.0, ge=0, le=1)
    """Fraction of deltas sent twice."""
    fault_reorder: float = Field(default=0.0, ge=0, le=1)
    """Fraction of deltas held back and sent after the next one."""
    fault_seed: int = 0
    """Seed of the fault injection's random choices."""
    fault_drop_after_t_s: float | None = None
    """Drop every delta whose mission time is at or past this (s)."""
    fault_drop_final: bool = False
    """Drop every delta of the shutdown batch (the last delta of each tile dirty at SIGTERM)."""

    @model_validator(mode="after")
    def _user_is_the_agent(self) -> AgentSettings:
        """A scout authenticates with its agent name: the routers' policy grants a user its own keys only,
        so any other name could publish nothing (docs/design.md "Security")."""
        if self.zenoh_user is not None and self.zenoh_user != self.agent:
            raise ValueError(f"zenoh_user {self.zenoh_user!r} must be the agent name {self.agent!r} "
                             "(a scout authenticates as itself)")
        return self

    @field_validator("fault_drop_after_t_s")
    @classmethod
    def _finite(cls, value: float | None) -> float | None:
        if value is not None and not math.isfinite(value):
            raise ValueError("must be finite")
        return value

    def agent_config(self, epoch: int | None = None) -> AgentConfig:
        """The pipeline's configuration: this process's mission, identity and estimator thresholds (a new
        epoch, ``time.time_ns()``, unless one is given)."""
        shared = {name: getattr(self, name) for name in AgentConfig.model_fields if name != "epoch"}
        return AgentConfig(**shared) if epoch is None else AgentConfig(**shared, epoch=epoch)

    def fault_config(self) -> FaultConfig:
        return FaultConfig(
            drop=self.fault_drop, duplicate=self.fault_duplicate, reorder=self.fault_reorder,
            seed=self.fault_seed, drop_after_t_s=self.fault_drop_after_t_s, drop_final=self.fault_drop_final,
        )

    @property
    def replay_path(self) -> Path | None:
        """The log file to replay, or None for ``--proprio zenoh``."""
        return None if self.proprio == "zenoh" else Path(self.proprio)


def load_settings(config_file: Path | None = None, **overrides: Any) -> AgentSettings:
    """Settings from flags (``overrides``, None values ignored), environment and an optional TOML file.

    Raises :class:`SettingsError` naming the bad field (never a raw pydantic traceback at the CLI).
    """
    try:
        return load_program_settings(AgentSettings, config_file, **overrides)
    except SettingsFileError as err:
        raise SettingsError(str(err)) from None


__all__ = ["AgentSettings", "load_settings"]
