"""The sampling process: its record stream, its bring-up and its end."""

from __future__ import annotations

import dataclasses
import os
import select
import signal
import subprocess
import sys
import textwrap
import time
from types import SimpleNamespace

import numpy as np
import pytest

from sinsd.config import DaemonConfig, HardwareConfig, SimConfig
from sinsd.daemon.sampler import (
    _STATS_GROUPS,
    SamplerError,
    SamplerProcess,
    _encode_fatal,
    _encode_state,
    _encode_stats,
    decode,
    imu_record,
    mag_record,
    pack_imu,
    pack_mag,
)
from sinsd.daemon.sensors import SensorCounters
from sinsd.hw.adis16470 import Adis16470Stats, DiagStat
from sinsd.hw.rm3100 import Rm3100Stats
from sinsd.samples import ImuSample, MagSample


class _Rx:
    def __init__(self) -> None:
        self.got: list[tuple[str, object]] = []

    def on_imu(self, s):
        self.got.append(("imu", s))

    def on_mag(self, m):
        self.got.append(("mag", m))

    def on_stats(self, values):
        self.got.append(("stats", values))

    def on_state(self, imu_off, mag_off):
        self.got.append(("state", (imu_off, mag_off)))

    def on_fatal(self, reason):
        self.got.append(("fatal", reason))


def test_records_survive_any_split_of_the_stream():
    """A pipe delivers the stream in arbitrary pieces: every split gives the same
    records, values bit for bit."""
    imu = ImuSample(123_456_789_012, (0.1, -2e-7, 3.5), (-9.8, 1e-3, 0.25), 31.5, 7, 0x40)
    mag = MagSample(-5, (25.0, -40.25, 1e3), 1234)
    stats = Adis16470Stats(samples=9, missed_samples=3, diag_flags=DiagStat(0x10))
    counters = SensorCounters(loop_stalls=2, longest_stall_s=0.125)
    stream = (
        bytes(pack_imu(imu_record(), imu))
        + bytes(pack_mag(mag_record(), mag))
        + _encode_stats({"imu": stats, "counters": counters, "mag": None, "timing": None})
        + _encode_state("ADIS16470: PROD_ID read 0x0000", "")
        + _encode_fatal("no IMU sample for 5.0 s")
    )
    for cut in range(len(stream) + 1):
        rx, buf = _Rx(), bytearray()
        for piece in (stream[:cut], stream[cut:]):
            buf += piece
            del buf[: decode(buf, rx)]
        assert not buf
        kinds = [k for k, _ in rx.got]
        assert kinds == ["imu", "mag", "stats", "state", "fatal"]
        assert rx.got[0][1] == imu and rx.got[1][1] == mag
        assert rx.got[3][1] == ("ADIS16470: PROD_ID read 0x0000", "")
        assert rx.got[4][1] == "no IMU sample for 5.0 s"
    values = dict(
        zip(
            [f"{g}.{n}" for g, fs in _STATS_GROUPS for n, _ in fs],
            rx.got[2][1],
            strict=True,
        )
    )
    assert values["imu.samples"] == 9 and values["imu.missed_samples"] == 3
    assert values["imu.diag_flags"] == 0x10
    assert values["counters.longest_stall_s"] == 0.125 and values["counters.loop_stalls"] == 2
    assert values["mag.reads"] == 0


def test_every_counter_the_status_reads_crosses_the_pipe():
    """Every field of the driver and loop counters, each set to a value of its own, comes
    out of the stats record into the daemon's copies as it went in (a float stays a
    float, the flags stay flags)."""
    from sinsd.daemon.sampler import SamplerProcess, _MagView

    def distinct(cls, start):
        values = {}
        for i, f in enumerate(dataclasses.fields(cls)):
            t = f.type if isinstance(f.type, str) else f.type.__name__
            values[f.name] = {"float": start + i + 0.375, "DiagStat": DiagStat(1 << (i % 8))}.get(
                t, start + i
            )
        return cls(**values)

    imu, counters, mag = (
        distinct(Adis16470Stats, 10),
        distinct(SensorCounters, 100),
        distinct(Rm3100Stats, 1000),
    )
    timing = SimpleNamespace(polls=77, early_windows=5)
    rx = _Rx()
    decode(_encode_stats({"imu": imu, "counters": counters, "mag": mag, "timing": timing}), rx)
    parent = SimpleNamespace(
        imu=SimpleNamespace(stats=Adis16470Stats()),
        counters=SensorCounters(),
        mag=_MagView(drdy=None),
    )
    SamplerProcess.on_stats(parent, rx.got[0][1])
    assert parent.imu.stats == imu
    assert parent.counters == counters
    assert isinstance(parent.counters.longest_stall_s, float)
    assert isinstance(parent.imu.stats.diag_flags, DiagStat)
    assert parent.mag.stats == mag
    assert (parent.mag.timing.polls, parent.mag.timing.early_windows) == (77, 5)


def test_a_stream_out_of_step_is_an_error():
    with pytest.raises(SamplerError, match="record kind 99"):
        decode(b"\x63\x00\x00\x00\x04\x00\x00\x00abcd", _Rx())


def _sampler(**sim) -> SamplerProcess:
    sp = SamplerProcess(
        HardwareConfig(imu_rate_hz=200.0, mag_rate_hz=37.0),
        SimConfig(scenario="static", **sim),
        DaemonConfig(),
    )
    sp.go()
    return sp


def _collect(sp: SamplerProcess, seconds: float) -> tuple[list[ImuSample], list[MagSample]]:
    imu: list[ImuSample] = []
    mag: list[MagSample] = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        select.select([sp.fileno()], [], [], 0.1)
        if not sp.drain(imu.append, mag.append):
            break
    return imu, mag


def test_the_sampling_process_reads_the_chips_and_reports_their_counters():
    sp = _sampler()
    try:
        assert sp.imu_rate_hz == 200.0 and sp.mag is not None and sp.mag.drdy is None
        assert "simulated world 'static'" in sp.description
        assert sp.ideal_calibration is not None
        pid = sp.pid
        assert pid is not None and pid != os.getpid()
        assert sp.threads()["sampler"] == pid and sp.threads()["sim_world"]
        imu, mag = _collect(sp, 2.0)
    finally:
        sp.close()
    t = np.array([s.t_ns for s in imu])
    assert 300 <= len(imu) <= 420  # 2 s at 200 Hz, less the start-up
    assert np.all(np.diff(t) > 0)
    period = np.median(np.diff(t)) * 1e-9
    assert period == pytest.approx(1 / 200, rel=0.01)
    # gravity, through the simulated chip's bias and scale factor
    assert np.linalg.norm(np.mean([s.f_s_m_s2 for s in imu], axis=0)) == pytest.approx(
        9.81, abs=0.1
    )
    assert 50 <= len(mag) <= 80
    # The counters came across: every sample read is counted there.
    assert sp.imu.stats.samples >= len(imu) - 25
    assert sp.mag.stats.reads >= len(mag) - 5 and sp.mag.timing.polls > 0
    assert sp.imu_off == "" and sp.mag_off == ""
    assert not _running(pid)


def test_a_dead_chip_fails_the_start_with_the_drivers_message():
    with pytest.raises(SamplerError, match="PROD_ID read 0x0000, expected 0x4056"):
        _sampler(imu_dead="zeros")


def test_a_sampling_process_that_dies_ends_the_stream_with_its_cause():
    sp = _sampler()
    try:
        _collect(sp, 0.3)
        assert sp.pid is not None
        os.kill(sp.pid, signal.SIGKILL)
        imu, _ = _collect(sp, 3.0)
        assert not sp.drain(imu.append, imu.append)
        assert sp.ended == "the sampling process ended (killed by signal 9)"
    finally:
        sp.close()


def test_the_sampling_process_ends_with_the_daemon():
    """A daemon killed outright (no close) takes its sampling process with it."""
    script = textwrap.dedent(
        """
        import os, sys
        from sinsd.config import DaemonConfig, HardwareConfig, SimConfig
        from sinsd.daemon.sampler import SamplerProcess
        sp = SamplerProcess(HardwareConfig(), SimConfig(scenario="static"), DaemonConfig())
        sp.go()
        print(sp.pid, flush=True)
        os.kill(os.getpid(), 9)
        """
    )
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()  # the sampler inherits stdout: no read to EOF
        proc.wait(30)
    finally:
        proc.stdout.close()
        if proc.poll() is None:
            proc.kill()
    pid = int(line)
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline:
        if not _running(pid):
            return
        time.sleep(0.1)
    os.kill(pid, signal.SIGKILL)
    pytest.fail("the sampling process outlived the daemon")


def _running(pid: int) -> bool:
    """Alive and not a zombie waiting for whoever adopted it to reap it."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False
