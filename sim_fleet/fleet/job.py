"""What one scout process is asked to do: a picklable description, built by the CLI and the demo.

Plain data only (names and numbers, no MuJoCo or Zenoh objects), so it crosses the ``spawn`` boundary.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from agent.config import CotConfig, GiaConfig, SlipConfig
from schemas.limits import DEFAULT_GIA_SUPPORT, DEFAULT_RES_M, GiaSupport
from schemas.mission import DEFAULT_ROBOT
from sim_fleet.control.state import StateEstimate
from sim_fleet.sensors.presets import SensorPresetName
from sim_fleet.settings import DEMO_MISSION
from sim_fleet.terrains.base import FrictionPatch


@dataclass
class ScoutJob:
    """Everything one scout process needs (picklable). Mission and identity defaults are the shared ones
    of ``schemas.mission`` (the mission is the simulated fleet's ``demo``, as in ``SimSettings``); the
    estimator thresholds are the agent's models, so a ``[sim_fleet.slip]`` table reaches the scouts."""

    agent: str
    robot: str = DEFAULT_ROBOT
    terrain: str = "lunar:7"
    route: list[tuple[float, float]] = field(default_factory=list)
    route_name: str = "direct"
    duration_s: float = 120.0
    control_hz: int = 500
    speed_mps: float = 0.2
    gravity_mps2: float = 1.62
    pose_noise_m: float = 0.0
    sensors: SensorPresetName = "ideal"
    state_estimate: StateEstimate = "truth"
    friction_field: bool = True
    seed: int = 0
    mission: str = DEMO_MISSION
    res_m: float = DEFAULT_RES_M
    gia_support: GiaSupport = DEFAULT_GIA_SUPPORT
    slip: SlipConfig = field(default_factory=SlipConfig)
    cot: CotConfig = field(default_factory=CotConfig)
    gia: GiaConfig = field(default_factory=GiaConfig)
    patches: tuple[FrictionPatch, ...] = ()
    out_dir: str | None = None
    record_dir: str | None = None
    publish: bool = False
    connect: list[str] = field(default_factory=list)
    publish_period_s: float = 0.5
    state_dir: str | None = None
    zenoh_user: str | None = None
    zenoh_password_file: Path | None = None
    tls_cert: Path | None = None
    tls_key: Path | None = None
    tls_ca: Path | None = None
    tls_mtls: bool = False
    """Zenoh credentials and TLS files of the scout's node (``schemas.zenoh_config.ZenohSecurity``)."""
    stop_at_goal: bool = True
    batch_s: float = 0.1
    # ---- exploration (sim-fleet explore / demo): the route is only the first step out ----
    explore: bool = False
    """Ask the fusion server for tasks and walk their paths (``sim_fleet.fleet.explorer``)."""
    field: tuple[float, float, float, float] | None = None
    """The field explored (xmin, ymin, xmax, ymax, m): coverage is measured over it."""
    block_m: float = 2.0
    """Side of the coverage blocks (m)."""
    coverage_period_s: float = 5.0
    """Mission seconds between coverage samples."""
    speedup: float = 0.0
    """Mission time per wall-clock second (1: real time); 0: as fast as the machine allows."""
