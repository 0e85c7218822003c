"""The navigator on synthetic streams with exact truth (tests/synthetic.py, scipy)."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from alloc_counter import count_array_allocations
from sinsd.nav.attitude_ekf import QUAT
from sinsd.nav.gating import GatingParams
from sinsd.nav.navigator import Navigator, NavigatorParams
from sinsd.pipeline import Pipeline
from sinsd.samples import ImuSample, MagSample, NavFlags
from synthetic import angle_deg, imu_sample, mag_sample, rotating, run, samples

Q0 = Rotation.from_euler("ZYX", [40, 10, -20], degrees=True)
MOTION = [(4, [0.3, -0.2, 0.5]), (2, [0, 0, 0]), (4, [-1.0, 0.5, 0.2])]


def noisy(**kw):
    base = dict(
        q0=Q0,
        gyro_bias=(0.01, -0.02, 0.005),
        gyro_sigma=0.003,
        acc_sigma=0.02,
        mag_sigma=0.1,
        seed=1,
    )
    base.update(kw)
    return base


def test_static_alignment_gives_attitude_and_gyro_bias():
    s = rotating(200, 4.0, [], **noisy())
    nav = Navigator(NavigatorParams(filter="article", align_max_s=3.0))
    q, flags = run(nav, s)
    assert flags[-1] & NavFlags.ALIGNED
    assert angle_deg(q[-1], s.q_nb[-1]) < 0.3
    assert np.allclose(nav.gyro_bias_b_rad_s, [0.01, -0.02, 0.005], atol=1e-3)


def test_rotation_tracked_with_bias_removed():
    s = rotating(200, 3.0, MOTION, **noisy())
    nav = Navigator(NavigatorParams(filter="article"))
    q, flags = run(nav, s)
    first = int(np.argmax(flags & NavFlags.ALIGNED))
    assert 190 <= first <= 610  # alignment ends at the first motion, after ≥ 1 s
    assert angle_deg(q[first:], s.q_nb[first:]).max() < 1.0


def test_converges_from_wrong_initial_attitude_static_and_rotating():
    for segments in ([(10, [0, 0, 0])], [(10, [0.2, 0.1, -0.3])]):
        s = rotating(200, 2.0, segments, **noisy())
        nav = Navigator(NavigatorParams(filter="article", align_max_s=2.0))
        k = 0
        while not nav.aligned:
            nav.push_mag(mag_sample(s, k))
            nav.step_imu(imu_sample(s, k))
            k += 1
        # 40° of heading and 12° of tilt: within the accelerometer's direction gate.
        wrong = (
            Rotation.from_euler("z", 40, degrees=True)
            * Rotation.from_quat(nav.filter.q_nb, scalar_first=True)
            * Rotation.from_euler("x", 12, degrees=True)
        )
        # Wrong and over-confident: the filter must work its way back.
        nav.filter.x[QUAT] = wrong.as_quat(scalar_first=True)
        errs = [angle_deg(nav.filter.q_nb, s.q_nb[k - 1])]
        for j in range(k, len(s.t_ns)):
            nav.push_mag(mag_sample(s, j))
            sol = nav.step_imu(imu_sample(s, j))
            errs.append(angle_deg(sol.q_nb, s.q_nb[j]))
        assert errs[0] > 20
        assert max(errs[-200:]) < 1.0


def test_accelerometer_disturbance_is_gated():
    def push(t):  # 5 m/s² of linear acceleration between 5 and 7 s
        return np.array([5.0, 0.0, 0.0]) if 5.0 <= t < 7.0 else np.zeros(3)

    s = rotating(200, 3.0, [(6, [0.0, 0.0, 0.2])], f_extra_n=push, **noisy())
    nav = Navigator(NavigatorParams(filter="article"))
    q, flags = run(nav, s)
    t = (s.t_ns - s.t_ns[0]) * 1e-9
    inside = (t >= 5.0) & (t < 7.0)
    assert np.all(flags[inside] & NavFlags.ACC_REJECTED)
    assert not np.any(flags[inside] & NavFlags.ACC_USED)
    outside = (t > 3.5) & ~inside
    assert not np.any(flags[outside] & NavFlags.ACC_REJECTED)
    assert np.all(flags[outside] & NavFlags.ACC_USED)
    # Gyro-only through the disturbance: no tilt pulled in.
    assert angle_deg(q[inside], s.q_nb[inside]).max() < 0.5


def test_magnetic_disturbance_gives_tilt_only_and_heading_holds():
    def magnet(t):
        return np.array([15.0, -10.0, 5.0]) if 5.0 <= t < 8.0 else np.zeros(3)

    s = rotating(200, 3.0, [(7, [0.0, 0.0, 0.3])], m_extra_n=magnet, **noisy())
    nav = Navigator(NavigatorParams(filter="article"))
    q, flags = run(nav, s)
    t = (s.t_ns - s.t_ns[0]) * 1e-9
    inside = (t >= 5.0) & (t < 8.0)
    assert np.all(flags[inside] & NavFlags.MAG_REJECTED)
    assert np.all(flags[inside] & NavFlags.TILT_ONLY)
    assert not np.any(flags[inside] & NavFlags.MAG_USED)
    after = t > 8.1
    assert np.all(flags[after] & NavFlags.MAG_USED)
    assert angle_deg(q[inside], s.q_nb[inside]).max() < 0.5
    # Without the gate the same disturbance drags the heading.
    loose = Navigator(
        NavigatorParams(
            filter="article", gating=GatingParams(mag_norm_tol_uT=1e3, mag_dip_tol_rad=3.0)
        )
    )
    q2, _ = run(loose, s)
    assert angle_deg(q2[inside], s.q_nb[inside]).max() > 2.0


def test_lasting_field_change_recovers():
    def new_site(t):
        return np.array([0.0, 8.0, -6.0]) if t >= 4.0 else np.zeros(3)

    s = rotating(100, 3.0, [(10, [0.0, 0.0, 0.1])], m_extra_n=new_site, **noisy())
    nav = Navigator(NavigatorParams(filter="article", gating=GatingParams(recovery_s=3.0)))
    _, flags = run(nav, s)
    t = (s.t_ns - s.t_ns[0]) * 1e-9
    assert np.any(flags & NavFlags.MAG_RECOVERED)
    recovered_at = t[np.argmax(flags & NavFlags.MAG_RECOVERED)]
    assert 6.9 <= recovered_at <= 7.3
    assert np.all(flags[t > 7.5] & NavFlags.MAG_USED)


def test_multi_rate_and_stale_magnetometer():
    s = rotating(400, 3.0, [(4, [0.1, 0.2, 0.3])], **noisy())
    nav = Navigator(NavigatorParams(filter="article"))
    q, flags = run(nav, s, mag_every=8)  # 50 Hz field, 400 Hz IMU
    aligned = flags & NavFlags.ALIGNED > 0
    assert np.sum((flags & NavFlags.MAG_USED) > 0) == pytest.approx(np.sum(aligned) / 8, abs=2)
    assert angle_deg(q[aligned], s.q_nb[aligned]).max() < 1.0
    # The field stops arriving: flagged stale, tilt-only.
    nav2 = Navigator(NavigatorParams(filter="article"))
    n = len(s.t_ns)
    for k in range(n):
        if k < n // 2:
            nav2.push_mag(mag_sample(s, k))
        sol = nav2.step_imu(imu_sample(s, k))
    assert sol.flags & NavFlags.MAG_STALE and sol.flags & NavFlags.TILT_ONLY


def test_late_magnetometer_sample_dropped_and_counted():
    # Time order is the pipeline's job: it drops what does not advance; the navigator
    # drops a field sample that is too old at its IMU step.
    s = rotating(200, 2.0, [(1, [0, 0, 0.1])], **noisy())
    nav = Navigator(NavigatorParams(filter="article"))
    pipe = Pipeline(nav)
    pipe.feed(samples(s))
    t_last = int(s.t_ns[-1])
    w, f, m = tuple(s.omega_b[-1]), tuple(s.f_b[-1]), tuple(s.m_b[-1])
    pipe.mag(MagSample(t_last + 1, m))
    sol = pipe.imu(ImuSample(t_last + 200_000_000, w, f))  # 0.2 s old, limit 0.05 s
    assert sol is not None and sol.flags & NavFlags.MISSED_INPUT
    assert nav.counters.mag_stale == 1
    steps = nav.counters.imu_steps
    assert pipe.imu(ImuSample(t_last, w, f)) is None
    assert pipe.counters.imu_out_of_order == 1
    assert pipe.imu(ImuSample(t_last + 200_000_000, w, f)) is None
    assert pipe.counters.imu_duplicate == 1
    assert nav.counters.imu_steps == steps  # neither reached the navigator
    pipe.mag(MagSample(t_last, m))
    pipe.mag(MagSample(t_last + 1, m))
    assert (pipe.counters.mag_out_of_order, pipe.counters.mag_duplicate) == (1, 1)
    assert nav.counters.mag_superseded == 0  # neither reached the navigator


class _Missed:
    """A pipeline sink keeping the ``missed`` of every admitted IMU sample that has one."""

    def __init__(self):
        self.missed = {}

    def imu(self, s):
        if s.missed:
            self.missed[s.t_ns] = s.missed

    def mag(self, s):
        pass

    def solution(self, sol, s):
        pass


def test_time_gaps_are_flagged_as_missed_input():
    s = rotating(200, 3.0, [(2, [0, 0, 0.2])], **noisy())
    n = len(s.t_ns)
    drop = set(range(700, 703)) | set(range(800, 804))  # 4 and 5 periods apart
    drop |= {900, 901}  # 3 periods apart: not a gap
    nav = Navigator(NavigatorParams(filter="article"))
    sink = _Missed()
    pipe = Pipeline(nav, sink, imu_period_s=1 / 200)
    flags = {}
    for k in range(n):
        pipe.mag(mag_sample(s, k))
        if k not in drop:
            flags[k] = int(pipe.imu(imu_sample(s, k)).flags)
    missed = {k for k, fl in flags.items() if fl & NavFlags.MISSED_INPUT}
    assert missed == {703, 804}
    assert sink.missed == {int(s.t_ns[703]): 3, int(s.t_ns[804]): 4}  # samples lost
    assert pipe.counters.time_gaps == 2
    assert pipe.counters.longest_gap_s == pytest.approx(0.025)
    assert [(g.t_ns, g.length_s) for g in pipe.gaps] == [
        (int(s.t_ns[703]), pytest.approx(0.020)),
        (int(s.t_ns[804]), pytest.approx(0.025)),
    ]
    # The navigator flags what the sample says, whoever set it (the driver's DATA_CNTR).
    direct = Navigator(NavigatorParams(filter="article"))
    for k in range(700):
        direct.push_mag(mag_sample(s, k))
        direct.step_imu(imu_sample(s, k))
    assert direct.aligned
    assert direct.step_imu(imu_sample(s, 700, missed=2)).flags & NavFlags.MISSED_INPUT
    assert not direct.step_imu(imu_sample(s, 701)).flags & NavFlags.MISSED_INPUT


@pytest.mark.parametrize("frame", ["ned", "initial"])
def test_other_frames_differ_by_a_fixed_rotation(frame):
    s = rotating(200, 3.0, MOTION, **noisy())
    q_enu, _ = run(Navigator(NavigatorParams(filter="article", frame="enu")), s)
    q_other, flags = run(Navigator(NavigatorParams(filter="article", frame=frame)), s)
    a = flags & NavFlags.ALIGNED > 0
    r = (
        Rotation.from_quat(q_other[a], scalar_first=True)
        * Rotation.from_quat(q_enu[a], scalar_first=True).inv()
    )
    C = r.as_matrix()
    assert np.ptp(C, axis=0).max() < 0.02  # the same fixed rotation all along
    if frame == "ned":
        assert np.allclose(np.abs(r[0].as_matrix()), [[0, 1, 0], [1, 0, 0], [0, 0, 1]], atol=0.01)
    else:
        assert np.allclose(q_other[a][0], [1, 0, 0, 0], atol=0.01)


def test_navigator_step_creates_no_arrays():
    s = rotating(200, 2.0, [(3, [0.3, -0.2, 0.5])], **noisy())
    nav = Navigator(NavigatorParams(filter="article"))
    n = len(s.t_ns)
    rows = [(imu_sample(s, k), mag_sample(s, k)) for k in range(n)]
    for imu, mag in rows[:500]:
        nav.push_mag(mag)
        nav.step_imu(imu)
    assert nav.aligned
    with count_array_allocations() as c:
        for i, (imu, mag) in enumerate(rows[500:]):
            if i % 3 == 0:
                nav.push_mag(mag)
            nav.step_imu(imu)
    assert c.count == 0


def test_observation_covariance_has_the_tilt_and_heading_variances():
    s = rotating(200, 2.0, [(1, [0, 0, 0.1])], **noisy())
    nav = Navigator(NavigatorParams(filter="article"))
    run(nav, s)
    nav._q_obs[:] = s.q_nb[-1]
    for tilt, head in ((1e-4, 4e-3), (10.0, 1e-4)):
        nav._build_R_q(tilt, head)
        R = nav._R_q
        assert np.allclose(R, R.T) and np.all(np.linalg.eigvalsh(R) > 0)
        # heading direction in quaternion space: d/dψ of exp(ψ u_n) ⊗ q
        q = s.q_nb[-1]
        dq = Rotation.from_rotvec([0, 0, 1e-6]) * Rotation.from_quat(q, scalar_first=True)
        v = (dq.as_quat(scalar_first=True) - q) / 1e-6
        v /= np.linalg.norm(v)
        assert np.isclose(v @ R @ v, head / 4)
        w = np.cross(np.r_[0, 0, 1.0], [1.0, 0, 0])  # a tilt axis
        dq = Rotation.from_rotvec(1e-6 * w) * Rotation.from_quat(q, scalar_first=True)
        t = (dq.as_quat(scalar_first=True) - q) / 1e-6
        t /= np.linalg.norm(t)
        assert np.isclose(t @ R @ t, tilt / 4)


def test_prediction_far_off_is_pulled_back_after_the_recovery_time():
    # 60° of tilt error: every accelerometer sample fails the direction gate, which
    # must open after recovery_s and let the filter converge.
    s = rotating(100, 2.0, [(12, [0, 0, 0])], **noisy())
    nav = Navigator(
        NavigatorParams(filter="article", align_max_s=2.0, gating=GatingParams(recovery_s=3.0))
    )
    k = 0
    while not nav.aligned:
        nav.push_mag(mag_sample(s, k))
        nav.step_imu(imu_sample(s, k))
        k += 1
    wrong = Rotation.from_quat(nav.filter.q_nb, scalar_first=True) * Rotation.from_euler(
        "y", 60, degrees=True
    )
    nav.filter.x[QUAT] = wrong.as_quat(scalar_first=True)
    t0, flags, errs = s.t_ns[k], [], []
    for j in range(k, len(s.t_ns)):
        nav.push_mag(mag_sample(s, j))
        sol = nav.step_imu(imu_sample(s, j))
        flags.append(int(sol.flags))
        errs.append(angle_deg(sol.q_nb, s.q_nb[j]))
    t = (s.t_ns[k:] - t0) * 1e-9
    flags = np.array(flags)
    assert np.all(flags[t < 2.9] & NavFlags.ACC_REJECTED)
    rec = t[np.argmax(flags & NavFlags.ACC_RECOVERED)]
    assert 2.9 <= rec <= 3.2
    assert max(errs[-100:]) < 1.0


@pytest.mark.parametrize("estimator", ["article", "eskf"])
def test_alignment_completes_while_the_body_sways(estimator):
    """1° of sway at 2 Hz (8 °/s, beyond the old 2.9 °/s rate test) is rest to the alignment."""
    rate = np.radians(8.0)
    sway = [(0.125, [rate, 0, 0])] + [(0.25, [(-1) ** (k + 1) * rate, 0, 0]) for k in range(24)]
    s = rotating(200, 0.0, [*sway, (1.0, [0, 0, np.radians(10.0)])], **noisy())
    nav = Navigator(NavigatorParams(filter=estimator, align_max_s=30.0))
    _, flags = run(nav, s)
    first = int(np.argmax(flags & NavFlags.ALIGNED))
    assert flags[-1] & NavFlags.ALIGNED
    assert first / 200 < 6.3  # before the end of the sway and the turn


def _heading_deg(q_est: np.ndarray, q_true: np.ndarray) -> np.ndarray:
    """Heading error (rotation about ENU up), degrees."""
    e = (
        Rotation.from_quat(q_est, scalar_first=True)
        * Rotation.from_quat(q_true, scalar_first=True).inv()
    )
    return np.degrees(np.abs(e.as_rotvec()[:, 2]))


def _run_with_hard_iron(filt: str, calibrate_at: int | None, first_off_deg: float = 0.0):
    """A turning body whose chip reads its field plus a hard iron; the calibration that
    removes it is set at sample ``calibrate_at`` (None: never). The field sample there is
    turned ``first_off_deg`` about body x (a glitch: its dip is off on a level body)."""
    hard = np.array([12.0, -8.0, 5.0])
    s = rotating(200.0, 4.0, [(20.0, [0.0, 0.0, 0.3]), (20.0, [0.0, 0.0, -0.3])] * 2, seed=3,
                 gyro_sigma=1e-3, acc_sigma=1e-2, mag_sigma=0.1)  # fmt: skip
    if calibrate_at is not None:
        turn = Rotation.from_rotvec([np.radians(first_off_deg), 0.0, 0.0])
        s.m_b[calibrate_at] = turn.apply(s.m_b[calibrate_at])
    s.m_b = s.m_b + hard
    nav = Navigator(NavigatorParams(filter=filt, align_max_s=3.0))
    n = len(s.t_ns)
    q = np.zeros((n, 4))
    flags = np.zeros(n, dtype=np.int64)
    for k in range(n):
        if k == calibrate_at:
            nav.set_calibration(hard, np.eye(3))
        nav.push_mag(mag_sample(s, k))
        sol = nav.step_imu(imu_sample(s, k))
        q[k], flags[k] = sol.q_nb, int(sol.flags)
    return s, q, flags


@pytest.mark.parametrize("filt", ["eskf", "article"])
def test_a_new_calibration_is_taken_without_losing_the_alignment(filt):
    """A calibration set while navigating (as over Zenoh) takes the hard iron's heading
    error away, while the alignment, the attitude's continuity and the field's use survive
    the change; the same run without it keeps the error."""
    rate = 200
    k_cal = 44 * rate
    s, q, flags = _run_with_hard_iron(filt, k_cal)
    _, q_uncal, _ = _run_with_hard_iron(filt, None)
    aligned = (flags & NavFlags.ALIGNED) > 0
    assert aligned[5 * rate :].all()  # never lost, before or after the change
    err, err_uncal = _heading_deg(q, s.q_nb), _heading_deg(q_uncal, s.q_nb)
    late = slice(k_cal + 15 * rate, None)
    assert err_uncal[late].max() > 5.0  # the hard iron shows
    if filt == "eskf":
        # The heading's variance widens to its disagreement with the new field, so the
        # correction takes seconds, not the settled filter's 15 s to halve it.
        assert err[k_cal + 5 * rate] < 0.4 * err[k_cal]
        assert err[late].mean() < 0.35 * err_uncal[late].mean()
        assert err[-rate:].mean() < 1.0
    else:  # the article's filter turns its heading more slowly: converging, not there yet
        assert err[-rate:].mean() < 0.7 * err[k_cal : k_cal + rate].mean()
    # No jump at the change: the attitude moves on as it was.
    step = angle_deg(q[k_cal - 1 : k_cal + 1], q[k_cal - 2 : k_cal])
    assert step.max() < 0.5
    used = (flags[k_cal + 2 * rate :] & NavFlags.MAG_USED) > 0
    assert used.mean() > 0.5  # the field is used again under its new reference


def test_a_glitch_in_the_first_field_sample_of_a_new_calibration_does_not_shut_it_out():
    """The new field reference starts from one sample and is known to that sample's
    spread: a first sample 10° off in dip (3.7σ of a 2° dip spread at the gate: beyond
    it) is outvoted by the next ones instead of shutting the field out until a relearn
    (20 s)."""
    rate = 200
    k_cal = 44 * rate
    s, q, flags = _run_with_hard_iron("eskf", k_cal, first_off_deg=10.0)
    used = (flags[k_cal + 1 : k_cal + 5 * rate] & NavFlags.MAG_USED) > 0
    assert used.mean() > 0.9
    err = _heading_deg(q, s.q_nb)
    assert err[k_cal + 5 * rate] < 0.4 * err[k_cal]


def _run_with_late_field(filt: str, frame: str, start_s: float):
    """A turning body whose field samples begin ``start_s`` after the start, after its
    alignment: a magnetometer that started late."""
    rate = 200
    s = rotating(rate, 4.0, [(20.0, [0.0, 0.0, 0.3]), (20.0, [0.0, 0.0, -0.3])], q0=Q0, seed=3,
                 gyro_sigma=1e-3, acc_sigma=1e-2, mag_sigma=0.1)  # fmt: skip
    nav = Navigator(NavigatorParams(filter=filt, frame=frame, align_max_s=3.0))
    n = len(s.t_ns)
    q = np.zeros((n, 4))
    flags = np.zeros(n, dtype=np.int64)
    for k in range(n):
        if k >= start_s * rate:
            nav.push_mag(mag_sample(s, k))
        sol = nav.step_imu(imu_sample(s, k))
        q[k], flags[k] = sol.q_nb, int(sol.flags)
    return s, q, flags, nav


@pytest.mark.parametrize("filt", ["eskf", "article"])
def test_a_field_that_starts_after_the_alignment_is_used_and_turns_the_heading(filt):
    """Aligned without a field, the heading starts at zero (40° off here); a magnetometer
    that starts later is taken from its first sample, and the heading turns to it."""
    rate, start_s = 200, 10.0
    s, q, flags, nav = _run_with_late_field(filt, "enu", start_s)
    k = int(start_s * rate)
    assert (flags[rate * 4 : k] & NavFlags.ALIGNED).all()
    assert not (flags[:k] & NavFlags.MAG_USED).any()
    err = _heading_deg(q, s.q_nb)
    assert err[k - 1] > 30.0
    used = (flags[k + rate :] & NavFlags.MAG_USED) > 0
    assert used.mean() > 0.5
    if filt == "eskf":
        assert err[k + 5 * rate :].max() < 1.0
    else:  # the article's filter turns its heading more slowly
        assert err[-rate:].mean() < 0.2 * err[k - 1]
    assert nav.counters.field_started == 1


@pytest.mark.parametrize("filt", ["eskf", "article"])
def test_a_late_field_in_the_initial_frame_becomes_the_reference_without_a_jump(filt):
    """The initial frame has no north: the field's direction when it starts is the
    reference, so the heading goes on as it was, and the field then holds it."""
    rate, start_s = 200, 10.0
    _, q, flags, nav = _run_with_late_field(filt, "initial", start_s)
    k = int(start_s * rate)
    step = angle_deg(q[k - 1 : k + 2 * rate], q[k - 2 : k + 2 * rate - 1])
    assert step.max() < 0.5
    assert ((flags[k + rate :] & NavFlags.MAG_USED) > 0).mean() > 0.5
    assert nav.counters.field_started == 1


@pytest.mark.parametrize("filt", ["eskf", "article"])
def test_field_samples_stamped_ahead_of_the_imu_are_flagged_stale_and_counted(filt):
    """Field stamps ahead of the IMU's by more than a field period (two clocks that
    disagree, an IMU stamp that fell behind its samples), 20 ms (within the age limit)
    or 100 ms: each field sample is replaced before any IMU step reaches its time. The
    field is then not used, and the solution says so (MAG_STALE, ``mag_ahead``) instead
    of looking fresh. On time, nothing is flagged or counted, neither for fields before
    the IMU's first sample nor for fields that go on through an IMU outage."""
    rate = 200
    s = rotating(rate, 4.0, [(6.0, [0.0, 0.0, 0.3])], seed=3, gyro_sigma=1e-3,
                 acc_sigma=1e-2, mag_sigma=0.1)  # fmt: skip
    for lead_s in (0.0, 0.02, 0.1):
        nav = Navigator(NavigatorParams(filter=filt, align_max_s=3.0))
        for k in range(10):  # before the IMU's first sample: no disagreement
            m = mag_sample(s, k)
            nav.push_mag(MagSample(int(s.t_ns[0]) - (10 - k) * 5_000_000, m.mag_s_uT))
        flags = []
        for k in range(len(s.t_ns)):
            m = mag_sample(s, k)
            nav.push_mag(MagSample(m.t_ns + round(lead_s * 1e9), m.mag_s_uT))
            flags.append(int(nav.step_imu(imu_sample(s, k)).flags))
        f = np.array(flags[5 * rate :])
        assert (f & NavFlags.ALIGNED).all()
        stale = (f & NavFlags.MAG_STALE) > 0
        used = (f & NavFlags.MAG_USED) > 0
        if lead_s == 0.0:
            assert not stale.any() and used.mean() > 0.5
            for k in range(1, 21):  # the IMU goes quiet, the field goes on
                nav.push_mag(MagSample(int(s.t_ns[-1]) + k * 5_000_000, s.m_b[-1].tolist()))
            assert nav.counters.mag_ahead == 0
        else:
            assert stale.all() and not used.any()
            assert nav.counters.mag_ahead > 0.9 * len(f)


def test_a_calibration_during_the_alignment_restarts_it():
    s = rotating(200.0, 6.0, [])
    nav = Navigator(NavigatorParams(align_max_s=3.0))
    for k in range(200):
        nav.push_mag(mag_sample(s, k))
        nav.step_imu(imu_sample(s, k))
    assert not nav.aligned
    nav.set_calibration(np.zeros(3), np.eye(3))
    t_restart = k_aligned = None
    for k in range(200, len(s.t_ns)):
        nav.push_mag(mag_sample(s, k))
        if nav.step_imu(imu_sample(s, k)).flags & NavFlags.ALIGNED and k_aligned is None:
            k_aligned = k
    t_restart = (k_aligned - 200) / 200.0
    assert t_restart >= 2.9  # a whole alignment after the change, not the rest of the old one
    with pytest.raises(ValueError, match="finite"):
        nav.set_calibration(np.array([np.nan, 0, 0]), np.eye(3))
