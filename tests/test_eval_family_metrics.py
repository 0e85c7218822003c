"""tools/eval_family.py's consistency figures against the χ² distribution, on synthetic
runs whose errors are drawn with a known spread."""

from __future__ import annotations

import math
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))

import eval_family

from sinsd.samples import NavFlags
from sinsd.sim.sensor_errors import Adis16470ErrorParams

N = 20000


def _synthetic(sigma_true: float, sigma_reported: float, *, velocity_variance: bool = True):
    """A straight 1 m/s run whose estimates err by N(0, sigma_true²) per horizontal axis
    and report sigma_reported."""
    rng = np.random.default_rng(7)
    t = np.arange(N) * 0.01
    p_true = np.zeros((N, 3))
    p_true[:, 0] = t
    v_true = np.zeros((N, 3))
    v_true[:, 0] = 1.0
    q = np.tile([1.0, 0.0, 0.0, 0.0], (N, 1))
    spec = SimpleNamespace(
        seed=1,
        kind="chair",
        imu_rate_hz=100.0,
        mag_rate_hz=50.0,
        duration_s=t[-1],
        initial_rest_s=0.0,
        features=(),
        C_bs_imu=np.eye(3),
        imu_errors=Adis16470ErrorParams(),
    )
    run = SimpleNamespace(
        spec=spec, t_s=t, p_n_m=p_true, v_n_m_s=v_true, q_nb=q, accel_bias_s_m_s2=np.zeros((N, 3))
    )
    out = eval_family._Collect(N)
    out.k = N
    out.flags[:] = int(NavFlags.ALIGNED)
    out.q[:] = q
    out.p[:] = p_true
    out.p[:, :2] += rng.normal(0.0, sigma_true, (N, 2))
    out.p[0] = p_true[0]  # dead reckoning starts at the truth
    out.p_var[:] = sigma_reported**2
    out.v[:] = v_true
    out.v[:, :2] += rng.normal(0.0, sigma_true, (N, 2))
    if velocity_variance:
        out.v_var[:] = sigma_reported**2
    return run, out


def test_a_consistent_spread_gives_the_chi2_figures():
    rec = eval_family.metrics(*_synthetic(0.1, 0.1))
    chi2_2dof_within_2sigma = 100.0 * (1.0 - math.exp(-2.0))  # 86.5 %
    assert rec["within_2sigma_pct"] == pytest.approx(chi2_2dof_within_2sigma, abs=1.0)
    assert rec["v_within_2sigma_pct"] == pytest.approx(chi2_2dof_within_2sigma, abs=1.0)
    assert rec["nees_mean"] == pytest.approx(2.0, rel=0.05)
    assert rec["v_nees_median"] == pytest.approx(2.0 * math.log(2.0), rel=0.05)


def test_a_pessimistic_velocity_sigma_shows_in_the_median_nees():
    """σ reported three times the error's: the NEES falls by 9, every sample within 2σ."""
    rec = eval_family.metrics(*_synthetic(0.1, 0.3))
    assert rec["v_nees_median"] == pytest.approx(2.0 * math.log(2.0) / 9.0, rel=0.05)
    assert rec["v_within_2sigma_pct"] > 99.9


def test_without_a_velocity_variance_there_is_no_velocity_figure():
    """The article's filter publishes none: NaN, not a score."""
    rec = eval_family.metrics(*_synthetic(0.1, 0.1, velocity_variance=False))
    assert math.isnan(rec["v_within_2sigma_pct"]) and math.isnan(rec["v_nees_median"])
    assert rec["within_2sigma_pct"] == pytest.approx(86.5, abs=1.0)


def test_the_velocity_variance_is_the_filters_own_and_only_the_error_state_filters():
    """_Collect reads P's velocity block from the error-state filter; the article's filter
    has none (NaN)."""
    from sinsd.nav.eskf import ErrorStateFilter, EskfParams
    from sinsd.samples import NavSolution

    ins = ErrorStateFilter(EskfParams())
    ins.P[np.diag_indices(15)] = np.arange(1.0, 16.0)
    sol = NavSolution()
    for name, want in (("eskf", [4.0, 5.0, 6.0]), ("article", [math.nan] * 3)):
        nav = SimpleNamespace(params=SimpleNamespace(filter=name), ins=ins)
        out = eval_family._Collect(1, nav)
        out.solution(sol, None)
        np.testing.assert_array_equal(out.v_var[0], want)


def test_a_diverged_velocity_counts_outside_its_bounds():
    run, out = _synthetic(0.1, 0.1)
    out.v[N // 2 :] = np.nan
    rec = eval_family.metrics(run, out)
    assert rec["v_within_2sigma_pct"] == pytest.approx(0.5 * 86.5, abs=1.0)
    assert math.isinf(rec["v_nees_median"]) or rec["v_nees_median"] > 10.0


def test_the_worst_nees_is_the_farthest_from_consistency_either_way():
    """A pessimistic run (NEES 0.01) is worse than a slightly confident one (3)."""
    runs = [
        {"seed": s, "kind": "chair", "aligned": True, "v_nees_median": v}
        | {m: 1.0 for m, _, _ in eval_family.METRICS if m != "v_nees_median"}
        for s, v in ((1, 1.4), (2, 0.01), (3, 3.0))
    ]
    summary = eval_family.summarise(runs, "kind")["chair"]["v_nees_median"]
    assert summary["worst_seed"] == 2 and summary["worst"] == 0.01


def test_the_summaries_give_the_mean_and_the_goal_shares_per_kind_and_overall():
    """Shares of runs within 1 % and 3 % of path; runs without a path left out of them."""
    pct = {1: ("chair", 0.5), 2: ("chair", 2.0), 3: ("chair", 9.5), 4: ("wheeled", 1.0)}
    runs = [
        {"seed": s, "kind": k, "aligned": True, "final_pct": p}
        | {m: 1.0 for m, _, _ in eval_family.METRICS if m != "final_pct"}
        for s, (k, p) in pct.items()
    ] + [
        {"seed": 5, "kind": "wheeled", "aligned": True}
        | dict.fromkeys((m for m, _, _ in eval_family.METRICS), math.nan)
    ]
    s = eval_family.summarise(runs, "kind") | eval_family.summarise(runs, None)
    assert s["chair"]["final_pct"]["mean"] == pytest.approx(4.0)
    assert s["chair"]["within_1pct_runs"] == pytest.approx(100.0 / 3.0)
    assert s["chair"]["within_3pct_runs"] == pytest.approx(200.0 / 3.0)
    assert s["wheeled"]["runs"] == 2 and s["wheeled"]["within_1pct_runs"] == 100.0
    assert s["all"]["runs"] == 5 and s["all"]["within_3pct_runs"] == 75.0
    assert s["all"]["final_pct"]["worst"] == 9.5 and s["all"]["final_pct"]["worst_seed"] == 3


def test_the_levelling_limit_is_the_tilt_the_accelerometers_errors_make():
    """A horizontal bias b tilts a perfect levelling by atan(b / g); a scale factor on
    the vertical axis does not; turned through the mounting, the same bias in chip axes
    gives the same angle."""
    run, _ = _synthetic(0.1, 0.1)
    g = 9.80665
    b = g * math.tan(math.radians(0.25))
    run.accel_bias_s_m_s2[:] = [b, 0.0, 0.0]
    assert eval_family.levelling_limit_deg(run, 5) == pytest.approx(0.25, abs=1e-9)
    run.spec.imu_errors = Adis16470ErrorParams(accel_scale_factor_ppm=(0.0, 0.0, 2000.0))
    assert eval_family.levelling_limit_deg(run, 5) == pytest.approx(
        math.degrees(math.atan(b / (g * 1.002))), abs=1e-9
    )
    run.spec.imu_errors = Adis16470ErrorParams()
    # Chip z along body x: the body then lies on its side, gravity along chip z again.
    C_bs = Rotation.from_euler("y", 90, degrees=True).as_matrix()
    run.spec.C_bs_imu = C_bs
    q_side = Rotation.from_euler("y", -90, degrees=True).as_quat(scalar_first=True)
    run.q_nb[:] = q_side
    assert eval_family.levelling_limit_deg(run, 5) == pytest.approx(0.25, abs=1e-9)
    assert eval_family.metrics(run, _)["tilt_level_deg"] == pytest.approx(0.25, abs=1e-9)


def test_a_zero_velocity_begun_while_the_truth_moves_is_a_false_rest():
    """Two zero-velocity stretches on a run at 1 m/s, one of them over the end of the run:
    two false rests; the same flags with the truth standing still: none."""
    run, out = _synthetic(0.01, 0.01)
    zupt = int(NavFlags.ZUPT)
    out.flags[100:200] |= zupt
    out.flags[5000:] |= zupt
    assert eval_family.metrics(run, out)["false_rests"] == 2
    run.v_n_m_s[:] = 0.0
    assert eval_family.metrics(run, out)["false_rests"] == 0
    out.flags[:] = int(NavFlags.ALIGNED)
    run.v_n_m_s[:, 0] = 1.0
    assert eval_family.metrics(run, out)["false_rests"] == 0


def test_a_stand_of_the_truth_without_a_zero_velocity_is_a_missed_rest():
    """The truth stands for 3 s and 0.5 s inside a 1 m/s run: with no zero velocity the
    long stand is a missed rest (the short one is too short to count); one zero-velocity
    sample in it, and it is not."""
    run, out = _synthetic(0.01, 0.01)
    run.v_n_m_s[1000:1300] = 0.0  # 3 s at 100 Hz
    run.v_n_m_s[2000:2050] = 0.0  # 0.5 s
    run.v_n_m_s[3000:3200, 0] = 0.004  # creeping below a rest's 5 mm/s: a stand too
    assert eval_family.metrics(run, out)["missed_rests"] == 2
    out.flags[1200] |= int(NavFlags.ZUPT)
    assert eval_family.metrics(run, out)["missed_rests"] == 1
    run.v_n_m_s[:] = 0.0  # standing throughout, the zero velocity at 12 s is in it
    assert eval_family.metrics(run, out)["missed_rests"] == 0


def test_the_kind_and_rate_lists_choose_runs():
    """``--kind`` and ``--rate`` keep the runs of those kinds and IMU rates (both lists at
    once: both hold), and a kind not known or a rate that is no number is refused by
    name."""
    from sinsd.sim.family import draw

    specs = [draw(s) for s in range(200, 260)]
    kept = eval_family.select(specs, "chair,wheeled", "100, 2000")
    assert kept and all(s.kind in ("chair", "wheeled") for s in kept)
    assert all(s.imu_rate_hz in (100.0, 2000.0) for s in kept)
    assert len(kept) == sum(
        s.kind in ("chair", "wheeled") and s.imu_rate_hz in (100.0, 2000.0) for s in specs
    )
    assert eval_family.select(specs, None, None) == specs
    with pytest.raises(ValueError, match="--kind: unknown"):
        eval_family.select(specs, "boat", None)
    with pytest.raises(ValueError, match="--rate: not a list of numbers"):
        eval_family.select(specs, None, "fast")


def test_seed_lists_count_from_the_report_set_only():
    """``0-19`` of the report set is 10000–10019; the wide set's numbers are its seeds
    (``200-209``), and one below it is refused rather than moved."""
    from sinsd.sim.family import DEV_WIDE_SEEDS, REPORT_SEEDS

    assert eval_family.parse_seeds("0-2", REPORT_SEEDS) == [10000, 10001, 10002]
    assert eval_family.parse_seeds("200-202,1999", DEV_WIDE_SEEDS, relative=False) == [
        200,
        201,
        202,
        1999,
    ]
    with pytest.raises(ValueError, match="seed 192 is not in the set"):
        eval_family.parse_seeds("192", DEV_WIDE_SEEDS, relative=False)
