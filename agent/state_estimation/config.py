"""Parameters of the onboard state estimator, each with its default and the reason for it.

The filter is the MIT Cheetah 3 linear Kalman filter with a separate attitude filter (see
:mod:`agent.state_estimation.estimator`); these numbers are its noise densities, gates and timings, in
the style of :mod:`agent.config`: frozen, unknown keys rejected, docstrings as descriptions.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

CHI2_3DOF_99 = 11.344866730144373
"""99 % quantile of χ² with 3 degrees of freedom (scipy.stats.chi2.ppf(0.99, 3))."""


class EstimatorConfig(BaseModel):
    """Noise densities, gates and timings of :class:`~agent.state_estimation.StateEstimator`."""

    model_config = ConfigDict(extra="forbid", frozen=True, use_attribute_docstrings=True)

    foot_model: Literal["rolling", "point"] = "rolling"
    """``rolling``: the contact point is one foot radius below the sphere centre (world z as the normal),
    the foot material at the contact is at rest and the contact point advances as the sphere rolls
    (ω_foot × r·ẑ). ``point``: the foot frame itself is the fixed contact (the baseline that drifts a few
    % of the distance when the feet roll)."""
    ground_normal: Literal["footholds", "vertical"] = "footholds"
    """The ground normal of the rolling model: ``footholds``, the least-squares plane through the four
    latest anchored contact points (world z until each foot has one); ``vertical``, world z. On a slope
    the contact lies r·n below the sphere centre and the centre rolls with ω_foot × r·n: with world z
    instead, the legs' base velocity had a z bias of -1.8 mm/s on `lunar:7`'s 8-15° slopes (-0.02 mm/s
    with the true normal), the main height drift left after the contact physics change."""
    accel_noise_mps2_rthz: float = Field(default=0.01, gt=0)
    """Process noise of the velocity (m/s²/√Hz). Five times the `nominal` accelerometer's white noise
    (2e-3): the propagation error also holds attitude error times g and the accelerometer bias, which
    this filter does not estimate. A stiffer prior is what keeps a slipping foot from dragging the
    velocity before the gate sees it: on the synthetic slide of 10 cm/s, 0.02 let 2.3 cm/s through
    (with σ_v 0.02), 0.01 with σ_v 0.015 0.65 cm/s, 0.005 0.45 cm/s."""
    position_noise_m_rthz: float = Field(default=1e-4, gt=0)
    """Extra process noise of the base position (m/√Hz): discretisation of p += v·dt."""
    foot_noise_m_rthz: float = Field(default=2e-3, gt=0)
    """Random walk of a stance contact point (m/√Hz): soft ground, small creep below the gate."""
    kin_position_noise_m: float = Field(default=3e-3, gt=0)
    """σ of one leg's relative contact position (joint noise and quantisation, link lengths, contact
    patch): a few mm."""
    kin_velocity_noise_mps: float = Field(default=0.015, gt=0)
    """σ of one leg's base-velocity measurement: joint velocity noise ~0.02 rad/s on 0.2-0.4 m levers,
    three joints (~0.01 m/s), plus some margin; impact transients are left to the blank and the gate.
    It also sets the gate's width: 3.4·σ ≈ 5 cm/s of disagreement with the prior."""
    gate_chi2: float = Field(default=CHI2_3DOF_99, gt=0)
    """χ² gate on a foot's 3-dof velocity innovation (99 % quantile): a foot beyond it is left out of
    that tick's update (slip, a contact flag that lies) and re-anchored when it agrees again."""
    touchdown_blank_s: float = Field(default=0.05, ge=0)
    """A foot is not trusted in the first part of a contact (impact transient, the foot settling into
    the ground, a flag that lies for a few frames); also how long a foot the gate rejected stays out.
    On a MuJoCo laikago trot (flat, 12 s, exact IMU) the end-of-run height error was 3.3 cm with 20 ms,
    2.5 cm with 35 ms, 1.0 cm with 50 ms, 1.6 cm with 80 ms: early anchors inherit the touchdown
    transient, late ones leave too few trusted feet."""
    max_unsupported_s: float = Field(default=0.2, gt=0)
    """When every trusted foot has been rejected for this long, the gate opens (the prior, not the legs,
    is then likely wrong: a whole-body slide or a bad start)."""
    initial_position_std_m: float = Field(default=1e-3, gt=0)
    """σ of the start position: the mission frame is defined by the start pose."""
    initial_velocity_std_mps: float = Field(default=0.3, gt=0)
    """σ of the start velocity, which starts at zero (the frames' own ``base_v`` is not used)."""
    tilt_gain_per_s: float = Field(default=0.05, ge=0)
    """Gain of the accelerometer's roll/pitch correction (Mahony complementary filter, 1/s); 0 turns it
    off. The trot's accelerations pull the measured gravity direction around: on the MuJoCo trot the
    largest roll/pitch error was 34 mrad with 0.5/s and 5 mrad with 0.05/s (a 20 s time constant),
    while a gyro bias b leaves a steady tilt error of only b/k (2 mrad for 1e-4 rad/s)."""
    tilt_average_s: float = Field(default=1.0, ge=0)
    """Time constant (s) of the running average of the mission-frame specific force that the roll/pitch
    correction uses (0: each tick's own reading, gated on its norm). On a flat 20 s trot with an exact
    IMU the per-tick correction left the pitch 11 mrad off (and drifting towards ~17 mrad): the gate
    keeps the gait phases where |f| ≈ g, whose forward accelerations do not average out, and 11 mrad
    turns 0.2 m/s of walking into 2 mm/s of false climb (-1.5 cm of height in 20 s)."""
    tilt_gate_frac: float = Field(default=0.05, gt=0)
    """The accelerometer corrects roll/pitch only while | |f| - g | < this fraction of g (under motion it
    measures more than gravity)."""
    gyro_bias_rps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Initial gyroscope bias (from a calibration), subtracted from every sample. Yaw drifts with the
    residual bias, as it does on a robot: nothing observes it while the robot walks."""
    bias_time_constant_s: float = Field(default=0.0, ge=0)
    """Learn the gyro bias while standing still (four feet in contact, every joint slower than
    ``still_qd_rps``, specific force ≈ g): the bias estimate follows the raw gyro with this time
    constant. 0 (the default) keeps the bias fixed: a robot that is pushed or turned while its joints
    rest would teach the filter a false bias."""
    still_qd_rps: float = Field(default=0.05, gt=0)
    """Joint speed below which a four-footed frame counts as standing still (bias learning only)."""


__all__ = ["CHI2_3DOF_99", "EstimatorConfig"]
