"""What every experiment is asked: its size, seeds, parallel jobs, state estimate and output folder."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, get_args

from sim_fleet.control.state import StateEstimate
from sim_fleet.fleet.job import ScoutJob
from sim_fleet.settings import SimSettings

Size = Literal["tiny", "quick", "full"]
"""``tiny``: the test suite's configuration (seconds of walking, shapes and numbers checked);
``quick``: the same design at CI size (``make experiments-quick``, minutes); ``full``: the paper's."""
SIZES: tuple[Size, ...] = get_args(Size)


@dataclass(frozen=True)
class ExperimentOptions:
    """The command line of ``sim-fleet experiment``, as one value every experiment reads."""

    out: Path
    size: Size = "full"
    seeds: int | None = None
    """Terrain seeds (lunar-routes, drift, transfer) or runs per angle (ramps, slopes); None: the size's."""
    jobs: int = 2
    """Scout processes at once (each one core)."""
    state_estimate: StateEstimate = "ekf"
    """The base state of every scout: the onboard estimator (default) or the simulator's truth."""
    progress: bool = True
    mapping_dir: Path | None = None
    """transfer: take the team's map from this run folder (``sim-fleet explore --out``) instead of
    mapping by fixed routes."""
    run_missing: bool = True
    """False: run nothing, report the runs already finished (``--report-only``)."""

    def __post_init__(self) -> None:
        if self.size not in SIZES:
            raise ValueError(f"size must be one of {SIZES}, got {self.size!r}")
        if self.seeds is not None and self.seeds < 1:
            raise ValueError(f"--seeds must be >= 1, got {self.seeds}")
        if self.jobs < 1:
            raise ValueError(f"--jobs must be >= 1, got {self.jobs}")

    def count(self, tiny: int, quick: int, full: int) -> int:
        """``--seeds`` if given, else the size's number."""
        if self.seeds is not None:
            return self.seeds
        return {"tiny": tiny, "quick": quick, "full": full}[self.size]


def scout_job(opts: ExperimentOptions, run_id: str, **fields: Any) -> ScoutJob:
    """A job of ``sim-fleet run``'s defaults (robot, sensors, speed, rates, lunar gravity) on the
    experiment's state estimate, offline; ``fields`` override (terrain, route, seed, duration, ...)."""
    defaults = SimSettings.model_construct()
    base: dict[str, Any] = {
        "agent": run_id, "robot": defaults.robot, "sensors": defaults.sensors, "control_hz": defaults.control_hz,
        "speed_mps": defaults.speed_mps, "gravity_mps2": defaults.gravity_mps2, "res_m": defaults.res_m,
        "gia_support": defaults.gia_support, "friction_field": defaults.friction_field,
        "state_estimate": opts.state_estimate, "publish": False, "mission": "experiment",
    }
    return ScoutJob(**{**base, **fields})
