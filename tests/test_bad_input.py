"""Bad input to the offline commands: one clear line naming the file, exit status 2.

Each case of issue 10 ("Found", last bullet; "Clear errors"): binary files, absurd
times, files without samples, output folders that do not exist, --plot without
matplotlib, static data for calibrate, and I/O errors. Nothing already written may
be lost.
"""

import gzip
import re
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sinsd import config
from sinsd.cli import main
from sinsd.nav.magcal import MagCalError, MagCalParams, fit_ellipsoid
from sinsd.recording import (
    MAX_T_NS,
    POSE_HEADER,
    SENSOR_HEADER,
    RecordingError,
    SensorCsvWriter,
    read_pose_csv,
    read_sensor_csv,
)

HEADER = ",".join(SENSOR_HEADER)
IMU_ROW = "0,0,0,0,0,9.8,,,"  # a row's fields after t_s: IMU only
FIELD = np.array([0.0, 20.0, -45.0])
HARD_IRON = np.array([5.0, -3.0, 8.0])


def fails(capsys, argv: list[str], *words: str) -> str:
    """Run ``sinsd argv``: exit status 2 and one error line holding every word."""
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(f"sinsd {argv[0]}: error: "), err
    for w in words:
        assert w in lines[0], err
    return lines[0]


def mag_csv(path: Path, m: np.ndarray) -> Path:
    with path.open("w") as fh:
        w = SensorCsvWriter(fh)
        for k, v in enumerate(m):
            w.write(1_000_000_000 + k * 10_000_000, mag_s_uT=v)
    return path


@pytest.fixture
def tumble(tmp_path) -> Path:
    """Field samples of a sensor turned through all orientations (calibrates)."""
    rng = np.random.default_rng(0)
    m = Rotation.random(2000, random_state=1).inv().apply(FIELD) + HARD_IRON
    return mag_csv(tmp_path / "tumble.csv", m + 0.05 * rng.standard_normal(m.shape))


@pytest.fixture
def static(tmp_path) -> Path:
    """Field samples of a sensor that never moved: noise about one point."""
    rng = np.random.default_rng(2)
    m = FIELD + HARD_IRON + 0.05 * rng.standard_normal((2000, 3))
    return mag_csv(tmp_path / "static.csv", m)


def sensor_csv(tmp_path: Path, *rows: str, name: str = "s.csv") -> Path:
    p = tmp_path / name
    p.write_text("\n".join((HEADER, *rows)) + "\n")
    return p


# --- binary files -------------------------------------------------------------------------

PNG = b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR\x00\x00\x00\x01\x00\x00\x00\x01\x08\x02"


def binaries(tmp_path: Path) -> dict[str, tuple[Path, str]]:
    """name -> (file, what the error must say)."""
    rng = np.random.default_rng(5)
    files = {
        "random": (rng.integers(128, 256, 4096, dtype=np.uint8).tobytes(), "is not UTF-8"),
        "png": (PNG, "it is a PNG image"),
        "gzip": (gzip.compress((HEADER + "\n1.0," + IMU_ROW + "\n").encode()), "gunzip it"),
        "nul": (b"\x00" * 64, "NUL byte in column 1"),
    }
    out = {}
    for name, (data, words) in files.items():
        p = tmp_path / f"{name}.bin"
        p.write_bytes(data)
        out[name] = (p, words)
    return out


@pytest.mark.parametrize("kind", ["random", "png", "gzip", "nul"])
@pytest.mark.parametrize("command", ["replay", "calibrate"])
def test_a_binary_file_is_not_a_text_file(tmp_path, capsys, command, kind):
    path, words = binaries(tmp_path)[kind]
    argv = [command, str(path), "--out", str(tmp_path / "out")]
    fails(capsys, argv, f"{path}:1: not a text file, expected a sensor CSV", words)


def test_a_bad_byte_further_down_names_its_line_and_the_rows_before_it_stay(tmp_path):
    # A strict decoder fails a whole buffer ahead of the row csv is at; this names the row.
    rows = [f"{1 + k / 100:.2f},{IMU_ROW}" for k in range(500)]
    p = sensor_csv(tmp_path, *rows)
    p.write_bytes(p.read_bytes() + b"6.0,0,0,0,0,0,9.8,\xe9,,\n")
    got = []
    with pytest.raises(RecordingError, match=rf"^{p}:502: not a text file.*0xe9 in column 19"):
        for row in read_sensor_csv(p):
            got.append(row)
    assert len(got) == 500


def test_a_binary_truth_file_is_refused_by_replay(tmp_path, capsys):
    sensors = sensor_csv(tmp_path, *(f"{1 + k / 100:.2f},{IMU_ROW}" for k in range(10)))
    png = tmp_path / "truth.png"
    png.write_bytes(PNG)
    argv = ["replay", str(sensors), "--truth", str(png), "--out", str(tmp_path / "p.csv")]
    fails(capsys, argv, f"{png}:1: not a text file, expected a pose CSV")


def test_a_utf8_byte_order_mark_is_accepted(tmp_path):
    p = tmp_path / "bom.csv"
    p.write_text("\ufeff" + HEADER + "\n1.0," + IMU_ROW + "\n", encoding="utf-8")
    assert [r.t_ns for r in read_sensor_csv(p)] == [1_000_000_000]


# --- absurd times -------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("t_s", "words"),
    [
        ("1e308", "t_s = 1e308 is out of range; times must be at most 9223372036.854775807 s"),
        ("99999999999.5", "t_s = 99999999999.5 is out of range"),
        ("9223372036.854775808", "t_s = 9223372036.854775808 is out of range"),
        ("-1.0", "t_s = -1.0 is negative; times are CLOCK_MONOTONIC seconds"),
        ("-0.000000001", "t_s = -0.000000001 is negative"),
    ],
)
@pytest.mark.parametrize("command", ["replay", "calibrate"])
def test_absurd_times_name_their_line(tmp_path, capsys, command, t_s, words):
    p = sensor_csv(tmp_path, f"1.0,{IMU_ROW}", f"{t_s},{IMU_ROW}", f"2.0,{IMU_ROW}")
    fails(capsys, [command, str(p), "--out", str(tmp_path / "out")], f"{p}:3: {words}")


def test_the_last_int64_nanosecond_is_a_valid_time(tmp_path):
    p = sensor_csv(tmp_path, f"0,{IMU_ROW}", f"9223372036.854775807,{IMU_ROW}")
    assert [r.t_ns for r in read_sensor_csv(p)] == [0, MAX_T_NS]


def test_absurd_times_in_a_truth_file(tmp_path):
    p = tmp_path / "truth.csv"
    p.write_text(",".join(POSE_HEADER) + "\n1.0,1,0,0,0,0,0,0,0,0,0\n1e308,1,0,0,0,0,0,0,0,0,0\n")
    with pytest.raises(RecordingError, match=rf"^{p}:3: t_s = 1e308 is out of range"):
        read_pose_csv(p)


# --- files without samples ----------------------------------------------------------------


@pytest.mark.parametrize("command", ["replay", "calibrate"])
def test_a_header_only_file_has_no_samples(tmp_path, capsys, command):
    p = sensor_csv(tmp_path)
    fails(capsys, [command, str(p), "--out", str(tmp_path / "out")], f"{p}: no samples")


@pytest.mark.parametrize("command", ["replay", "calibrate"])
def test_a_file_whose_times_are_all_negative_is_refused_at_its_first_row(tmp_path, capsys, command):
    # These rows used to reach the pipeline, which dropped every one: 0 poses, exit 0.
    p = sensor_csv(tmp_path, *(f"{-5 + k / 100:.2f},{IMU_ROW}" for k in range(100)))
    fails(capsys, [command, str(p), "--out", str(tmp_path / "out")], f"{p}:2: t_s = -5.00")


def test_calibrate_on_imu_rows_only_says_there_is_no_field(tmp_path, capsys):
    p = sensor_csv(tmp_path, *(f"{1 + k / 100:.2f},{IMU_ROW}" for k in range(100)))
    fails(capsys, ["calibrate", str(p), "--out", str(tmp_path / "c.toml")], "no magnetometer")


# --- output folders that do not exist, checked before any work ----------------------------


def test_calibrate_out_into_a_missing_folder_fails_before_reading(tmp_path, capsys):
    # The input is binary: the folder must be checked first, or the error would be the input's.
    png = tmp_path / "x.png"
    png.write_bytes(PNG)
    out = tmp_path / "nowhere" / "magcal.toml"
    fails(
        capsys,
        ["calibrate", str(png), "--out", str(out)],
        f"{out}: cannot write --out: folder {out.parent} does not exist",
    )


def test_calibrate_plot_into_a_missing_folder_fails_before_any_work(tumble, tmp_path, capsys):
    out, plot = tmp_path / "magcal.toml", tmp_path / "nowhere" / "magcal.png"
    argv = ["calibrate", str(tumble), "--out", str(out), "--plot", str(plot)]
    fails(capsys, argv, f"{plot}: cannot write --plot: folder {plot.parent} does not exist")
    assert not out.exists()  # the calibration was not fitted and written first


def test_calibrate_out_under_a_file_or_onto_a_folder_or_the_input(tumble, tmp_path, capsys):
    out = tumble / "magcal.toml"
    fails(capsys, ["calibrate", str(tumble), "--out", str(out)], "is not a directory")
    fails(capsys, ["calibrate", str(tumble), "--out", str(tmp_path)], "--out is a directory")
    before = tumble.read_bytes()
    fails(capsys, ["calibrate", str(tumble), "--out", str(tumble)], "overwrite the input")
    assert tumble.read_bytes() == before
    same = tmp_path / "c.toml"
    argv = ["calibrate", str(tumble), "--out", str(same), "--plot", str(same)]
    fails(capsys, argv, "--plot and --out must be different files")


# --- --plot without matplotlib ------------------------------------------------------------


def test_plot_without_matplotlib_names_the_extra_before_any_work(
    tumble, tmp_path, capsys, monkeypatch
):
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # import matplotlib now fails
    out = tmp_path / "magcal.toml"
    argv = ["calibrate", str(tumble), "--out", str(out), "--plot", str(tmp_path / "m.png")]
    line = fails(capsys, argv, "matplotlib, which is not installed", "pip install 'sinsd[plot]'")
    assert "pip install matplotlib" not in line
    assert not out.exists()


# --- calibrate on data that hardly turned -------------------------------------------------


def test_calibrate_on_static_data_says_the_sensor_hardly_turned(static, tmp_path, capsys):
    out = tmp_path / "magcal.toml"
    line = fails(
        capsys,
        ["calibrate", str(static), "--out", str(out)],
        "calibration refused: the sensor was hardly turned",
        "0.12% of the 41.0 µT they read, need 5%",
        "turn the sensor slowly through all orientations",
    )
    # Noise about one point falls in one or two cells of the direction grid.
    assert re.search(r"point in [12] of 100 directions \(need 50\)", line)
    assert "0.0 µT" not in line and "rms residual" not in line
    assert not out.exists()


def test_a_residual_refusal_of_a_noise_sphere_does_not_print_a_zero_radius():
    # With the spread gate off, static data reach the residual gate: the fitted "sphere"
    # is the noise, and the refusal must say so instead of "40 % of 0.0 µT".
    rng = np.random.default_rng(2)
    m = FIELD + HARD_IRON + 0.02 * rng.standard_normal((2000, 3))
    with pytest.raises(MagCalError) as info:
        fit_ellipsoid(m, MagCalParams(min_spread_pct=0.0))
    msg = str(info.value)
    assert "of 0.0 µT" not in msg
    assert "far smaller than the 41.0 µT the samples read" in msg
    assert "hardly turned" in msg and "directions (need 50)" in msg


def test_a_full_tumble_with_a_hard_iron_five_times_the_field_still_calibrates():
    rng = np.random.default_rng(4)
    hard = 5.0 * np.linalg.norm(FIELD) * np.array([0.6, 0.0, 0.8])
    m = Rotation.random(3000, random_state=3).inv().apply(FIELD) + hard
    cal = fit_ellipsoid(m + 0.05 * rng.standard_normal(m.shape))
    assert np.allclose(cal.hard_iron_uT, hard, atol=0.1)


# --- errors reading or writing ------------------------------------------------------------


@pytest.mark.parametrize("command", ["replay", "calibrate"])
def test_an_input_that_cannot_be_opened(tmp_path, capsys, command):
    argv = [command, str(tmp_path), "--out", str(tmp_path / "o.toml")]
    fails(capsys, argv, f"{tmp_path}: cannot open: Is a directory")
    missing = tmp_path / "missing.csv"
    argv = [command, str(missing), "--out", str(tmp_path / "o.toml")]
    fails(capsys, argv, f"{missing}: cannot open: No such file or directory")


def test_a_failed_write_keeps_the_calibration_that_was_there(tumble, tmp_path, capsys, monkeypatch):
    out = tmp_path / "magcal.toml"
    out.write_text("# the previous calibration\n")

    def full_disk(path, cal, note=""):
        Path(path).write_text("[magnetometer]\nhard_iron_uT = [")
        raise OSError(28, "No space left on device", str(path))

    monkeypatch.setattr(config, "write_magcal", full_disk)
    fails(
        capsys,
        ["calibrate", str(tumble), "--out", str(out)],
        f"{out}: cannot write: No space left on device",
    )
    assert out.read_text() == "# the previous calibration\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["magcal.toml", "tumble.csv"]


def test_calibrate_replaces_its_outputs_and_leaves_no_temporary_files(tumble, tmp_path, capsys):
    pytest.importorskip("matplotlib")
    out, plot = tmp_path / "magcal.toml", tmp_path / "magcal.png"
    out.write_text("# old\n")
    assert main(["calibrate", str(tumble), "--out", str(out), "--plot", str(plot)]) == 0
    assert np.allclose(config.load_magcal(out).hard_iron_uT, HARD_IRON, atol=0.05)
    assert plot.read_bytes().startswith(b"\x89PNG")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["magcal.png", "magcal.toml", "tumble.csv"]
    capsys.readouterr()


@pytest.mark.skipif(not Path("/dev/full").is_char_device(), reason="needs /dev/full")
@pytest.mark.parametrize("command", ["replay", "calibrate", "simulate"])
def test_a_full_disk_is_an_error_with_status_2(tumble, tmp_path, capsys, command):
    # /dev/full fails every write with ENOSPC; it must still be a device afterwards.
    argv = {
        "replay": ["replay", str(sensor_csv(tmp_path, f"1.0,{IMU_ROW}")), "--out", "/dev/full"],
        "calibrate": ["calibrate", str(tumble), "--out", "/dev/full"],
        "simulate": ["simulate", "static", "--duration", "0.5", "--out", "/dev/full"],
    }[command]
    fails(capsys, argv, "No space left on device")
    assert Path("/dev/full").is_char_device()
