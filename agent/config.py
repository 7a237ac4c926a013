"""Configuration of the agent's estimators and pipeline (plain pydantic; the CLI settings wrap it).

Every threshold of the estimators lives here with its default and the reason for it, so a run can
report exactly which values it used (the paper does not give its own; see docs/estimators.md).
"""

from __future__ import annotations

import time
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from schemas.mission import AgentIdentity, MissionParams


class _Config(BaseModel):
    """Estimator parameters are values: frozen, unknown keys rejected, docstrings as descriptions (the
    ``--help`` of the programs shows their first sentence)."""

    model_config = ConfigDict(extra="forbid", frozen=True, use_attribute_docstrings=True)


class SlipConfig(_Config):
    """Nisticò et al. slip detector (paper eq. 1-3), evaluated per stance foot in the base frame."""

    mode: Literal["displacement", "paper"] = "displacement"
    """``paper``: ΔP = ||x_des|| - ||x|| (eq. 2, one-sided; blind to slips that do not bring the foot
    closer to the base origin). ``displacement``: ΔP = ||x_des - x|| (catches slips in any direction)."""
    eps_p_m: float = Field(default=0.0125, gt=0)
    """Fixed position threshold ε_p. Tuned under the onboard estimator against the 2 cm slip truth
    (``python -m sim_fleet.slip_tuning``, docs/estimation.md "Slip detection"): 12.5 mm, with h 0.1 m/s
    and the 90th percentile, had the best F1 on the tuning runs (no setting of the grid held precision
    ≥ 0.93 with ≤ 0.5 false detections/min on patch-free ground). On the validation runs it took the
    precision from 0.87 (the oracle-tuned 7.5 mm) to 0.90 and the recall from 0.77 to 0.64."""
    eps_v_percentile: float = Field(default=90.0, gt=0, le=100)
    """ε_v is this percentile of ΔV over the recent window of non-slip stance samples (all feet)."""
    eps_v_window_s: float = Field(default=1.0, gt=0)
    """Length of that window (mission time)."""
    eps_v_update_s: float = Field(default=0.1, gt=0)
    """ε_v is recomputed on this fixed mission-time grid (so results do not depend on batch sizes);
    samples inside one update period use the threshold of the window that ended at its start."""
    eps_v_min: float = Field(default=0.0, ge=0)
    """Floor of ε_v."""
    eps_v_min_samples: int = Field(default=20, ge=1)
    """While the window holds fewer samples there is no threshold yet and nothing is flagged (start of
    a stream: the robot settles onto its feet; on the MuJoCo scouts that drop gave false onsets)."""
    h_mps: float = Field(default=0.1, gt=0)
    """Regulariser h of eq. 1 (m/s): keeps ΔV finite along axes where the desired velocity is ~0."""
    contact_gap_s: float = Field(default=0.1, ge=0)
    """Contact losses shorter than this do not end a stance (a sliding foot chatters: in MuJoCo it loses
    and regains contact every few ms); the bridged samples are not tested and β keeps its value across
    them. 0 turns bridging off (then the MuJoCo recall of slips > 2 cm fell from 1.0 to 0.06 on the
    tuning run). 0.1 s is below the shortest swing of the trot (0.17 s); 0.03-0.05 s did almost as well."""
    touchdown_blank_s: float = Field(default=0.02, ge=0)
    """No detection in the first part of a stance: the impact transient is not slip (the MuJoCo ground
    truth ignores the first ~20 ms of a stance too). Blanked samples also feed no elevation."""
    rearm_after_slip: bool = True
    """When a slip ends (β falls), re-anchor the desired stance position at the foot's new place, so
    one slip is one event instead of a train of onsets while ΔV flickers around ε_v."""
    omega_source: Literal["base_w", "imu_gyro"] = "base_w"
    """Angular velocity used in the non-slip prediction -(v_B + ω_B × x_B)."""
    velocity_source: Literal["estimate", "other_feet"] = "other_feet"
    """Base velocity v_B of that prediction: per foot, one that foot never updated (``other_feet``), or
    the frames' state estimate (``estimate``). An estimate updated from the stance feet is dragged by a
    slipping foot, which then hides its slip (or, with two feet down, makes the other foot look
    slipping). ``other_feet``: for foot i, the other contact feet's leg odometry at i's touchdown
    (rolling spherical feet, averaged over the touchdown blank; base_v if no other settled foot is
    down), carried through the stance with the accelerometer (docs/estimators.md §1)."""
    reference_settle_s: float = Field(default=0.1, ge=0)
    """``other_feet``: a foot's odometry enters the others' anchors only this long after its own touchdown
    (on the MuJoCo trot it is off by 13 cm/s in the first 20 ms, 3 cm/s at 50-100 ms, ~1 cm/s after;
    with 0.1 s the reference is within 2 mm/s of the true velocity on 95 % of stance samples)."""
    reference_hold_s: float = Field(default=0.5, gt=0)
    """``other_feet``: a stance longer than this re-anchors every ``reference_hold_s``, which bounds the
    accelerometer integration (a bias b costs at most b·hold²/2 of ΔP). Above a trot's stance (0.42 s at
    a 0.7 s period), so a walking stance is never re-anchored while another foot may be slipping."""


SLIP_PAPER_MODE: dict[str, float] = {"eps_p_m": 0.008, "h_mps": 0.1, "eps_v_percentile": 90.0,
                                     "touchdown_blank_s": 0.02}
"""The ``paper`` mode's own tuned thresholds, ``SlipConfig(mode="paper", **SLIP_PAPER_MODE)``: its ΔP (a
difference of norms) is only the part of a slide along the foot's position vector, so it needs a smaller
ε_p than the default mode. Chosen by the same sweep on the same tuning runs as the defaults."""


class CotConfig(_Config):
    """Windowed cost of transport (eq. 4-5)."""

    window: Literal["distance", "gait_cycle"] = "distance"
    """Close a window once the CoM has travelled ``window_m`` (chord), or after each gait period."""
    window_m: float = Field(default=0.3, gt=0)
    """CoM travel per window, measured as the window's horizontal chord (start to end of the CoM track;
    a path length summed over frames grows with position noise: docs/estimators.md §2). 0.2-0.5 m keeps
    CoT from exploding at low speed."""
    min_distance_m: float = Field(default=0.05, gt=0)
    """A gait-cycle window with a shorter chord is discarded (standing still has no CoT)."""
    max_window_s: float = Field(default=30.0, gt=0)
    """A window still open after this long (robot idle) is discarded and restarted."""


class GiaConfig(_Config):
    """GIA stability margins (eq. 6-8), sampled as body metrics."""

    sample_hz: float = Field(default=20.0, gt=0)
    """Fixed mission-time sampling rate (docs/design.md: 20 Hz whatever the control rate)."""
    acc_window_s: float = Field(default=0.05, gt=0)
    """CoM acceleration = backward difference of the mission-frame CoM velocity over this span (a
    finite difference over one control period amplifies noise 1/dt)."""
    acc_source: Literal["com_fd", "imu"] = "com_fd"
    """``com_fd``: a_com from the CoM velocity (state estimate + leg kinematics); ``imu``: a_GIA =
    -world_R_base · imu_acc (the base's specific force; ignores the legs' own accelerations)."""
    min_support: int = Field(default=3, ge=2)
    """Samples with fewer support points are not mapped (a 2-point margin is never positive)."""
    default_gait_period_s: float = Field(default=0.7, gt=0)
    """``stride`` window when the frames carry no ``gait_period``."""


class EstimatorParams(BaseModel):
    """The three estimators' thresholds, as one block: ``AgentConfig`` and the settings of ``scout-agent``
    and ``sim-fleet`` inherit it, so an operator sets them in TOML (``[scout_agent.slip]``) or the
    environment (``SCOUTMAP_SLIP__EPS_P_M``) and they are validated by these same models."""

    model_config = ConfigDict(extra="forbid", use_attribute_docstrings=True)

    slip: SlipConfig = Field(default_factory=SlipConfig)
    """Slip detector (paper eq. 1-3)."""
    cot: CotConfig = Field(default_factory=CotConfig)
    """Windowed cost of transport (eq. 4-5)."""
    gia: GiaConfig = Field(default_factory=GiaConfig)
    """GIA stability margins (eq. 6-8)."""


class AgentConfig(MissionParams, AgentIdentity, EstimatorParams):
    """What one scout's estimator pipeline needs: mission, identity and the estimator parameters (the
    first two defined once in ``schemas.mission``, shared with the programs' settings), plus the epoch."""

    model_config = ConfigDict(extra="forbid", frozen=True, use_attribute_docstrings=True)

    epoch: int = Field(default_factory=time.time_ns, ge=0)
    """Agent incarnation (docs/design.md: time.time_ns() at start, never reused)."""
