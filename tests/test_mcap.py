"""MCAP recordings: what is written reads back, in order and exactly; a truncated or
killed recording reads up to its last chunk; ROS tools' view of the file (the rosbags
decoder, driven by the schemas in the file); bad files get errors naming them."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from sinsd import config, mcapfile
from sinsd.cli import main
from sinsd.config import ConfigError, RecordConfig
from sinsd.nav.navigator import Navigator
from sinsd.pipeline import Fanout, Pipeline
from sinsd.record import RecorderSink, feed, recorded_config
from sinsd.recording import read_pose_csv, read_sensor_csv, read_sensor_samples
from sinsd.samples import ImuSample, MagSample

DATA = Path(__file__).resolve().parent / "data"
SENSORS = DATA / "golden_sensors.csv"
CONFIG = DATA / "golden.toml"
PERIOD_S = 0.01  # golden_sensors.csv is 100 Hz
WRITER = {"compression": RecordConfig().compression, "flush_period_s": 1.0}


def test_the_writers_compressions_are_the_configurations():
    from sinsd.params import specs

    [choices] = [s.choices for f, s, _ in specs(RecordConfig) if f.name == "compression"]
    assert set(choices) == set(mcapfile.COMPRESSIONS)


class Collect:
    """Every sample and a copy of every solution the pipeline handed on."""

    def __init__(self) -> None:
        self.samples: list[ImuSample | MagSample] = []
        self.solutions = []

    def imu(self, s):
        self.samples.append(s)

    def mag(self, s):
        self.samples.append(s)

    def solution(self, sol, s):
        self.solutions.append(sol.copy())


def _record(path: Path, **rc) -> tuple[Collect, RecorderSink]:
    """The golden recording through the pipeline with a recorder beside a collector, as
    the daemon runs it."""
    cfg = config.load(CONFIG)
    pattern = str(path)
    sink = RecorderSink(
        RecordConfig(path=pattern, **rc),
        cfg,
        prefix="sinsd/test",
        imu_period_s=PERIOD_S,
        calibration_source="test",
    )
    got = Collect()
    Pipeline(Navigator(cfg.navigation), Fanout(got, sink), imu_period_s=PERIOD_S).feed(
        read_sensor_samples(SENSORS)
    )
    sink.close()
    return got, sink


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> tuple[Path, Collect]:
    path = tmp_path_factory.mktemp("mcap") / "golden.mcap"
    got, _ = _record(path)
    return path, got


def _pose_fields(p) -> tuple:
    return (
        p.t_ns, tuple(p.q_nb), tuple(p.p_n_m), tuple(p.v_n_m_s), tuple(p.omega_b_rad_s),
        tuple(p.att_var_rad2), tuple(p.p_var_m2), int(p.flags),
    )  # fmt: skip


def test_samples_read_back_exactly_and_in_pipeline_order(recorded) -> None:
    path, got = recorded
    rec = mcapfile.read(path)
    # repr: exact floats, and a NaN temperature (a CSV has none) equal to itself.
    assert [repr(s) for s in rec.samples()] == [repr(s) for s in got.samples]
    assert rec.truncated == ""
    assert rec.imu_period_s == PERIOD_S
    assert rec.metadata["sinsd"]["from_start"] == "true"


def test_recorded_poses_are_the_pipelines_every_field(recorded) -> None:
    path, got = recorded
    poses = list(mcapfile.read(path).poses())
    assert [p.seq for p in poses] == list(range(len(got.solutions)))
    assert [_pose_fields(p) for p in poses] == [_pose_fields(s) for s in got.solutions]
    assert {p.frame for p in poses} == {"enu"}


def test_replay_with_the_recorded_configuration_is_exact(recorded) -> None:
    path, got = recorded
    rec = mcapfile.read(path)
    cfg = recorded_config(rec)
    again = Collect()
    Pipeline(Navigator(cfg.navigation), again, imu_period_s=rec.imu_period_s).feed(rec.samples())
    assert [_pose_fields(s) for s in again.solutions] == [_pose_fields(s) for s in got.solutions]


def test_recorded_configuration_and_calibration_are_the_effective_ones(tmp_path) -> None:
    hard = np.array([7.25, -4.5, 11.125])
    soft = np.array([[0.97, -0.02, 0.01], [-0.02, 1.04, -0.015], [0.01, -0.015, 0.99]])
    want = config.with_calibration(config.load(CONFIG), hard, soft)
    path = tmp_path / "cal.mcap"
    sink = RecorderSink(RecordConfig(path=str(path)), want, prefix="p",
                        imu_period_s=PERIOD_S, calibration_source="test")  # fmt: skip
    Pipeline(None, sink, imu_period_s=PERIOD_S).feed(read_sensor_samples(SENSORS))
    sink.close()
    rec = mcapfile.read(path)
    cfg = recorded_config(rec)
    assert config.to_document(cfg) == config.to_document(want)
    np.testing.assert_array_equal(cfg.navigation.mag_hard_iron_uT, hard)
    np.testing.assert_array_equal(cfg.navigation.mag_soft_iron, soft)
    assert rec.calibration["source"] == "test"


def test_cli_replay_and_export_read_mcap(recorded, tmp_path, capsys) -> None:
    path, got = recorded
    assert main(["replay", str(path), "--out", str(tmp_path / "p.csv")]) == 0
    assert "configuration recorded in" in capsys.readouterr().err
    table = read_pose_csv(tmp_path / "p.csv")
    assert len(table.t_s) == len(got.solutions)
    np.testing.assert_allclose(table.q_nb, [s.q_nb for s in got.solutions], atol=1e-9)

    assert main(["export", str(path), "--csv", str(tmp_path / "s.csv"),
                 "--poses", str(tmp_path / "r.csv")]) == 0  # fmt: skip
    rows = list(read_sensor_csv(tmp_path / "s.csv"))
    n_imu = sum(isinstance(s, ImuSample) for s in got.samples)
    assert sum(r.omega_s_rad_s is not None for r in rows) == n_imu
    t = [r.t_ns for r in rows]
    assert t == sorted(t)
    recorded_poses = read_pose_csv(tmp_path / "r.csv")
    np.testing.assert_array_equal(recorded_poses.q_nb, table.q_nb)


def test_calibrate_reads_mcap(tmp_path, capsys) -> None:
    """A simulated tumble recorded to MCAP calibrates to the simulated magnetometer's own
    hard and soft iron."""
    import io

    from sinsd.config import SimConfig
    from sinsd.daemon.factory import SimFactory
    from sinsd.daemon.simulate import simulate_to_csv

    csv_text = io.StringIO()
    simulate_to_csv("tumble", 60.0, csv_text, seed=0, imu_rate_hz=100.0)
    csv_path = tmp_path / "tumble.csv"
    csv_path.write_text(csv_text.getvalue(), encoding="utf-8")
    path = tmp_path / "tumble.mcap"
    sink = RecorderSink(RecordConfig(path=str(path)), config.load(None), prefix="p",
                        imu_period_s=0.01, calibration_source="none")  # fmt: skip
    Pipeline(None, sink, imu_period_s=0.01).feed(read_sensor_samples(csv_path))
    sink.close()
    out = tmp_path / "magcal.toml"
    assert main(["calibrate", str(path), "--out", str(out)]) == 0
    n_mag = sum(r.mag_s_uT is not None for r in read_sensor_csv(csv_path))
    assert f"samples            {n_mag}" in capsys.readouterr().out
    got = config.load_magcal(out)
    soft, hard = SimFactory(SimConfig(scenario="tumble", seed=0), realtime=False).ideal_calibration
    np.testing.assert_allclose(got.hard_iron_uT, hard, atol=0.3)
    # The fit's scale is its own (radius); its shape is the simulated one.
    np.testing.assert_allclose(got.soft_iron / np.cbrt(np.linalg.det(got.soft_iron)),
                               soft / np.cbrt(np.linalg.det(soft)), atol=0.01)  # fmt: skip


def test_a_chair_recording_is_refused_for_calibration(recorded, tmp_path, capsys) -> None:
    """A chair run covers few directions: refused with the reason, nothing written."""
    out = tmp_path / "magcal.toml"
    assert main(["calibrate", str(recorded[0]), "--out", str(out)]) == 2
    assert "calibration refused" in capsys.readouterr().err
    assert not out.exists()


def _decoder():
    typesys = pytest.importorskip("rosbags.typesys")
    return typesys


def test_ros_tools_decode_every_message_from_the_files_own_schemas(recorded) -> None:
    """What Foxglove or rosbag2 do: take each channel's ros2msg schema from the file,
    build the type from it, decode every message."""
    typesys = _decoder()
    from mcap.reader import make_reader

    path, got = recorded
    store = typesys.get_typestore(typesys.Stores.EMPTY)
    counts: dict[str, int] = {}
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        for schema in summary.schemas.values():
            if schema.encoding == "ros2msg":
                store.register(typesys.get_types_from_msg(schema.data.decode(), schema.name))
        for schema, channel, message in reader.iter_messages():
            if channel.message_encoding == "cdr":
                msg = store.deserialize_cdr(message.data, schema.name)
                counts[channel.topic] = counts.get(channel.topic, 0) + 1
                if channel.topic == "/odom":
                    assert msg.child_frame_id == "base_link"
                    assert message.log_time == msg.header.stamp.sec * 10**9 + (
                        msg.header.stamp.nanosec
                    )
            else:
                assert channel.message_encoding == "json"
    n_imu = sum(isinstance(s, ImuSample) for s in got.samples)
    n_mag = len(got.samples) - n_imu
    assert counts == {
        "/sinsd/imu_raw": n_imu,
        "/sinsd/mag_raw": n_mag,
        "/imu/mag": n_mag,
        "/sinsd/pose": len(got.solutions),
        "/odom": len(got.solutions),
        "/imu/data": len(got.solutions),
    }


@pytest.mark.parametrize("compression", sorted(mcapfile.COMPRESSIONS))
def test_messages_are_the_mcap_librarys_in_file_order(tmp_path, compression) -> None:
    # The chunks are cut up by sinsd (struct per message, indexes skipped): the library's
    # own reader is the oracle, for each compression the writer offers.
    from mcap.reader import make_reader

    path = tmp_path / f"{compression}.mcap"
    _record(path, compression=compression, flush_period_s=0.3)
    with open(path, "rb") as fh:
        oracle = [
            (ch.topic, sc.name if sc else "", m.log_time, m.data)
            for sc, ch, m in make_reader(fh).iter_messages(log_time_order=False)
        ]
    rec = mcapfile.read(path)
    assert list(rec.messages()) == oracle
    assert rec.truncated == ""
    assert len({m[0] for m in oracle}) >= 3 and len(oracle) > 1000


@pytest.mark.parametrize("compression", sorted(mcapfile.COMPRESSIONS))
def test_a_corrupt_chunk_ends_the_reading_before_it(tmp_path, compression) -> None:
    # Compressed, the flipped byte may break the decompression instead of the CRC: the
    # reading ends there all the same, with what came before it.
    path = tmp_path / "c.mcap"
    _record(path, compression=compression, flush_period_s=0.3)
    from mcap.records import Chunk
    from mcap.stream_reader import StreamReader

    data = bytearray(path.read_bytes())
    n_all = len(list(mcapfile.read(path).messages()))
    with open(path, "rb") as fh:
        chunks = [
            r.data for r in StreamReader(fh, emit_chunks=True).records if isinstance(r, Chunk)
        ]
    middle = chunks[len(chunks) // 2]
    data[data.find(middle) + len(middle) // 2] ^= 0xFF  # inside the middle chunk
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    rec = mcapfile.read(bad)
    n = len(list(rec.messages()))
    assert rec.truncated
    if compression == "none":
        assert "crc" in rec.truncated.lower()
    assert 0.2 * n_all < n < 0.8 * n_all


def test_a_truncated_file_reads_up_to_its_last_chunk(recorded, tmp_path) -> None:
    path, _ = recorded
    whole = path.read_bytes()
    # Small chunks (a flush every 0.2 s of samples) give a file with many of them.
    small, _ = _record(tmp_path / "small.mcap", flush_period_s=0.2)
    data = (tmp_path / "small.mcap").read_bytes()
    assert len(whole) > 0
    n_all = len(list(mcapfile.read(tmp_path / "small.mcap").samples()))
    last = 0
    for frac in (0.15, 0.3, 0.5, 0.7, 0.9):
        cut = tmp_path / f"cut{frac}.mcap"
        cut.write_bytes(data[: int(len(data) * frac)])
        rec = mcapfile.read(cut)
        samples = list(rec.samples())
        assert rec.truncated, frac
        assert [repr(s) for s in samples] == [repr(s) for s in small.samples[: len(samples)]]
        assert last <= len(samples) < n_all
        last = len(samples)
    # 0.2 s of samples per chunk: the 90 % cut is within a few chunks of its place.
    assert last > 0.8 * n_all
    # Cut in the summary at the end: every message is there.
    cut = tmp_path / "cut_end.mcap"
    cut.write_bytes(data[:-1])
    rec = mcapfile.read(cut)
    assert len(list(rec.samples())) == n_all
    assert rec.truncated


def test_a_killed_recorder_loses_at_most_the_last_flush_period(tmp_path) -> None:
    out = tmp_path / "killed.mcap"
    script = textwrap.dedent(
        f"""
        import os, signal
        from sinsd import mcapfile
        w = mcapfile.McapWriter({str(out)!r}, nav_frame="enu", view=None, metadata={{}},
                                compression="zstd", flush_period_s=0.5)
        for k in range(1000):  # 10 s at 100 Hz
            t = k * 10_000_000
            w.imu_raw(k, t, t, (0.0, 0.0, 0.0), (0.0, 0.0, 9.8), 25.0, 0)
        os.kill(os.getpid(), signal.SIGKILL)
        """
    )
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, timeout=60)
    assert proc.returncode == -9, proc.stderr
    rec = mcapfile.read(out)
    seqs = [s.t_ns // 10_000_000 for s in rec.samples()]
    assert seqs == list(range(len(seqs)))
    assert rec.truncated
    assert len(seqs) >= 1000 - 51  # at most 0.5 s lost


def test_rotation_by_size_starts_new_readable_files(tmp_path) -> None:
    _, sink = _record(tmp_path / "rot.mcap", rotate_size_mb=0.05, flush_period_s=0.2)
    assert len(sink.files) >= 3
    names = [p.name for p in sink.files]
    assert names[0] == "rot.mcap" and names[1] == "rot-1.mcap"
    total = 0
    for i, p in enumerate(sink.files):
        rec = mcapfile.read(p)
        assert rec.truncated == ""
        assert rec.metadata["sinsd"]["from_start"] == ("true" if i == 0 else "false")
        assert rec.config_toml is not None
        total += sum(isinstance(s, ImuSample) for s in rec.samples())
    assert total == sum(1 for r in read_sensor_csv(SENSORS) if r.omega_s_rad_s is not None)


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="needs /dev/full (Linux)")
def test_a_recording_that_cannot_start_is_a_configuration_error(tmp_path) -> None:
    cfg = config.load(CONFIG)
    for path, why in (("/dev/full", "No space left"), (f"{tmp_path}/f/x.mcap", "File exists")):
        (tmp_path / "f").write_text("a file where a folder should be")
        with pytest.raises(ConfigError, match=f"record.path: .*{why}"):
            RecorderSink(RecordConfig(path=path), cfg, prefix="p", imu_period_s=PERIOD_S,
                         calibration_source="")  # fmt: skip


def test_a_recording_that_cannot_go_on_stops_and_says_why(tmp_path) -> None:
    """The file may grow no further (RLIMIT_FSIZE, as a full disk): the recording ends
    with the reason, navigation goes on, and the file reads up to where it stopped."""
    out = tmp_path / "limited.mcap"
    script = textwrap.dedent(
        f"""
        import resource, signal, sys
        sys.path.insert(0, {str(Path(__file__).parent)!r})
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (300_000, 300_000))
        from test_mcap import Collect, CONFIG, PERIOD_S, SENSORS
        from sinsd import config
        from sinsd.config import RecordConfig
        from sinsd.nav.navigator import Navigator
        from sinsd.pipeline import Fanout, Pipeline
        from sinsd.record import RecorderSink
        from sinsd.recording import read_sensor_samples
        cfg = config.load(CONFIG)
        sink = RecorderSink(RecordConfig(path={str(out)!r}, flush_period_s=0.2), cfg,
                            prefix="p", imu_period_s=PERIOD_S, calibration_source="")
        got = Collect()
        Pipeline(Navigator(cfg.navigation), Fanout(sink, got), imu_period_s=PERIOD_S).feed(
            read_sensor_samples(SENSORS))
        sink.close()
        print(len(got.solutions), sink.failed)
        """
    )
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          timeout=120)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    n, _, failed = proc.stdout.strip().partition(" ")
    assert "limited.mcap" in failed and "File too large" in failed
    assert "recording stopped" in proc.stderr
    n_imu = sum(1 for r in read_sensor_csv(SENSORS) if r.omega_s_rad_s is not None)
    assert int(n) == n_imu  # navigation went on
    rec = mcapfile.read(out)
    assert 0 < sum(isinstance(s, ImuSample) for s in rec.samples()) < n_imu


def test_bad_files_get_errors_naming_them(tmp_path, capsys) -> None:
    not_mcap = tmp_path / "x.mcap"
    not_mcap.write_bytes(b"t_s,gyr\n")
    with pytest.raises(mcapfile.RecordingReadError, match=r"x\.mcap: not an MCAP file"):
        mcapfile.read(not_mcap)
    with pytest.raises(mcapfile.RecordingReadError, match=r"missing\.mcap: cannot read"):
        mcapfile.read(tmp_path / "missing.mcap")
    empty = tmp_path / "empty.mcap"
    w = mcapfile.McapWriter(empty, nav_frame="enu", view=None, metadata={}, **WRITER)
    w.close()
    with pytest.raises(mcapfile.RecordingReadError, match="no sinsd_msgs/msg/ImuRaw"):
        mcapfile.read(empty)
    # The CLI: exit 2 and the reason, no traceback.
    assert main(["replay", str(empty)]) == 2
    assert "empty.mcap: no sinsd_msgs/msg/ImuRaw" in capsys.readouterr().err
    assert main(["export", str(not_mcap), "--csv", "-"]) == 2
    assert "not an MCAP file" in capsys.readouterr().err


def test_a_recording_without_configuration_needs_config(tmp_path, capsys) -> None:
    path = tmp_path / "bare.mcap"
    w = mcapfile.McapWriter(path, nav_frame="enu", view=None, metadata={}, **WRITER)
    for k, s in enumerate(read_sensor_samples(SENSORS)):
        if isinstance(s, ImuSample):
            w.imu_raw(k, s.t_ns, s.t_ns, s.omega_s_rad_s, s.f_s_m_s2, s.temp_c, 0)
    w.close()
    with pytest.raises(ConfigError, match="--config"):
        recorded_config(mcapfile.read(path))
    assert main(["replay", str(path), "--config", str(CONFIG), "--out", os.devnull]) == 0


def test_a_recording_made_with_numba_replays_where_numba_cannot_run(
    tmp_path, monkeypatch, caplog
) -> None:
    from sinsd.nav import kernels

    if kernels.compiled()[0] is None:
        pytest.skip(f"records with kernel = numba, which cannot run here: {kernels.compiled()[1]}")
    path = tmp_path / "numba.mcap"
    cfg = config.override(config.load(CONFIG), "eskf.kernel", "numba", Path.cwd())
    sink = RecorderSink(
        RecordConfig(path=str(path), **WRITER), cfg, prefix="sinsd/test",
        imu_period_s=PERIOD_S, calibration_source="test",
    )  # fmt: skip
    got = Collect()
    Pipeline(Navigator(cfg.navigation), Fanout(got, sink), imu_period_s=PERIOD_S).feed(
        read_sensor_samples(SENSORS)
    )
    sink.close()
    monkeypatch.setattr(kernels, "compiled", lambda: (None, "numba is not installed"))
    with caplog.at_level("WARNING", logger="sinsd"):
        rec = mcapfile.read(path)
        replayed = recorded_config(rec)
    assert replayed.navigation.eskf.kernel == "auto"
    assert "cannot run here (numba is not installed)" in caplog.text
    again = Collect()
    pipeline = Pipeline(Navigator(replayed.navigation), again, imu_period_s=PERIOD_S)
    feed(pipeline, rec)
    assert len(again.solutions) == len(got.solutions)
    for a, b in zip(again.solutions, got.solutions, strict=True):
        np.testing.assert_allclose(a.q_nb, b.q_nb, atol=1e-9)
        np.testing.assert_allclose(a.p_n_m, b.p_n_m, atol=1e-6)


def test_the_recorded_configuration_is_portable(recorded) -> None:
    """No calibration path of the robot: the values travel in sinsd.calibration."""
    rec = mcapfile.read(recorded[0])
    import tomllib

    assert "calibration" not in tomllib.loads(rec.config_toml).get("magnetometer", {})
    cal = json.loads(rec.metadata["sinsd.calibration"]["json"])
    assert len(cal["soft_iron"]) == 3


def test_status_is_recorded_as_json(tmp_path) -> None:
    cfg = dataclasses.replace(config.load(CONFIG))
    sink = RecorderSink(RecordConfig(path=str(tmp_path / "s.mcap")), cfg, prefix="p",
                        imu_period_s=PERIOD_S, calibration_source="")  # fmt: skip
    sink.status(5, b'{"version":1,"state":"aligning"}')
    sink.close()
    from mcap.reader import make_reader

    with open(tmp_path / "s.mcap", "rb") as fh:
        msgs = [(c.topic, m.data) for _, c, m in make_reader(fh).iter_messages()]
    assert msgs == [("/sinsd/status", b'{"version":1,"state":"aligning"}')]


def test_a_calibration_set_while_recording_replays_where_the_daemon_took_it(tmp_path):
    cfg = config.load(CONFIG)
    path = tmp_path / "recal.mcap"
    sink = RecorderSink(RecordConfig(path=str(path)), cfg, prefix="p", imu_period_s=PERIOD_S,
                        calibration_source="file")  # fmt: skip
    got = Collect()
    nav = Navigator(cfg.navigation)
    pipeline = Pipeline(nav, Fanout(got, sink), imu_period_s=PERIOD_S)
    samples = list(read_sensor_samples(SENSORS))
    half = len(samples) // 2
    pipeline.feed(samples[:half])
    p = cfg.navigation
    new = config.with_calibration(cfg, p.mag_hard_iron_uT + 1.5, p.mag_soft_iron * 1.02)
    nav.set_calibration(new.navigation.mag_hard_iron_uT, new.navigation.mag_soft_iron)
    sink.set_calibration(new, "set over zenoh")
    pipeline.feed(samples[half:])
    sink.close()

    rec = mcapfile.read(path)
    assert rec.calibration["source"] == "file"  # the one it started with
    again = Collect()
    replay = Pipeline(Navigator(recorded_config(rec).navigation), again, imu_period_s=PERIOD_S)
    assert feed(replay, rec) == 1
    assert [_pose_fields(s) for s in again.solutions] == [_pose_fields(s) for s in got.solutions]
    # Without the change the replay parts from the daemon's after it: the test can fail.
    plain = Collect()
    Pipeline(Navigator(recorded_config(rec).navigation), plain, imu_period_s=PERIOD_S).feed(
        s for s in rec.samples()
    )
    assert [_pose_fields(s) for s in plain.solutions] != [_pose_fields(s) for s in got.solutions]


def test_rotation_by_time_counts_sample_time(tmp_path):
    """A new file every 5 s of samples, whatever the wall clock did meanwhile."""
    _, sink = _record(tmp_path / "t.mcap", rotate_interval_s=5.0)
    spans = []
    for p in sink.files:
        t = [s.t_ns for s in mcapfile.read(p).samples() if isinstance(s, ImuSample)]
        spans.append((t[-1] - t[0]) / 1e9)
    n_imu = sum(1 for r in read_sensor_csv(SENSORS) if r.omega_s_rad_s is not None)
    assert len(spans) == int(n_imu * PERIOD_S // 5.0) + 1
    assert all(4.9 < s < 5.1 for s in spans[:-1])


def test_a_reset_and_a_configuration_set_while_recording_replay_where_they_came(tmp_path):
    cfg = config.load(CONFIG)
    path = tmp_path / "events.mcap"
    sink = RecorderSink(RecordConfig(path=str(path)), cfg, prefix="p", imu_period_s=PERIOD_S,
                        calibration_source="file")  # fmt: skip
    got = Collect()
    pipeline = Pipeline(Navigator(cfg.navigation), Fanout(got, sink), imu_period_s=PERIOD_S)
    samples = list(read_sensor_samples(SENSORS))
    third = len(samples) // 3
    pipeline.feed(samples[:third])
    pipeline.nav.reset()  # as the daemon's reset queryable does
    sink.reset()
    pipeline.feed(samples[third : 2 * third])
    new = config.override(cfg, "navigation.mag_max_age_s", 0.08)
    pipeline.nav = Navigator(new.navigation)  # as a configuration set does
    sink.restarted(new, "file")
    pipeline.feed(samples[2 * third :])
    sink.close()

    rec = mcapfile.read(path)
    again = Collect()
    replay = Pipeline(Navigator(recorded_config(rec).navigation), again, imu_period_s=PERIOD_S)
    assert feed(replay, rec) == 2
    assert replay.nav.params.mag_max_age_s == 0.08
    assert [_pose_fields(s) for s in again.solutions] == [_pose_fields(s) for s in got.solutions]
    # The recording's own configuration stays the one it started with.
    assert recorded_config(mcapfile.read(path)).navigation.mag_max_age_s == 0.05
