import io
import itertools
import random

import pytest

from sinsd.recording import (
    _BLOCK_LINES,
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


def _row_by_row(path):
    """The oracle: every row through the csv module and the per-field checks."""
    from sinsd.recording import _checked_rows, _csv_rows

    return list(_checked_rows(path, itertools.islice(_csv_rows(path, "sensor CSV"), 1, None), -1))


def _random_sensor_csv(path, n, seed, *, start_ns=1_000_000_000, period_ns=500_000):
    rng = random.Random(seed)
    with path.open("w", newline="") as fh:
        w = SensorCsvWriter(fh)
        t = start_ns
        for k in range(n):
            t += period_ns if rng.random() > 0.01 else 0  # (equal times are allowed)
            imu = k % 17 != 5  # some field-only rows
            mag = (rng.gauss(20, 5), rng.gauss(0, 5), rng.gauss(-40, 5))
            if imu and k % 13:
                mag = None
            w.write(
                t,
                (rng.gauss(0, 1), rng.gauss(0, 1e-3), rng.gauss(0, 1e3)) if imu else None,
                (rng.gauss(0, 1e-7), rng.gauss(0, 1), 9.80665 + rng.gauss(0, 1)) if imu else None,
                mag,
            )
    return path


@pytest.mark.parametrize("start_ns", [1_000_000_000, 30 * 86400 * 10**9 + 7])
def test_bulk_reader_gives_the_row_by_row_values(tmp_path, start_ns):
    # Several blocks of rows as sinsd writes them, before and after the uptime beyond
    # which times are converted from their text.
    p = _random_sensor_csv(tmp_path / "s.csv", 3 * _BLOCK_LINES + 11, seed=4, start_ns=start_ns)
    rows = list(read_sensor_csv(p))
    assert rows == _row_by_row(p)
    assert len(rows) == 3 * _BLOCK_LINES + 11
    samples = list(read_sensor_samples(p))
    groups = [(r.mag_s_uT is not None) + (r.omega_s_rad_s is not None) for r in rows]
    assert len(samples) == sum(groups)


@pytest.mark.parametrize(
    "row",
    [
        " {t} , +0.1,0.2 ,3e-1,0,0,9.8,,,",  # spaces, signs, exponents
        "{t}9,0.1,0.2,0.3,0,0,9.8,,,",  # ten decimals: truncated to ns, not rounded
        "{t},1_0,0.2,0.3,0,0,9.8,,,",  # what float() accepts and loadtxt does not
        "{t},,,,,,,20,0,-45",
    ],
)
def test_bulk_reader_hands_unusual_rows_to_the_exact_reader(tmp_path, row):
    lines = [f"{1 + k * 0.0005:.9f},0.1,0.2,0.3,0,0,9.8,,," for k in range(_BLOCK_LINES + 50)]
    lines[_BLOCK_LINES + 20] = row.format(t=f"{1 + (_BLOCK_LINES + 20) * 0.0005:.9f}")
    p = write(tmp_path, *lines)
    assert list(read_sensor_csv(p)) == _row_by_row(p)
    crlf = tmp_path / "crlf.csv"
    crlf.write_bytes(p.read_bytes().replace(b"\n", b"\r\n"))
    assert list(read_sensor_csv(crlf)) == _row_by_row(p)


@pytest.mark.parametrize("t", ["3.0e6", "+3000000.5", "3000000", "3000000.25"])
def test_bulk_reader_takes_late_times_in_any_form_as_the_exact_reader(tmp_path, t):
    """Beyond 23 days of uptime times are converted from their text; one written as an
    exponent or with a sign is the float's, as row by row, never 0."""
    lines = [f"{3_000_001 + k * 0.0005:.9f},0.1,0.2,0.3,0,0,9.8,,," for k in range(100)]
    p = write(tmp_path, f"{t},0.1,0.2,0.3,0,0,9.8,,,", *lines)  # (first: nothing before)
    rows = list(read_sensor_csv(p))
    assert rows == _row_by_row(p)
    assert rows[0].t_ns == round(float(t) * 1e9)


def test_bulk_reader_leaves_a_blank_line_to_the_exact_reader_quietly(tmp_path, recwarn):
    p = write(tmp_path, "")  # (a block of blank lines only: loadtxt warns of no data)
    with pytest.raises(RecordingError, match="empty line"):
        list(read_sensor_csv(p))
    assert not [w for w in recwarn if issubclass(w.category, UserWarning)]


@pytest.mark.parametrize(
    ("bad", "words"),
    [
        ("x,0,0,0,0,0,9.8,,,", "t_s = 'x' is not a number"),
        ("0.1,0,0,0,0,0,9.8,,,", "goes back in time"),
        ("{t},0,0,0,0,0,9.8,1,,", "incomplete group"),
        ("{t},0,0,0,0,0,9.8,1e999,0,0", "not finite"),
        ("{t},0,0,0,0,0,9.8,,", "9 fields"),
        ("", "empty line"),
    ],
)
def test_bulk_reader_errors_name_the_line_in_a_later_block(tmp_path, bad, words):
    n = 2 * _BLOCK_LINES + 100
    lines = [f"{1 + k * 0.0005:.9f},0,0,0,0,0,9.8,,," for k in range(n)]
    at = _BLOCK_LINES + 40  # (0-based: file line at + 2)
    lines[at] = bad.format(t=f"{1 + at * 0.0005:.9f}")
    p = write(tmp_path, *lines)
    got = []
    with pytest.raises(RecordingError, match=words) as exc:
        got.extend(read_sensor_csv(p))
    assert str(exc.value).startswith(f"{p}:{at + 2}:")
    assert len(got) == at  # every row before it was delivered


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
