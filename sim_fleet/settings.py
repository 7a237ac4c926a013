"""Defaults of the ``sim-fleet`` program: one settings object; TOML file and environment override them.

Precedence: command-line flag > ``SCOUTMAP_<NAME>`` environment variable > ``--config`` TOML file >
the defaults below. Nothing else in sim_fleet reads the environment.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

from pydantic import Field
from pydantic_settings import BaseSettings, PydanticBaseSettingsSource, SettingsConfigDict, TomlConfigSettingsSource

from schemas.limits import DEFAULT_RES_M


class SimSettings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="SCOUTMAP_", extra="ignore")

    robot: str = "laikago"
    terrain: str = "lunar:7"
    route: list[str] = Field(default_factory=lambda: ["direct"])
    scouts: int = Field(1, ge=1, le=16)
    duration: float = Field(150.0, gt=0, description="simulated seconds per scout (a scout stops at its goal)")
    control_hz: int = Field(500, ge=100, le=2000)
    speed: float = Field(0.2, gt=0, le=1.0, description="commanded speed, m/s")
    gravity: float = Field(1.62, gt=0, description="m/s², lunar by default")
    pose_noise: float = Field(0.0, ge=0, description="std of the state estimate's position noise, m")
    seed: int = 0
    mission: str = "demo"
    res: float = Field(DEFAULT_RES_M, gt=0)
    gia_support: Literal["stride", "stance"] = "stride"
    connect: list[str] = Field(default_factory=lambda: ["tcp/127.0.0.1:7447"])
    publish: bool = True
    publish_period: float = Field(0.5, gt=0)
    http: str = "127.0.0.1:8000"
    listen: list[str] = Field(default_factory=lambda: ["tcp/127.0.0.1:7447"])
    db: str = "./scoutmap.sqlite"

    @classmethod
    def settings_customise_sources(
        cls,
        settings_cls: type[BaseSettings],
        init_settings: PydanticBaseSettingsSource,
        env_settings: PydanticBaseSettingsSource,
        dotenv_settings: PydanticBaseSettingsSource,
        file_secret_settings: PydanticBaseSettingsSource,
    ) -> tuple[PydanticBaseSettingsSource, ...]:
        """Flags (init) over environment over the TOML file named by ``model_config["toml_file"]``."""
        return init_settings, env_settings, TomlConfigSettingsSource(settings_cls)


def load_settings(config: Path | None = None, **overrides: Any) -> SimSettings:
    """Settings from defaults, the TOML file, the environment and explicit overrides (flags)."""
    cls: type[SimSettings] = SimSettings
    if config is not None:
        if not Path(config).is_file():
            raise FileNotFoundError(f"config file {config} does not exist")
        cls = type("SimSettingsFromFile", (SimSettings,),
                   {"model_config": SettingsConfigDict(**{**SimSettings.model_config, "toml_file": config})})
    return cls(**{k: v for k, v in overrides.items() if v is not None})
