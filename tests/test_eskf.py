"""The error-state filter: Jacobians against finite differences, bias convergence,
consistency, and its place in the navigator."""

from __future__ import annotations

import copy
import dataclasses
import importlib.util
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import synthetic
from sinsd.nav import kernels, quat
from sinsd.nav.eskf import (
    BA,
    BG,
    N_ERR,
    POS,
    TH,
    VEL,
    ErrorStateFilter,
    EskfParams,
    _Meas,
    chi2_quantile,
)
from sinsd.nav.navigator import Navigator, NavigatorParams
from sinsd.params import ParamError
from sinsd.samples import ImuSample, NavFlags

G = synthetic.G


def _filter(seed: int = 0, **params) -> ErrorStateFilter:
    """A filter in a random attitude, moving, with biases, its P filled in (nominal
    period 5 ms); ``params`` set EskfParams."""
    rng = np.random.default_rng(seed)
    f = ErrorStateFilter(EskfParams(**params))
    q = Rotation.random(random_state=seed).as_quat(scalar_first=True)
    f.initialise(
        q,
        quat.rotate(quat.conj(q), np.array([0.0, 0.0, G])),
        np.array([0.0, 0.0, 1.0]),
        np.array([0.0, 1.0, 0.0]),
        rng.normal(0, 0.01, 3),
        np.full(3, 1e-6),
        np.full(3, 1e-4),
        0.005,
        200,
        50.0,
        math.radians(60.0),
        0.01,
    )
    f.v_n[:] = rng.normal(0, 1.0, 3)
    f.p_n[:] = rng.normal(0, 5.0, 3)
    f.b_a[:] = rng.normal(0, 0.05, 3)
    return f


def _clone(f: ErrorStateFilter) -> ErrorStateFilter:
    """A deep copy (the filter binds its views again itself)."""
    g = copy.deepcopy(f)
    assert np.shares_memory(g.q_nb, g._x) and np.shares_memory(g._Ct, g._C)
    return g


def _error(a: ErrorStateFilter, b: ErrorStateFilter) -> np.ndarray:
    """δx taking a's nominal state to b's: q_b = exp(δθ) ⊗ q_a."""
    dx = np.zeros(N_ERR)
    dx[TH] = quat.log(quat.mul(b.q_nb, quat.conj(a.q_nb)))
    dx[VEL] = b.v_n - a.v_n
    dx[POS] = b.p_n - a.p_n
    dx[BG] = b.b_g - a.b_g
    dx[BA] = b.b_a - a.b_a
    return dx


def test_chi2_quantile_matches_scipy():
    from scipy.stats import chi2

    for k in (1, 2, 3):
        for p in (0.9, 0.99, 0.999):
            assert chi2_quantile(p, k) == pytest.approx(chi2.ppf(p, k), rel=0.04)


def test_transition_matches_finite_differences():
    """Φ over 100 steps against the difference of two propagated nominal states."""
    rng = np.random.default_rng(3)
    a = _filter(1)
    sigmas = (1e-4, 1e-3, 1e-3, 1e-5, 1e-4)  # attitude, v, p, gyro bias, accel bias
    dx0 = np.concatenate([rng.normal(0, s, 3) for s in sigmas])
    b = _clone(a)
    b._inject(dx0)
    Phi = np.eye(N_ERR)
    dt = 0.002
    for k in range(100):
        w = np.array([0.5 * math.sin(0.1 * k), 0.3, -0.8])
        f = np.array([1.0, -0.5 + 0.01 * k, G + 0.3])
        a.predict(dt, w, f)
        b.predict(dt, w, f)
        Phi = a._Phi @ Phi
    # The trapezoid shifts half a step of δv into the next step: tolerate O(dt) of it.
    np.testing.assert_allclose(_error(a, b), Phi @ dx0, atol=2e-6, rtol=0.02)


def _fd_check(model, seed: int) -> None:
    """y(x̂) − y(x̂ ⊕ δx) = H δx to first order, for a measurement model filling ``u``."""
    rng = np.random.default_rng(seed)
    a = _filter(seed)
    a._f_m[:] = [0.3, -0.2, G + 0.1]
    ua = model(a)
    for _ in range(5):
        dx = np.concatenate([rng.normal(0, s, 3) for s in (1e-5, 1e-5, 0.0, 1e-6, 1e-5)])
        b = _clone(a)
        b._inject(dx)
        ub = model(b)
        np.testing.assert_allclose(ua.y - ub.y, ua.H @ dx, rtol=1e-3, atol=1e-10)


def test_gravity_jacobian_matches_finite_differences():
    def model(f: ErrorStateFilter) -> _Meas:
        u = _Meas(3)
        f.gravity_model(u)
        return u

    _fd_check(model, 5)


def test_heading_jacobian_matches_finite_differences():
    """At the predicted field (m_b = Ĉᵀ m_ref), where the filter takes H."""
    a = _filter(6)
    m_ref = np.array([0.0, 20.0, -45.0])
    m_b = quat.rotate(quat.conj(a.q_nb), m_ref)

    def model(f: ErrorStateFilter) -> _Meas:
        u = _Meas(1)
        m_n = quat.to_dcm(f.q_nb) @ m_b
        m_up = float(m_n @ f.up_n)
        m_h = float(np.linalg.norm(m_n - m_up * f.up_n))
        f.heading_model(m_n, m_up, m_h, u)
        return u

    _fd_check(model, 6)


def test_nonholonomic_jacobian_matches_finite_differences():
    def model(f: ErrorStateFilter) -> _Meas:
        u = _Meas(2)
        f.nonholonomic_model(u)
        return u

    _fd_check(model, 7)


# -- the filter in the navigator, on synthetic streams with exact truth ------------------

Q0 = Rotation.from_euler("ZYX", [40, 10, -20], degrees=True)
NOISE = dict(q0=Q0, gyro_bias=(0.01, -0.02, 0.005), gyro_sigma=0.003, acc_sigma=0.02, mag_sigma=0.1)


def _eskf(**kw) -> Navigator:
    return Navigator(NavigatorParams(filter="eskf", eskf=EskfParams(gravity_m_s2=G), **kw))


def _poses(rate_hz: float, seed: int = 1, **kw) -> synthetic.Stream:
    """Rest, then quarter turns about each axis with rests between: every bias observable."""
    seg = []
    for w in ([1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0], [-1.0, 0, 0], [0, -1.0, 0]):
        seg += [(math.pi / 2, w), (3.0, [0, 0, 0])]
    return synthetic.rotating(rate_hz, 3.0, seg, seed=seed, **{**NOISE, **kw})


def test_tracks_rotation_and_removes_gyro_bias():
    motion = [(4, [0.3, -0.2, 0.5]), (2, [0, 0, 0]), (4, [-1, 0.5, 0.2])]
    s = synthetic.rotating(200, 3.0, motion, **NOISE)
    nav = _eskf()
    q, flags = synthetic.run(nav, s)
    first = int(np.argmax(flags & NavFlags.ALIGNED))
    assert 190 <= first <= 610
    assert synthetic.angle_deg(q[first:], s.q_nb[first:]).max() < 1.0
    np.testing.assert_allclose(nav.ins.b_g, NOISE["gyro_bias"], atol=1e-3)


def test_accelerometer_bias_is_learned_and_tilt_freed_of_it():
    """A turn-on bias the alignment cannot see tilts the article's alignment by b/g; the
    filter separates it from tilt once the body has turned."""
    b_a = np.array([0.06, -0.04, 0.05])
    s = _poses(200)
    s.f_b += b_a
    nav = _eskf()
    q, _ = synthetic.run(nav, s)
    np.testing.assert_allclose(nav.ins.b_a, b_a, atol=0.01)
    tilt_deg = np.degrees(np.hypot(*(b_a[:2]))) / synthetic.G
    assert tilt_deg > 0.4  # what it would cost unestimated
    assert synthetic.angle_deg(q[-200:], s.q_nb[-200:]).max() < 0.15


def test_rests_are_zero_velocity_and_rate_measurements():
    s = _poses(200)
    nav = _eskf()
    _, flags = synthetic.run(nav, s)
    zupt = (flags & NavFlags.ZUPT) > 0
    assert zupt.mean() > 0.4
    assert nav.ins.counters.zupt == int(zupt.sum())
    assert np.linalg.norm(nav.ins.v_n) < 0.01


def test_attitude_error_is_consistent_with_its_covariance():
    """NEES of the attitude over seeds: mean within the χ² bounds of its dof."""
    nees = []
    for seed in range(6):
        s = _poses(100, seed=seed)
        nav = _eskf()
        k = 0
        for k in range(len(s.t_ns)):
            nav.push_mag(synthetic.mag_sample(s, k))
            sol = nav.step_imu(synthetic.imu_sample(s, k))
            if nav.aligned and k % 50 == 0:
                e = quat.log(quat.mul(s.q_nb[k], quat.conj(sol.q_nb)))
                P = nav.ins.P[TH, TH]
                nees.append(float(e @ np.linalg.solve(P, e)))
    nees = np.array(nees)
    # Correlated samples: compare the mean with generous bounds around 3 (its dof).
    assert 0.3 < nees.mean() < 6.0
    assert np.mean(nees < chi2_quantile(0.99, 3)) > 0.9


def test_same_motion_at_any_rate_gives_the_same_attitude():
    finals = []
    for rate in (100, 400, 2000):
        s = _poses(rate, seed=2)
        nav = _eskf()
        q, _ = synthetic.run(nav, s, mag_every=max(1, rate // 100))
        finals.append(synthetic.angle_deg(q[-rate:], s.q_nb[-rate:]).mean())
    assert max(finals) < 0.3
    assert max(finals) - min(finals) < 0.15


def _arrays_created(nav: Navigator, s: synthetic.Stream, k0: int, k1: int, mag_every: int) -> int:
    """Arrays ``nav`` creates over samples k0..k1 of ``s`` (a field sample every
    ``mag_every``), after an alignment on the samples before k0."""
    from alloc_counter import count_array_allocations

    rows = [(synthetic.imu_sample(s, k), synthetic.mag_sample(s, k)) for k in range(k1)]
    for imu, mag in rows[:k0]:
        nav.push_mag(mag)
        nav.step_imu(imu)
    assert nav.aligned
    with count_array_allocations() as c:
        for i, (imu, mag) in enumerate(rows[k0:]):
            if i % mag_every == 0:
                nav.push_mag(mag)
            nav.step_imu(imu)
    return c.count


def test_step_creates_no_arrays():
    assert _arrays_created(_eskf(), _poses(200), 800, 2000, mag_every=3) == 0
    swaying = EskfParams(gravity_m_s2=G, rest_sway_max_rad=0.05, rest_sway_max_hz=5.0)
    nav = Navigator(NavigatorParams(filter="eskf", eskf=swaying))
    assert _arrays_created(nav, _poses(200), 800, 2000, mag_every=3) == 0


# -- vehicle pseudo-measurements, on the pushed-chair stream of test_dead_reckoning -------


def _vehicle(**eskf) -> NavigatorParams:
    return NavigatorParams(filter="eskf", eskf=EskfParams(gravity_m_s2=G, **eskf))


def test_planar_constraint_holds_the_height():
    """A vertical accelerometer bias that appears after the alignment lifts the track; no
    vertical velocity (kind chair or wheeled) holds it down."""
    from test_dead_reckoning import navigate, stream

    s = stream()
    s.f_b[s.t_ns - s.t_ns[0] > 3.5e9, 2] += 0.05  # after the alignment
    _, p_free, *_ = navigate(_vehicle(), s)
    _, p_planar, *_ = navigate(_vehicle(planar=True), s)
    assert abs(p_free[-1, 2]) > 0.05
    assert abs(p_planar[-1, 2]) < 0.3 * abs(p_free[-1, 2])


def test_nonholonomic_constraint_stops_sideways_drift():
    """Pushes along the body's forward axis with a lateral accelerometer bias: without the
    constraint the track drifts sideways, with it (kind wheeled) it does not."""
    from test_dead_reckoning import navigate, stream

    plan = [(4.0, 3.0, 0.6, (1, 0, 0)), (8.0, 4.0, 0.5, (1, 0, 0))]
    s = stream(plan=plan, seconds=14.0)
    s.f_b[s.t_ns - s.t_ns[0] > 3.5e9, 1] += 0.04  # after the alignment
    shift = sum(A * T**2 / (2 * math.pi) for _, T, A, _ in plan)
    # A tight velocity model (1 % rate error), so that rests alone do not learn the bias.
    _, p_free, *_ = navigate(_vehicle(planar=True, acc_rate_error=0.01), s)
    _, p_nh, *_ = navigate(_vehicle(planar=True, nonholonomic=True, acc_rate_error=0.01), s)
    lateral_free, lateral_nh = abs(p_free[-1, 1]), abs(p_nh[-1, 1])
    assert lateral_free > 0.05
    assert lateral_nh < 0.3 * lateral_free
    assert abs(p_nh[-1, 0] - shift) < 0.05 * shift


def test_counters_name_the_filters_own():
    s = _poses(100)
    nav = _eskf()
    synthetic.run(nav, s)
    values = nav.counter_values()
    assert values["eskf_zupt"] == nav.ins.counters.zupt > 0
    assert values["imu_steps"] == len(s.t_ns)
    article = Navigator(NavigatorParams(filter="article")).counter_values()
    assert not any(k.startswith("eskf_") for k in article)


# -- rests: what the detector proposes, the filter decides ---------------------------------


def _sway(amplitude_deg: float, hz: float, seconds: float) -> list:
    """Triangle-wave sway about body x and y (rate segments), zero net rotation."""
    rate = math.radians(amplitude_deg) * 4.0 * hz
    quarter, half = 0.25 / hz, 0.5 / hz
    seg = [(quarter, [rate, 0.5 * rate, 0.0])]
    for k in range(round(seconds * hz) - 1):
        sign = (-1) ** (k + 1)
        seg.append((half, [sign * rate, sign * 0.5 * rate, 0.0]))
    seg.append((quarter, [(-1) ** round(seconds * hz) * rate, 0.0, 0.0]))
    return seg


def test_a_steady_braking_is_not_taken_for_a_rest():
    """0.3 m/s² for 2 s, then braking at 0.3 m/s² to a stop: a constant specific force
    turned off gravity looks like rest to the detector (no vibration, no change) while
    the speed is still low; the filter's acceleration test refuses it."""

    def push(t):
        a = 0.3 if 5.0 <= t < 7.0 else -0.3 if 7.0 <= t < 9.0 else 0.0
        return np.array([a, 0.0, 0.0])

    s = synthetic.rotating(200, 5.0, [(6.0, [0, 0, 0])], f_extra_n=push, **NOISE)
    nav = _eskf(align_max_s=4.0)
    n = len(s.t_ns)
    t = (s.t_ns - s.t_ns[0]) * 1e-9
    v_true = 0.3 * (np.clip(t, 5.0, 7.0) - 5.0) - 0.3 * (np.clip(t, 7.0, 9.0) - 7.0)
    flags, proposed = np.zeros(n, dtype=np.int64), np.zeros(n, dtype=bool)
    for k in range(n):
        nav.push_mag(synthetic.mag_sample(s, k))
        flags[k] = int(nav.step_imu(synthetic.imu_sample(s, k)).flags)
        proposed[k] = nav.dr.rest.at_rest
    braking = (t > 7.0) & (v_true > 0.03)
    assert proposed[braking].any()  # the detector calls part of it rest
    assert nav.ins.counters.rest_accelerating > 0
    assert not np.any(flags[braking] & NavFlags.ZUPT)
    assert np.all(flags[t > 9.5] & NavFlags.ZUPT)


def test_a_body_that_sways_where_it_stands_stays_at_rest():
    """0.5° of sway at 1 Hz (6 °/s) from the start: the gyro is never quiet, the specific
    force the gyro turns back is; zero-velocity updates hold the position."""
    s = synthetic.rotating(200, 0.0, _sway(0.5, 1.0, 40.0), **NOISE)
    nav = _eskf(align_max_s=5.0)
    n = len(s.t_ns)
    p = np.zeros((n, 3))
    flags = np.zeros(n, dtype=np.int64)
    for k in range(n):
        nav.push_mag(synthetic.mag_sample(s, k))
        sol = nav.step_imu(synthetic.imu_sample(s, k))
        p[k], flags[k] = sol.p_n_m, int(sol.flags)
    aligned = (flags & NavFlags.ALIGNED) > 0
    assert aligned.any()
    assert np.mean(flags[aligned] & NavFlags.ZUPT > 0) > 0.9
    assert nav.ins.counters.zupt_rotating > 0  # no zero-rate update in a sway
    assert np.linalg.norm(p[-1, :2]) < 0.05


def test_alignment_under_sway_ends_in_the_attitude_the_body_ends_in():
    """The rest's averages give the mean attitude of a sway; the alignment hands over the
    attitude at its end (within the sway the mean rate hides) instead."""
    errs = []
    for hz in (0.7, 1.0, 1.3):
        s = synthetic.rotating(200, 0.0, _sway(1.0, hz, 10.0), **NOISE)
        nav = _eskf(align_max_s=3.0)
        q, flags = synthetic.run(nav, s)
        first = int(np.argmax(flags & NavFlags.ALIGNED))
        errs.append(float(synthetic.angle_deg(q[first : first + 1], s.q_nb[first : first + 1])[0]))
    # A 1° sway: the mean attitude is up to 1° from the end's, over 3 s the bias hides
    # up to a third of that.
    assert max(errs) < 0.4


def test_a_sample_that_averages_its_period_is_integrated_at_its_middle():
    """A steady 1 rad/s roll at 100 Hz, the strapdown alone: each specific force is the
    mean over its 10 ms, the attitude that of the end. Turned to the end by half a
    period of rotation it leaves the velocity at rest; taken as of the end it leans
    0.3° and the velocity runs off at 0.05 m/s²."""
    s = synthetic.rotating(100, 1.0, [(6.0, [1.0, 0.0, 0.0])])
    drift = {}
    for rate in (2000.0, None):
        f = ErrorStateFilter(EskfParams(gravity_m_s2=G, imu_internal_rate_hz=rate))
        f.initialise(
            s.q_nb[0],
            s.f_b[0],
            np.array([0.0, 0.0, 1.0]),
            np.array([0.0, 1.0, 0.0]),
            np.zeros(3),
            np.full(3, 1e-8),
            np.full(3, 1e-6),
            0.01,
            100,
        )
        for k in range(1, len(s.t_ns)):
            f.predict(0.01, s.omega_b[k], s.f_b[k])
        drift[rate] = float(np.linalg.norm(f.v_n))
    assert drift[None] > 0.25
    assert drift[2000.0] < 0.1 * drift[None]


def test_a_chair_that_sways_at_a_stop_may_begin_a_rest_rotating():
    """A push, then a stop where the body sways: with ``rest_sway_max_rad`` (kind chair)
    the stop is a rest; without it (generic) a rest must begin with a quiet gyro; and a
    turn beyond the sway (here a turn about the sensor after the push) does not begin
    one."""

    def push(t):
        a = 0.3 if 4.0 <= t < 5.0 else -0.3 if 5.0 <= t < 6.0 else 0.0
        return np.array([a, 0.0, 0.0])

    s = synthetic.rotating(200, 6.0, _sway(0.5, 1.0, 10.0), f_extra_n=push, **NOISE)
    turn = synthetic.rotating(200, 6.0, [(5.0, [0, 0, 0.3])], f_extra_n=push, **NOISE)
    share = {}
    for sway_deg, stream in ((2.0, s), (0.0, s), (2.0, turn)):
        eskf = EskfParams(gravity_m_s2=G, rest_sway_max_rad=math.radians(sway_deg))
        nav = Navigator(NavigatorParams(filter="eskf", eskf=eskf, align_max_s=3.0))
        _, flags = synthetic.run(nav, stream)
        t = (stream.t_ns - stream.t_ns[0]) * 1e-9
        share[sway_deg, stream is s] = float(np.mean(flags[t > 8.0] & NavFlags.ZUPT > 0))
    assert share[2.0, True] > 0.8
    assert share[0.0, True] < 0.2
    assert share[2.0, False] < 0.2


def _sine_sway(amplitude_deg: float, hz: float, seconds: float, rate_hz: float) -> list:
    """A sinusoidal sway about body x (and half of it about y), one rate segment per
    sample: ω = A·2πf·cos(2πft), zero net rotation over whole periods."""
    w = math.radians(amplitude_deg) * 2.0 * math.pi * hz
    t = np.arange(round(seconds * rate_hz)) / rate_hz
    c = w * np.cos(2.0 * math.pi * hz * t)
    return [(1.0 / rate_hz, [x, 0.5 * x, 0.0]) for x in c]


def _vibration_tolerance(v) -> float:
    """The vibration test's tolerated mean square once long averaged, rad²/s²."""
    a = v._a_w
    white = 2.0 / 3.0 * a / (2.0 - a)
    return v._noise_ms * (1.0 + 3.0 * math.sqrt(v._colour * white + v._noise_rel_var))


@pytest.mark.parametrize("rate_hz", [100, 400, 2000])
def test_the_vibration_test_is_a_butterworth_high_pass_at_any_rate(rate_hz):
    """The rotating begin's vibration test: its response is scipy's fourth-order
    Butterworth high pass at 5 Hz, so in seconds and hertz the same at 100 to 2000 Hz: a
    sway an octave below keeps under 0.5 % of its mean square, a vibration an octave
    above over 95 %. Its noise is what it kept at a rest: the same white noise afterwards
    is quiet, 50 % stronger it is not, and a sway at the rest (1° at 1.5 Hz, 16 times the
    noise in amplitude) does not raise what it calls quiet."""
    from scipy import signal

    from sinsd.nav.navigator import _Vibration

    hz, window_s, dt = 5.0, 0.25, 1.0 / rate_hz
    b, a = signal.butter(4, hz, "highpass", fs=rate_hz)
    _, h = signal.freqz(b, a, worN=[2.5, 10.0], fs=rate_hz)
    _, h_noise = signal.freqz(b, a, worN=4096)
    assert _Vibration(hz, window_s, dt).gain == pytest.approx(
        float(np.mean(np.abs(h_noise) ** 2)), rel=1e-3
    )
    t = np.arange(round(20.0 * rate_hz)) * dt
    for f_hz, want in zip((2.5, 10.0), np.abs(h) ** 2, strict=True):
        v = _Vibration(hz, window_s, dt)
        ms = []
        for w in 0.3 + np.sin(2.0 * math.pi * f_hz * t):  # a bias does not pass
            v.update((float(w), 0.0, 0.0), False)
            ms.append(v._ms)
        # (the mean over the last half: the average over a window still ripples)
        assert np.mean(ms[len(ms) // 2 :]) / 0.5 == pytest.approx(want, rel=0.02)
    assert np.abs(h[0]) ** 2 < 0.005 and np.abs(h[1]) ** 2 > 0.95
    rng = np.random.default_rng(3)
    sigma = 0.01
    rest = rng.normal(0.0, sigma, (round(3.0 * rate_hz), 3))
    t_rest = np.arange(len(rest)) * dt
    for sway in (0.0, math.radians(1.0) * 2.0 * math.pi * 1.5):
        v = _Vibration(hz, window_s, dt)
        for k, w in enumerate(rest):
            wx = float(w[0]) + sway * math.cos(2.0 * math.pi * 1.5 * t_rest[k])
            v.update((wx, float(w[1]), float(w[2])), False)
            v.add_rest()
        v.set_noise(0.0, 0.0)
        # Just above the margin: twice the tolerance's excess over the noise.
        margin = _vibration_tolerance(v) / v._noise_ms
        above = math.sqrt(1.0 + 2.0 * (margin - 1.0))
        for scale, quiet_share in ((1.0, (0.95, 1.0)), (above, (0.0, 0.1)), (1.5, (0.0, 0.05))):
            verdicts = []
            for w in scale * rng.normal(0.0, sigma, (round(30.0 * rate_hz), 3)):
                v.update((float(w[0]), float(w[1]), float(w[2])), False)
                verdicts.append(v.quiet())
            share = float(np.mean(verdicts[round(window_s * 4 * rate_hz) :]))
            assert quiet_share[0] <= share <= quiet_share[1], (sway, scale, share)


@pytest.mark.parametrize("taps", [4, 8])
def test_the_vibration_test_learns_how_a_coloured_rest_noise_spreads(taps):
    """The chip's own low pass (FILT_CTRL: two averages of 4 or 8 samples at 2 kHz)
    colours the rate noise, and its mean square then spreads more than over white noise:
    the margin follows the spread seen at the rest, so the same noise afterwards is
    quiet, and 50 % stronger it is still refused."""
    from scipy import signal

    from sinsd.nav.navigator import _Vibration

    hz, window_s, rate_hz = 5.0, 0.25, 2000
    rng = np.random.default_rng(3)
    box = np.ones(taps) / taps

    def noise(seconds: float, scale: float = 1.0) -> np.ndarray:
        x = rng.normal(0.0, 0.01, (round(seconds * rate_hz) + 64, 3))
        return scale * signal.lfilter(box, 1.0, signal.lfilter(box, 1.0, x, axis=0), axis=0)[64:]

    refused, let_in = [], []
    for _ in range(5):
        v = _Vibration(hz, window_s, 1.0 / rate_hz)
        for w in noise(3.0):
            v.update((float(w[0]), float(w[1]), float(w[2])), False)
            v.add_rest()
        v.set_noise(0.0, 0.0)
        for scale, out in ((1.0, refused), (1.5, let_in)):
            verdicts = []
            for w in noise(20.0, scale):
                v.update((float(w[0]), float(w[1]), float(w[2])), False)
                verdicts.append(v.quiet())
            quiet = float(np.mean(verdicts[round(window_s * 4 * rate_hz) :]))
            out.append(1.0 - quiet if scale == 1.0 else quiet)
    assert np.mean(refused) < 0.02 and max(refused) < 0.06, refused
    assert max(let_in) < 0.02, let_in


@pytest.mark.parametrize("rate_hz", [100, 2000])
def test_the_motion_that_ends_a_rest_is_not_taken_for_its_noise(rate_hz):
    """A motor that starts in the last 0.2 s of the alignment's rest (a 30 Hz vibration
    growing to 20 times the noise's amplitude) is the motion that ends it: the noise and
    its spread are those of the rest before it, not widened for the whole run."""
    from sinsd.nav.navigator import _Vibration

    hz, window_s, dt = 5.0, 0.25, 1.0 / rate_hz
    out = []
    for onset in (False, True):
        rng = np.random.default_rng(11)
        v = _Vibration(hz, window_s, dt)
        n = round(3.0 * rate_hz)
        for k, w in enumerate(rng.normal(0.0, 0.01, (n, 3))):
            t_on = (k - (n - round(0.2 * rate_hz))) * dt
            vib = 0.2 * min(max(t_on / 0.2, 0.0), 1.0) * math.sin(2.0 * math.pi * 30.0 * k * dt)
            v.update((float(w[0]) + (vib if onset else 0.0), float(w[1]), float(w[2])), False)
            v.add_rest()
        v.set_noise(0.0, 0.0)
        out.append((v._noise_ms, v._colour))
    (quiet_ms, quiet_colour), (ms, colour) = out
    assert ms == quiet_ms and colour == quiet_colour


@pytest.mark.parametrize("rate_hz", [100, 2000])
def test_the_vibration_test_says_nothing_until_it_has_settled_after_a_restart(rate_hz):
    """After a gap the high pass starts from the rate as if it had been constant: a
    constant passes nothing, and the test says nothing for two periods of its corner
    and a window; a vibration of three times the tolerated mean square is refused from
    the first verdict on (an average begun from one sample would let it in at times; the
    first verdicts' margin is as wide as their fewer samples leave it)."""
    from sinsd.nav.navigator import _Vibration

    hz, window_s, dt = 5.0, 0.25, 1.0 / rate_hz
    rng = np.random.default_rng(5)
    sigma = 0.01
    v = _Vibration(hz, window_s, dt)
    for w in rng.normal(0.0, sigma, (round(3.0 * rate_hz), 3)):
        v.update((float(w[0]), float(w[1]), float(w[2])), False)
        v.add_rest()
    v.set_noise(0.0, 0.0)
    first_s = 2.0 / hz + window_s
    v.update((0.02, -0.01, 0.03), True)
    verdicts = []
    for _ in range(round(2.0 * rate_hz)):
        v.update((0.02, -0.01, 0.03), False)
        verdicts.append(v.quiet())
        assert v._ms < 1e-20
    assert not any(verdicts[: round(first_s * rate_hz) - 1]) and all(verdicts[-10:])
    # What a 25 Hz vibration adds: twice the tolerance's worth, on top of the noise.
    amp = math.sqrt(4.0 * _vibration_tolerance(v))
    for trial in range(20):
        v.update((0.0, 0.0, 0.0), True)
        t0 = rng.uniform(0.0, 1.0)
        for k in range(round(1.5 * rate_hz)):
            n = rng.normal(0.0, sigma, 3)
            vib = amp * math.sin(2.0 * math.pi * 25.0 * (t0 + k * dt))
            v.update((float(n[0]) + vib, float(n[1]), float(n[2])), False)
            assert not v.quiet(), (trial, k)


@pytest.mark.parametrize("rate_hz", [100, 200, 1000, 2000])
@pytest.mark.parametrize(
    "sway_deg, sway_hz, vibration_deg_s, vibration_hz, swaying_alignment",
    [(0.3, 1.5, 2.0, 25.0, False), (0.5, 1.5, 0.5, 8.0, False), (1.0, 1.5, 0.5, 8.0, True)],
    ids=["robot", "chair", "chair swaying from the start"],
)
def test_a_vehicle_that_sways_where_it_stands_rests_unless_it_vibrates(
    rate_hz, sway_deg, sway_hz, vibration_deg_s, vibration_hz, swaying_alignment
):
    """A stop with a slow sway (a robot's 0.3°, a chair's 0.5°, at 1.5 Hz) begins a
    rest rotating; the same stop with a vibration in the gyro (2 °/s at 25 Hz: a rolling
    wheel, a running motor; 0.5 °/s at 8 Hz, a caster, under a sway of nine times its rate;
    the specific force as still as before) does not, with ``rest_sway_max_hz`` (5, kinds
    wheeled and chair), and does without it: the vibration is all that tells a smooth
    roll from a sway, and the filter's velocity test is left to refuse what passes. A
    chair swaying 1° from the start, through its alignment, holds the same: the test's
    noise is the alignment's rate through the same high pass, which the sway hardly
    reaches (at 100 Hz half the variance of successive differences keeps 0.4 % of its
    mean square, several times the noise)."""

    def push(t):
        a = 0.3 if 4.0 <= t < 5.0 else -0.3 if 5.0 <= t < 6.0 else 0.0
        return np.array([a, 0.0, 0.0])

    rest_s = 0.0 if swaying_alignment else 6.0
    sway = _sine_sway(sway_deg, sway_hz, 16.0 - rest_s, rate_hz)
    share = {}
    for vibrating in (False, True):
        s = synthetic.rotating(rate_hz, rest_s, sway, f_extra_n=push, **NOISE)
        t = (s.t_ns - s.t_ns[0]) * 1e-9
        if vibrating:
            # (from the stop on: at the alignment it would be the rest's noise)
            s.omega_b[:, 0] += (
                (t >= 6.0)
                * math.radians(vibration_deg_s)
                * np.sin(2.0 * math.pi * vibration_hz * t)
            )
        for hz in (5.0, None):
            eskf = EskfParams(
                gravity_m_s2=G, rest_sway_max_rad=math.radians(3.0), rest_sway_max_hz=hz
            )
            nav = Navigator(NavigatorParams(filter="eskf", eskf=eskf, align_max_s=3.0))
            _, flags = synthetic.run(nav, s)
            share[vibrating, hz] = float(np.mean(flags[t > 8.0] & NavFlags.ZUPT > 0))
    assert share[False, 5.0] > 0.8
    assert share[True, 5.0] < 0.2
    assert share[True, None] > 0.8


def _brake(rate_hz: float, excess_weight: float, seed: int) -> float:
    """A push (0.4 m/s², 1 s), a 10 s cruise, the same braking to a stop, with gravity
    the only aid: the velocity error at the stop, m/s."""
    rng = np.random.default_rng(seed)
    f = ErrorStateFilter(EskfParams(gravity_m_s2=G, acc_excess_weight=excess_weight))
    dt, sa, sg = 1.0 / rate_hz, 0.02, 0.003
    f.initialise(
        quat.IDENTITY.copy(),
        np.array([0.0, 0.0, G]),
        np.array([0.0, 0.0, 1.0]),
        np.array([0.0, 1.0, 0.0]),
        np.zeros(3),
        np.full(3, sg**2),
        np.full(3, sa**2),
        dt,
        round(3 * rate_hz),
        50.0,
        math.radians(60.0),
        0.01,
    )
    v, omega, f_b = 0.0, np.zeros(3), np.zeros(3)
    for k in range(round(13.0 * rate_hz)):
        t = (k + 1) * dt
        a = 0.4 if t <= 1.0 else -0.4 if 11.0 < t <= 12.0 else 0.0
        v += a * dt
        omega[:] = rng.normal(0.0, sg, 3)
        f_b[:] = rng.normal(0.0, sa, 3)
        f_b += (a, 0.0, G)
        f.predict(dt, omega, f_b)
        f.update_gravity(dt, False)
    return abs(float(f.v_n[0]) - v)


@pytest.mark.parametrize("rate_hz", [100, 400])
def test_a_braking_is_not_taken_for_tilt(rate_hz):
    """With gravity the only aid, a braking after a cruise turns the specific force as a
    tilt would; its unexplained horizontal acceleration weighs the gravity measurement
    down, so the velocity (through its correlation with tilt) is not dragged off."""
    blind = np.mean([_brake(rate_hz, 0.0, seed) for seed in range(3)])
    seen = np.mean([_brake(rate_hz, 1.0, seed) for seed in range(3)])
    assert blind > 0.1
    assert seen < 0.4 * blind


@pytest.mark.parametrize(("amplitude_m_s2", "hz"), [(0.45, 160.0), (0.25, 36.0)])
def test_a_vibrating_robot_aligns_and_rests_at_a_fast_rate(amplitude_m_s2, hz):
    """A motor's vibration through the whole run at 2 kHz, where the chip's decimation
    filter no longer averages it: it neither restarts the alignment nor hides the stop
    after a push (successive differences cancel a vibration sampled this fast, so the
    detector's rest noise must not be taken from them)."""

    def push(t):
        a = 0.3 if 4.0 <= t < 5.0 else -0.3 if 5.0 <= t < 6.0 else 0.0
        return np.array([a, 0.0, 0.0])

    s = synthetic.rotating(2000, 4.0, [(5.0, [0, 0, 0])], f_extra_n=push, **NOISE)
    t = (s.t_ns - s.t_ns[0]) * 1e-9
    direction = np.array([0.3, -0.4, 0.866])
    s.f_b += amplitude_m_s2 * np.sin(2 * math.pi * hz * t + 0.3)[:, None] * direction
    nav = _eskf(align_max_s=3.0)
    _, flags = synthetic.run(nav, s)
    assert nav.counters.alignment_restarts == 0
    assert np.all(flags[(t > 3.5) & (t < 4.0)] & NavFlags.ALIGNED)
    assert np.mean(flags[t > 7.5] & NavFlags.ZUPT > 0) > 0.9


def test_a_forced_rest_resets_the_velocity_alone():
    """A rest refused for rest_glide_max_s with a quiet gyro is taken against the
    velocity: the velocity becomes zero, attitude, position and biases stay (had it been
    a glide, they would otherwise take its error for theirs)."""
    f = _filter(3)
    f.P[VEL, VEL] = np.eye(3) * 1e-4  # sure of its 1 m/s: every proposal is refused
    f.P[VEL, TH] = 1e-5  # and correlated with the tilt
    f.P[TH, VEL] = 1e-5
    dt = 0.01
    omega = f.b_g.copy()
    before = _clone(f)
    steps = 0
    while f.counters.rest_forced == 0:
        assert steps * dt < f.params.rest_glide_max_s + 1.0
        taken = f.update_rest(omega, dt, rate_quiet=True)
        steps += 1
    assert taken and f.counters.rest_refused == steps  # the forced one is refused first
    assert np.abs(f.v_n).max() < 1e-3
    dx = _error(before, f)
    assert np.abs(dx[TH]).max() < 1e-9
    for block in (POS, BA):
        assert np.abs(dx[block]).max() < 1e-9
    # (The zero angular rate that follows has no innovation here: ω is the bias.)
    assert np.all(np.diag(f.P)[VEL] < 1e-3)


def test_a_glide_broken_into_proposals_is_not_taken_for_a_rest():
    """A robot's cruise the accelerometer cannot see, its rest proposals broken every
    0.5 s by a bump: the velocity's variance grows (tilt) until 0.6 m/s would pass against
    it, but the velocity has not changed since the first proposal, so no rest is taken. A
    braking changes it, and the stop after it is taken."""
    f = _broken_glide(600.0)
    assert 0.6**2 / f.P[3, 3] < f._rest_gate  # the velocity alone no longer refuses it
    assert f.counters.zupt == 0 and f.counters.rest_refused > 0
    dt, omega = 0.01, np.zeros(3)
    brake = np.array([-0.3, 0.0, G])
    for _ in range(200):
        f.predict(dt, omega, brake)
        f.rest_ended(dt)
    for _ in range(100):
        f.predict(dt, omega, np.array([0.0, 0.0, G]))
        f.update_rest(omega, dt, rate_quiet=True)
    assert f.counters.zupt > 50
    assert np.abs(f.v_n).max() < 0.01


def test_a_glide_is_held_no_longer_than_the_vehicle_glides():
    """The same cruise for a vehicle that glides 5 s at most (a pushed chair): past
    that, the rest is tested against the velocity's present variance, and taken."""
    assert _broken_glide(5.0).counters.zupt > 0


def _still_filter(dt: float, v_m_s: float, sigma_m_s: float, **params) -> ErrorStateFilter:
    """A level, still filter for steps of ``dt`` whose velocity reads ``v_m_s`` east,
    known to ``sigma_m_s`` east and to a sixth of it north and up; ``params`` set
    EskfParams."""
    f = ErrorStateFilter(EskfParams(**params))
    f.initialise(
        quat.IDENTITY.copy(), np.array([0.0, 0.0, G]), np.array([0.0, 0.0, 1.0]),
        np.array([0.0, 1.0, 0.0]), np.zeros(3), np.full(3, 1e-6), np.full(3, 1e-4),
        dt, 200, 50.0, math.radians(60.0), 0.01,
    )  # fmt: skip
    f.v_n[:] = (v_m_s, 0.0, 0.0)
    f.P[VEL, VEL] = np.diag([1.0, 1.0 / 36.0, 1.0 / 36.0]) * sigma_m_s**2
    return f


def _speed_after_rest(dt: float, t_s: float, **params) -> float:
    f = _still_filter(dt, 0.2, 0.3, **params)
    for _ in range(round(t_s / dt)):
        assert f.update_rest(np.zeros(3), dt, rate_quiet=False)
    return float(np.linalg.norm(f.v_n))


def test_a_rest_grows_to_its_worth_over_rest_onset_s():
    """A rest taken at 0.2 m/s east, the velocity known to 0.3 m/s there (and better
    across): after 10 and 20 ms the speed is what a static velocity keeps of information
    that arrives at the rate 1/(A + B e^(−t/τ)) (A the rest's own, B from that axis's
    variance, τ = rest_onset_s; integrated here by quadrature), the same at filter steps
    of 0.5, 5 and 10 ms, and (τ = 1 ms) in one step of 30 τ; a rest worth its whole at
    once would have left a thousandth."""
    p = EskfParams()
    a = 2.0 * p.rest_tau_s * p.zupt_sigma_m_s**2
    cases = [(p.rest_onset_s, 0.01, (0.0005, 0.005, 0.01)), (p.rest_onset_s, 0.02, (0.005, 0.01))]
    for tau, t_s, steps in [*cases, (0.001, 0.03, (0.03, 0.005))]:
        t = np.linspace(0.0, t_s, 200001)
        info = np.trapezoid(1.0 / (a + 2.0 * tau * 0.3**2 * np.exp(-t / tau)), t)
        expected = 0.2 / (1.0 + 0.3**2 * info)  # v·P⁻¹/(P⁻¹ + I)
        for dt in steps:
            got = _speed_after_rest(dt, t_s, rest_onset_s=tau)
            assert got == pytest.approx(expected, rel=1e-3)
    assert _speed_after_rest(0.005, 0.01) > 0.04
    assert _speed_after_rest(0.005, 0.2) < 1e-3


def test_a_rest_survives_a_broken_velocity_variance():
    """A velocity variance gone negative (rounding) where a rest begins, or a step of
    minutes: the rest is taken and the velocity stays finite."""
    for var, dt in ((-1e-3, 0.005), (0.09, 600.0)):
        f = _still_filter(dt, 0.2, 0.3)
        f.P[3, 3] = var
        assert f.update_rest(np.zeros(3), dt, rate_quiet=False)
        assert np.isfinite(f.v_n).all()


def test_a_rest_after_motion_or_a_refusal_grows_anew():
    """A rest taken for 50 ms, then motion (or a proposal the filter refuses), then a
    rest again at 0.2 m/s known to 0.3 m/s: its first 5 ms move the velocity as a
    first rest's would, not as a rest already grown to its worth."""
    dt, omega = 0.005, np.zeros(3)
    fresh = _speed_after_rest(dt, dt)
    for between in ("motion", "refusal"):
        f = _still_filter(dt, 0.2, 0.3)
        for _ in range(10):
            assert f.update_rest(omega, dt, rate_quiet=False)
        if between == "motion":
            f.rest_ended(dt)
        else:
            f.v_n[:] = (3.0, 0.0, 0.0)
            f.P[VEL, VEL] = np.eye(3) * 1e-4
            assert not f.update_rest(omega, dt, rate_quiet=False)
        f.v_n[:] = (0.2, 0.0, 0.0)
        f.P[VEL, :] = f.P[:, VEL] = 0.0
        f.P[VEL, VEL] = np.eye(3) * 0.3**2
        assert f.update_rest(omega, dt, rate_quiet=False)
        assert float(np.linalg.norm(f.v_n)) == pytest.approx(fresh, rel=1e-3), between


def _level_filter(dt: float, f_var: float, **params) -> ErrorStateFilter:
    """A level, still filter for samples of ``dt`` whose specific force has the
    per-sample variance ``f_var`` (m²/s⁴), its covariance zeroed."""
    f = ErrorStateFilter(EskfParams(**params))
    f.initialise(
        quat.IDENTITY.copy(), np.array([0.0, 0.0, G]), np.array([0.0, 0.0, 1.0]),
        np.array([0.0, 1.0, 0.0]), np.zeros(3), np.full(3, 1e-12), np.full(3, f_var),
        dt, 200, 50.0, math.radians(60.0), 0.01,
    )  # fmt: skip
    f.P.fill(0.0)
    return f


def test_a_rest_refused_for_an_acceleration_that_lasts_is_taken_after_rest_acc_max_s():
    """A device standing still whose filter is tilted by 0.3° and believes its tilt to
    0.01° (its velocity to 0.1 m/s): after the detector's 0.5 s window, the low-passed
    linear acceleration (g·0.3°, 0.05 m/s²) refuses each rest it proposes. Unset,
    rest_acc_max_s leaves the 2 s of proposals without a rest, and so does a gyro that
    is not quiet; at 0.5 s (the hand-held preset) the rest is taken once the refusals
    have lasted that long, and the velocity is held where the tilt error drives it to
    0.1 m/s without it."""
    out = {}
    for max_s, quiet in ((None, True), (0.5, False), (0.5, True)):
        dt = 0.005
        f = _level_filter(dt, 1e-4, rest_acc_max_s=max_s)
        f.q_nb[:] = quat.exp_scalar(math.radians(0.3), 0.0, 0.0)
        f.P[TH, TH] = np.eye(3) * math.radians(0.01) ** 2
        f.P[VEL, VEL] = np.eye(3) * 0.1**2
        f_b, omega = np.array([0.0, 0.0, G]), np.zeros(3)
        first_s = None
        for _ in range(round(0.5 / dt)):
            f.predict(dt, omega, f_b)
        for k in range(round(2.0 / dt)):
            f.predict(dt, omega, f_b)
            if f.update_rest(omega, dt, rate_quiet=quiet) and first_s is None:
                first_s = (k + 1) * dt
        out[max_s, quiet] = (f.counters, first_s, float(np.linalg.norm(f.v_n)))
    (unset, _, speed_unset), (loud, _, _) = out[None, True], out[0.5, False]
    assert unset.zupt == 0 and unset.rest_accelerating > 0 and speed_unset > 0.08
    assert loud.zupt == 0 and loud.rest_acc_taken == 0
    taken, first_s, speed = out[0.5, True]
    assert taken.rest_acc_taken > 0 and first_s == pytest.approx(0.5, abs=0.011)
    assert speed < 0.02


def _broken_glide(glide_max_s: float) -> ErrorStateFilter:
    """20 s of a 0.6 m/s cruise, level, tilt known to 0.5°, no aid but rest proposals
    that a bump breaks every 0.5 s."""
    f = ErrorStateFilter(EskfParams(rest_glide_max_s=glide_max_s))
    up, north = np.array([0.0, 0.0, 1.0]), np.array([0.0, 1.0, 0.0])
    f_b = np.array([0.0, 0.0, G])
    dt, omega = 0.01, np.zeros(3)
    f.initialise(
        quat.IDENTITY.copy(), f_b, up, north, omega, np.full(3, 1e-6), np.full(3, 1e-4),
        dt, 200, 50.0, math.radians(60.0), 0.01,
    )  # fmt: skip
    f.v_n[:] = (0.6, 0.0, 0.0)
    f.P[TH, TH] = np.eye(3) * math.radians(0.5) ** 2
    for k in range(2000):
        f.predict(dt, omega, f_b)
        if k % 50 < 45:
            f.update_rest(omega, dt, rate_quiet=True)
        else:
            f.rest_ended(dt)
    return f


def _tilt_after(acc_excess_max_s: float) -> float:
    """A moving vehicle's filter 1° off in tilt but sure of it to 0.05° (as after a false
    rest), gravity its only aid: the tilt error after 20 s, rad."""
    f = ErrorStateFilter(
        EskfParams(gravity_m_s2=G, acc_excess_weight=1.0, acc_excess_max_s=acc_excess_max_s)
    )
    dt = 0.01
    f.initialise(
        quat.IDENTITY.copy(), np.array([0.0, 0.0, G]), np.array([0.0, 0.0, 1.0]),
        np.array([0.0, 1.0, 0.0]), np.zeros(3), np.full(3, 1e-8), np.full(3, 1e-6),
        dt, 200, 50.0, math.radians(60.0), 0.01,
    )  # fmt: skip
    f.P[TH, TH] = np.eye(3) * math.radians(0.05) ** 2
    tilt = math.radians(1.0)
    up_b = np.array([math.sin(tilt), 0.0, math.cos(tilt)])  # the body leans about y
    for _ in range(2000):
        f.predict(dt, np.zeros(3), G * up_b)
        f.update_gravity(dt, False)
    up_est_b = quat.rotate(quat.conj(f.q_nb), np.array([0.0, 0.0, 1.0]))
    return math.acos(min(1.0, float(up_est_b @ up_b)))


def test_a_lasting_excess_fades_so_the_gravity_corrects_the_tilt():
    """A tilt error beyond its variance looks, to the excess term, like a lasting
    horizontal acceleration, and keeps the gravity away from it (on a development chair
    the filter diverged by a kilometre so). An excess that lasts beyond acc_excess_max_s
    fades out, and the gravity corrects the tilt."""
    assert _tilt_after(1e9) > math.radians(0.5)
    assert _tilt_after(5.0) < 0.5 * _tilt_after(1e9)


def test_a_filter_interval_propagates_the_covariance_of_its_samples():
    """Ten 2 kHz samples integrated, then one propagation over their 5 ms, against ten
    propagations: the same nominal state exactly, and the covariance within what the
    interval's first-order transition leaves (a small part of what was added)."""
    # Initialised for a 5 ms nominal period: a 50 ms step is ten samples.
    a = _filter(4, update_period_s=0.05)
    b = _clone(a)
    P0 = a.P.copy()
    dt = 0.0005
    for k in range(10):
        w = np.array([0.4, -0.2 + 0.02 * k, 0.9])
        f = np.array([0.8, -0.4, G + 0.2 * math.sin(k)])
        a.predict(dt, w, f)
        b.integrate(dt, w, f)
        assert b.due() == (k == 9)
    assert b.propagate() == pytest.approx(10 * dt)  # the time integrated, not the nominal
    assert b.propagate() == 0.0  # nothing left to propagate
    np.testing.assert_array_equal(b.q_nb, a.q_nb)
    np.testing.assert_array_equal(b.v_n, a.v_n)
    np.testing.assert_array_equal(b.p_n, a.p_n)
    grown = np.abs(a.P - P0).max()
    assert grown > 0
    np.testing.assert_allclose(b.P, a.P, atol=0.02 * grown)


@pytest.mark.parametrize("rate_hz", [400.0, 2000.0])
def test_between_filter_steps_the_strapdown_runs_and_the_flags_hold(rate_hz):
    """Above 1 / update_period_s the navigator propagates and measures once an interval;
    the samples between carry the strapdown's state and the last step's flags."""
    s = synthetic.rotating(rate_hz, 4.0, [(3.0, [0.0, 0.0, 0.5])], seed=1)
    params = NavigatorParams(align_max_s=3.0)
    params = dataclasses.replace(
        params, eskf=dataclasses.replace(params.eskf, update_period_s=0.005)
    )
    nav = Navigator(params)
    props = []
    orig = nav.ins.propagate

    def counting():
        props.append(nav.ins.pending()[0])
        return orig()

    nav.ins.propagate = counting
    q, flags, stepped = [], [], []
    for k in range(len(s.t_ns)):
        nav.push_mag(synthetic.mag_sample(s, k))
        n = len(props)
        sol = nav.step_imu(synthetic.imu_sample(s, k))
        if sol.flags & NavFlags.ALIGNED:
            q.append(sol.q_nb.copy())
            flags.append(int(sol.flags))
            stepped.append(len(props) > n)
    period = nav.params.eskf.update_period_s
    assert props, "the filter never stepped"
    assert np.allclose(props[1:], period, rtol=0.01)
    # Between steps the flags are the last step's, and the attitude moves on with the
    # strapdown at every sample (0.5 rad/s turns it 0.07° a sample at 400 Hz, 0.014° at
    # 2 kHz), following the truth, not only at the filter steps.
    between = [i for i in range(1, len(flags)) if not stepped[i]]
    assert between and all(flags[i] == flags[i - 1] for i in between)
    q = np.array(q)
    turned = synthetic.angle_deg(q[1:], q[:-1])
    assert turned[-int(rate_hz) :].min() > 0.5 * np.degrees(0.5 / rate_hz)
    err = synthetic.angle_deg(q, s.q_nb[-len(q) :])
    assert err.max() < 1.0


@pytest.mark.parametrize(("update_period_s", "samples"), [(0.0005, 1), (0.005, 10)])
def test_filter_steps_are_counted_in_samples_whatever_the_stamps_jitter(update_period_s, samples):
    """At 2 kHz with 5 % of the stamps 200 µs early, a filter step comes every
    update_period_s worth of nominal periods: jitter never merges two samples into one
    step, nor splits one."""
    s = synthetic.rotating(2000.0, 4.0, [(1.0, [0.0, 0.0, 0.5])], seed=2)
    rng = np.random.default_rng(0)
    jitter = np.where(rng.random(len(s.t_ns)) < 0.05, -200_000, 0)
    s.t_ns = s.t_ns + jitter
    params = NavigatorParams(align_max_s=3.0)
    params = dataclasses.replace(
        params, eskf=dataclasses.replace(params.eskf, update_period_s=update_period_s)
    )
    nav = Navigator(params)
    props = []
    orig = nav.ins.propagate
    nav.ins.propagate = lambda: props.append(nav.ins.pending()[1]) or orig()
    aligned = 0
    for k in range(len(s.t_ns)):
        aligned += bool(nav.step_imu(synthetic.imu_sample(s, k)).flags & NavFlags.ALIGNED)
    assert aligned > 1000
    assert set(props[1:]) == {samples}
    assert len(props) >= aligned // samples - 1


def _reference_strapdown(f: ErrorStateFilter, dt: float, w_m: np.ndarray, f_m: np.ndarray):
    """One sample of the nominal-state equations, in whole-array numpy from scipy's
    rotations (the oracle of the filter's scalar integration): returns q, v, p, a_lp and
    the dynamics term after the sample."""
    p = f.params
    w = w_m - f.b_g
    fm = np.array(f_m, dtype=float)
    if p.imu_internal_rate_hz is not None and dt > 1.0 / p.imu_internal_rate_hz:
        fm = fm - 0.5 * (dt - 1.0 / p.imu_internal_rate_hz) * np.cross(w, fm)
    fb = fm - f.b_a
    r = Rotation.from_quat(f.q_nb, scalar_first=True) * Rotation.from_rotvec(w * dt)
    q = r.as_quat(scalar_first=True)
    q = q if np.dot(q, f.q_nb) >= 0 else -q
    a = r.apply(fb) - f.u_n
    v = f.v_n + 0.5 * dt * (f.a_n + a)
    pos = f.p_n + 0.5 * dt * (f.v_n + v)
    alpha = min(dt / p.rest_acc_tau_s, 1.0)
    a_lp = f._a_lp + alpha * (a - f._a_lp)
    dn = np.linalg.norm(fb) - f.g
    lp = min(dt / p.acc_dyn_tau_s, 1.0)
    dyn2 = f._dyn2 + lp * (p.acc_dyn_weight * dn * dn - f._dyn2)
    if p.acc_excess_weight > 0.0:
        # The horizontal part of a_lp beyond what tilt, bias and noise variances explain.
        up, P = f.up_n, f.P
        horizontal = np.eye(3) - np.outer(up, up)
        expected = (
            f.g**2 * np.trace(horizontal @ P[TH, TH])
            + np.trace(horizontal @ P[BA, BA])
            + 2.0 * f._r_acc * alpha / (2.0 - alpha)
        )
        excess = a_lp @ horizontal @ a_lp - expected
        lasted = f._excess_s + dt if excess > 0.0 else 0.0
        excess *= p.acc_excess_weight * (1.0 - lasted / p.acc_excess_max_s)
        dyn2 = max(dyn2, excess)
    return q, v, pos, a_lp, dyn2


def _kernel_or_skip(kernel: str) -> str:
    """Skipped without numba; where numba is installed, kernels that do not compile fail."""
    if kernel == "numba" and kernels.compiled()[0] is None:
        if importlib.util.find_spec("numba") is not None:
            pytest.fail(kernels.compiled()[1])
        pytest.skip(kernels.compiled()[1])
    return kernel


@pytest.mark.parametrize("kernel", ["python", "numba"])
@pytest.mark.parametrize(
    ("dt", "internal_hz", "excess"),
    [(0.0005, 2000.0, 0.0), (0.01, 2000.0, 0.0), (0.005, None, 0.0), (0.005, 2000.0, 1.0)],
)
def test_the_scalar_integration_is_the_strapdown_equations(dt, internal_hz, excess, kernel):
    """Random rates (up to 5 rad/s) and specific forces, one sample at a time: the
    filter's hand-unrolled integration, in Python floats and compiled, against the same
    equations in numpy and scipy (with a vehicle's horizontal excess too, its variances
    taken from P)."""
    kernel = _kernel_or_skip(kernel)
    f = _filter(5, imu_internal_rate_hz=internal_hz, acc_excess_weight=excess, kernel=kernel)
    rng = np.random.default_rng(1)
    for _ in range(200):
        w = rng.normal(0.0, 2.0, 3)
        fm = f.u_n @ quat.to_dcm(f.q_nb) + rng.normal(0.0, 1.0, 3)
        f._sync()  # the reference reads the low-passes' state
        want = _reference_strapdown(f, dt, w, fm)
        f.integrate(dt, w, fm)
        f._sync()
        for got, ref in zip((f.q_nb, f.v_n, f.p_n, f._a_lp, f._dyn2), want, strict=True):
            np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12)
        if f.due():
            f.propagate()


def test_a_rest_is_worth_the_same_per_second_at_any_filter_step():
    """Zero velocity and zero rate for 0.2 s, in steps of 0.5 ms or of 5 ms: what they
    teach the velocity and the gyro bias depends on the rest's duration, not on how
    often the filter steps (each step is worth its share of the rest's correlation
    time)."""
    after = {}
    for dt in (0.0005, 0.005):
        f = _filter(6)
        f.v_n[:] = 0.0
        f.P[VEL, :] = f.P[:, VEL] = 0.0
        f.P[VEL, VEL] = np.eye(3) * 0.01
        omega = f.b_g.copy()
        for _ in range(round(0.2 / dt)):
            assert f.update_rest(omega, dt, rate_quiet=True)
        after[dt] = (np.diag(f.P)[VEL].mean(), np.diag(f.P)[BG].mean())
    (v_fast, bg_fast), (v_slow, bg_slow) = after[0.0005], after[0.005]
    assert v_fast < 0.01 * 0.01  # the rest taught the velocity
    assert v_fast == pytest.approx(v_slow, rel=0.05)
    assert bg_fast == pytest.approx(bg_slow, rel=0.05)


def test_an_injection_moves_the_low_passed_acceleration_as_the_corrected_state_would():
    """With a low-pass that follows at once (rest_acc_tau_s below the sample period), the
    low-passed acceleration after a sample is C f̂ − u_n; corrected by a small δθ and δb_a,
    it must equal that expression recomputed from the corrected attitude and bias (to
    first order in the correction)."""
    f = _filter(7, rest_acc_tau_s=1e-4)
    w = np.array([0.3, -0.2, 0.5])
    f_m = f.u_n @ quat.to_dcm(f.q_nb) + np.array([0.4, -0.3, 0.2])
    f.integrate(0.005, w, f_m)
    f.propagate()
    dx = np.zeros(N_ERR)
    dx[TH] = [2e-4, -1e-4, 3e-4]
    dx[BA] = [1e-3, -2e-3, 5e-4]
    f._inject(dx)
    # The sample's specific force as integrated, turned to its end (imu_internal_rate_hz).
    f_end = f._f_m
    want = quat.to_dcm(f.q_nb) @ (f_end - f.b_a) - f.u_n
    np.testing.assert_allclose(f._a_lp, want, atol=1e-6)


def test_a_gentle_start_swallowed_by_a_rest_leaves_the_gyro_bias_alone():
    """Development seed 161 (a chair at 100 Hz): the first push's acceleration grows from
    zero at 0.015 m/s³, and the stationary detector sees it only after a second, while
    the rest's zero velocity, zero rate and gravity go on. Its specific force turns off
    the vertical meanwhile as if the chair tilted at 0.09 °/s, which the gyro denies: the
    gyro bias must not take it (it took 0.05 °/s when the rest's gravity could teach it,
    and tilted the filter at that rate for the two minutes the chair then moved)."""
    from sinsd import config
    from sinsd.pipeline import NullSink, Pipeline
    from sinsd.sim.family import DEV_SEEDS, draw, render

    assert 161 in DEV_SEEDS
    spec = draw(161)
    run = render(spec)
    assert spec.kind == "chair" and spec.imu_rate_hz == 100.0
    soft, hard = spec.mag_errors.ideal_calibration()
    params = dataclasses.replace(
        config.override(config.load(None), "vehicle.kind", "chair").navigation,
        C_bs_imu=np.array(spec.C_bs_imu),
        C_bs_mag=np.array(spec.C_bs_mag),
        mag_hard_iron_uT=hard,
        mag_soft_iron=soft,
    )
    nav = Navigator(params)
    end = int(np.searchsorted(run.t_s, 30.0))
    pipe = Pipeline(nav, NullSink(), imu_period_s=0.01)
    n = 0
    for x in run.samples():
        if isinstance(x, ImuSample):
            pipe.imu(x)
            n += 1
            if n >= end:
                break
        else:
            pipe.mag(x)
    true_b = np.array(spec.C_bs_imu) @ run.gyro_bias_s_rad_s[n - 1]
    err_deg_s = np.degrees(nav.ins.b_g - true_b)
    assert np.max(np.abs(err_deg_s[:2])) < 0.025


def test_the_compiled_strapdown_navigates_as_the_float_one():
    """The navigator with the numba kernel and with Python floats, the same turning run
    at 400 Hz (eight samples a filter step): the same solution at every sample, to
    rounding (the kernel's sin/cos may differ from libm's in the last bit)."""
    _kernel_or_skip("numba")
    s = synthetic.rotating(400.0, 6.0, [(3.0, [0.2, -0.1, 0.5])], seed=4)
    out = {}
    for kernel in ("python", "numba"):
        params = NavigatorParams(align_max_s=3.0)
        params = dataclasses.replace(params, eskf=dataclasses.replace(params.eskf, kernel=kernel))
        nav = Navigator(params)
        assert (nav.ins._kernel is None) == (kernel == "python")
        rows = []
        for k in range(len(s.t_ns)):
            nav.push_mag(synthetic.mag_sample(s, k))
            sol = nav.step_imu(synthetic.imu_sample(s, k))
            rows.append((*sol.q_nb, *sol.v_n_m_s, *sol.p_n_m, *sol.p_var_m2, int(sol.flags)))
        out[kernel] = np.array(rows)
    aligned = (out["python"][:, -1].astype(int) & int(NavFlags.ALIGNED)) > 0
    assert aligned.sum() > 1000
    np.testing.assert_array_equal(out["numba"][:, -1], out["python"][:, -1])
    np.testing.assert_allclose(out["numba"][:, :-1], out["python"][:, :-1], rtol=1e-9, atol=1e-12)


def test_a_kernel_asked_for_that_cannot_run_is_a_clear_error(monkeypatch, tmp_path):
    """kernel = "numba" where numba cannot run is a configuration error naming the key and
    why (the daemon exits 2 on it, not into a restart loop); auto falls back to floats."""
    from sinsd import config

    monkeypatch.setattr(kernels, "compiled", lambda: (None, "numba is not installed"))
    with pytest.raises(ParamError, match="kernel: 'numba' cannot run here: numba is not"):
        EskfParams(kernel="numba")
    cfg = tmp_path / "sinsd.toml"
    cfg.write_text('[eskf]\nkernel = "numba"\n', encoding="utf-8")
    with pytest.raises(config.ConfigError, match=r"eskf\.kernel: 'numba' cannot run here"):
        config.load(cfg)
    f = ErrorStateFilter(EskfParams(kernel="auto"))
    assert f._kernel is None and f.compiled is None


def test_the_article_filter_leaves_the_kernels_alone(monkeypatch):
    def never():
        raise AssertionError("kernels asked for")

    monkeypatch.setattr(kernels, "compiled", never)
    nav = Navigator(NavigatorParams(filter="article"))
    assert nav.ins.compiled is None


@pytest.mark.parametrize("m", [1, 2, 3])
@pytest.mark.parametrize("consider", ["none", "ba", "bg"])
@pytest.mark.parametrize("gated", [False, True])
def test_the_compiled_update_is_the_numpy_one(m, consider, gated):
    """One Kalman update and injection with a random m-dimensional measurement, through
    numba and through numpy: the same state, covariance and verdict (an innovation
    made large enough for the gate to down-weight it when ``gated``)."""
    _kernel_or_skip("numba")
    blocks = {"none": (), "ba": (BA,), "bg": (BG,)}[consider]
    rng = np.random.default_rng(m)
    fs = {k: _filter(8, kernel=k) for k in ("python", "numba")}
    H = rng.normal(0.0, 1.0, (m, N_ERR))
    y = rng.normal(0.0, 30.0 if gated else 0.01, m)
    R = np.diag(rng.uniform(0.5, 2.0, m)) * 1e-4
    out = {}
    for k, f in fs.items():
        f._Cf[:] = (0.3, -0.2, 9.8)
        u = _Meas(m)
        u.H[:], u.y[:], u.R[:] = H, y, R
        full = f._update(u, chi2_quantile(0.999, m), blocks)
        out[k] = (full, f.q_nb.copy(), f._x.copy(), f.P.copy(), f._C.copy(), u.R.copy())
    assert out["numba"][0] == out["python"][0] == (not gated)
    for got, want in zip(out["numba"][1:], out["python"][1:], strict=True):
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-15)
    if blocks:
        np.testing.assert_array_equal(
            fs["numba"].P[blocks[0], blocks[0]], _filter(8).P[blocks[0], blocks[0]]
        )


def test_the_compiled_propagation_is_the_numpy_one():
    """Covariance propagation over 5 ms from a filled-in P, moving and turning: Φ and
    Φ P Φᵀ + Q through numba and through numpy."""
    _kernel_or_skip("numba")
    out = {}
    for k in ("python", "numba"):
        f = _filter(9, kernel=k)
        f.omega_b[:] = (0.3, -0.2, 1.1)
        f.a_n[:] = (0.5, 0.1, -0.2)
        f._propagate(0.005, np.array([0.4, -0.3, 9.7]))
        out[k] = (f._Phi.copy(), f.P.copy())
    np.testing.assert_allclose(out["numba"][0], out["python"][0], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(out["numba"][1], out["python"][1], rtol=1e-9, atol=1e-15)


def _turned_field(
    turn_deg: float,
    t0_s: float,
    t1_s: float,
    relearn_s: float = 20.0,
    mag_gap_s: tuple[float, float] | None = None,
    **eskf,
):
    """A body turning about up now and then while the field's direction turns by
    ``turn_deg`` about up from ``t0_s`` to ``t1_s`` (a magnet nearby: norm and dip
    unchanged, so only its heading can tell); no field samples within ``mag_gap_s``.
    Heading error (°, about up, wrapped) per sample of the eskf, and its counters."""
    turned = Rotation.from_rotvec([0.0, 0.0, math.radians(turn_deg)]).apply(synthetic.M_N_UT)

    def extra(t: float) -> np.ndarray:
        ramp = min(max((t - t0_s) / 0.5, 0.0), 1.0) * min(max((t1_s - t) / 0.5, 0.0), 1.0)
        return ramp * (turned - synthetic.M_N_UT)

    seg = [(4.0, [0, 0, 0.4]), (6.0, [0, 0, 0]), (4.0, [0, 0, -0.4]), (6.0, [0, 0, 0])] * 4
    s = synthetic.rotating(200, 3.0, seg, m_extra_n=extra, **NOISE)
    params = EskfParams(gravity_m_s2=G, mag_relearn_s=relearn_s, **eskf)
    nav = Navigator(NavigatorParams(filter="eskf", eskf=params))
    q = np.zeros((len(s.t_ns), 4))
    for k in range(len(s.t_ns)):
        t = k / 200.0
        if mag_gap_s is None or not mag_gap_s[0] <= t < mag_gap_s[1]:
            nav.push_mag(synthetic.mag_sample(s, k))
        q[k] = nav.step_imu(synthetic.imu_sample(s, k)).q_nb
    e = (
        Rotation.from_quat(q, scalar_first=True)
        * Rotation.from_quat(s.q_nb, scalar_first=True).inv()
    )
    return np.degrees(e.as_rotvec()[:, 2]), nav.ins.counters


def test_a_field_turned_by_a_magnet_does_not_turn_the_heading():
    """Norm and dip pass, the direction does not: the gyro's heading, known to a fraction
    of a degree, contradicts a field turned 30° for 12 s, which is not used (tested against
    the field's own heading spread, not the per-sample share the update gives it, which
    would let it turn the heading all the way)."""
    err, c = _turned_field(30.0, 20.0, 32.0)
    k0, k1 = 20 * 200, 40 * 200
    assert np.abs(err[k0:k1]).max() < 4.0
    assert np.abs(err[-200:]).max() < 1.0
    assert c.mag_misdirected > 0.8 * 12 * 200
    assert c.mag_heading_relearned == 0


@pytest.mark.parametrize("turn_deg", [30.0, 180.0])
def test_a_field_turned_for_good_is_believed_after_the_relearning_time(turn_deg):
    """A turn that lasts (a heading learnt in a disturbed field, a mounting that moved)
    is believed over the gyro once it has held ``mag_relearn_s``: then the heading
    follows the field within seconds. Half a turn too (the offset is an angle)."""
    err, c = _turned_field(turn_deg, 20.0, 1e9, relearn_s=10.0)
    assert np.abs(err[25 * 200 : 30 * 200]).max() < 4.0  # held at first
    assert c.mag_heading_relearned >= 1
    follows = np.abs(np.remainder(np.abs(err[34 * 200 :]) - turn_deg + 180.0, 360.0) - 180.0)
    assert follows.max() < 2.0  # the field's way


def test_a_gap_in_the_field_is_not_a_disturbance_that_held():
    """Samples missing for longer than the relearning time (a magnetometer that stopped)
    do not count as the disturbance holding: the first sample after the gap is not
    believed on its own."""
    err, c = _turned_field(30.0, 20.0, 1e9, relearn_s=10.0, mag_gap_s=(21.5, 45.0))
    assert np.abs(err[45 * 200 : 52 * 200]).max() < 4.0
    assert c.mag_heading_relearned >= 1
    assert np.abs(np.abs(err[-200:]) - 30.0).max() < 2.0


@pytest.mark.parametrize("mag_tilt", [True, False])
def test_a_misdirected_field_and_its_relearning_create_no_arrays(mag_tilt):
    turned = Rotation.from_rotvec([0.0, 0.0, math.radians(30.0)]).apply(synthetic.M_N_UT)

    def extra(t: float) -> np.ndarray:
        return min(max((t - 8.0) / 0.5, 0.0), 1.0) * (turned - synthetic.M_N_UT)

    s = synthetic.rotating(200, 3.0, [(4.0, [0, 0, 0.4]), (6.0, [0, 0, 0])] * 2,
                           m_extra_n=extra, **NOISE)  # fmt: skip
    params = EskfParams(gravity_m_s2=G, mag_relearn_s=3.0, mag_tilt=mag_tilt)
    nav = Navigator(NavigatorParams(filter="eskf", eskf=params))
    assert _arrays_created(nav, s, 1200, len(s.t_ns), mag_every=1) == 0
    assert nav.ins.counters.mag_misdirected > 0
    assert nav.ins.counters.mag_heading_relearned >= 1


def _push_from_rest(
    rate_hz: float, push_m_s2: float, seed: int, duration_s: float = 7.0, tilt_deg: float = 1.0
) -> tuple[ErrorStateFilter, float]:
    """A level filter at rest after a motion (tilt known to ``tilt_deg``), a rest
    proposed at every step: after 2 s a push along x begins gently, its acceleration
    rising to ``push_m_s2`` over 2 s (the detector, blind to it, goes on proposing).
    Returns the filter and the x velocity's error at the end, m/s."""
    rng = np.random.default_rng(seed)
    dt, acc_sigma, gyro_sigma = 1.0 / rate_hz, 0.02, 0.002
    f = ErrorStateFilter(EskfParams(gravity_m_s2=G))
    f_b = np.array([0.0, 0.0, G])
    f.initialise(
        quat.IDENTITY.copy(), f_b, np.array([0.0, 0.0, 1.0]), np.array([0.0, 1.0, 0.0]),
        np.zeros(3), np.full(3, gyro_sigma**2), np.full(3, acc_sigma**2), dt, 400,
        50.0, math.radians(60.0), 0.01,
    )  # fmt: skip
    f.P[TH, TH] = np.eye(3) * math.radians(tilt_deg) ** 2
    v_true = 0.0
    for k in range(round(duration_s * rate_hz)):
        t = k * dt
        a = push_m_s2 * min(max(0.5 * (t - 2.0), 0.0), 1.0)
        v_true += a * dt
        omega = rng.normal(0.0, gyro_sigma, 3)
        f.predict(dt, omega, f_b + np.array([a, 0.0, 0.0]) + rng.normal(0.0, acc_sigma, 3))
        f.update_rest(omega, dt, rate_quiet=True)
    return f, float(f.v_n[0]) - v_true


@pytest.mark.parametrize("rate_hz", [100.0, 400.0])
def test_a_push_begun_gently_from_a_rest_is_not_taken_into_tilt_and_bias(rate_hz, monkeypatch):
    """The rest's own corrections follow a push whose acceleration rises slowly (each
    step's velocity innovation small, tilt and bias turning to explain it), so the test
    of the acceleration against the present state sees it late. Against the specific
    force the gyro carried from the rest's start it is a change, seen sooner: over eight
    runs the velocity's error at the end (of the push's 0.2 m/s) is under 0.8 of the
    same filter's without the change test (0.033 against 0.059 m/s at 100 Hz, 0.020
    against 0.028 at 400 Hz)."""
    seeds = range(8)
    runs = [_push_from_rest(rate_hz, 0.05, seed) for seed in seeds]
    assert all(f.counters.rest_acc_changed > 0 for f, _ in runs)
    with_test = np.mean([abs(v) for _, v in runs])
    monkeypatch.setattr(ErrorStateFilter, "_hold_step", lambda self, dt_s: False)
    without = np.mean([abs(_push_from_rest(rate_hz, 0.05, seed)[1]) for seed in seeds])
    assert with_test < 0.8 * without, (with_test, without)


@pytest.mark.parametrize("rate_hz", [100.0, 400.0])
def test_the_change_test_passes_a_rest(rate_hz):
    """The same rest without the push: the change test refuses under 2 % of the steps
    (its level, rest_probability, is 1 %; the statistic is correlated from step to step,
    so its alarms come in runs), and the velocity stays at zero."""
    for seed in range(3):
        f, v_err = _push_from_rest(rate_hz, 0.0, seed, duration_s=20.0, tilt_deg=0.3)
        steps = round(20.0 * rate_hz)
        assert f.counters.rest_acc_changed < 0.02 * steps
        assert f.counters.zupt > 0.95 * steps
        assert abs(v_err) < 0.01


@pytest.mark.parametrize("rate_hz", [100.0, 2000.0])
def test_a_rest_begun_in_a_brakings_tail_is_no_change(rate_hz):
    """A rest whose low pass still holds a braking (1 m/s² along x) when it begins: its
    samples are gravity alone from the start, so the low pass restarted there and the
    samples' mean agree (noise-free), however far the low pass has yet to fall. The mean
    reconstructed from the low pass must carry the trapezoid's half sample: without it
    41 of this rest's 300 steps at 100 Hz were called changed (at 2 kHz the half sample
    is within the test's noise)."""
    dt = 1.0 / rate_hz
    f = ErrorStateFilter(EskfParams(gravity_m_s2=G))
    f_b = np.array([0.0, 0.0, G])
    f.initialise(
        quat.IDENTITY.copy(), f_b, np.array([0.0, 0.0, 1.0]), np.array([0.0, 1.0, 0.0]),
        np.zeros(3), np.full(3, 1e-6), np.full(3, 0.02**2), dt, 400,
        50.0, math.radians(60.0), 0.01,
    )  # fmt: skip
    for _ in range(round(1.0 * rate_hz)):
        f.predict(dt, np.zeros(3), f_b + np.array([1.0, 0.0, 0.0]))
    assert f._a_lp[0] > 0.9  # (what the braking left)
    changed = 0
    for _ in range(round(3.0 * rate_hz)):
        f.predict(dt, np.zeros(3), f_b)
        changed += f._hold_step(dt)
    assert changed == 0
