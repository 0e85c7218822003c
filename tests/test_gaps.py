"""Input gaps: short ones are carried by the gyro, long ones never integrated as a step."""

from __future__ import annotations

import dataclasses
import math
from types import SimpleNamespace

import numpy as np
import pytest
from test_dead_reckoning import RATE, REST, chair, during, stream

from sinsd.nav.eskf import EskfParams
from sinsd.nav.navigator import Navigator, NavigatorParams
from sinsd.pipeline import NullSink, Pipeline
from sinsd.samples import NavFlags
from synthetic import imu_sample, mag_sample


class Collect(NullSink):
    def __init__(self) -> None:
        self.t, self.p, self.v, self.pvar, self.flags = [], [], [], [], []

    def solution(self, sol, s) -> None:
        self.t.append(sol.t_ns * 1e-9)
        self.p.append(sol.p_n_m.copy())
        self.v.append(sol.v_n_m_s.copy())
        self.pvar.append(sol.p_var_m2.copy())
        self.flags.append(int(sol.flags))


def run_with_gap(gap_from_s: float, gap_s: float, params=None):
    """The pushed-chair stream with every sample in [gap_from_s, gap_from_s + gap_s) lost."""
    s = stream()
    nav = Navigator(params or chair())
    sink = Collect()
    pipe = Pipeline(nav, sink, imu_period_s=1.0 / RATE)
    t_s = s.t_ns * 1e-9 - s.t_ns[0] * 1e-9
    for k in range(len(s.t_ns)):
        if gap_from_s <= t_s[k] < gap_from_s + gap_s:
            continue
        pipe.mag(mag_sample(s, k))
        pipe.imu(imu_sample(s, k))
    return SimpleNamespace(
        nav=nav,
        pipe=pipe,
        t=np.array(sink.t) - s.t_ns[0] * 1e-9,
        p=np.array(sink.p),
        v=np.array(sink.v),
        pvar=np.array(sink.pvar),
        flags=np.array(sink.flags),
    )


def has(flags, flag):
    return (flags & int(flag)) > 0


def _eskf_chair():
    return NavigatorParams(filter="eskf", eskf=EskfParams(planar=True, mag_tilt=False))


@pytest.mark.parametrize("make", [chair, _eskf_chair], ids=["article", "eskf"])
def test_a_long_gap_while_moving_freezes_position_and_invalidates_until_the_next_rest(make):
    # 1 s lost in the middle of the first push (4–7 s), at its fastest.
    r = run_with_gap(5.0, 1.0, make())
    nav, pipe, t, p, v, pvar, flags = r.nav, r.pipe, r.t, r.p, r.v, r.pvar, r.flags
    after = int(np.searchsorted(t, 6.0))
    before = after - 1
    assert pipe.counters.time_gaps == 1 and abs(pipe.gaps[0].length_s - 1.0) < 0.01
    assert nav.counters.gaps_bridged == 1
    assert has(flags[after], NavFlags.DR_INVALID) and has(flags[after], NavFlags.MISSED_INPUT)
    # Frozen over the gap, not integrated with the old velocity for 1 s (> 0.3 m): the
    # eskf's measurements of that step may still move it by their correlations (mm).
    assert np.linalg.norm(p[after] - p[before]) < 0.005
    speed = float(np.linalg.norm(v[before]))
    assert speed > 0.3
    assert pvar[after][0] >= pvar[before][0] + (speed * 1.0) ** 2 * 0.99
    # Invalid until the next rest re-establishes the velocity, and not after it.
    next_rest = REST[1]
    invalid = has(flags, NavFlags.DR_INVALID)
    assert invalid[(t > 6.0) & (t < 7.0)].all()
    assert not invalid[during(t, [(next_rest[0] + 0.5, next_rest[1])])].any()
    assert not invalid[t < 5.0].any()


def test_a_short_gap_is_integrated_and_flagged():
    r = run_with_gap(5.0, 0.1)
    nav, pipe, t, p, flags = r.nav, r.pipe, r.t, r.p, r.flags
    after = int(np.searchsorted(t, 5.1))
    assert pipe.counters.time_gaps == 1
    assert nav.counters.gaps_bridged == 0
    assert has(flags[after], NavFlags.MISSED_INPUT)
    assert not has(flags, NavFlags.DR_INVALID).any()
    # Carried across: the position moved on over the gap.
    assert np.linalg.norm(p[after] - p[after - 1]) > 0.02


def test_a_very_long_gap_restarts_the_alignment():
    # A gap longer than realign_gap_s in the second rest: the navigator aligns again at
    # the next rest long enough (12.6–13.9 s).
    params = dataclasses.replace(chair(), realign_gap_s=0.5)
    r = run_with_gap(8.0, 0.6, params)
    nav, t, p, pvar, flags = r.nav, r.t, r.p, r.pvar, r.flags
    after = int(np.searchsorted(t, 8.6))
    assert nav.counters.realignments == 1
    assert not has(flags[after], NavFlags.ALIGNED)
    assert has(flags[-1], NavFlags.ALIGNED)
    assert np.all(np.isfinite(p)) and math.isfinite(float(pvar[-1][0]))


def test_replay_reports_each_gap_and_strict_fails_on_it(tmp_path, capsys):
    from sinsd import cli
    from sinsd.recording import SensorCsvWriter

    s = stream()
    path = tmp_path / "gap.csv"
    t0 = int(s.t_ns[0])
    with open(path, "w", encoding="ascii", newline="") as fh:
        w = SensorCsvWriter(fh)
        for k in range(len(s.t_ns)):
            t = int(s.t_ns[k])
            if 5.0 <= (t - t0) * 1e-9 < 5.75:
                continue
            w.write(t, s.omega_b[k], s.f_b[k], s.m_b[k])
    out = tmp_path / "poses.csv"
    assert cli.main(["replay", str(path), "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "time gaps 1" in err
    assert "time gap of 0.755 s before t = " in err
    assert cli.main(["replay", str(path), "--out", str(out), "--strict"]) == 2
    assert "--strict: 1 time gaps (longest 0.755 s)" in capsys.readouterr().err


def test_replay_of_a_bad_input_keeps_the_earlier_pose_file(tmp_path, capsys):
    from sinsd import cli

    good = tmp_path / "poses.csv"
    good.write_text("an earlier run\n", encoding="utf-8")
    bad = tmp_path / "bad.csv"
    bad.write_text(
        "t_s,gyr_x_rad_s,gyr_y_rad_s,gyr_z_rad_s,acc_x_m_s2,acc_y_m_s2,acc_z_m_s2,"
        "mag_x_uT,mag_y_uT,mag_z_uT\n1.0,0,0,0,0,0,9.8,,,\n1.01,0,0,x,0,0,9.8,,,\n",
        encoding="ascii",
    )
    assert cli.main(["replay", str(bad), "--out", str(good)]) == 2
    assert good.read_text(encoding="utf-8") == "an earlier run\n"
    assert "(the 1 poses before it are in" in capsys.readouterr().err
    assert (tmp_path / "poses.csv.partial").read_text(encoding="utf-8").count("\n") == 2


def test_replay_of_magnetometer_rows_only_is_an_error(tmp_path, capsys):
    from sinsd import cli

    mag_only = tmp_path / "mag.csv"
    mag_only.write_text(
        "t_s,gyr_x_rad_s,gyr_y_rad_s,gyr_z_rad_s,acc_x_m_s2,acc_y_m_s2,acc_z_m_s2,"
        "mag_x_uT,mag_y_uT,mag_z_uT\n1.0,,,,,,,20,0,-40\n1.1,,,,,,,20,0,-40\n",
        encoding="ascii",
    )
    assert cli.main(["replay", str(mag_only), "--out", str(tmp_path / "p.csv")]) == 2
    assert "no IMU samples" in capsys.readouterr().err


def test_a_binary_calibration_file_is_a_clear_error(tmp_path, capsys):
    from sinsd import cli

    cal = tmp_path / "magcal.toml"
    cal.write_bytes(b"\x89PNG\r\n\x1a\n\x00\xff\xfe")
    csv = tmp_path / "s.csv"
    csv.write_text(
        "t_s,gyr_x_rad_s,gyr_y_rad_s,gyr_z_rad_s,acc_x_m_s2,acc_y_m_s2,acc_z_m_s2,"
        "mag_x_uT,mag_y_uT,mag_z_uT\n1.0,0,0,0,0,0,9.8,,,\n",
        encoding="ascii",
    )
    assert cli.main(["replay", str(csv), "--calibration", str(cal)]) == 2
    err = capsys.readouterr().err
    assert "not a text file" in err and "Traceback" not in err
