"""The stationary detector alone (no attitude, no zero-velocity update), on synthetic IMU data."""

import math

import numpy as np
import pytest

from sinsd.nav.stationary import StationaryDetector, StationaryParams
from sinsd.params import ParamError

RATE_HZ = 200.0
DT_NS = 5_000_000
G = 9.80665
GYRO_SIGMA = 0.0015  # rad/s per axis and sample
ACC_SIGMA = 0.01  # m/s² per axis and sample


def detector(**kw) -> StationaryDetector:
    det = StationaryDetector(StationaryParams(**kw))
    det.set_reference((0.0, 0.0, 0.0), G)
    # What the initial rest measured: summed per-axis variances of the noise below.
    det.set_noise(3 * GYRO_SIGMA**2, 3 * ACC_SIGMA**2)
    return det


def feed(det, omega, f, t0_ns=0):
    """One verdict per sample; omega and f are (N, 3)."""
    return np.array(
        [det.update(t0_ns + k * DT_NS, omega[k], f[k]) for k in range(len(omega))], dtype=bool
    )


def quiet(n, seed=0):
    rng = np.random.default_rng(seed)
    omega = GYRO_SIGMA * rng.standard_normal((n, 3))
    f = np.array([0.0, 0.0, G]) + ACC_SIGMA * rng.standard_normal((n, 3))
    return omega, f


def test_rest_needs_a_full_window_then_holds():
    omega, f = quiet(400)
    rest = feed(detector(), omega, f)
    first = int(np.argmax(rest))
    # 0.25 s window, full at 90 % of it: the first verdict comes after about 45 samples.
    assert 44 <= first <= 52
    assert rest[first:].all()


def test_window_statistics_match_numpy():
    omega, f = quiet(300, seed=3)
    det = detector()
    feed(det, omega, f)
    # The window holds the samples no older than 0.25 s: the last 51.
    w, a = omega[-51:], f[-51:]
    assert math.isclose(det.gyro_ms_rad2_s2, np.mean(np.sum(w**2, axis=1)), rel_tol=1e-9)
    assert math.isclose(det.acc_var_m2_s4, np.sum(np.var(a, axis=0)), rel_tol=1e-6)
    assert math.isclose(
        det.acc_norm_dev_m_s2, abs(np.linalg.norm(a.mean(axis=0)) - G), abs_tol=1e-9
    )


def test_thresholds_scale_with_the_rest_noise_and_keep_their_floors():
    det = detector()
    assert math.isclose(det.gyro_tol_rad_s, 1.5 * math.sqrt(3) * GYRO_SIGMA)
    assert math.isclose(det.gyro_rest_tol_rad_s, 1.25 * math.sqrt(3) * GYRO_SIGMA)
    assert math.isclose(det.acc_tol_m_s2, 1.5 * math.sqrt(3) * ACC_SIGMA)
    det.set_noise(0.0, 0.0)  # a perfectly quiet, quantised sensor
    assert det.gyro_tol_rad_s == det.params.gyro_floor_rad_s
    assert det.acc_tol_m_s2 == det.params.acc_floor_m_s2


@pytest.mark.parametrize(
    "what",
    ["rotation", "vibration", "shock", "vertical"],
)
def test_motion_ends_the_rest_within_a_window(what):
    omega, f = quiet(600, seed=1)
    t = np.arange(600) / RATE_HZ
    on = t >= 1.5
    if what == "rotation":  # 1 °/s about z
        omega[on, 2] += math.radians(1.0)
    elif what == "vibration":  # rocking at 10 Hz, 3× the gyro noise
        omega[on, 0] += 3 * math.sqrt(3) * GYRO_SIGMA * math.sqrt(2) * np.sin(20 * np.pi * t[on])
    elif what == "shock":  # 0.2 m/s² jolts, alternating every sample
        f[on, 0] += 0.2 * (-1.0) ** np.arange(on.sum())
    else:  # 0.1 m/s² of steady vertical acceleration
        f[on, 2] += 0.1
    rest = feed(detector(), omega, f)
    assert rest[(t > 1.0) & (t < 1.5)].all()
    assert not rest[t >= 1.76].any()


def test_smooth_horizontal_acceleration_ends_the_rest_and_does_not_begin_one():
    # A vehicle easing into motion: the gyro stays quiet, f turns by a/g with a
    # growing linearly to 0.2 m/s² over 1 s; variance and norm barely change.
    omega, f = quiet(800, seed=2)
    t = np.arange(800) / RATE_HZ
    a = np.clip(t - 2.0, 0.0, 1.0) * 0.2
    f[:, 0] += a
    rest = feed(detector(), omega, f)
    assert rest[(t > 1.0) & (t < 2.0)].all()
    ended = t[np.argmax(~rest & (t > 2.0))]
    assert 2.0 < ended < 2.35  # after a shift of about 0.02 m/s²
    # While a still changes, no new rest begins on a fresh window.
    assert not rest[(t > ended) & (t < 3.0)].any()


def test_hysteresis_between_the_rest_and_motion_thresholds():
    # A statistic between enter_factor and exit_factor times the rest RMS keeps a
    # rest going but does not begin one.
    rng = np.random.default_rng(5)
    n = 1000
    f = np.array([0.0, 0.0, G]) + ACC_SIGMA * rng.standard_normal((n, 3))
    scale = np.where(np.arange(n) < 300, 1.0, 1.5)
    omega = GYRO_SIGMA * rng.standard_normal((n, 3)) * scale[:, None]
    params = dict(enter_factor=1.2, exit_factor=1.8)
    rest = feed(detector(**params), omega, f)
    assert rest[250:].all()
    omega[:300] *= 1.5  # the same level from the start: never a rest
    assert not feed(detector(**params), omega, f).any()


def test_a_gap_in_time_empties_the_window():
    omega, f = quiet(200)
    det = detector()
    feed(det, omega, f)
    assert det.at_rest
    # One sample 1 s later: alone in its window, which is not full.
    assert not det.update(200 * DT_NS + 1_000_000_000, omega[0], f[0])


def test_rest_mean_is_the_mean_since_the_rest_began():
    omega, f = quiet(500, seed=4)
    det = detector()
    rest = feed(det, omega, f)
    first = int(np.argmax(rest))
    out = [0.0, 0.0, 0.0]
    assert det.rest_mean_f_b(out)
    # The rest's reference starts with the window that began it.
    start = first - 50
    assert np.allclose(out, f[start:].mean(axis=0), atol=1e-12)
    det.update(500 * DT_NS, (0.0, 0.0, 1.0), f[-1])  # a fast rotation
    assert not det.rest_mean_f_b(out)


def test_invalid_parameters_are_refused():
    with pytest.raises(
        ParamError, match=r"StationaryParams\.enter_factor: must not exceed exit_factor"
    ):
        StationaryParams(enter_factor=2.0, exit_factor=1.5)
    with pytest.raises(ParamError, match=r"StationaryParams\.window_s: must be > 0"):
        StationaryParams(window_s=0.0)


def _turning(n: int, rate_rad_s: float, seed: int = 0):
    """A body turning about its x axis at the sensor: f is gravity turning in body axes."""
    from scipy.spatial.transform import Rotation

    omega, f = quiet(n, seed)
    t = np.arange(n) * DT_NS * 1e-9
    # Rocking ±0.5 rad s⁻¹ at 1 Hz: no net turn, no linear acceleration.
    rate = rate_rad_s * np.cos(2 * math.pi * t)
    angle = rate_rad_s * np.sin(2 * math.pi * t) / (2 * math.pi)
    omega[:, 0] += rate
    f_b = Rotation.from_rotvec(np.outer(angle, [1.0, 0.0, 0.0])).inv().apply([0.0, 0.0, G])
    return omega, f + (f_b - [0.0, 0.0, G])


def test_stabilised_a_sway_is_still_but_not_at_rest():
    """Specific force taken back through the gyro's rotation: a body rocking about the
    sensor has no linear motion (still) though it rotates (not at rest)."""
    omega, f = _turning(800, 0.1)
    det = detector(stabilised=True)
    still, rest = [], []
    for k in range(len(omega)):
        det.update(k * DT_NS, omega[k], f[k])
        still.append(det.still)
        rest.append(det.at_rest)
    assert np.mean(still[100:]) > 0.95
    assert not any(rest[100:])
    plain = detector()
    assert not feed(plain, omega, f)[100:].any()  # raw f swings with the tilt
    assert plain.still == plain.at_rest


def test_stabilised_linear_motion_is_not_still():
    """A push: the still ends while the acceleration builds up (a steady one afterwards
    is the filter's to refuse, see test_eskf)."""
    omega, f = quiet(400)
    f[200:, 0] += 0.3 * np.minimum(np.arange(200) / 50.0, 1.0)  # a push ramping up
    det = detector(stabilised=True)
    still = []
    for k in range(len(omega)):
        det.update(k * DT_NS, omega[k], f[k])
        still.append(det.still)
    assert all(still[100:200])
    assert still[200:].index(False) < 25


def test_stabilised_swing_is_the_turn_over_the_window():
    """The rocking above turns back and forth within ±0.9° (angle amplitude 0.1/2π rad);
    a steady turn about the vertical, which leaves f alone, is still too but turns by
    its rate × the window."""
    omega, f = _turning(800, 0.1)
    det = detector(stabilised=True)
    swing = []
    for k in range(len(omega)):
        det.update(k * DT_NS, omega[k], f[k])
        swing.append(det.swing_rad if det.still else math.nan)
    assert np.nanmax(swing[100:]) < 2 * 0.1 / (2 * math.pi) + 0.002
    omega, f = quiet(400, seed=1)
    omega[:, 2] += math.radians(20.0)
    det = detector(stabilised=True)
    feed(det, omega, f)
    assert det.still and not det.at_rest
    window_s = det.params.window_s
    assert det.swing_rad == pytest.approx(math.radians(20.0) * window_s, rel=0.05)


@pytest.mark.parametrize("stabilised", [False, True])
def test_the_compiled_detector_is_the_python_one(stabilised):
    """The same samples through the detector in Python and through kernels.detect: a rest,
    a rocking, a push, a reset and a new gyro bias on the way; every verdict, statistic
    and the rest's mean specific force the same at every sample (to rounding)."""
    import importlib.util

    from sinsd.nav import kernels

    compiled, why = kernels.compiled()
    if compiled is None:
        if importlib.util.find_spec("numba") is not None:
            pytest.fail(why)
        pytest.skip(why)
    w1, f1 = quiet(300, seed=3)
    w2, f2 = _turning(300, 0.1)
    w3, f3 = quiet(300, seed=4)
    f3[100:, 0] += 0.3 * np.minimum(np.arange(200) / 50.0, 1.0)
    omega, f = np.vstack([w1, w2, w3, w1]), np.vstack([f1, f2, f3, f1])
    dets = [detector(stabilised=stabilised), detector(stabilised=stabilised)]
    dets[1].use_compiled(compiled.detect)
    rows = [[], []]
    for k in range(len(omega)):
        if k == 700:
            for det in dets:
                det.reset()
        if k == 950:
            for det in dets:
                det.set_gyro_bias((0.001, -0.002, 0.0005))
        for det, out in zip(dets, rows, strict=True):
            at = det.update(k * DT_NS, omega[k], f[k])
            mean = [math.nan] * 3
            det.rest_mean_f_b(mean)
            out.append(
                (at, det.still, det.gyro_ms_rad2_s2, det.acc_var_m2_s4, det.acc_norm_dev_m_s2,
                 det.acc_shift_m_s2, det.swing_rad, *mean)
            )  # fmt: skip
    a, b = np.array(rows[0], dtype=float), np.array(rows[1], dtype=float)
    assert a[:, 0].any() and not a[:, 0].all()  # rests and motion both
    np.testing.assert_array_equal(b[:, :2], a[:, :2])
    np.testing.assert_allclose(b[:, 2:], a[:, 2:], rtol=1e-9, atol=1e-12)
