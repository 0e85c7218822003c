"""Physics of the simulated world checked against independent oracles.

Trajectories: integrating the body rate with a fine quaternion integrator (scipy
rotations) must reproduce the attitude; integrating the nav-frame acceleration
recovered from the specific force must reproduce velocity and position; the
scenario rules (chair, tumble, handheld) are checked on the rendered truth. Error
models: Allan deviations against the datasheet figures and closed forms, turn-on
bias behaviour, seeding; the RM3100 model and the magnetic environment against
their defining formulas.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import itertools
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import cumulative_trapezoid
from scipy.spatial.transform import Rotation

from sinsd.conventions import DEG, G0_M_S2
from sinsd.sim.allan import (
    cluster_sizes,
    gauss_markov_adev,
    overlapping_adev,
    white_noise_adev,
)
from sinsd.sim.sensor_errors import (
    ADIS16470_ACCEL_M_S2_PER_LSB,
    ADIS16470_GYRO_RAD_S_PER_LSB,
    EARTH_FIELD_N_UT,
    Adis16470ErrorParams,
    Adis16470Errors,
    FieldOffset,
    MagneticDipole,
    MagneticEnvironment,
    Rm3100ErrorParams,
    Rm3100Errors,
    earth_field_n_uT,
    quantize_adis16470_burst,
    rm3100_noise_nT,
)
from sinsd.sim.trajectory import (
    EARTH_RATE_RAD_S,
    SCENARIOS,
    TRUTH_COLUMNS,
    StaticTrajectory,
    earth_rate_b_rad_s,
    make_trajectory,
    render_truth,
    sample_times_s,
)

G_N = np.array([0.0, 0.0, -G0_M_S2])
DURATIONS_S = {"static": 30.0, "chair": 180.0, "tumble": 150.0, "handheld": 120.0}
RATE_HZ = 500.0


def _rot(q_wxyz: np.ndarray) -> Rotation:
    return Rotation.from_quat(q_wxyz, scalar_first=True)


def _integrate_body_rate(trajectory, t: np.ndarray) -> Rotation:
    """Attitude at times t from q(t[0]) and the body rate alone.

    Per step: Simpson's rule on ω at both ends and the midpoint, plus the coning term
    h²/12 (ω0 × ω1), exact for a rate that varies linearly over the step. The body
    increments are then composed by a parallel prefix product of scipy rotations.
    """
    h = np.diff(t)
    w0 = trajectory.truth(t[:-1]).omega_b_rad_s
    w1 = trajectory.truth(t[1:]).omega_b_rad_s
    wm = trajectory.truth(0.5 * (t[:-1] + t[1:])).omega_b_rad_s
    phi = (h / 6.0)[:, None] * (w0 + 4.0 * wm + w1) + (h * h / 12.0)[:, None] * np.cross(w0, w1)
    prefix = Rotation.from_rotvec(phi).as_quat()
    shift = 1
    while shift < prefix.shape[0]:
        combined = Rotation.from_quat(prefix[:-shift]) * Rotation.from_quat(prefix[shift:])
        prefix = prefix.copy()
        prefix[shift:] = combined.as_quat()
        shift *= 2
    q0 = _rot(trajectory.truth(t[0]).q_nb[0])
    return Rotation.concatenate([q0, q0 * Rotation.from_quat(prefix)])


@pytest.fixture(scope="module", params=SCENARIOS)
def scenario(request):
    name = request.param
    traj = make_trajectory(name, DURATIONS_S[name], seed=7)
    return name, traj, render_truth(traj, RATE_HZ)


# --------------------------------------------------------------------------------------
# Trajectory consistency


def test_gyro_integration_reproduces_attitude(scenario):
    _, traj, truth = scenario
    q_int = _integrate_body_rate(traj, truth.t_s)
    err = (q_int.inv() * _rot(truth.q_nb)).magnitude()
    assert err.max() < 0.1 * DEG
    # Far tighter in practice; a rate inconsistent with q would drift by degrees.
    assert err.max() < 1e-4 * DEG


def test_accelerometer_double_integration_reproduces_position(scenario):
    _, _, truth = scenario
    # The nav-frame acceleration as a navigator would recover it from f_b and q.
    a_n = _rot(truth.q_nb).apply(truth.f_b_m_s2) + G_N
    v = truth.v_n_m_s[0] + cumulative_trapezoid(a_n, truth.t_s, axis=0, initial=0.0)
    p = truth.p_n_m[0] + cumulative_trapezoid(v, truth.t_s, axis=0, initial=0.0)
    assert np.abs(v - truth.v_n_m_s).max() < 1e-5
    assert np.abs(p - truth.p_n_m).max() < 1e-4


def test_specific_force_matches_scipy(scenario):
    _, _, truth = scenario
    expected = _rot(truth.q_nb).inv().apply(truth.a_n_m_s2 - G_N)
    np.testing.assert_allclose(truth.f_b_m_s2, expected, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(truth.q_nb, axis=1), 1.0, atol=1e-12)
    assert np.all(truth.q_nb[:, 0] >= 0.0)
    np.testing.assert_allclose(truth.C_nb, _rot(truth.q_nb).as_matrix(), atol=1e-12)


def test_velocity_and_acceleration_are_derivatives(scenario):
    """Central differences at random times, including ones close to profile knots."""
    _, traj, _ = scenario
    rng = np.random.default_rng(3)
    knots = np.array([s.t_start_s for s in traj.segments[1:]])
    t = np.concatenate((rng.uniform(0.0, traj.duration_s, 200), knots + 1e-4))
    h = 1e-4
    plus, minus, mid = traj.truth(t + h), traj.truth(t - h), traj.truth(t)
    v_fd = (plus.p_n_m - minus.p_n_m) / (2 * h)
    a_fd = (plus.v_n_m_s - minus.v_n_m_s) / (2 * h)
    np.testing.assert_allclose(v_fd, mid.v_n_m_s, atol=1e-6)
    np.testing.assert_allclose(a_fd, mid.a_n_m_s2, atol=1e-5)


def test_starts_at_rest(scenario):
    name, _, truth = scenario
    first = truth.t_s <= 10.0
    assert np.abs(truth.v_n_m_s[first]).max() < 1e-12
    assert np.abs(truth.omega_b_rad_s[first]).max() < 1e-12
    np.testing.assert_allclose(truth.f_b_m_s2[first], truth.f_b_m_s2[:1].repeat(first.sum(), 0))
    if name != "static":
        assert np.abs(truth.omega_b_rad_s[~first]).max() > 0.1


def test_truth_at_arbitrary_times_matches_grid():
    traj = make_trajectory("chair", 120.0, seed=2)
    grid = render_truth(traj, 100.0)
    idx = np.random.default_rng(0).permutation(len(grid))[:50]
    scattered = traj.truth(grid.t_s[idx])
    np.testing.assert_array_equal(scattered.q_nb, grid.q_nb[idx])
    np.testing.assert_array_equal(scattered.p_n_m, grid.p_n_m[idx])
    one = traj.truth(float(grid.t_s[idx[0]]))
    assert len(one) == 1
    np.testing.assert_array_equal(one.f_b_m_s2[0], grid.f_b_m_s2[idx[0]])
    # Outside [0, duration] the chair stands still where it was.
    outside = traj.truth([-5.0, 0.0, traj.duration_s, traj.duration_s + 50.0])
    np.testing.assert_array_equal(outside.p_n_m[0], outside.p_n_m[1])
    np.testing.assert_allclose(outside.p_n_m[2], outside.p_n_m[3], atol=1e-12)
    assert np.abs(outside.v_n_m_s).max() < 1e-12


def test_seed_reproduces_and_varies():
    for name in ("chair", "tumble", "handheld"):
        a = render_truth(make_trajectory(name, 60.0, seed=11), 50.0)
        b = render_truth(make_trajectory(name, 60.0, seed=11), 50.0)
        c = render_truth(make_trajectory(name, 60.0, seed=12), 50.0)
        np.testing.assert_array_equal(a.q_nb, b.q_nb)
        np.testing.assert_array_equal(a.p_n_m, b.p_n_m)
        assert np.abs(a.q_nb - c.q_nb).max() > 1e-3


def test_unknown_scenario_lists_names():
    with pytest.raises(ValueError, match="known scenarios: static, chair, tumble, handheld"):
        make_trajectory("bicycle", 60.0, seed=0)


def test_bad_inputs_are_rejected():
    with pytest.raises(ValueError, match="duration_s"):
        make_trajectory("static", 0.0, seed=0)
    with pytest.raises(ValueError, match="chair needs duration_s"):
        make_trajectory("chair", 12.0, seed=0)
    traj = make_trajectory("static", 10.0, seed=0)
    with pytest.raises(ValueError, match="non-finite"):
        traj.truth([0.0, float("nan")])
    with pytest.raises(ValueError, match="1-D"):
        traj.truth(np.zeros((2, 2)))


def test_static_with_tilt_and_heading():
    q = Rotation.from_euler("ZYX", [120.0, 10.0, -25.0], degrees=True)
    traj = StaticTrajectory(20.0, q_nb=q.as_quat(scalar_first=True), p_n_m=(1.0, 2.0, 3.0))
    truth = render_truth(traj, 10.0)
    expected = np.broadcast_to(q.inv().apply([0.0, 0.0, G0_M_S2]), truth.f_b_m_s2.shape)
    np.testing.assert_allclose(truth.f_b_m_s2, expected, atol=1e-12)
    np.testing.assert_allclose(truth.p_n_m, [[1.0, 2.0, 3.0]] * len(truth))
    level = render_truth(make_trajectory("static", 5.0, seed=0), 10.0)
    np.testing.assert_allclose(level.f_b_m_s2, [[0.0, 0.0, G0_M_S2]] * len(level), atol=1e-15)
    assert traj.path_length_m() == 0.0


def test_pose_table_and_sample_times():
    traj = make_trajectory("handheld", 40.0, seed=1)
    t = sample_times_s(40.0, 25.0)
    assert t.size == 1001 and t[-1] == pytest.approx(40.0)
    truth = traj.truth(t)
    table = truth.pose_table()
    assert table.shape == (t.size, len(TRUTH_COLUMNS))
    assert TRUTH_COLUMNS[:5] == ("t_s", "qw", "qx", "qy", "qz")
    np.testing.assert_array_equal(table[:, 1:5], truth.q_nb)
    np.testing.assert_array_equal(table[:, 8:11], truth.v_n_m_s)


def test_earth_rate_in_body_axes():
    lat = 48.0 * DEG
    level = earth_rate_b_rad_s(np.array([1.0, 0.0, 0.0, 0.0]), lat)
    np.testing.assert_allclose(
        level[0], EARTH_RATE_RAD_S * np.array([0.0, math.cos(lat), math.sin(lat)])
    )
    q = Rotation.from_euler("ZYX", [30.0, 20.0, 10.0], degrees=True)
    rotated = earth_rate_b_rad_s(q.as_quat(scalar_first=True), lat)
    np.testing.assert_allclose(rotated[0], q.inv().apply(level[0]), atol=1e-18)


# --------------------------------------------------------------------------------------
# Scenario rules


def _rest_intervals(t: np.ndarray, at_rest: np.ndarray) -> list[tuple[float, float]]:
    """(first, last) sample times of each run of True in at_rest."""
    edges = np.diff(np.concatenate(([0], at_rest.astype(np.int8), [0])))
    starts = np.flatnonzero(edges == 1)
    ends = np.flatnonzero(edges == -1) - 1
    return [(float(t[a]), float(t[b])) for a, b in zip(starts, ends, strict=True)]


def test_chair_rules():
    duration = 240.0
    traj = make_trajectory("chair", duration, seed=5)
    truth = render_truth(traj, 200.0)
    t = truth.t_s
    speed = np.linalg.norm(truth.v_n_m_s, axis=1)
    # Planar floor.
    assert np.all(truth.p_n_m[:, 2] == 0.0)
    assert np.all(truth.v_n_m_s[:, 2] == 0.0)
    assert np.all(truth.a_n_m_s2[:, 2] == 0.0)
    # Gentle vehicle.
    assert np.linalg.norm(truth.a_n_m_s2, axis=1).max() <= 1.0
    assert 0.3 <= speed.max() <= 1.0 + 1e-12
    # Initial rest of at least 10 s, then stops of 2 s or more.
    rests = _rest_intervals(t, speed < 1e-9)
    assert rests[0][0] == 0.0 and rests[0][1] >= 10.0
    stops = [r for r in rests[1:] if r[1] - r[0] >= 2.0 - 0.01]
    assert len(stops) >= 8
    # Every push reaches glide speed.
    pushes = [s for s in traj.segments if s.kind == "push"]
    for s in pushes:
        inside = (t >= s.t_start_s) & (t <= s.t_end_s)
        assert 0.3 - 1e-9 <= speed[inside].max() <= 1.0 + 1e-9
    # Turns: heading changes only while the chair stands, and it does turn.
    heading = np.unwrap(_rot(truth.q_nb).as_euler("ZYX")[:, 0])
    heading_rate = np.gradient(heading, t)
    turning = np.abs(heading_rate) > 1e-3
    assert turning.any()
    assert speed[turning].max() < 1e-9
    turn_total = np.abs(heading[-1] - heading[0]) + np.abs(np.diff(heading)).sum()
    assert turn_total > 80.0 * DEG
    # Yaw-only turns: level whenever the chair stands (rocking and vibration need motion).
    standing = (speed == 0.0) & np.all(truth.a_n_m_s2 == 0.0, axis=1)
    assert standing.sum() > 0.3 * t.size
    assert np.hypot(truth.f_b_m_s2[standing, 0], truth.f_b_m_s2[standing, 1]).max() < 1e-12
    # The motion fills the run and it ends at rest.
    moving = np.flatnonzero(speed > 1e-6)
    assert t[moving[-1]] > duration - 15.0
    assert speed[-1] < 1e-12
    # Straight pushes: the path length is the sum of push displacements.
    straight = sum(
        np.linalg.norm(np.diff(traj.truth([s.t_start_s, s.t_end_s]).p_n_m, axis=0)) for s in pushes
    )
    assert traj.path_length_m() == pytest.approx(straight, rel=1e-9)
    assert traj.segments[0].t_start_s == 0.0 and traj.segments[-1].t_end_s == duration


def test_tumble_covers_the_sphere():
    traj = make_trajectory("tumble", 150.0, seed=9)
    truth = render_truth(traj, 50.0)
    assert np.abs(truth.p_n_m).max() == 0.0
    assert np.abs(truth.a_n_m_s2).max() == 0.0
    # Body-frame gravity direction, binned in 288 equal-area cells (12 bands in z × 24).
    g_b = truth.f_b_m_s2 / np.linalg.norm(truth.f_b_m_s2, axis=1, keepdims=True)
    band = np.minimum(((g_b[:, 2] + 1.0) / 2.0 * 12).astype(int), 11)
    sector = np.minimum(((np.arctan2(g_b[:, 1], g_b[:, 0]) + np.pi) / (2 * np.pi) * 24), 23)
    cells = np.unique(band * 24 + sector.astype(int))
    assert cells.size / 288 > 0.8
    # The field direction in body axes sweeps the sphere too (heading changes as well).
    m_b = _rot(truth.q_nb).inv().apply(EARTH_FIELD_N_UT)
    m_b /= np.linalg.norm(m_b, axis=1, keepdims=True)
    band = np.minimum(((m_b[:, 2] + 1.0) / 2.0 * 12).astype(int), 11)
    sector = np.minimum(((np.arctan2(m_b[:, 1], m_b[:, 0]) + np.pi) / (2 * np.pi) * 24), 23)
    assert np.unique(band * 24 + sector.astype(int)).size / 288 > 0.8
    rate = np.linalg.norm(truth.omega_b_rad_s, axis=1)
    assert rate.max() < 90.0 * DEG  # slow, hand-turned


def test_handheld_rules():
    traj = make_trajectory("handheld", 120.0, seed=4)
    truth = render_truth(traj, 200.0)
    t = truth.t_s
    speed = np.linalg.norm(truth.v_n_m_s, axis=1)
    rate = np.linalg.norm(truth.omega_b_rad_s, axis=1)
    still = (speed < 1e-9) & (rate < 1e-9)
    rests = _rest_intervals(t, still)
    assert rests[0][1] >= 10.0
    assert len([r for r in rests if r[1] - r[0] >= 2.0 - 0.01]) >= 10
    # Never more than one move (≤ 5 s, longer only for big moves) between rests.
    gaps = [b[0] - a[1] for a, b in itertools.pairwise(rests)]
    assert max(gaps) < 8.0
    # Tens of centimetres of translation in all three axes, and real rotations.
    extent = truth.p_n_m.max(axis=0) - truth.p_n_m.min(axis=0)
    assert np.all(extent > 0.1) and np.all(extent < 1.0)
    tilt = np.degrees(np.arccos(np.clip(truth.f_b_m_s2[still, 2] / G0_M_S2, -1.0, 1.0)))
    assert tilt.max() > 20.0
    moves = [s for s in traj.segments if s.kind == "move"]
    straight = sum(
        np.linalg.norm(np.diff(traj.truth([s.t_start_s, s.t_end_s]).p_n_m, axis=0)) for s in moves
    )
    assert traj.path_length_m() == pytest.approx(straight, rel=1e-9)
    assert traj.path_length_m(t_end_s=5.0) == 0.0


# --------------------------------------------------------------------------------------
# Allan deviation


def test_adev_matches_brute_force_cluster_averages():
    rng = np.random.default_rng(0)
    x = rng.standard_normal(500) + np.linspace(0.0, 2.0, 500)
    rate = 10.0
    tau, adev = overlapping_adev(x, rate, [0.1, 0.5, 2.0, 10.0])
    for tj, aj in zip(tau, adev, strict=True):
        m = round(tj * rate)
        means = np.array([x[k : k + m].mean() for k in range(x.size - m + 1)])
        expected = math.sqrt(0.5 * np.mean((means[m:] - means[:-m]) ** 2))
        assert aj == pytest.approx(expected, rel=1e-10)


def test_adev_of_white_noise_of_known_density():
    rng = np.random.default_rng(1)
    rate, density = 100.0, 0.02  # unit/√Hz
    x = rng.standard_normal((400_000, 2)) * density * math.sqrt(rate)
    tau, adev = overlapping_adev(x, rate, [0.01, 0.1, 1.0, 10.0])
    np.testing.assert_allclose(
        adev, white_noise_adev(density, tau)[:, None].repeat(2, 1), rtol=0.05
    )


def test_adev_of_rate_random_walk():
    rng = np.random.default_rng(2)
    rate, k = 10.0, 1e-3  # unit/s/√Hz
    x = np.cumsum(rng.standard_normal((200_000, 3)) * k / math.sqrt(rate), axis=0)
    tau, adev = overlapping_adev(x, rate, [10.0, 100.0])
    # σ(τ) = K √(τ/3); the three axes averaged to tame the estimate's spread.
    rms = np.sqrt(np.mean(adev**2, axis=1))
    np.testing.assert_allclose(rms, k * np.sqrt(tau / 3.0), rtol=0.2)


def test_gauss_markov_closed_form_matches_simulation():
    rng = np.random.default_rng(3)
    rate, tc, sigma, n = 20.0, 5.0, 0.5, 400_000
    phi = math.exp(-1.0 / (rate * tc))
    e = rng.standard_normal((n, 4)) * sigma * math.sqrt(1.0 - phi * phi)
    x = np.empty_like(e)
    x[0] = rng.standard_normal(4) * sigma
    for i in range(1, n):  # the plain recursion, as an oracle for the closed form
        x[i] = phi * x[i - 1] + e[i]
    tau, adev = overlapping_adev(x, rate, [0.5, 2.0, 10.0, 40.0])
    rms = np.sqrt(np.mean(adev**2, axis=1))
    np.testing.assert_allclose(rms, gauss_markov_adev(sigma, tc, tau), rtol=0.08)
    peak_tau = np.geomspace(0.1, 100.0, 2001)
    curve = gauss_markov_adev(1.0, 1.0, peak_tau)
    assert curve.max() == pytest.approx(0.6174, abs=1e-3)
    assert peak_tau[curve.argmax()] == pytest.approx(1.89, rel=0.01)


def test_adev_input_checks():
    assert cluster_sizes(1000)[0] == 1 and cluster_sizes(1000)[-1] == 250
    with pytest.raises(ValueError, match="taus_s"):
        overlapping_adev(np.zeros(100), 10.0, [5.0])
    with pytest.raises(ValueError, match="non-finite"):
        overlapping_adev(np.array([0.0, 1.0, np.inf, 0.0, 1.0]), 1.0, [1.0])


# --------------------------------------------------------------------------------------
# ADIS16470 error model


def _static_errors(params, rate_hz, duration_s, seed):
    truth = render_truth(make_trajectory("static", duration_s, seed=0), rate_hz)
    errors = Adis16470Errors(params, rate_hz=rate_hz, seed=seed)
    omega, f = errors.apply(truth.omega_b_rad_s, truth.f_b_m_s2)
    return omega - truth.omega_b_rad_s, f - truth.f_b_m_s2, errors


def test_adis_white_noise_matches_arw_and_vrw():
    p = Adis16470ErrorParams()
    d_omega, d_f, _ = _static_errors(p, 200.0, 25 * 60.0, seed=1)
    _, adev = overlapping_adev(np.column_stack((d_omega, d_f)), 200.0, [1.0])
    n_gyro = 0.34 * DEG / 60.0  # °/√h -> rad/s/√Hz, σ(1 s)
    n_accel = 0.037 / 60.0  # m/s/√h -> m/s²/√Hz
    np.testing.assert_allclose(adev[0, :3], n_gyro, rtol=0.10)
    np.testing.assert_allclose(adev[0, 3:], n_accel, rtol=0.10)
    assert p.gyro_noise_density_rad_s_sqrt_hz == pytest.approx(n_gyro)
    assert p.accel_noise_density_m_s2_sqrt_hz == pytest.approx(n_accel)


def test_adis_bias_instability_floor():
    p = Adis16470ErrorParams()
    rate = 5.0
    d_omega, d_f, _ = _static_errors(p, rate, 8 * 3600.0, seed=2)
    taus = np.array([30.0, 100.0, 300.0, 1000.0])
    _, adev = overlapping_adev(np.column_stack((d_omega, d_f)), rate, taus)
    gyro = np.sqrt(np.mean(adev[:, :3] ** 2, axis=1))
    accel = np.sqrt(np.mean(adev[:, 3:] ** 2, axis=1))

    def model(density, floor):
        s = p.bias_component_sigma(floor)
        bank = sum(gauss_markov_adev(s, tc, taus) ** 2 for tc in p.bias_time_constants_s)
        return np.sqrt(white_noise_adev(density, taus) ** 2 + bank)

    b_gyro = 8.0 * DEG / 3600.0
    b_accel = 13e-6 * G0_M_S2
    gyro_model = model(p.gyro_noise_density_rad_s_sqrt_hz, b_gyro)
    accel_model = model(p.accel_noise_density_m_s2_sqrt_hz, b_accel)
    np.testing.assert_allclose(gyro, gyro_model, rtol=0.25)
    np.testing.assert_allclose(accel, accel_model, rtol=0.25)
    # The model's floor is the datasheet's in-run bias stability.
    assert gyro_model[1:].min() == pytest.approx(b_gyro, rel=0.1)
    assert accel_model[2:].min() == pytest.approx(b_accel, rel=0.1)


def test_adis_turn_on_bias_constant_and_seeded():
    only_turn_on = dataclasses.replace(
        Adis16470ErrorParams.ideal(),
        gyro_turn_on_bias_sigma_deg_s=0.2,
        accel_turn_on_bias_sigma_mg=4.0,
    )
    d_omega, d_f, errors = _static_errors(only_turn_on, 100.0, 20.0, seed=3)
    np.testing.assert_allclose(d_omega, errors.turn_on_bias_gyro_rad_s[None].repeat(2001, 0))
    np.testing.assert_allclose(d_f, errors.turn_on_bias_accel_m_s2[None].repeat(2001, 0))
    # Across power-ups the turn-on bias has the datasheet spread.
    gyro = np.array([Adis16470Errors(seed=s).turn_on_bias_gyro_rad_s for s in range(400)])
    accel = np.array([Adis16470Errors(seed=s).turn_on_bias_accel_m_s2 for s in range(400)])
    assert np.std(gyro) == pytest.approx(0.2 * DEG, rel=0.1)
    assert np.std(accel) == pytest.approx(4e-3 * G0_M_S2, rel=0.1)
    assert np.abs(gyro[0] - gyro[1]).min() > 0.0
    # With all errors on, the run's mean error is the turn-on bias plus a small wander.
    d_omega, _, errors = _static_errors(Adis16470ErrorParams(), 100.0, 60.0, seed=4)
    wander = np.abs(d_omega.mean(axis=0) - errors.turn_on_bias_gyro_rad_s)
    p = errors.params
    in_run_sigma = p.bias_component_sigma(p.gyro_bias_instability_rad_s) * math.sqrt(
        len(p.bias_time_constants_s)
    )
    assert wander.max() < 5.0 * (in_run_sigma + p.gyro_noise_density_rad_s_sqrt_hz / math.sqrt(60))
    assert np.abs(errors.turn_on_bias_gyro_rad_s).max() > 0.01 * DEG


def test_adis_seed_reproduces_and_blocks_do_not_matter():
    truth = render_truth(make_trajectory("chair", 60.0, seed=1), 100.0)
    whole = Adis16470Errors(rate_hz=100.0, seed=8).apply_detailed(
        truth.omega_b_rad_s, truth.f_b_m_s2
    )
    split = Adis16470Errors(rate_hz=100.0, seed=8)
    parts = [
        split.apply_detailed(truth.omega_b_rad_s[a:b], truth.f_b_m_s2[a:b])
        for a, b in ((0, 1), (1, 1), (1, 777), (777, 3000), (3000, len(truth)))
    ]
    np.testing.assert_allclose(
        np.concatenate([p.omega_b_rad_s for p in parts]), whole.omega_b_rad_s, rtol=0, atol=1e-15
    )
    np.testing.assert_allclose(
        np.concatenate([p.f_b_m_s2 for p in parts]), whole.f_b_m_s2, rtol=0, atol=1e-14
    )
    np.testing.assert_allclose(split.gyro_bias_rad_s, whole.gyro_bias_rad_s[-1], atol=1e-15)
    other = Adis16470Errors(rate_hz=100.0, seed=9).apply(truth.omega_b_rad_s, truth.f_b_m_s2)
    assert np.abs(other[0] - whole.omega_b_rad_s).min() > 0.0


def test_adis_rejects_bad_input():
    with pytest.raises(ValueError, match="bias_time_constants_s"):
        Adis16470ErrorParams(bias_time_constants_s=(100.0, 10.0))
    with pytest.raises(ValueError, match="gyro_arw_deg_sqrt_h"):
        Adis16470ErrorParams(gyro_arw_deg_sqrt_h=-1.0)
    with pytest.raises(ValueError, match="rate_hz"):
        Adis16470Errors(rate_hz=0.0)
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        Adis16470Errors().apply(np.zeros(3), np.zeros(3))


def test_quantize_burst():
    omega = np.array([[0.049 * DEG, -0.051 * DEG, 2500.0 * DEG]])
    f = np.array([[0.6e-3 * G0_M_S2, G0_M_S2, -50.0 * G0_M_S2]])
    qo, qf = quantize_adis16470_burst(omega, f)
    np.testing.assert_allclose(qo / ADIS16470_GYRO_RAD_S_PER_LSB, [[0.0, -1.0, 20000.0]])
    np.testing.assert_allclose(qf / ADIS16470_ACCEL_M_S2_PER_LSB, [[0.0, 800.0, -32000.0]])


# --------------------------------------------------------------------------------------
# RM3100 and the magnetic environment


def test_rm3100_noise_by_cycle_count():
    assert rm3100_noise_nT(200) == 15.0
    assert rm3100_noise_nT(100) == 20.0
    assert rm3100_noise_nT(50) == 30.0
    assert rm3100_noise_nT(400) == pytest.approx(15.0 / math.sqrt(2.0))
    for cc, nt in ((50, 30.0), (200, 15.0)):
        model = Rm3100Errors(Rm3100ErrorParams.ideal(cc), seed=cc)
        out = model.apply(np.zeros((50_000, 3)))
        np.testing.assert_allclose(out.std(axis=0), nt * 1e-3, rtol=0.02)
    with pytest.raises(ValueError, match="cycle count"):
        rm3100_noise_nT(0)


def test_rm3100_iron_model_and_ideal_calibration():
    params = dataclasses.replace(Rm3100ErrorParams(), noise_nT=0.0)
    model = Rm3100Errors(params, seed=0)
    m_true = np.random.default_rng(0).normal(0.0, 40.0, (100, 3))
    a = np.asarray(params.soft_iron)
    m_meas = model.apply(m_true)
    np.testing.assert_allclose(m_meas, (a @ m_true.T).T + params.hard_iron_uT, atol=1e-12)
    s, h = params.ideal_calibration()
    np.testing.assert_allclose((s @ (m_meas - h).T).T, m_true, atol=1e-10)
    assert np.abs(a - a.T).max() == 0.0  # default soft iron is symmetric
    noisy_a = Rm3100Errors(seed=5).apply(m_true)
    noisy_b = Rm3100Errors(seed=5).apply(m_true)
    np.testing.assert_array_equal(noisy_a, noisy_b)
    with pytest.raises(ValueError, match="singular"):
        Rm3100ErrorParams(soft_iron=((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 0.0)))


def test_earth_field():
    m = earth_field_n_uT()
    np.testing.assert_allclose(m, EARTH_FIELD_N_UT)
    assert np.linalg.norm(m) == pytest.approx(49.0)
    assert m[0] == 0.0 and m[1] > 0.0 and m[2] < 0.0
    assert math.degrees(math.atan2(-m[2], m[1])) == pytest.approx(64.0)
    east = earth_field_n_uT(50.0, 60.0 * DEG, declination_rad=90.0 * DEG)
    np.testing.assert_allclose(east, [25.0, 0.0, -50.0 * math.sin(60.0 * DEG)], atol=1e-12)


def test_magnetic_environment_disturbances():
    q = Rotation.from_euler("ZYX", [40.0, 15.0, -20.0], degrees=True)
    n = 5
    t = np.array([0.0, 10.0, 10.25, 12.0, 30.0])
    qs = np.tile(q.as_quat(scalar_first=True), (n, 1))
    p = np.zeros((n, 3))
    quiet = MagneticEnvironment().field_b_uT(t, qs, p)
    np.testing.assert_allclose(quiet, q.inv().apply(EARTH_FIELD_N_UT)[None].repeat(n, 0))

    nav = FieldOffset(10.0, 20.0, (5.0, 0.0, 0.0), frame="n", ramp_s=0.5)
    body = FieldOffset(10.0, 20.0, (0.0, 0.0, 3.0), frame="b", ramp_s=0.5)
    env = MagneticEnvironment(disturbances=(nav, body))
    d = env.field_b_uT(t, qs, p) - quiet
    full = q.inv().apply([5.0, 0.0, 0.0]) + np.array([0.0, 0.0, 3.0])
    np.testing.assert_allclose(d[[0, 1, 4]], 0.0, atol=1e-12)  # outside, and the ramp's start
    np.testing.assert_allclose(d[2], 0.5 * full, atol=1e-12)  # half way up the raised cosine
    np.testing.assert_allclose(d[3], full, atol=1e-12)
    np.testing.assert_array_equal(env.disturbed(t), [False, False, True, True, False])

    # A 1 A·m² dipole 0.2 m below the sensor along +z: axial field 2·(μ0/4π)·m/r³.
    dip = MagneticDipole(0.0, 100.0, (0.0, 0.0, -0.2), (0.0, 0.0, 1.0), ramp_s=0.0)
    level = np.tile([1.0, 0.0, 0.0, 0.0], (2, 1))
    env = MagneticEnvironment(field_n_uT=(0.0, 0.0, 0.0), disturbances=(dip,))
    b = env.field_b_uT([50.0, 50.0], level, [[0.0, 0.0, 0.0], [0.2, 0.0, -0.2]])
    np.testing.assert_allclose(b[0], [0.0, 0.0, 2e-7 / 0.2**3 * 1e6], rtol=1e-12)
    # Equatorial: −(μ0/4π)·m/r³.
    np.testing.assert_allclose(b[1], [0.0, 0.0, -1e-7 / 0.2**3 * 1e6], rtol=1e-12, atol=1e-12)

    with pytest.raises(ValueError, match="ramp_s"):
        FieldOffset(0.0, 1.0, (1.0, 0.0, 0.0), ramp_s=0.8)
    with pytest.raises(ValueError, match="frame"):
        FieldOffset(0.0, 10.0, (1.0, 0.0, 0.0), frame="s")  # type: ignore[arg-type]


# --------------------------------------------------------------------------------------
# tools/allan_plot.py


def test_allan_plot_tool(tmp_path, capsys):
    pytest.importorskip("matplotlib")
    path = Path(__file__).resolve().parents[1] / "tools" / "allan_plot.py"
    spec = importlib.util.spec_from_file_location("allan_plot", path)
    assert spec is not None and spec.loader is not None
    tool = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tool)
    out = tmp_path / "allan.png"
    assert (
        tool.main(["--duration-s", "120", "--rate-hz", "50", "--seed", "1", "--out", str(out)]) == 0
    )
    assert out.stat().st_size > 10_000
    printed = capsys.readouterr().out
    assert "gyro x" in printed and "accel z" in printed and "σ(1 s)" in printed


def test_sim_factory_ideal_calibration_undoes_the_worlds_magnetometer():
    # What `sinsd run --sim` uses when no calibration is configured.
    from sinsd.config import SimConfig
    from sinsd.daemon.factory import SimFactory

    params = dataclasses.replace(Rm3100ErrorParams(), noise_nT=0.0)
    factory = SimFactory(
        SimConfig(scenario="static", duration_s=5.0), realtime=False, mag_errors=params
    )
    try:
        soft, hard = factory.ideal_calibration
        expected_soft, expected_hard = params.ideal_calibration()
        np.testing.assert_array_equal(soft, expected_soft)
        np.testing.assert_array_equal(hard, expected_hard)
        true = np.random.default_rng(3).normal(0.0, 30.0, (50, 3))
        measured = factory.world.mag_errors.apply(true)
        recovered = (np.asarray(soft) @ (measured - np.asarray(hard)).T).T
        np.testing.assert_allclose(recovered, true, atol=1e-9)
    finally:
        factory.close()
