"""The `sinsd` command line, end to end on small synthetic files."""

import re

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sinsd import __version__, config
from sinsd.cli import main
from sinsd.recording import SensorCsvWriter, read_pose_csv
from synthetic import rotating


@pytest.fixture
def recording(tmp_path):
    s = rotating(
        100,
        3.0,
        [(3, [0.2, -0.1, 0.3])],
        gyro_sigma=0.002,
        acc_sigma=0.02,
        mag_sigma=0.05,
        q0=Rotation.from_euler("z", 30, degrees=True),
    )
    path = tmp_path / "sensors.csv"
    with path.open("w") as fh:
        w = SensorCsvWriter(fh)
        for k in range(len(s.t_ns)):
            w.write(int(s.t_ns[k]), s.omega_b[k], s.f_b[k], s.m_b[k] if k % 2 == 0 else None)
    truth = tmp_path / "truth.csv"
    with truth.open("w") as fh:
        fh.write("t_s,qw,qx,qy,qz,p_x_m,p_y_m,p_z_m,v_x_m_s,v_y_m_s,v_z_m_s\n")
        for t, q in zip(s.t_ns, s.q_nb, strict=True):
            fh.write(f"{t * 1e-9:.9f},{q[0]},{q[1]},{q[2]},{q[3]},0,0,0,0,0,0\n")
    return path, truth, s


def test_replay_writes_one_pose_per_imu_row_and_reports_truth(recording, tmp_path, capsys):
    path, truth, s = recording
    out = tmp_path / "poses.csv"
    assert main(["replay", str(path), "--out", str(out), "--truth", str(truth)]) == 0
    poses = read_pose_csv(out)
    assert len(poses.t_s) == len(s.t_ns)
    err = capsys.readouterr().err
    m = re.search(r"attitude error vs truth over \d+ aligned poses: mean ([0-9.]+)°", err)
    assert m and float(m.group(1)) < 1.0


def test_replay_with_calibration_override(recording, tmp_path):
    path, _, _ = recording
    cal = config.load_magcal  # the file format round trip is tested in test_config
    magcal = tmp_path / "magcal.toml"
    magcal.write_text(
        "[magnetometer]\nhard_iron_uT = [0, 0, 0]\nsoft_iron = [[1, 0, 0], [0, 1, 0], [0, 0, 1]]\n"
    )
    assert cal(magcal).samples == 0
    out = tmp_path / "p.csv"
    assert main(["replay", str(path), "--calibration", str(magcal), "--out", str(out)]) == 0
    missing = tmp_path / "nope.toml"
    assert main(["replay", str(path), "--calibration", str(missing), "--out", str(out)]) == 2


def test_calibrate_writes_a_calibration_the_config_loads(tmp_path, capsys):
    rng = np.random.default_rng(0)
    field = np.array([0.0, 20.0, -45.0])
    hard = np.array([5.0, -3.0, 8.0])
    m = Rotation.random(2000, random_state=1).inv().apply(field) + hard
    m += 0.05 * rng.standard_normal(m.shape)
    path = tmp_path / "tumble.csv"
    with path.open("w") as fh:
        w = SensorCsvWriter(fh)
        for k, v in enumerate(m):
            w.write(1_000_000_000 + k * 10_000_000, mag_s_uT=v)
    out = tmp_path / "magcal.toml"
    assert main(["calibrate", str(path), "--out", str(out)]) == 0
    assert "rms residual" in capsys.readouterr().out
    cal = config.load_magcal(out)
    assert np.allclose(cal.hard_iron_uT, hard, atol=0.05)


def test_errors_are_reported_without_traceback(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("[navigation]\nframe = 'up'\n")
    csv = tmp_path / "s.csv"
    csv.write_text("t_s,gyr_x_rad_s\n1,2\n")
    assert main(["replay", str(csv), "--config", str(bad)]) == 2
    assert "navigation.frame: 'up' is not one of" in capsys.readouterr().err
    assert main(["replay", str(csv)]) == 2
    assert ":1: not a sensor CSV header" in capsys.readouterr().err
    few = tmp_path / "few.csv"
    few.write_text(
        "t_s,gyr_x_rad_s,gyr_y_rad_s,gyr_z_rad_s,acc_x_m_s2,acc_y_m_s2,acc_z_m_s2,"
        "mag_x_uT,mag_y_uT,mag_z_uT\n1.0,,,,,,,1,2,3\n"
    )
    assert main(["calibrate", str(few), "--out", str(tmp_path / "c.toml")]) == 2
    assert "calibration refused" in capsys.readouterr().err


def test_version(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    assert __version__ in capsys.readouterr().out


def test_replay_reports_what_the_pipeline_dropped_and_the_gaps(recording, tmp_path, capsys):
    path, _, s = recording
    rows = path.read_text().splitlines()
    # Repeat one IMU row and cut 50 ms out of the recording.
    k = 100
    edited = [*rows[: k + 1], rows[k], *rows[k + 1 : 150], *rows[155:]]
    bad = tmp_path / "edited.csv"
    bad.write_text("\n".join(edited) + "\n")
    out = tmp_path / "poses.csv"
    assert main(["replay", str(bad), "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "duplicate or out-of-order samples 1 IMU, 0 field" in err
    assert "time gaps 1" in err and "replay: time gap of 0.060 s before t = " in err
    assert len(read_pose_csv(out).t_s) == len(s.t_ns) - 5  # one pose per admitted sample


def _status():
    from sinsd.transport import status as st

    return st.Status(
        uptime_s=42.0,
        state="running",
        aligned=True,
        flags=3,
        prefix="sinsd/robot",
        sensors="simulated world 'static' (seed 0)",
        rates_hz=st.Rates(imu=200.0, mag=142.9, pose=50.0, imu_nominal=200.0, mag_nominal=146.1),
        imu=st.ImuHealth(samples=8400, missed=2, time_gaps=1),
        mag=st.MagHealth(mode="polled", samples=6000, t_sigma_us_mean=250.0, t_sigma_us_max=3500.0),
        gating=st.Gating(acc_rejected=0.0125, mag_applied=0.98),
        latency_us=st.Latency(p50=80.0, p99=200.0, max=900.0, n=200),
        calibration=st.Calibration(source="configuration (magcal.toml)"),
    )


def test_status_prints_the_typed_status(monkeypatch, capsys):
    from sinsd import client

    asked = []

    def query_status(prefix, connect, timeout_s):
        asked.append((prefix, connect, timeout_s))
        return _status()

    monkeypatch.setattr(client, "query_status", query_status)
    argv = ["status", "--prefix", "sinsd/robot", "--connect", "tcp/10.0.0.2:7447"]
    assert main(argv) == 0
    assert asked == [("sinsd/robot", ("tcp/10.0.0.2:7447",), 2.0)]
    out = capsys.readouterr().out
    assert out.startswith("sinsd/robot: running, up 42 s, simulated world 'static'")
    assert "imu 200.0 Hz (nominal 200), mag 142.9 Hz, pose 50.0 Hz" in out
    assert "8400 samples, 2 missed" in out and "1 time gaps" in out
    assert "6000 samples (polled)" in out and "time ±250 µs (max 3500)" in out
    assert "acc rejected 1.2%" in out and "mag applied 98.0%, rejected -, stale -" in out
    assert "p50 80 µs, p99 200 µs, max 900 µs" in out
    assert "calibration configuration (magcal.toml)" in out
    # Without a magnetometer there is no mag line; --json is the document itself.
    import dataclasses
    import json

    bare = dataclasses.replace(_status(), mag=None)
    monkeypatch.setattr(client, "query_status", lambda *a: bare)
    assert main(["status"]) == 0
    assert "  mag  " not in capsys.readouterr().out
    assert main(["status", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc == bare.to_dict() and doc["mag"] is None


def test_status_says_when_no_daemon_answers(monkeypatch, capsys):
    from sinsd import client

    monkeypatch.setattr(client, "query_status", lambda *a: None)
    assert main(["status", "--prefix", "sinsd/none", "--timeout", "0.1"]) == 1
    err = capsys.readouterr().err
    assert "no daemon answered on sinsd/none/status" in err and "within 0.1 s" in err


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["run", "--sim", "walk"], "unknown scenario 'walk'; choose one of static, chair"),
        (["run", "--sim", "static", "--duration", "0"], "--duration must be positive"),
        (["simulate", "static", "--duration", "-1", "--out", "x.csv"], "--duration must be"),
    ],
)
def test_run_and_simulate_refuse_bad_arguments(argv, needle, capsys):
    assert main(argv) == 2
    assert needle in capsys.readouterr().err
