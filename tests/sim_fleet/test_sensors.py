"""The simulated sensors (sim_fleet.sensors): noise levels, bias walk, quantisation, gains, hysteresis,
the ideal preset, seeding, and batch == tick by tick.

Statistical checks use fixed seeds; each tolerance is several standard errors of the estimate it
bounds (stated beside it), so a correct model passes for any seed and a wrong factor (√dt instead of
1/√dt, a missing axis, a shared noise term) fails.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim_fleet.control.params import NOMINAL_GRAVITY_MPS2, NOMINAL_MASS_KG, TrotParams
from sim_fleet.sensors.contact import ContactModel
from sim_fleet.sensors.imu import BiasedChannels
from sim_fleet.sensors.joints import EncoderModel, TorqueModel
from sim_fleet.sensors.noise import NoiseRows
from sim_fleet.sensors.presets import (
    DEFAULT_SENSOR_PRESET,
    SENSOR_PRESETS,
    ContactParams,
    EncoderParams,
    ImuParams,
    SensorPresetName,
    TorqueParams,
    sensor_preset,
)
from sim_fleet.sensors.suite import SensorReadings, SensorSuite

DT_S = 0.002  # the scouts' 500 Hz control period


def _truth(n: int, seed: int = 1) -> tuple[np.ndarray, ...]:
    """Plausible true values of n ticks: moving joints, a standing robot's specific force, stance forces."""
    rng = np.random.default_rng(seed)
    t = DT_S * np.arange(n)[:, None]
    acc = np.array([0.0, 0.0, 1.62]) + 0.3 * np.sin(7.0 * t + np.arange(3))
    gyro = 0.2 * np.sin(3.0 * t + np.arange(3))
    q = 0.5 * np.sin(2.0 * t + np.arange(12)) + rng.uniform(-0.1, 0.1, 12)
    qd = 1.0 * np.cos(2.0 * t + np.arange(12))
    tau = 5.0 * np.sin(4.0 * t + np.arange(12))
    force = np.clip(20.0 * np.sin(9.0 * t + np.arange(4)), 0.0, None)
    return acc, gyro, q, qd, tau, force


def _suite(name: SensorPresetName, seed: int = 0) -> SensorSuite:
    return SensorSuite(sensor_preset(name), DT_S, np.random.default_rng(seed))


def _fields(r: SensorReadings) -> tuple[np.ndarray, ...]:
    return r.imu_acc, r.imu_gyro, r.q, r.qd, r.tau, r.foot_force_n, r.contact


# ---- IMU -----------------------------------------------------------------------------------------

@pytest.mark.parametrize("dt_s", [0.002, 0.01])
@pytest.mark.parametrize("density", [2e-3, 2e-4])
def test_white_noise_std_is_the_density_over_sqrt_dt(dt_s: float, density: float) -> None:
    n = 20_000
    triad = BiasedChannels(density, 0.0, 0.0, dt_s, np.random.default_rng(3))
    truth = np.full((n, 3), 1.5)
    err = triad.read(truth) - truth
    # std of a sample std over 20000 draws: 0.5 %; 3 % is six of them
    np.testing.assert_allclose(err.std(axis=0), density / math.sqrt(dt_s), rtol=0.03)
    assert np.abs(err.mean(axis=0)).max() < 5 * density / math.sqrt(dt_s) / math.sqrt(n)
    assert abs(np.corrcoef(err.T)[0, 1]) < 0.05  # independent axes (standard error 0.007)


def test_nominal_imu_has_the_accelerometer_and_gyroscope_densities() -> None:
    n = 20_000
    acc, gyro = np.full((n, 3), [0.0, 0.0, 1.62]), np.full((n, 3), 0.1)
    imu = _suite("nominal", seed=2).imu
    acc_m, gyro_m = imu.read(acc, gyro)
    p = sensor_preset("nominal").imu
    # the bias walks by 6e-4 m/s² and 1e-5 rad/s in these 40 s: under 2 % of the white noise's std
    np.testing.assert_allclose((acc_m - acc).std(axis=0), p.acc_noise_mps2_rthz / math.sqrt(DT_S), rtol=0.03)
    np.testing.assert_allclose((gyro_m - gyro).std(axis=0), p.gyro_noise_radps_rthz / math.sqrt(DT_S), rtol=0.03)


def test_bias_variance_grows_linearly_with_time() -> None:
    """Over 200 independent units (600 axes) the bias variance at t is turn_on² + walk²·t."""
    walk, turn_on, n = 1e-3, 5e-3, 1500
    times_s = DT_S * np.arange(1, n + 1)
    turn_on_biases, biases = [], []
    for seed in range(200):
        triad = BiasedChannels(0.0, walk, turn_on, DT_S, np.random.default_rng(seed))
        turn_on_biases.append(triad.bias.copy())
        biases.append(triad.read(np.zeros((n, 3))))
    bias = np.concatenate(biases, axis=1)
    growth = bias - np.concatenate(turn_on_biases)  # the walk alone
    for k in (249, 749, 1499):  # t = 0.5, 1.5, 3 s
        # a variance over 600 samples has a relative standard error of sqrt(2/600) = 6 %; 20 % is 3.5 of them
        assert growth[k].var() == pytest.approx(walk**2 * times_s[k], rel=0.2)
        assert bias[k].var() == pytest.approx(turn_on**2 + walk**2 * times_s[k], rel=0.2)


def _allan_variance(y: np.ndarray, m: int) -> float:
    """Overlapping Allan variance of rate samples ``y`` (n, axes) at cluster size ``m`` (τ = m·dt)."""
    theta = np.concatenate((np.zeros((1, y.shape[1])), np.cumsum(y, axis=0)))
    d = theta[2 * m:] - 2.0 * theta[m:-m] + theta[:-2 * m]
    return float(np.mean(d**2) / (2.0 * m**2))


def test_allan_variance_has_white_noise_and_random_walk_slopes() -> None:
    """AVAR(τ) = N²/τ + K²τ/3: white noise falls as 1/τ, the bias walk rises as τ (crossover ≈ 0.17 s)."""
    noise, walk, n = 2e-4, 2e-3, 100_000  # 200 s of samples
    triad = BiasedChannels(noise, walk, 0.0, DT_S, np.random.default_rng(11))
    err = triad.read(np.zeros((n, 3)))
    for m in (5, 50, 500, 1000):  # τ = 0.01, 0.1, 1, 2 s
        tau_s = m * DT_S
        # overlapping AVAR over 200 s × 3 axes: about 10 % standard error at τ = 2 s; 30 % bounds it
        assert _allan_variance(err, m) == pytest.approx(noise**2 / tau_s + walk**2 * tau_s / 3.0, rel=0.3)


def test_turn_on_bias_is_drawn_once_and_stated() -> None:
    p = sensor_preset("nominal").imu
    biases = np.array([SensorSuite(sensor_preset("nominal"), DT_S, np.random.default_rng(s)).imu.gyro_bias_radps
                       for s in range(300)])
    # 900 axes: the std's relative standard error is 2.4 %; 10 % is four of them
    assert biases.std() == pytest.approx(p.gyro_turn_on_bias_radps, rel=0.1)
    assert not _suite("ideal").imu.acc_bias_mps2.any() and not _suite("ideal").imu.gyro_bias_radps.any()


# ---- joints --------------------------------------------------------------------------------------

def test_encoder_positions_are_whole_counts() -> None:
    quantum = 2.0 * math.pi / 2**16
    enc = EncoderModel(EncoderParams(quantum, 0.0, 0.0), np.random.default_rng(0))
    q_true = np.linspace(-0.05, 0.05, 5000)[:, None] * np.ones(12)  # 0.2 counts a tick
    q, _ = enc.read(q_true, np.zeros_like(q_true))
    counts = q / quantum
    np.testing.assert_allclose(counts, np.round(counts), atol=1e-6)
    assert np.abs(q - q_true).max() <= quantum / 2 + 1e-12
    steps = np.diff(q[:, 0])
    assert set(np.round(steps[steps != 0] / quantum).astype(int)) == {1}  # a slow ramp moves one count at a time


def test_encoder_noise_dithers_the_quantisation() -> None:
    p = sensor_preset("nominal").encoder
    enc = EncoderModel(p, np.random.default_rng(4))
    q_true = np.full((20_000, 12), 0.3)
    q, _ = enc.read(q_true, np.zeros_like(q_true))
    err = q - q_true
    assert np.unique(q).size > 3  # several counts around the true angle, not one stuck value
    # noise then rounding: variance ≈ σ² + quantum²/12 (within 5 %: 0.4 % standard error over 240000 draws)
    assert err.std() == pytest.approx(math.hypot(p.position_noise_rad, p.quantum_rad / math.sqrt(12)), rel=0.05)


def test_velocity_noise_is_its_own_not_differentiated_positions() -> None:
    p = sensor_preset("nominal").encoder
    n = 20_000
    enc = EncoderModel(p, np.random.default_rng(5))
    q_true = np.full((n, 12), -0.4)
    qd_true = np.full((n, 12), 0.7)
    q, qd = enc.read(q_true, qd_true)
    qd_err, q_err = qd - qd_true, q - q_true
    np.testing.assert_allclose(qd_err.std(axis=0), p.velocity_noise_radps, rtol=0.03)
    dq_dt = np.diff(q, axis=0) / DT_S
    for j in range(12):  # standard error of a correlation over 20000 pairs: 0.007
        assert abs(np.corrcoef(q_err[:, j], qd_err[:, j])[0, 1]) < 0.04
        assert abs(np.corrcoef(dq_dt[:, j], qd_err[1:, j])[0, 1]) < 0.04
    assert dq_dt.std() > 2 * p.velocity_noise_radps  # differentiating the encoder would be far worse


def test_torque_gain_is_fixed_per_joint_and_noise_adds() -> None:
    p = TorqueParams(gain_error_std=0.02, noise_nm=0.2)
    model = TorqueModel(p, np.random.default_rng(6))
    n = 20_000
    tau_true = 10.0 * np.sin(np.linspace(0.0, 60.0, n))[:, None] * np.ones(12)
    first = model.read(tau_true[: n // 2])
    second = model.read(tau_true[n // 2:])
    tau = np.concatenate((first, second))
    for j in range(12):
        slope, offset = np.polyfit(tau_true[:, j], tau[:, j], 1)
        assert slope == pytest.approx(model.gain[j], abs=1e-3)  # slope standard error ≈ 2e-4
        assert abs(offset) < 0.01  # no constant offset (standard error 0.0014)
    residual = tau - tau_true * model.gain
    np.testing.assert_allclose(residual.std(axis=0), p.noise_nm, rtol=0.04)
    gains = np.concatenate([TorqueModel(p, np.random.default_rng(s)).gain for s in range(100)])
    assert (gains - 1.0).std() == pytest.approx(p.gain_error_std, rel=0.1)  # 1200 joints: 2 % standard error


# ---- contact -------------------------------------------------------------------------------------

def _toggles(flags: np.ndarray) -> int:
    return int(np.abs(np.diff(flags.astype(int), axis=0)).sum())


def test_contact_hysteresis_switches_only_outside_the_band() -> None:
    model = ContactModel(ContactParams(force_noise_n=0.0, f_on_n=8.0, f_off_n=4.0), np.random.default_rng(0))
    wobble = 6.0 + 1.9 * np.sin(np.linspace(0.0, 40.0, 400))  # 4.1 .. 7.9 N, always inside the band
    ramp_up, ramp_down = np.linspace(0.0, 20.0, 100), np.linspace(20.0, 0.0, 100)
    force = np.concatenate((wobble, ramp_up, wobble, ramp_down, wobble))[:, None] * np.ones(4)
    flags = model.threshold(model.measure_force(force))
    assert not flags[:400].any()  # starts off and the wobble never reaches f_on
    up = 400 + int(np.argmax(flags[400:500, 0]))
    assert force[up, 0] > 8.0 >= force[up - 1, 0]  # on at the first tick above f_on
    assert flags[500:900].all()  # stays on through the wobble and the descent down to f_off
    down = 900 + int(np.argmin(flags[900:1000, 0]))
    assert force[down, 0] <= 4.0 < force[down - 1, 0]  # off at the first tick at or below f_off
    assert not flags[1000:].any()
    assert _toggles(flags) == 2 * 4


def test_nominal_contact_does_not_chatter_where_a_plain_threshold_would() -> None:
    """A foot held at f_on, then at f_off, through 1 N of noise: a plain threshold flips on about every
    other tick; with hysteresis the foot switches on once near f_on and off once near f_off, since
    switching back needs a 4σ excursion (3e-5 a tick: about 0.1 expected over these 8000 foot-ticks)."""
    suite = _suite("nominal", seed=8)
    c = suite.preset.contact
    n = 2000
    acc, gyro, q, qd, tau, _ = _truth(n)
    force = np.repeat([c.f_on_n, c.f_off_n], n // 2)[:, None] * np.ones(4)
    r = suite.read(acc, gyro, q, qd, tau, force)
    assert _toggles(r.foot_force_n > c.f_on_n) > 4 * 300
    assert _toggles(r.foot_force_n > c.f_off_n) > 4 * 300
    assert _toggles(r.contact) <= 4 * 2 + 2
    assert r.contact[n // 2 - 1].all() and not r.contact[-1].any()


def _reference_hysteresis(force: np.ndarray, on: float, off: float, state: np.ndarray) -> np.ndarray:
    """The definition, one tick at a time."""
    out = np.empty(force.shape, dtype=np.uint8)
    s = state.copy()
    for k, f in enumerate(force):
        s = np.where(f > on, 1, np.where(f <= off, 0, s)).astype(np.uint8)
        out[k] = s
    return out


@settings(max_examples=60, deadline=None)
@given(forces=st.lists(st.lists(st.floats(0.0, 12.0), min_size=4, max_size=4), min_size=1, max_size=40),
       split=st.integers(0, 40))
def test_vectorised_hysteresis_is_the_tick_by_tick_definition(forces: list[list[float]], split: int) -> None:
    force = np.array(forces)
    model = ContactModel(ContactParams(0.0, 8.0, 4.0), np.random.default_rng(0))
    got = np.concatenate([model.threshold(part) for part in (force[:split], force[split:]) if len(part)])
    np.testing.assert_array_equal(got, _reference_hysteresis(force, 8.0, 4.0, np.zeros(4, dtype=np.uint8)))


# ---- presets and the suite -----------------------------------------------------------------------

def test_ideal_is_the_truth_and_the_controllers_plain_threshold() -> None:
    acc, gyro, q, qd, tau, force = _truth(500)
    force[::7] = TrotParams().contact_n  # exactly at the threshold: off, as `force > contact_n` says
    r = _suite("ideal").read(acc, gyro, q, qd, tau, force)
    for got, want in zip(_fields(r)[:6], (acc, gyro, q, qd, tau, force), strict=True):
        np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(r.contact, (force > TrotParams().contact_n).astype(np.uint8))
    assert r.contact.dtype == np.uint8 and r.contact.shape == (500, 4)


def test_ideal_scaled_by_the_weight_is_the_controllers_scaled_threshold() -> None:
    """The weight ratio that scales the presets is the one ``TrotParams.scaled`` scales forces with."""
    info = SimpleNamespace(mass_kg=12.5, gravity=9.81, leg_length_m=0.4, stand_height_m=0.3)  # an A1 on Earth
    weight_ratio = info.mass_kg * info.gravity / (NOMINAL_MASS_KG * NOMINAL_GRAVITY_MPS2)
    contact = sensor_preset("ideal").scaled(weight_ratio).contact
    assert contact.f_on_n == contact.f_off_n == pytest.approx(TrotParams().scaled(info).contact_n, rel=1e-12)


def test_presets_table() -> None:
    assert set(SENSOR_PRESETS) == {"ideal", "nominal", "noisy"} and DEFAULT_SENSOR_PRESET in SENSOR_PRESETS
    nominal, noisy = SENSOR_PRESETS["nominal"], SENSOR_PRESETS["noisy"]
    assert nominal.imu == ImuParams(2e-3, 1e-4, nominal.imu.acc_turn_on_bias_mps2, 2e-4, 2e-6,
                                    nominal.imu.gyro_turn_on_bias_radps)
    assert nominal.encoder.quantum_rad == 2.0 * math.pi / 2**16 and nominal.encoder.velocity_noise_radps == 0.02
    assert nominal.torque == TorqueParams(0.02, 0.2)
    for a, b in ((nominal.imu, noisy.imu), (nominal.encoder, noisy.encoder), (nominal.torque, noisy.torque)):
        for name, value in vars(a).items():
            assert 3.0 <= getattr(b, name) / value <= 5.0, name
    assert 3.0 <= noisy.contact.force_noise_n / nominal.contact.force_noise_n <= 5.0
    heavy = nominal.scaled(2.0)
    assert heavy.contact == ContactParams(2.0, 16.0, 8.0) and heavy.imu == nominal.imu


def test_same_seed_same_readings_other_seed_other_readings() -> None:
    truth = _truth(300)
    a, b, c = (_suite("nominal", s).read(*truth) for s in (5, 5, 6))
    for x, y, z in zip(_fields(a), _fields(b), _fields(c), strict=True):
        np.testing.assert_array_equal(x, y)
        if x.dtype != np.uint8:  # the contact flags of clear stance / swing forces agree across seeds
            assert not np.array_equal(x, z)


@pytest.mark.parametrize("name", ["nominal", "noisy", "ideal"])
def test_batch_equals_tick_by_tick(name: SensorPresetName) -> None:
    n = 700
    truth = _truth(n)
    batch = _suite(name, 9).read(*truth)
    ticks = _suite(name, 9)
    single = [ticks.read(*(x[k] for x in truth)) for k in range(n)]  # 1-D inputs: one tick each
    for field, got in zip(SensorReadings.__dataclass_fields__, _fields(batch), strict=True):
        np.testing.assert_array_equal(got, np.concatenate([getattr(r, field) for r in single]), err_msg=field)


@settings(max_examples=25, deadline=None)
@given(chunks=st.lists(st.integers(1, 300), min_size=1, max_size=8))
def test_any_batching_gives_the_same_readings(chunks: list[int]) -> None:
    n = sum(chunks)
    truth = _truth(n)
    whole = _suite("noisy", 2).read(*truth)
    parts_suite, start, parts = _suite("noisy", 2), 0, []
    for size in chunks:
        parts.append(parts_suite.read(*(x[start:start + size] for x in truth)))
        start += size
    for field, got in zip(SensorReadings.__dataclass_fields__, _fields(whole), strict=True):
        np.testing.assert_array_equal(got, np.concatenate([getattr(r, field) for r in parts]), err_msg=field)


def test_noise_rows_are_one_sequence_however_they_are_taken() -> None:
    a = NoiseRows(np.random.default_rng(1), 5, block_ticks=16)
    b = NoiseRows(np.random.default_rng(1), 5, block_ticks=7)
    got = np.concatenate([a.take(k).copy() for k in (1, 30, 2, 16, 100)])
    np.testing.assert_array_equal(got, b.take(len(got)))
    np.testing.assert_array_equal(got, np.random.default_rng(1).standard_normal((149, 5)))


# ---- bad input -----------------------------------------------------------------------------------

def test_bad_input_names_the_problem() -> None:
    acc, gyro, q, qd, tau, force = _truth(10)
    suite = _suite("nominal")
    with pytest.raises(ValueError, match="q_true"):
        suite.read(acc, gyro, q[:, :11], qd, tau, force)
    with pytest.raises(ValueError, match="normal_force_n"):
        suite.read(acc, gyro, q, qd, tau, force[:9])
    with pytest.raises(ValueError, match="unknown sensor preset 'perfect'"):
        sensor_preset("perfect")
    with pytest.raises(ValueError, match="f_off_n"):
        ContactParams(1.0, 4.0, 8.0)
    with pytest.raises(ValueError, match="noise_nm"):
        TorqueParams(0.02, -0.2)
    with pytest.raises(ValueError, match="dt_s"):
        SensorSuite(sensor_preset("nominal"), 0.0, np.random.default_rng(0))
    with pytest.raises(ValueError, match="weight_ratio"):
        sensor_preset("nominal").scaled(0.0)


# ---- on a real scout -----------------------------------------------------------------------------

def test_nominal_sensors_on_a_simulated_scout() -> None:
    """The scout's own arrays go in unchanged (shapes, units, joint order); standing, every foot reads
    in contact; trotting, the contact flags follow the plain threshold's stance pattern (the band only
    shifts the edges by a few ticks)."""
    from sim_fleet.scout import SimScout
    from sim_fleet.terrains.registry import make_terrain

    scout = SimScout(robot="laikago", terrain=make_terrain("flat"))
    weight_ratio = scout.info.mass_kg * scout.gravity / (NOMINAL_MASS_KG * NOMINAL_GRAVITY_MPS2)
    suite = SensorSuite(sensor_preset("nominal").scaled(weight_ratio), scout.control_dt, np.random.default_rng(0))
    frames, truth, readings = [], [], []
    for _ in range(16):  # 1 s of stand, then the first trot steps
        f, tb = scout.step_batch(0.1)
        frames.append(f)
        truth.append(tb)
        readings.append(suite.read(f.imu_acc, f.imu_gyro, f.q, f.qd, f.tau, tb.normal_force))
    stand = slice(3, 10)  # 0.3-1.0 s: settled, standing
    for f, r in zip(frames[stand], readings[stand], strict=True):
        assert r.contact.all()
        # 0.01 m/s² of turn-on bias and 0.045/√50 of noise: 0.05 is 4σ
        assert abs(r.imu_acc[:, 2].mean() - f.imu_acc[:, 2].mean()) < 0.05
    walk = slice(11, 16)
    agree = np.mean([np.mean(r.contact == f.contact) for f, r in zip(frames[walk], readings[walk], strict=True)])
    assert agree > 0.85


@pytest.mark.parametrize("name", ["nominal", "noisy", "ideal"])
def test_per_tick_paths_equal_the_batch_read(name: SensorPresetName) -> None:
    """The scout's per-tick reads (``read_tick``: IMU, encoders, contact) give the batch read's rows bit
    for bit, and leave the contact state where the batch read leaves it."""
    n = 700
    acc, gyro, q, qd, tau, force = _truth(n)
    batch_suite = _suite(name, 5)
    batch = batch_suite.read(acc, gyro, q, qd, tau, force)
    ticks = _suite(name, 5)
    rows = [(ticks.imu.read_tick(np.concatenate((acc[k], gyro[k]))), *ticks.encoders.read_tick(q[k], qd[k]),
             ticks.contact.read_tick(force[k])) for k in range(n)]
    imu = np.array([r[0] for r in rows])
    np.testing.assert_array_equal(imu[:, :3], batch.imu_acc)
    np.testing.assert_array_equal(imu[:, 3:], batch.imu_gyro)
    np.testing.assert_array_equal(np.array([r[1] for r in rows]), batch.q)
    np.testing.assert_array_equal(np.array([r[2] for r in rows]), batch.qd)
    flags = np.array([r[3] for r in rows])
    assert flags.dtype == np.bool_
    np.testing.assert_array_equal(flags.view(np.uint8), batch.contact)
    np.testing.assert_array_equal(ticks.contact.state, batch_suite.contact.state)
