"""Settings of the ``sim-fleet`` program: one settings object; TOML file and environment override them.

Precedence: command-line flag > ``SCOUTMAP_<NAME>`` environment variable > ``--config`` TOML file (keys
named like the fields, or a ``[sim_fleet]`` table) > the defaults below. Nothing else in sim_fleet reads
the environment.

The mission fields come from ``schemas.mission`` and the estimator thresholds from
``agent.config.EstimatorParams``, the same definitions ``scout-agent`` uses: the simulated scouts run the
thresholds of the ``[sim_fleet.slip]`` / ``[sim_fleet.cot]`` / ``[sim_fleet.gia]`` tables of a shared file
(sim-fleet's own table, like its other keys), and the environment names are the agent's
(``SCOUTMAP_SLIP__EPS_P_M`` sets both programs). Fields carry their unit; the names from before
(``duration``, ``speed``, ``gravity``, ``pose_noise``, ``publish_period``, ``res``) still work as TOML
keys, ``SCOUTMAP_*`` names and flags.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Any, ClassVar

from pydantic import AfterValidator, Field, model_validator

from agent.config import EstimatorParams
from schemas.mission import DEFAULT_ROBOT, MissionId, MissionParams, RobotName
from schemas.settings import DEFAULT_ENDPOINT, Endpoints, ProgramSettings, TextList, load_program_settings
from schemas.zenoh_config import ZenohSecurity
from sim_fleet.control.state import StateEstimate
from sim_fleet.sensors.presets import DEFAULT_SENSOR_PRESET, SensorPresetName

DEFAULT_FIELD_TEXT = "-10,-10,10,10"
"""The lunar field, [-10, 10]² m (docs/design.md "Team exploration")."""


def parse_field_text(text: str) -> tuple[float, float, float, float]:
    """``"xmin,ymin,xmax,ymax"`` as four finite numbers with min < max (ValueError naming the fault)."""
    parts = [p.strip() for p in str(text).split(",")]
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise ValueError(f"field must be four numbers xmin,ymin,xmax,ymax, got {text!r}") from None
    if len(values) != 4 or not all(math.isfinite(v) for v in values):
        raise ValueError(f"field must be four finite numbers xmin,ymin,xmax,ymax, got {text!r}")
    xmin, ymin, xmax, ymax = values
    if not (xmin < xmax and ymin < ymax):
        raise ValueError(f"field needs xmin < xmax and ymin < ymax, got {text!r}")
    return xmin, ymin, xmax, ymax


def check_field_text(text: str) -> str:
    parse_field_text(text)
    return text


DEMO_MISSION = "demo"
"""The mission of a simulated fleet unless one is named (``SimSettings.mission``, ``ScoutJob.mission``)."""


BENCH_SECTIONS = ("flat", "ramps", "a1", "lunar", "fleet", "accuracy", "estimation")
"""The sections of ``sim-fleet bench`` (``sim_fleet.acceptance``), here so the CLI can list them without
importing the simulator."""


SECURITY_JOB_FIELDS = tuple(ZenohSecurity.model_fields)
"""The Zenoh credential and TLS options every simulated scout gets (``ScoutJob`` fields of these names)."""


def scout_agent(index: int) -> str:
    """The agent name (and Zenoh user) of simulated scout ``index`` (0-based): ``scout-1``, ``scout-2``, ..."""
    return f"scout-{index + 1}"


class SimSettings(ProgramSettings, MissionParams, EstimatorParams, ZenohSecurity):
    """What ``sim-fleet run``, ``explore`` and ``demo`` simulate, and how their scouts publish. The Zenoh
    credentials and TLS files (inherited from ``ZenohSecurity``) are every scout's: each authenticates
    with its agent name, its password the ``scout-i:password`` line of ``zenoh_password_file`` (or the
    file's one password for all)."""

    model_config = ProgramSettings.model_config  # the settings behaviour, not the mixins' plain one
    TOML_TABLE: ClassVar[str | None] = "sim_fleet"
    LEGACY_NAMES: ClassVar[Mapping[str, str]] = {
        "duration": "duration_s", "speed": "speed_mps", "gravity": "gravity_mps2", "pose_noise": "pose_noise_m",
        "publish_period": "publish_period_s", "res": "res_m",
    }

    mission: MissionId = DEMO_MISSION
    """Mission id (a simulated fleet's mission is ``demo`` unless named)."""
    robot: RobotName = DEFAULT_ROBOT
    """example-robot-data quadruped of every scout: laikago, a1, go2."""
    terrain: str = "lunar:7"
    """flat | ramp:<deg> | lunar:<seed>."""
    route: TextList = Field(default_factory=lambda: ["direct"])
    """direct | via-a | via-b | x,y;x,y;... (repeatable: scout i walks route i mod count)."""
    scouts: int = Field(default=1, ge=1, le=16)
    """Number of scouts, one process each (agents scout-1..N). The demo's default is one per route (3)."""
    duration_s: float = Field(default=150.0, gt=0)
    """Simulated seconds per scout (a scout stops at its goal)."""
    control_hz: int = Field(default=500, ge=100, le=2000)
    """Control rate of the trot controller."""
    speed_mps: float = Field(default=0.2, gt=0, le=1.0)
    """Commanded speed."""
    gravity_mps2: float = Field(default=1.62, gt=0)
    """Gravity (the Moon's by default)."""
    pose_noise_m: float = Field(default=0.0, ge=0)
    """Std of white noise added to the frames' position estimate (a test of the agent's robustness)."""
    sensors: SensorPresetName = DEFAULT_SENSOR_PRESET
    """Simulated sensor preset: ideal (the truth) | nominal (a good industrial MEMS IMU) | noisy."""
    state_estimate: StateEstimate = "ekf"
    """Base state of the controller and the frames: ekf (the onboard estimator) | truth (the oracle)."""
    friction_field: bool = True
    """Seeded ground friction field (μ per 2 m tile); False: one constant μ everywhere."""
    seed: int = 0
    """Scout seed (noise; scout i gets seed + i); terrain seeds come with ``terrain``."""
    connect: Endpoints = Field(default_factory=lambda: [DEFAULT_ENDPOINT])
    """Zenoh router endpoints the scouts of ``run`` connect to (repeatable)."""
    publish: bool = True
    """False (``--no-publish``): stay offline (no Zenoh), same outputs."""
    publish_period_s: float = Field(default=0.5, gt=0)
    """Wall-clock period of each scout's delta batches."""
    http: str = "127.0.0.1:8000"
    """HTTP host:port of the demo's fusion server."""
    listen: Endpoints = Field(default_factory=lambda: [DEFAULT_ENDPOINT])
    """Zenoh endpoints of the demo's embedded router (its scouts connect there)."""
    # ---- exploration (explore and demo; docs/design.md "Team exploration") ----
    field: Annotated[str, AfterValidator(check_field_text)] = DEFAULT_FIELD_TEXT
    """Field the scouts of explore and demo cover, xmin,ymin,xmax,ymax in m (the lunar field's)."""
    speedup: float = Field(default=1.0, ge=0, le=100)
    """Mission seconds per wall-clock second of explore and demo (1: real time; 0: as fast as possible)."""
    block_m: float = Field(default=2.0, gt=0)
    """Side of the square blocks coverage is counted in (m)."""
    server_url: str | None = None
    """HTTP base URL of the fusion server explore reports the coverage of (e.g. http://127.0.0.1:8000)."""

    @property
    def field_bbox(self) -> tuple[float, float, float, float]:
        """The field as numbers."""
        return parse_field_text(self.field)

    @model_validator(mode="after")
    def _user_is_each_scout(self) -> SimSettings:
        """Each scout authenticates as its agent name; one ``zenoh_user`` fits only a one-scout run."""
        if self.zenoh_user is not None and (self.scouts != 1 or self.zenoh_user != scout_agent(0)):
            raise ValueError(f"zenoh_user: each simulated scout authenticates with its agent name "
                             f"({scout_agent(0)}..{scout_agent(self.scouts - 1)}); give zenoh_password_file "
                             "with one user:password line per scout instead")
        return self

    def scout_job_fields(self, index: int) -> dict[str, Any]:
        """The ``sim_fleet.fleet.ScoutJob`` fields of scout ``index`` (0-based) that come from these
        settings, so ``run`` and ``demo`` build their jobs from one mapping; route and outputs are the
        caller's."""
        return {
            "agent": scout_agent(index), "robot": self.robot, "terrain": self.terrain,
            "duration_s": self.duration_s, "control_hz": self.control_hz, "speed_mps": self.speed_mps,
            "gravity_mps2": self.gravity_mps2, "pose_noise_m": self.pose_noise_m, "seed": self.seed + index,
            "mission": self.mission, "res_m": self.res_m, "gia_support": self.gia_support,
            "publish": self.publish, "connect": list(self.connect), "publish_period_s": self.publish_period_s,
            "slip": self.slip, "cot": self.cot, "gia": self.gia, "sensors": self.sensors,
            "state_estimate": self.state_estimate, "friction_field": self.friction_field,
            **{name: getattr(self, name) for name in SECURITY_JOB_FIELDS},
        }

    def explore_job_fields(self, index: int) -> dict[str, Any]:
        """:meth:`scout_job_fields` plus what an exploring scout needs (``explore`` and ``demo``)."""
        return {**self.scout_job_fields(index), "explore": True, "field": self.field_bbox,
                "block_m": self.block_m, "speedup": self.speedup, "stop_at_goal": False}


def load_settings(config: Path | None = None, **overrides: Any) -> SimSettings:
    """Settings from defaults, the TOML file, the environment and explicit overrides (flags)."""
    return load_program_settings(SimSettings, config, **overrides)
