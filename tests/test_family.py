"""The random scenario family (sinsd.sim.family) and the opt-in sensor errors it draws.

Oracles: the draws themselves (determinism, coverage, disjoint seed sets); the rendered
samples against the truth through the mounting and the ideal calibration; the chip's
decimation of a vibration against the closed-form mean of a sampled sinusoid; the
planar trajectories against finite differences and a local rotation-vector check; the
scale-factor, misalignment and g-sensitivity terms against hand computation.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from sinsd.conventions import DEG, G0_M_S2
from sinsd.nav import quat
from sinsd.sim.family import (
    DEV_SEEDS,
    DEV_WIDE_SEEDS,
    IMU_RATES_HZ,
    KINDS,
    REPORT_SEEDS,
    Vibration,
    draw,
    render,
    trajectory_of,
)
from sinsd.sim.sensor_errors import (
    ADIS16470_ACCEL_M_S2_PER_LSB,
    ADIS16470_GYRO_RAD_S_PER_LSB,
    Adis16470ErrorParams,
    Adis16470Errors,
    MagneticEnvironment,
)
from sinsd.sim.trajectory import (
    MinJerkMove,
    PlanarPlan,
    TrapezoidMove,
    TumbleParams,
    Turn,
    bring_to_rest,
    make_planar_vehicle,
    make_tumble,
)

N_COVER = 40
"""Development seeds over which every kind and every IMU rate must appear."""


@pytest.fixture(scope="module")
def first_draws():
    return [draw(s) for s in DEV_SEEDS[:N_COVER]]


# --- draws and seed sets ---------------------------------------------------------------------


def test_draw_is_deterministic(first_draws):
    for spec in first_draws[:5]:
        again = draw(spec.seed)
        assert again == spec
        assert repr(again) == repr(spec)
    assert draw(0) != draw(1)


def test_seed_sets_are_disjoint():
    assert set(DEV_SEEDS).isdisjoint(REPORT_SEEDS)
    assert set(DEV_WIDE_SEEDS).isdisjoint(REPORT_SEEDS)
    assert set(DEV_WIDE_SEEDS).isdisjoint(DEV_SEEDS)
    assert len(DEV_SEEDS) >= len(REPORT_SEEDS) >= 50


def test_first_dev_seeds_cover_every_kind_and_rate(first_draws):
    assert {s.kind for s in first_draws} == set(KINDS)
    assert {s.imu_rate_hz for s in first_draws} == set(IMU_RATES_HZ)
    feats = {f for s in first_draws for f in s.features}
    for f in (
        "minjerk-push",
        "trapezoid-push",
        "irregular-push",
        "turn-in-place",
        "turn-rolling",
        "long-run",
        "sway",
        "vibration",
        "mounting",
        "mag-disturbance",
        "scale-factor",
        "misalignment",
        "g-sensitivity",
    ):
        assert f in feats, f
    for s in first_draws:
        assert 60.0 <= s.duration_s <= 240.0
        assert 10.0 <= s.mag_rate_hz <= 600.0
        for c in (s.C_bs_imu, s.C_bs_mag):
            m = np.asarray(c)
            np.testing.assert_allclose(m @ m.T, np.eye(3), atol=1e-12)
            assert np.linalg.det(m) == pytest.approx(1.0)


def test_every_run_starts_and_ends_at_rest(first_draws):
    for spec in first_draws:
        traj = trajectory_of(spec)
        t = np.arange(0.0, spec.duration_s, 0.05)
        truth = traj.truth(t)
        speed = np.linalg.norm(truth.v_n_m_s, axis=1)
        assert spec.initial_rest_s >= 2.0
        assert np.all(speed[t < spec.initial_rest_s] == 0.0), spec.seed
        assert np.any(speed > 0.0) or spec.kind == "tumble"
        end = traj.truth(spec.duration_s)
        assert np.all(end.v_n_m_s == 0.0), spec.seed
        if "sway" not in spec.features:
            assert np.all(end.omega_b_rad_s == 0.0), spec.seed
        assert traj.segments[0].kind == "rest" and traj.segments[-1].kind == "rest"


# --- a rendered run --------------------------------------------------------------------------


@pytest.fixture(scope="module")
def ideal_run(first_draws):
    """A mounted chair or robot at 100–200 Hz, rendered without IMU errors or vibration."""
    spec = next(
        s
        for s in first_draws
        if s.kind in ("chair", "wheeled") and s.imu_rate_hz <= 200.0 and "mounting" in s.features
    )
    spec = dataclasses.replace(
        spec,
        imu_errors=Adis16470ErrorParams.ideal(),
        mag_errors=dataclasses.replace(spec.mag_errors, noise_nT=0.0),
        vibration=None,
        latitude_rad=0.0,
    )
    return render(spec)


def test_samples_are_time_ordered_at_the_drawn_rates(ideal_run):
    run, spec = ideal_run, ideal_run.spec
    imu_ns = run.imu_t_ns
    mag_ns = np.array([m.t_ns for m in run.mag])
    assert np.all(np.diff(imu_ns) > 0) and np.all(np.diff(mag_ns) > 0)
    assert imu_ns.dtype == np.int64 and isinstance(run.mag[0].t_ns, int)
    dt_imu = np.median(np.diff(imu_ns)) / 1e9
    assert dt_imu == pytest.approx(1.0 / spec.imu_output_rate_hz, rel=1e-4)
    assert dt_imu == pytest.approx(1.0 / spec.imu_rate_hz, rel=0.006)  # the chip's clock
    assert np.median(np.diff(mag_ns)) / 1e9 == pytest.approx(spec.mag_period_s, rel=1e-4)
    assert len(run.imu) == run.t_s.shape[0] == run.q_nb.shape[0] == run.p_n_m.shape[0]
    assert run.t_s[0] >= 0.0 and run.t_s[-1] <= spec.duration_s
    # The stream a reader sees: each field sample after its measurement has ended.
    merged = list(run.samples())
    assert len(merged) == len(run.imu) + len(run.mag)
    arrival = dict(zip((id(m) for m in run.mag), run.mag_arrival_ns.tolist(), strict=True))
    last = 0
    for s in merged:
        t = arrival.get(id(s), s.t_ns)
        assert t >= last
        last = t
    assert np.all(run.mag_arrival_ns > mag_ns)


def test_run_starts_with_a_rest_of_two_seconds(ideal_run):
    run = ideal_run
    still = np.linalg.norm(run.v_n_m_s, axis=1) == 0.0
    assert np.all(still[run.t_s < max(2.0, run.spec.initial_rest_s)])
    assert still[-1]


def test_samples_are_the_truth_in_chip_axes(ideal_run):
    """Ideal sensors: the mounting and the calibration undo exactly what render did."""
    run, spec = ideal_run, ideal_run.spec
    C_imu = np.asarray(spec.C_bs_imu)
    omega_s = np.array([s.omega_s_rad_s for s in run.imu])
    f_s = np.array([s.f_s_m_s2 for s in run.imu])
    # 16-bit burst resolution.
    np.testing.assert_allclose(
        omega_s / ADIS16470_GYRO_RAD_S_PER_LSB, np.rint(omega_s / ADIS16470_GYRO_RAD_S_PER_LSB)
    )
    np.testing.assert_allclose(
        f_s / ADIS16470_ACCEL_M_S2_PER_LSB, np.rint(f_s / ADIS16470_ACCEL_M_S2_PER_LSB)
    )
    # Each output is the mean of its window: compare with the truth at the window's middle.
    n = spec.imu_dec_rate + 1
    truth = run.trajectory.truth(run.t_s - 0.5 * (n - 1) / spec.imu_internal_rate_hz)
    C_nb = quat.to_dcm(truth.q_nb)
    f_b_true = np.einsum("nji,j->ni", C_nb, [0.0, 0.0, G0_M_S2])  # at rest: C_bn (−g_n)
    rest = run.t_s < spec.initial_rest_s
    # In chip axes (v_s = C_bsᵀ v_b), where the rounding is: half an LSB.
    np.testing.assert_allclose(
        f_s[rest], f_b_true[rest] @ C_imu, atol=0.51 * ADIS16470_ACCEL_M_S2_PER_LSB
    )
    np.testing.assert_allclose(
        omega_s, truth.omega_b_rad_s @ C_imu, atol=0.01 * DEG + 0.5 * ADIS16470_GYRO_RAD_S_PER_LSB
    )
    # Field: the ideal calibration and the mounting give the field at mid-measurement.
    S, h = spec.mag_errors.ideal_calibration()
    m_s = np.array([m.mag_s_uT for m in run.mag])
    m_b = (m_s - h) @ S.T @ np.asarray(spec.C_bs_mag).T
    t_mid = (np.array([m.t_ns for m in run.mag]) - run.t0_ns) / 1e9
    t_mid += (0.5 * spec.mag_conversion_ns - spec.edge_latency_ns) / 1e9  # the stamp's offset
    t_mid -= 0.5 * spec.mag_conversion_ns / 1e9 / (1.0 + spec.mag_clock_offset)
    mt = run.trajectory.truth(t_mid)
    expected = spec.environment.field_b_uT(t_mid, mt.q_nb, mt.p_n_m)
    np.testing.assert_allclose(m_b, expected, atol=0.15)


def test_vibration_aliases_as_the_chips_decimation_filter_does(first_draws):
    """At 100 Hz each output is the mean of 20 internal samples: a sinusoid of frequency f
    comes out scaled by the Dirichlet kernel sin(NπfT)/(N sin(πfT)) and centred in the
    window."""
    hz, amp = 130.0, 0.4
    base = next(s for s in first_draws if s.kind == "chair")
    spec = dataclasses.replace(
        base,
        duration_s=4.0,
        motion=PlanarPlan(heading_rad=0.0, moves=()),
        imu_rate_hz=100.0,
        imu_errors=Adis16470ErrorParams.ideal(),
        environment=MagneticEnvironment(),
        C_bs_imu=((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)),
        latitude_rad=0.0,
        vibration=Vibration(amp, hz, (1.0, 0.0, 0.0), phases_rad=(0.3, 0.0)),
    )
    run = render(spec)
    fx = np.array([s.f_s_m_s2[0] for s in run.imu])
    n, T = 20, 1.0 / spec.imu_internal_rate_hz
    w = 2.0 * math.pi * hz
    dirichlet = math.sin(n * w * T / 2.0) / (n * math.sin(w * T / 2.0))
    t_mid = run.t_s - 0.5 * (n - 1) * T
    expected = amp * dirichlet * np.sin(w * t_mid + 0.3)
    assert abs(dirichlet) < 0.25  # attenuated, and aliased to |130 − 100| Hz
    np.testing.assert_allclose(fx, expected, atol=0.51 * ADIS16470_ACCEL_M_S2_PER_LSB)


# --- the trajectories the family builds ------------------------------------------------------


def _check_kinematics(traj, t_end: float, dt: float = 1e-3) -> None:
    t = np.arange(0.0, t_end, dt)
    tr = traj.truth(t)
    v_fd = (tr.p_n_m[2:] - tr.p_n_m[:-2]) / (2 * dt)
    np.testing.assert_allclose(v_fd, tr.v_n_m_s[1:-1], atol=2e-6)
    a_fd = (tr.v_n_m_s[2:] - tr.v_n_m_s[:-2]) / (2 * dt)
    np.testing.assert_allclose(a_fd, tr.a_n_m_s2[1:-1], atol=5e-3)
    # q_k⁻¹ ⊗ q_k+1 is the rotation by the body rate integrated over the step (Simpson;
    # the coning term is far smaller at these rates).
    w_half = traj.truth(t[:-1] + 0.5 * dt).omega_b_rad_s
    dq = quat.mul(quat.conj(tr.q_nb[:-1]), tr.q_nb[1:])
    dq *= np.sign(dq[:, :1])
    rotvec = 2.0 * np.arcsin(np.linalg.norm(dq[:, 1:], axis=1, keepdims=True))
    rotvec = (
        rotvec * dq[:, 1:] / np.maximum(np.linalg.norm(dq[:, 1:], axis=1, keepdims=True), 1e-300)
    )
    w = tr.omega_b_rad_s
    integral = (w[:-1] + 4.0 * w_half + w[1:]) * (dt / 6.0)
    np.testing.assert_allclose(rotvec, integral, atol=1e-10)


def test_planar_vehicle_is_consistent():
    plan = PlanarPlan(
        heading_rad=0.4,
        moves=(
            MinJerkMove(2.0, 3.0, 2.0),
            MinJerkMove(3.5, 2.0, 1.0),
            TrapezoidMove(8.0, 1.0, 0.6, 0.3, 2.0),
        ),
        turns=(Turn(5.5, 2.0, 1.2), Turn(9.0, 3.0, -0.8, plateau=0.5)),
        pitch_per_accel_rad_s2_m=0.6 * DEG,
        rock_window_s=0.3,
        roll_per_lateral_accel_rad_s2_m=0.3 * DEG,
        vibration_rad_s_m=0.02 * DEG,
        vibration_hz=(9.0, 11.0),
        sway_rad=(0.3 * DEG, 0.2 * DEG),
        sway_hz=(0.8, 1.4),
    )
    traj = make_planar_vehicle("chair", 16.0, plan)
    _check_kinematics(traj, 16.0)
    assert [s.kind for s in traj.segments] == ["rest", "move", "turn", "rest", "move", "rest"]
    # Minimum-jerk moves: their lengths; the trapezoid: v·(ramp + cruise), ramp = v/a + jerk.
    assert traj.path_length_m() == pytest.approx(3.0 + 1.0 * (1.0 / 0.6 + 0.3 + 2.0), rel=1e-6)


def test_tumble_brought_to_rest_is_consistent_and_still():
    base = make_tumble(40.0, 3, TumbleParams(initial_rest_s=2.0, ramp_s=2.0))
    traj = bring_to_rest(base, 30.0, 3.0, 40.0)
    _check_kinematics(traj, 32.0)
    after = traj.truth(np.linspace(30.0, 40.0, 50))
    assert np.all(after.omega_b_rad_s == 0.0)
    np.testing.assert_array_equal(after.q_nb, np.tile(after.q_nb[0], (50, 1)))
    assert traj.segments[-1].kind == "rest" and traj.segments[-1].t_start_s == 30.0


# --- the opt-in sensor errors ----------------------------------------------------------------


def test_opt_in_errors_are_zero_by_default():
    p = Adis16470ErrorParams()
    assert p.gyro_scale_factor_ppm == (0.0, 0.0, 0.0) == p.accel_scale_factor_ppm
    for m in (p.gyro_misalignment_deg, p.accel_misalignment_deg, p.gyro_g_sensitivity_deg_s_per_g):
        assert not np.any(m)
    assert p.gyro_sensitivity_matrix() is None and p.accel_sensitivity_matrix() is None
    assert p.gyro_g_sensitivity_matrix() is None


def _ideal(**changes) -> Adis16470ErrorParams:
    return dataclasses.replace(Adis16470ErrorParams.ideal(), **changes)


def test_scale_factor_misalignment_and_g_sensitivity_follow_the_model():
    n = 5
    omega = np.tile([0.5, -0.3, 0.2], (n, 1))
    f = np.tile([0.0, 0.0, G0_M_S2], (n, 1))
    w, a = Adis16470Errors(_ideal(gyro_scale_factor_ppm=(1000.0, 0.0, 0.0))).apply(omega, f)
    np.testing.assert_allclose(w[:, 0], 0.5 * 1.001, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(w[:, 1:], omega[:, 1:])
    np.testing.assert_array_equal(a, f)

    mis = ((0.0, 0.0, 0.1), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))  # gyro x leans 0.1° toward z
    w, _ = Adis16470Errors(_ideal(gyro_misalignment_deg=mis)).apply(omega, f)
    np.testing.assert_allclose(w[:, 0], 0.5 + 0.2 * math.sin(math.radians(0.1)), atol=1e-15)

    g_sens = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.015), (0.0, 0.0, 0.0))  # °/s per g, y from f_z
    w, _ = Adis16470Errors(_ideal(gyro_g_sensitivity_deg_s_per_g=g_sens)).apply(omega, 2.0 * f)
    np.testing.assert_allclose(w[:, 1], -0.3 + 2.0 * math.radians(0.015), atol=1e-15)

    _, a = Adis16470Errors(_ideal(accel_scale_factor_ppm=(0.0, 0.0, 2500.0))).apply(omega, f)
    np.testing.assert_allclose(a[:, 2], G0_M_S2 * 1.0025, atol=1e-14)


def test_opt_in_errors_leave_the_noise_stream_alone():
    """With every datasheet error on, adding a scale factor changes the output by exactly
    the scale factor times the input: the random draws are the same."""
    rng = np.random.default_rng(0)
    omega = rng.normal(0.0, 1.0, (400, 3))
    f = rng.normal(0.0, 5.0, (400, 3))
    ppm = (300.0, -1200.0, 2500.0)
    plain = Adis16470Errors(Adis16470ErrorParams(), rate_hz=400.0, seed=9).apply(omega, f)
    scaled = Adis16470Errors(
        Adis16470ErrorParams(gyro_scale_factor_ppm=ppm), rate_hz=400.0, seed=9
    ).apply(omega, f)
    np.testing.assert_allclose(scaled[0] - plain[0], omega * np.array(ppm) * 1e-6, atol=1e-12)
    np.testing.assert_array_equal(scaled[1], plain[1])


def test_misalignment_needs_a_zero_diagonal():
    with pytest.raises(ValueError, match="diagonal"):
        Adis16470ErrorParams(gyro_misalignment_deg=((0.1, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0,) * 3))
