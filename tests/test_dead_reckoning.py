"""Dead reckoning through the navigator, on synthetic streams with exact truth, and its config."""

import dataclasses
import math

import numpy as np
import pytest

from alloc_counter import count_array_allocations
from sinsd import config
from sinsd.nav.dead_reckoning import DeadReckoningParams, dead_reckoning_profile
from sinsd.nav.navigator import Navigator, NavigatorParams
from sinsd.pipeline import Pipeline
from sinsd.samples import NavFlags
from synthetic import imu_sample, mag_sample, rotating

RATE = 200.0
NOISE = dict(gyro_bias=(0.004, -0.003, 0.002), gyro_sigma=0.0015, acc_sigma=0.01, mag_sigma=0.1)


def pushes(plan):
    """Nav-frame acceleration of rest-to-rest pushes: a = A sin(2π(t − t0)/T) along d.

    ``plan`` holds (t0, T, A, d); each push moves A T²/(2π) along d.
    """

    def a_n(t):
        out = np.zeros(3)
        for t0, T, A, d in plan:
            if t0 <= t < t0 + T:
                out += A * math.sin(2 * math.pi * (t - t0) / T) * np.asarray(d, float)
        return out

    return a_n


PLAN = [(4.0, 3.0, 0.6, (1, 0, 0)), (9.0, 3.0, 0.6, (0, 1, 0)), (14.0, 2.0, -0.5, (1, 0, 0))]
SHIFT = sum(A * T**2 / (2 * math.pi) * np.asarray(d, float) for _, T, A, d in PLAN)
REST = [(0.5, 3.9), (7.6, 8.9), (12.6, 13.9), (16.6, 18.0)]  # inside the rests, s


def stream(plan=PLAN, seconds=18.0, segments=None, **kw):
    segs = segments if segments is not None else [(seconds - 3.0, [0.0, 0.0, 0.0])]
    return rotating(RATE, 3.0, segs, f_extra_n=pushes(plan), seed=2, **{**NOISE, **kw})


def navigate(params, s):
    nav = Navigator(params)
    n = len(s.t_ns)
    p, v, pvar = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3))
    flags = np.zeros(n, dtype=np.int64)
    for k in range(n):
        nav.push_mag(mag_sample(s, k))
        sol = nav.step_imu(imu_sample(s, k))
        p[k], v[k], pvar[k], flags[k] = sol.p_n_m, sol.v_n_m_s, sol.p_var_m2, int(sol.flags)
    return nav, p, v, pvar, flags


def chair():
    return NavigatorParams(filter="article", dead_reckoning=dead_reckoning_profile("chair"))


def during(t, spans):
    return np.any([(t >= a) & (t <= b) for a, b in spans], axis=0)


def test_pushes_are_dead_reckoned_and_every_rest_zeroes_the_velocity():
    # The alignment ends 2 s before the first push: a rest settles the attitude filter
    # (with the accelerometer in the attitude, a push right at the end of the alignment
    # pulls the tilt while the filter's gain is still large).
    s = stream()
    t = (s.t_ns - s.t_ns[0]) * 1e-9
    for params, tol in ((NavigatorParams(filter="article"), 0.05), (chair(), 0.03)):
        nav, p, v, _, flags = navigate(dataclasses.replace(params, align_max_s=2.0), s)
        assert nav.aligned and nav.counters.rests == 3  # after the one the alignment ended in
        rest = during(t, REST[1:])
        assert np.all(flags[rest] & NavFlags.AT_REST) and np.all(flags[rest] & NavFlags.ZUPT)
        assert np.all(v[rest] == 0.0)
        moving = during(t, [(a + 0.3, a + T - 0.3) for a, T, _, _ in PLAN])
        assert not np.any(flags[moving] & NavFlags.AT_REST)
        # Each push moves 0.86 m (the last 0.32 m back): within tol of the path (2.0 m).
        assert np.linalg.norm(p[-1, :2] - SHIFT[:2]) < tol * 2.0


def test_only_the_chair_profile_keeps_the_accelerometer_out_while_moving():
    s = stream()
    t = (s.t_ns - s.t_ns[0]) * 1e-9
    moving = during(t, [(a + 0.3, a + T - 0.3) for a, T, _, _ in PLAN])
    _, _, _, _, flags = navigate(chair(), s)
    assert np.all(flags[moving] & NavFlags.ACC_WITHHELD)
    assert not np.any(flags[during(t, REST[1:])] & NavFlags.ACC_WITHHELD)
    _, _, _, _, flags = navigate(NavigatorParams(filter="article"), s)
    assert not np.any(flags & NavFlags.ACC_WITHHELD)


def test_planar_mode_keeps_the_height_at_zero():
    # The pushes bounce vertically too, and the body turns in place between them.
    bouncy = [(t0, T, A, (d[0], d[1], 0.5)) for t0, T, A, d in PLAN]
    turn = [(4.0, [0.0, 0.0, 0.0]), (2.0, [0.0, 0.0, math.pi / 4]), (9.0, [0.0, 0.0, 0.0])]
    s = stream(bouncy, segments=turn)
    _, p, v, pvar, _ = navigate(chair(), s)
    assert np.all(p[:, 2] == 0.0) and np.all(v[:, 2] == 0.0) and np.all(pvar[:, 2] == 0.0)
    _, p3, _, _, _ = navigate(NavigatorParams(filter="article"), s)  # generic: 3-D
    assert np.max(np.abs(p3[:, 2])) > 0.1


def test_position_variance_grows_while_moving_and_holds_at_rests():
    s = stream()
    t = (s.t_ns - s.t_ns[0]) * 1e-9
    _, _, _, pvar, flags = navigate(NavigatorParams(filter="article"), s)
    aligned = (flags & NavFlags.ALIGNED) > 0
    assert np.all(np.diff(pvar[aligned, 0]) >= 0.0)
    for a, b in REST[1:]:
        span = pvar[(t >= a) & (t <= b), 0]
        assert span[-1] == pytest.approx(span[0], rel=1e-3)
    ends = [pvar[np.searchsorted(t, b) - 1, 0] for _, b in REST]
    assert ends[1] > ends[0] and ends[2] > 1.5 * ends[1]


VIBRATION_RAD_S_PER_M_S = math.radians(1.3)


def vibrating(s, plan, rad_per_m=VIBRATION_RAD_S_PER_M_S):
    """The stream with a gyro vibration proportional to the speed, as every vehicle
    shows while it moves: without it, a steady acceleration leaves the IMU exactly as a
    tilt would, and no IMU-only detector can tell it from rest."""
    t = (s.t_ns - s.t_ns[0]) * 1e-9
    a = pushes(plan)
    speed = np.linalg.norm(np.cumsum([a(x) for x in t], axis=0) / RATE, axis=1)
    w = s.omega_b.copy()
    # The simulated chair's: 0.02° of roll and pitch at 9 and 11 Hz per m/s.
    w[:, 0] += rad_per_m * speed * np.sin(2 * math.pi * 9.0 * t)
    w[:, 1] += rad_per_m * speed * np.sin(2 * math.pi * 11.0 * t)
    return dataclasses.replace(s, omega_b=w)


def test_the_detector_ends_the_alignment_at_a_gentle_first_motion():
    # 0.15 m/s² peak: below the alignment's coarse motion tolerances.
    gentle = [(5.0, 4.0, 0.15, (1, 0, 0))]
    s = vibrating(stream(gentle, seconds=12.0), gentle)
    t = (s.t_ns - s.t_ns[0]) * 1e-9
    for params in (NavigatorParams(filter="article"), chair()):
        _, p, _, _, flags = navigate(params, s)
        assert 5.0 <= t[np.argmax(flags & NavFlags.ALIGNED)] < 5.4
        assert not np.any(flags[(t > 5.5) & (t < 8.0)] & NavFlags.AT_REST)
    # Navigated from its start, the push is all there (0.38 m).
    assert p[-1, 0] == pytest.approx(0.15 * 16 / (2 * math.pi), rel=0.05)
    off = NavigatorParams(filter="article", dead_reckoning=DeadReckoningParams(enabled=False))
    _, p, v, _, flags = navigate(off, s)
    assert not np.any(flags[t < 9.0] & NavFlags.ALIGNED)  # the push went into the average
    assert np.all(p == 0.0) and np.all(v == 0.0)


@pytest.mark.parametrize("profile", ["generic", "chair"])
def test_dead_reckoning_step_creates_no_arrays(profile):
    turn = [(6.0, [0.0, 0.0, 0.0]), (2.0, [0.0, 0.0, math.pi / 4]), (7.0, [0.0, 0.0, 0.0])]
    s = stream(segments=turn)
    params = NavigatorParams(
        filter="article",
        dead_reckoning=dead_reckoning_profile(profile, const_vel=True, const_acc=True),
    )
    nav = Navigator(params)
    # Through the pipeline, as the daemon runs it: its order and gap checks allocate
    # nothing either, and find no gap in this stream.
    pipe = Pipeline(nav, imu_period_s=1 / RATE)
    rows = [(imu_sample(s, k), mag_sample(s, k)) for k in range(len(s.t_ns))]
    start = 1000  # aligned at the first push (4 s), moving
    for imu, mag in rows[:start]:
        pipe.mag(mag)
        pipe.imu(imu)
    assert nav.aligned
    seen = 0
    with count_array_allocations() as c:
        for i, (imu, mag) in enumerate(rows[start:]):
            if i % 3 == 0:
                pipe.mag(mag)
            seen |= int(pipe.imu(imu).flags)
    assert c.count == 0
    assert pipe.counters.time_gaps == 0 and pipe.counters.imu_admitted == len(rows)
    # The block went through rests, motion and rules, not just one branch.
    assert seen & NavFlags.ZUPT and seen & NavFlags.MISSED_INPUT == 0
    assert nav.counters.rests >= 2


def test_dead_reckoning_config_section():
    cfg = config.load(None)
    dr = cfg.navigation.dead_reckoning
    assert cfg.presets.profile == "generic"
    assert dr == dead_reckoning_profile("generic") == DeadReckoningParams()
    cfg = config.from_mapping(
        {
            "dead_reckoning": {
                "profile": "chair",
                "clip": False,
                "integration": "zoh",
                "turn_rate_deg_s": 10.0,
            }
        }
    )
    assert cfg.presets.profile == "chair"
    dr = cfg.navigation.dead_reckoning
    assert dr.rules.planar and dr.rules.turns_after_stops and dr.rules.const_acc
    assert not dr.rules.clip and not dr.rules.const_vel and dr.gyro_only_moving
    assert dr.integration == "zoh" and math.isclose(dr.rules.turn_rate_rad_s, math.radians(10))
    assert dr.uncertainty.acc_offset_sigma_m_s2 == 0.003
    want = dataclasses.replace(
        dead_reckoning_profile("chair", clip=False),
        integration="zoh",
        rules=dataclasses.replace(dr.rules),
    )
    assert dr == want
    for text, words in (
        ({"profile": "boat"}, r"dead_reckoning\.profile: 'boat' is not one of generic, chair"),
        ({"planar": "yes"}, r"dead_reckoning\.planar: expected true or false"),
        ({"rest_exit_factor": 0.0}, r"dead_reckoning\.rest_exit_factor: must be > 0"),
        ({"zuptt": True}, r"dead_reckoning\.zuptt: unknown key; did you mean 'zupt'"),
        (
            {"rest_factor": 2.0},
            r"dead_reckoning\.rest_factor: renamed to dead_reckoning\.rest_enter_factor",
        ),
    ):
        with pytest.raises(config.ConfigError, match=words):
            config.from_mapping({"dead_reckoning": text})


def test_rest_thresholds_out_of_order_name_the_key():
    with pytest.raises(
        config.ConfigError, match=r"dead_reckoning\.rest_enter_factor: must not exceed"
    ):
        config.from_mapping({"dead_reckoning": {"rest_enter_factor": 2.0}})
