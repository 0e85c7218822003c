"""``sinsd simulate`` end to end: world → emulated chips → real drivers → CSV → navigator.

Oracles: the trajectory and field models evaluated independently at the CSV's times, the
chips' documented resolution (0.1 °/s and 1.25 mg per 16-bit LSB, 75 LSB/µT at cycle
count 200), the data-sheet noise figures, the declared chip clock offsets, and the
world's record of when each magnetometer measurement was made. ``simulate`` brings the
chips up and samples them as ``sinsd run --sim`` does (``open_sensors``, ``run_sync``,
``Pipeline``): a test checks it gives exactly the samples of that path.
"""

from __future__ import annotations

import io
import math
from pathlib import Path

import numpy as np
import pytest

from sinsd import cli, config
from sinsd.cli import CliError
from sinsd.config import HardwareConfig, SimConfig
from sinsd.conventions import DEG, G0_M_S2
from sinsd.daemon import simulate as simulate_module
from sinsd.daemon.factory import SimFactory, open_sensors, run_sync
from sinsd.daemon.simulate import simulate_to_csv
from sinsd.hw.emulated import RM3100_TMRC_INTERVAL_NS, rm3100_axis_time_ns
from sinsd.nav.navigator import Navigator
from sinsd.pipeline import Pipeline
from sinsd.recording import (
    SensorCsvSink,
    SensorRow,
    read_pose_csv,
    read_sensor_csv,
    read_sensor_samples,
)
from sinsd.samples import ImuSample, MagSample, NavSolution
from sinsd.sim.allan import overlapping_adev
from sinsd.sim.sensor_errors import (
    Adis16470ErrorParams,
    MagneticEnvironment,
    Rm3100ErrorParams,
)
from sinsd.sim.trajectory import SCENARIOS, make_trajectory
from sinsd.sim.world import DEFAULT_START_NS

GYRO_LSB_RAD_S = 0.1 * DEG
ACCEL_LSB_M_S2 = 1.25e-3 * G0_M_S2
MAG_LSB_UT = 1.0 / 75.0  # cycle count 200
NS = 1_000_000_000

WHITE_ONLY = Adis16470ErrorParams(
    gyro_turn_on_bias_sigma_deg_s=0.0,
    accel_turn_on_bias_sigma_mg=0.0,
    gyro_bias_instability_deg_h=0.0,
    accel_bias_instability_ug=0.0,
)
"""Data-sheet white noise (ARW, VRW) and no bias, so each sample is truth + noise."""


class Collect:
    """A pipeline sink keeping every sample it is handed, in arrival order."""

    def __init__(self) -> None:
        self.samples: list[ImuSample | MagSample] = []

    def imu(self, s: ImuSample) -> None:
        self.samples.append(s)

    def mag(self, s: MagSample) -> None:
        self.samples.append(s)

    def solution(self, sol: NavSolution, s: ImuSample) -> None:
        pass


def _direct(
    scenario: str,
    duration_s: float,
    *,
    seed: int,
    hw: HardwareConfig | None = None,
    mag_drdy_line: bool = False,
    imu_low_words: bool = False,
    **world_kwargs,
):
    """The daemon's bring-up and sampling on the simulated clock: (samples, sensors, world)."""
    sim = SimConfig(scenario=scenario, duration_s=duration_s, seed=seed)
    factory = SimFactory(sim, realtime=False, mag_drdy_line=mag_drdy_line, **world_kwargs)
    sink = Collect()
    with open_sensors(factory, hw or HardwareConfig(), imu_low_words=imu_low_words) as sensors:
        pipeline = Pipeline(None, sink, imu_period_s=1.0 / sensors.imu_rate_hz)
        run_sync(sensors, pipeline, factory.world.end_ns)
    return sink.samples, sensors, factory.world


def _simulate_cli_run(argv: list[str]) -> int:
    """The subcommand's function, so that CliError reaches the test."""
    args = cli.build_parser().parse_args(argv)
    return args.func(args)


def _split(rows: list[SensorRow]) -> tuple[np.ndarray, ...]:
    imu = [r for r in rows if r.omega_s_rad_s is not None]
    mag = [r for r in rows if r.mag_s_uT is not None]
    return (
        np.array([r.t_ns for r in imu], dtype=np.int64),
        np.array([r.omega_s_rad_s for r in imu]),
        np.array([r.f_s_m_s2 for r in imu]),
        np.array([r.t_ns for r in mag], dtype=np.int64),
        np.array([r.mag_s_uT for r in mag]),
    )


def _scenario_s(t_ns: np.ndarray) -> np.ndarray:
    return (t_ns - DEFAULT_START_NS) / NS


def test_cli_scenario_list_is_the_simulations() -> None:
    assert cli.SCENARIO_NAMES == SCENARIOS


def test_simulate_static_through_the_chips(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out, truth = tmp_path / "sensors.csv", tmp_path / "truth.csv"
    argv = ["simulate", "static", "--duration", "10", "--out", str(out), "--truth", str(truth)]
    assert _simulate_cli_run(argv) == 0
    summary = capsys.readouterr().err
    assert "simulate: static" in summary and "missed 0, corrupt 0, lost edges 0" in summary
    assert "mag samples (146 Hz)" in summary  # 100 requested: TMRC 0x94, capped by CC 200
    t_imu, gyro, acc, t_mag, mag = _split(list(read_sensor_csv(out)))
    assert 1900 <= len(t_imu) <= 2000
    # The magnetometer on its own schedule, at the chip's rate (TMRC 0x94 on its clock).
    assert len(t_mag) == pytest.approx(10.0 * NS / RM3100_TMRC_INTERVAL_NS[0x94], rel=0.03)
    assert np.all(np.diff(t_imu) > 0) and np.all(np.diff(t_mag) > 0)
    # The truth CSV has one row per IMU row, at exactly its time, level at the origin.
    table = read_pose_csv(truth)
    assert np.array_equal(np.round(table.t_s * 1e9).astype(np.int64), t_imu)
    assert np.allclose(table.q_nb, [1.0, 0.0, 0.0, 0.0]) and not np.any(table.p_n_m)
    # Every value is on the 16-bit grid: the magnetometer's whole LSBs; the IMU's at half
    # an LSB, since the driver centres the floored 16-bit word when the chip decimates.
    assert np.allclose(mag / MAG_LSB_UT, np.round(mag / MAG_LSB_UT), atol=1e-6)
    for values, lsb in ((gyro, GYRO_LSB_RAD_S), (acc, ACCEL_LSB_M_S2)):
        assert np.allclose(values / lsb - 0.5, np.round(values / lsb - 0.5), atol=1e-6)
    # Default sensors: turn-on biases within their 3σ, noise of the data-sheet size.
    assert np.all(np.abs(gyro.mean(axis=0)) < 3 * 0.2 * DEG + GYRO_LSB_RAD_S)
    assert np.all(np.abs(acc.mean(axis=0) - [0, 0, G0_M_S2]) < 3 * 4e-3 * G0_M_S2 + ACCEL_LSB_M_S2)
    # Magnetometer: hard and soft iron of the default installation on the ENU field.
    a_soft = Rm3100ErrorParams().soft_iron_matrix()
    hard = np.array(Rm3100ErrorParams().hard_iron_uT)
    expected = a_soft @ np.array(MagneticEnvironment().field_n_uT) + hard
    assert np.allclose(mag.mean(axis=0), expected, atol=0.01)
    assert np.all(np.abs(mag - expected) < 5 * 0.015 + MAG_LSB_UT)


def test_static_noise_and_quantisation_match_the_data_sheet(tmp_path: Path) -> None:
    out = tmp_path / "s.csv"
    with out.open("w") as fh:
        simulate_to_csv("static", 10.0, fh, seed=3, imu_rate_hz=200.0, imu_errors=WHITE_ONLY)
    _, gyro, acc, _, _ = _split(list(read_sensor_csv(out)))
    for values, truth, lsb, density in (
        (gyro, np.zeros(3), GYRO_LSB_RAD_S, WHITE_ONLY.gyro_noise_density_rad_s_sqrt_hz),
        (
            acc,
            np.array([0.0, 0.0, G0_M_S2]),
            ACCEL_LSB_M_S2,
            WHITE_ONLY.accel_noise_density_m_s2_sqrt_hz,
        ),
    ):
        sigma = density * math.sqrt(200.0)
        n = len(values)
        # The burst carries the upper half of a 32-bit value (floored); the driver adds
        # half an LSB back, so the mean is unbiased.
        err = values.mean(axis=0) - truth
        assert np.all(np.abs(err) < 0.03 * lsb + 4 * sigma / math.sqrt(n))
        # Noise plus the quantiser's own lsb²/12.
        assert np.allclose(values.std(axis=0), math.hypot(sigma, lsb / math.sqrt(12)), rtol=0.1)


def test_simulate_chair_matches_truth_at_the_chips_timing(tmp_path: Path) -> None:
    offset, latency_ns, seed = 0.002, 15_000, 5
    out, truth = tmp_path / "s.csv", tmp_path / "t.csv"
    with out.open("w") as fh, truth.open("w") as th:
        summary = simulate_to_csv(
            "chair",
            20.0,
            fh,
            th,
            seed=seed,
            imu_rate_hz=200.0,
            imu_errors=Adis16470ErrorParams.ideal(),
            mag_errors=Rm3100ErrorParams(
                noise_nT=0.0,
                hard_iron_uT=(0.0, 0.0, 0.0),
                soft_iron=((1, 0, 0), (0, 1, 0), (0, 0, 1)),
            ),
            imu_clock_offset=offset,
            mag_clock_offset=-0.01,
            edge_latency_ns=latency_ns,
            edge_jitter_ns=0,
        )
    assert summary.imu_missed == 0 and summary.imu_corrupt == 0 and summary.imu_lost_edges == 0
    assert summary.counters.imu_duplicate == summary.counters.mag_out_of_order == 0
    assert summary.mag_rate_hz == pytest.approx(NS / 6_846_667, rel=1e-6)
    t_imu, gyro, acc, t_mag, mag = _split(list(read_sensor_csv(out)))
    traj = make_trajectory("chair", 20.0, seed)
    assert any(s.kind == "push" for s in traj.segments)
    # The decimation filter: each output is the mean of the 10 internal 2 kHz samples up
    # to its DR pulse, then the burst floors it to its 16-bit word and the driver adds half
    # an LSB back (within ±½ LSB).
    internal_ns = NS / (2000.0 * (1.0 + offset))
    t_dr = t_imu - latency_ns
    window = traj.truth(_scenario_s((t_dr[:, None] - np.arange(10) * internal_ns).ravel()))
    for meas, true, lsb in (
        (gyro, window.omega_b_rad_s, GYRO_LSB_RAD_S),
        (acc, window.f_b_m_s2, ACCEL_LSB_M_S2),
    ):
        short = (true.reshape(-1, 10, 3).mean(axis=1) - meas) / lsb
        assert short.min() > -0.5 - 1e-3 and short.max() < 0.5 + 1e-3
    assert np.max(np.linalg.norm(acc[:, :2], axis=1)) > 0.3  # it was pushed
    # The truth CSV is the trajectory at the IMU rows' times.
    table = read_pose_csv(truth)
    assert np.array_equal(np.round(table.t_s * 1e9).astype(np.int64), t_imu)
    at_rows = traj.truth(_scenario_s(t_imu))
    assert np.allclose(table.q_nb, at_rows.q_nb, atol=2e-9)
    assert np.allclose(table.p_n_m, at_rows.p_n_m, atol=2e-6)
    # Magnetometer at the TMRC 0x94 rate on its own (1 % slow) clock.
    rate_hz = (len(t_mag) - 1) * NS / (t_mag[-1] - t_mag[0])
    assert rate_hz == pytest.approx(NS / RM3100_TMRC_INTERVAL_NS[0x94] * 0.99, rel=0.002)
    # Its timestamps estimate the measurement's middle to ±0.25 ms (half the poll interval)
    # plus the chip's conversion time against the data sheet's: the field at them.
    mag_truth = traj.truth(_scenario_s(t_mag))
    field = MagneticEnvironment().field_b_uT(mag_truth.t_s, mag_truth.q_nb, mag_truth.p_n_m)
    err = np.abs(mag - field)
    rest = mag_truth.t_s < traj.segments[0].t_end_s
    assert np.all(err[rest] <= MAG_LSB_UT / 2 + 1e-9)
    rate = np.linalg.norm(mag_truth.omega_b_rad_s, axis=1)[:, None]
    assert np.all(err <= MAG_LSB_UT / 2 + rate * np.linalg.norm(field, axis=1)[:, None] * 3e-4)


def test_field_samples_come_at_the_chips_rate_not_the_imus(tmp_path: Path) -> None:
    # The magnetometer is polled on its own schedule: at a 50 Hz IMU it still gives all of
    # its ~143 Hz (TMRC 0x94 on the model's clock), several between two IMU samples.
    out = tmp_path / "s.csv"
    with out.open("w") as fh:
        summary = simulate_to_csv("static", 5.0, fh, seed=4, imu_rate_hz=50.0, mag_clock_offset=0)
    t_imu, _, _, t_mag, _ = _split(list(read_sensor_csv(out)))
    assert summary.imu_rows == len(t_imu) and summary.mag_rows == len(t_mag)
    assert summary.rows == len(t_imu) + len(t_mag)  # no two samples share a time here
    chip_hz = NS / RM3100_TMRC_INTERVAL_NS[0x94]
    assert (len(t_mag) - 1) * NS / (t_mag[-1] - t_mag[0]) == pytest.approx(chip_hz, rel=1e-4)
    per_imu_interval = np.bincount(np.searchsorted(t_imu, t_mag))
    assert set(per_imu_interval[1:-1].tolist()) == {2, 3}
    assert summary.counters.mag_sigma_max_ns <= 250_000  # ± half the 0.5 ms poll interval


def test_same_seed_same_recording() -> None:
    runs = []
    for seed in (11, 11, 12):
        out = io.StringIO()
        simulate_to_csv("static", 2.0, out, seed=seed)
        runs.append(out.getvalue())
    assert runs[0] == runs[1]
    assert runs[0] != runs[2]


def test_simulated_chair_replay_attitude_error(tmp_path: Path) -> None:
    out, truth = tmp_path / "chair.csv", tmp_path / "truth.csv"
    argv = ["simulate", "chair", "--duration", "60", "--seed", "2", "--out", str(out)]
    assert _simulate_cli_run([*argv, "--truth", str(truth)]) == 0
    # The world's installation calibration (what `sinsd calibrate` finds on a tumble run).
    soft, hard = Rm3100ErrorParams().ideal_calibration()
    cfg = config.with_calibration(config.load(None), hard, soft)
    nav = Navigator(cfg.navigation)
    q_est, t_est = [], []

    class Poses:
        def imu(self, s: ImuSample) -> None:
            pass

        def mag(self, s: MagSample) -> None:
            pass

        def solution(self, sol: NavSolution, s: ImuSample) -> None:
            if nav.aligned:
                q_est.append(sol.q_nb.copy())
                t_est.append(s.t_ns)

    pipeline = Pipeline(nav, Poses())
    pipeline.feed(read_sensor_samples(out))
    c = pipeline.counters
    assert c.imu_duplicate == c.imu_out_of_order == c.mag_out_of_order == c.time_gaps == 0
    assert nav.counters.mag_stale == 0  # every field sample within the age limit
    table = read_pose_csv(truth)
    t_truth = np.round(table.t_s * 1e9).astype(np.int64)
    idx = np.searchsorted(t_truth, t_est)
    assert np.array_equal(t_truth[idx], t_est)
    dot = np.abs(np.sum(np.array(q_est) * table.q_nb[idx], axis=1))
    err_deg = np.degrees(2.0 * np.arccos(np.clip(dot, 0.0, 1.0)))
    assert len(err_deg) > 0.6 * len(t_truth)
    assert err_deg.mean() < 2.0
    assert np.percentile(err_deg, 95) < 4.0


def test_static_allan_deviation_through_the_chips() -> None:
    """σ(τ = 1 s) is the ARW / VRW through the 32-bit path; the 16-bit burst adds lsb²/12.

    At 100 Hz the 16-bit quantisation alone would add 12 % (gyro) and 15 % (accel) to
    σ(1 s), inside the 20 % of the data-sheet check but with little margin, so the chips
    are read with their *_LOW words and the 16-bit values are derived from the same data.
    """
    rate_hz = 100.0
    hw = HardwareConfig(imu_rate_hz=rate_hz, mag_enabled=False)
    samples, sensors, _ = _direct("static", 400.0, seed=1, hw=hw, imu_low_words=True)
    assert sensors.imu.stats.missed_samples == 0 and sensors.mag is None
    assert all(isinstance(s, ImuSample) for s in samples)
    assert len(samples) == pytest.approx(400.0 * rate_hz, rel=0.01)
    gyro = np.array([s.omega_s_rad_s for s in samples])
    acc = np.array([s.f_s_m_s2 for s in samples])
    params = Adis16470ErrorParams()
    for values, density, lsb in (
        (gyro, params.gyro_noise_density_rad_s_sqrt_hz, GYRO_LSB_RAD_S),
        (acc, params.accel_noise_density_m_s2_sqrt_hz, ACCEL_LSB_M_S2),
    ):
        _, adev = overlapping_adev(values, rate_hz, [1.0])
        assert np.all(np.abs(adev[0] / density - 1.0) < 0.2), adev[0] / density
        # The burst's 16-bit word is the upper half of the same 32-bit value.
        burst = np.floor(values / lsb + 1e-9) * lsb
        _, adev16 = overlapping_adev(burst, rate_hz, [1.0])
        predicted = math.hypot(density, lsb / math.sqrt(12.0 * rate_hz))
        assert np.all(np.abs(adev16[0] / predicted - 1.0) < 0.1), adev16[0] / predicted


def test_cli_refuses_bad_input(tmp_path: Path) -> None:
    out = str(tmp_path / "x.csv")
    with pytest.raises(CliError, match="unknown scenario 'walk'; choose one of static"):
        _simulate_cli_run(["simulate", "walk", "--duration", "10", "--out", out])
    with pytest.raises(CliError, match="imu_rate_hz: must be ≤ 2000, got 5000"):
        _simulate_cli_run(
            ["simulate", "static", "--duration", "2", "--out", out, "--imu-rate", "5000"]
        )
    with pytest.raises(CliError, match="chair needs duration_s"):
        _simulate_cli_run(["simulate", "chair", "--duration", "5", "--out", out])
    with pytest.raises(CliError, match="different files"):
        _simulate_cli_run(["simulate", "static", "--duration", "2", "--out", out, "--truth", out])
    with pytest.raises(CliError, match="cannot write"):
        _simulate_cli_run(
            ["simulate", "static", "--duration", "2", "--out", str(tmp_path / "no" / "x")]
        )


@pytest.mark.parametrize("mag_drdy_line", [False, True])
def test_simulate_gives_the_samples_of_the_daemons_path(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, mag_drdy_line: bool
) -> None:
    """One pipeline: simulate_to_csv and open_sensors + run_sync + Pipeline, same scenario
    and seed, give the same IMU and field samples, values and times exactly."""
    kept: list[ImuSample | MagSample] = []

    class Tee(SensorCsvSink):
        """simulate's CSV sink, keeping the samples it is handed as well."""

        def imu(self, s: ImuSample) -> None:
            kept.append(s)
            super().imu(s)

        def mag(self, s: MagSample) -> None:
            kept.append(s)
            super().mag(s)

    monkeypatch.setattr(simulate_module, "SensorCsvSink", Tee)
    out = tmp_path / "s.csv"
    with out.open("w") as fh:
        summary = simulate_to_csv("chair", 20.0, fh, seed=21, mag_drdy_line=mag_drdy_line)
    direct, sensors, _ = _direct("chair", 20.0, seed=21, mag_drdy_line=mag_drdy_line)
    assert len(direct) > 6000
    assert kept == direct  # dataclass equality: every field, t_ns and t_sigma_ns included
    n_mag = sum(isinstance(s, MagSample) for s in direct)
    assert (summary.imu_rows, summary.mag_rows) == (len(direct) - n_mag, n_mag)
    assert sensors.mag is not None and (sensors.mag.drdy is not None) == mag_drdy_line
    # The CSV carries them in time order: times exactly, values to ten significant digits.
    from_csv = list(read_sensor_samples(out))
    ordered = sorted(direct, key=lambda s: (s.t_ns, isinstance(s, ImuSample)))
    assert [(type(s), s.t_ns) for s in from_csv] == [(type(s), s.t_ns) for s in ordered]
    for a, b in zip(from_csv, ordered, strict=True):
        if isinstance(a, ImuSample):
            assert isinstance(b, ImuSample)
            np.testing.assert_allclose(a.omega_s_rad_s, b.omega_s_rad_s, rtol=1e-9, atol=1e-12)
            np.testing.assert_allclose(a.f_s_m_s2, b.f_s_m_s2, rtol=1e-9)
        else:
            assert isinstance(b, MagSample)
            np.testing.assert_allclose(a.mag_s_uT, b.mag_s_uT, rtol=1e-9)


@pytest.mark.parametrize("mag_drdy_line", [False, True])
def test_field_timestamps_are_within_their_reported_sigma(mag_drdy_line: bool) -> None:
    """Each field sample's t_ns is the middle of the measurement the world made, to within
    its t_sigma_ns (polled: ± half the poll interval; DRDY: 0, plus the edge latency),
    once the data sheet's conversion time is told apart from the chip's own."""
    latency_ns = 15_000
    samples, sensors, world = _direct(
        "chair",
        20.0,
        seed=22,
        mag_drdy_line=mag_drdy_line,
        edge_latency_ns=latency_ns,
        edge_jitter_ns=0,
    )
    mags = [s for s in samples if isinstance(s, MagSample)]
    assert len(mags) == pytest.approx(world.mag_output_rate_hz * 19.0, rel=0.05)
    t = np.array([s.t_ns for s in mags])
    sigma = np.array([s.t_sigma_ns for s in mags])
    true_mid = np.array(world.mag_measurement_ns)
    diff = t[:, None] - true_mid[None, :]
    k = np.argmin(np.abs(diff), axis=1)
    assert np.all(np.diff(k) == 1)  # each measurement once
    assert sensors.mag is not None
    chip_conv_ns = 3 * rm3100_axis_time_ns(200) / (1.0 + world.mag_clock_offset)
    bias_ns = (chip_conv_ns - sensors.mag.conversion_time_ns) / 2
    assert abs(bias_ns) < 100_000
    err = diff[np.arange(len(t)), k] - bias_ns
    if mag_drdy_line:
        assert np.all(sigma == 0)
        assert np.all(np.abs(err - latency_ns) <= 2)
    else:
        assert np.all(np.abs(err) <= sigma + 2)
        assert sigma.max() <= 250_000
        # Far better than the old ±half an IMU period (2.5 ms at 200 Hz).
        assert np.abs(err).max() < 260_000
