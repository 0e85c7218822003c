import io

import pytest

from sinsd.recording import (
    SENSOR_HEADER,
    PoseCsvWriter,
    RecordingError,
    SensorCsvSink,
    SensorCsvWriter,
    read_pose_csv,
    read_sensor_csv,
    read_sensor_samples,
)
from sinsd.samples import ImuSample, MagSample, NavFlags, NavSolution

HEADER = ",".join(SENSOR_HEADER)


def write(tmp_path, *lines, header=HEADER):
    p = tmp_path / "s.csv"
    p.write_text("\n".join([header, *lines]) + "\n")
    return p


def test_round_trip_mixed_rows(tmp_path):
    buf = io.StringIO()
    w = SensorCsvWriter(buf)
    w.write(1_000_000_000, (0.1, 0.2, 0.3), (0.0, 0.0, 9.81), None)
    w.write(1_002_500_000, None, None, (20.0, 0.0, -45.0))
    w.write(1_005_000_000, (0.1, 0.2, 0.3), (0.0, 0.0, 9.81), (20.5, 0.1, -45.0))
    p = tmp_path / "r.csv"
    p.write_text(buf.getvalue())
    rows = list(read_sensor_csv(p))
    assert [r.t_ns for r in rows] == [1_000_000_000, 1_002_500_000, 1_005_000_000]
    assert rows[0].mag_s_uT is None and rows[1].omega_s_rad_s is None
    assert rows[2].mag_s_uT == (20.5, 0.1, -45.0)
    assert rows[0].f_s_m_s2 == (0.0, 0.0, 9.81)


def test_rows_as_typed_samples(tmp_path):
    p = write(
        tmp_path,
        "1.0,0.1,0.2,0.3,0,0,9.81,,,",
        "1.0025,,,,,,,20,0,-45",
        "1.005,0.1,0.2,0.3,0,0,9.81,20.5,0.1,-45",
    )
    w, f = (0.1, 0.2, 0.3), (0.0, 0.0, 9.81)
    # A row with both groups gives its field sample first: it is applied at that step.
    assert list(read_sensor_samples(p)) == [
        ImuSample(1_000_000_000, w, f),
        MagSample(1_002_500_000, (20.0, 0.0, -45.0)),
        MagSample(1_005_000_000, (20.5, 0.1, -45.0)),
        ImuSample(1_005_000_000, w, f),
    ]


def test_sensor_sink_writes_late_field_samples_in_time_order(tmp_path):
    w, f = (0.1, 0.2, 0.3), (0.0, 0.0, 9.81)
    buf = io.StringIO()
    sink = SensorCsvSink(buf, hold_ns=10_000_000)
    sink.imu(ImuSample(1_000_000_000, w, f))
    sink.imu(ImuSample(1_005_000_000, w, f))
    sink.mag(MagSample(1_002_500_000, (20.0, 0.0, -45.0)))  # stamped mid-measurement: late
    sink.imu(ImuSample(1_010_000_000, w, f))
    sink.mag(MagSample(1_010_000_000, (20.5, 0.1, -45.0)))
    sink.imu(ImuSample(1_015_000_000, w, f))
    sink.close()
    assert (sink.rows, sink.first_t_ns, sink.last_t_ns) == (5, 1_000_000_000, 1_015_000_000)
    p = tmp_path / "s.csv"
    p.write_text(buf.getvalue())
    rows = list(read_sensor_csv(p))
    assert [r.t_ns for r in rows] == [
        1_000_000_000,
        1_002_500_000,
        1_005_000_000,
        1_010_000_000,
        1_015_000_000,
    ]
    assert rows[1].omega_s_rad_s is None and rows[1].mag_s_uT == (20.0, 0.0, -45.0)
    assert rows[3].omega_s_rad_s == w and rows[3].mag_s_uT == (20.5, 0.1, -45.0)  # one row
    assert all(r.mag_s_uT is None for r in (rows[0], rows[2], rows[4]))


@pytest.mark.parametrize(
    "line, words",
    [
        ("1.0,0,0,0,0,0,9.8,1,2", "9 fields, expected 10"),
        ("1.0,0,0,x,0,0,9.8,,,", "gyr_z_rad_s = 'x' is not a number"),
        ("1.0,0,0,0,0,0,9.8,1,,3", "incomplete group, missing mag_y_uT"),
        ("1.0,0,0,0,,,,,,", "gyro and accelerometer fields must come together"),
        ("1.0,0,0,0,,,,1,2,3", "must come together"),
        ("1.0,,,,,,,,,", "neither IMU nor magnetometer"),
        ("nan,0,0,0,0,0,9.8,,,", "not finite"),
        ("1.0,inf,0,0,0,0,9.8,,,", "not finite"),
    ],
)
def test_malformed_rows_name_file_and_line(tmp_path, line, words):
    p = write(tmp_path, "0.5,0,0,0,0,0,9.8,,,", line)
    with pytest.raises(RecordingError, match=words) as exc:
        list(read_sensor_csv(p))
    assert str(exc.value).startswith(f"{p}:3:")


def test_time_going_back_and_bad_header(tmp_path):
    p = write(tmp_path, "2.0,0,0,0,0,0,9.8,,,", "1.0,0,0,0,0,0,9.8,,,")
    with pytest.raises(RecordingError, match=r":3: t_s = 1.0 goes back in time"):
        list(read_sensor_csv(p))
    p = write(tmp_path, "1.0,0,0,0,0,0,9.8,,,", header="t,gx,gy,gz,ax,ay,az,mx,my,mz")
    with pytest.raises(RecordingError, match=":1: not a sensor CSV header"):
        list(read_sensor_csv(p))
    with pytest.raises(RecordingError, match="cannot open"):
        list(read_sensor_csv(tmp_path / "missing.csv"))
    empty = tmp_path / "e.csv"
    empty.write_text("")
    with pytest.raises(RecordingError, match="empty file"):
        list(read_sensor_csv(empty))


def test_rows_before_an_error_are_delivered(tmp_path):
    p = write(tmp_path, "0.5,0,0,0,0,0,9.8,,,", "0.6,0,0,0,0,0,9.8,,,", "0.7,bad")
    got = []
    with pytest.raises(RecordingError):
        for row in read_sensor_csv(p):
            got.append(row)
    assert len(got) == 2


def test_pose_csv_round_trip(tmp_path):
    sol = NavSolution(t_ns=1_500_000_000)
    sol.q_nb[:] = [0.5, 0.5, 0.5, 0.5]
    sol.p_n_m[:] = [1, 2, 3]
    sol.flags = NavFlags.ALIGNED | NavFlags.ACC_USED
    p = tmp_path / "p.csv"
    with p.open("w") as fh:
        PoseCsvWriter(fh).write(sol)
    t = read_pose_csv(p)
    assert t.t_s[0] == 1.5
    assert list(t.q_nb[0]) == [0.5, 0.5, 0.5, 0.5]
    assert list(t.p_n_m[0]) == [1, 2, 3]
    assert int(t.extra["flags"][0]) == int(NavFlags.ALIGNED | NavFlags.ACC_USED)


def test_timestamps_round_trip_exactly_after_weeks_of_uptime(tmp_path):
    import random

    rng = random.Random(1)
    times = sorted(rng.randrange(3 * 86400 * 10**9, 60 * 86400 * 10**9) for _ in range(2000))
    p = tmp_path / "t.csv"
    with p.open("w") as fh:
        w = SensorCsvWriter(fh)
        for t in times:
            w.write(t, mag_s_uT=(1.0, 2.0, 3.0))
    assert [r.t_ns for r in read_sensor_csv(p)] == times


def test_pose_csv_errors_name_the_column(tmp_path):
    head = "t_s,qw,qx,qy,qz,p_x_m,p_y_m,p_z_m,v_x_m_s,v_y_m_s,v_z_m_s"
    p = tmp_path / "p.csv"
    p.write_text(head + "\n1.0,1,0,0,0,0,0,0,0,x,0\n")
    with pytest.raises(RecordingError, match=r":2: v_y_m_s = 'x' is not a number"):
        read_pose_csv(p)
    p.write_text(head + "\n1.0,1,0,0,0,0,0,nan,0,0,0\n")
    with pytest.raises(RecordingError, match=r"p_z_m = 'nan' is not finite"):
        read_pose_csv(p)
    p.write_text(head + "\n2.0,1,0,0,0,0,0,0,0,0,0\n1.0,1,0,0,0,0,0,0,0,0,0\n")
    with pytest.raises(RecordingError, match=r":3: t_s = 1.0 goes back in time"):
        read_pose_csv(p)
