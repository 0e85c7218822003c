"""Recording a running daemon: `sinsd run --sim` records itself ([record]) while this
process receives its poses over Zenoh and `sinsd record` records it from outside; the
replay of the daemon's own file reproduces every published pose exactly."""

from __future__ import annotations

import itertools
import re
import subprocess
import sys

import pytest
from daemon_helpers import free_port, start_daemon, stop, write_config

from sinsd import client, mcapfile
from sinsd.cli import main
from sinsd.nav.navigator import Navigator
from sinsd.pipeline import Pipeline
from sinsd.record import recorded_config

RUN_S = 9.0


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """The daemon (chair scenario: it moves) for RUN_S seconds with its own recording; the
    poses it published as this process received them; `sinsd record` beside."""
    tmp = tmp_path_factory.mktemp("rec")
    port = free_port()
    own = tmp / "own.mcap"
    cfg = write_config(
        tmp / "sinsd.toml",
        port,
        tmp / "state",
        f'[record]\npath = "{own}"\nflush_period_s = 0.5\n[hardware]\nimu_rate_hz = 200\n',
    )
    connect, prefix = f"tcp/127.0.0.1:{port}", f"sinsd/test{port}"
    proc = start_daemon(cfg, "chair", None, "--duration", str(RUN_S))
    got = []
    outside = tmp / "outside.mcap"
    record_cmd = [sys.executable, "-m", "sinsd", "record", "--connect", connect, "--prefix",
                  prefix, "--out", str(outside), "--duration", "4"]  # fmt: skip
    recorder = None
    try:
        with client.subscribe_poses(prefix, connect, capacity=100_000) as sub:
            first = sub.get(timeout=20.0)
            assert first is not None, "no pose within 20 s of starting the daemon"
            got.append(first)
            recorder = subprocess.Popen(record_cmd, stderr=subprocess.PIPE, text=True)
            health = client.query_status(prefix, connect)
            while (p := sub.get(timeout=3.0)) is not None:
                got.append(p)
        _, record_err = recorder.communicate(timeout=30)
    finally:
        status, _, err = stop(proc, timeout_s=15.0)
        if recorder is not None and recorder.poll() is None:
            recorder.kill()
    assert status == 0, err
    return {
        "own": own,
        "outside": outside,
        "poses": got,
        "record": (recorder.returncode, record_err),
        "health": health,
    }


def test_replaying_the_daemons_recording_reproduces_its_published_poses(run):
    rec = mcapfile.read(run["own"])
    assert rec.truncated == ""
    cfg = recorded_config(rec)
    by_t = {}

    class Keep:
        def imu(self, s): ...
        def mag(self, s): ...
        def solution(self, sol, s):
            by_t[sol.t_ns] = sol.copy()

    Pipeline(Navigator(cfg.navigation), Keep(), imu_period_s=rec.imu_period_s).feed(rec.samples())
    published = run["poses"]
    assert len(published) > 0.7 * RUN_S * 200
    aligned = 0
    for p in published:
        s = by_t[p.t_ns]
        assert (p.q_nb, p.p_n_m, p.v_n_m_s) == (tuple(s.q_nb), tuple(s.p_n_m), tuple(s.v_n_m_s))
        assert (p.omega_b_rad_s, p.att_var_rad2, p.p_var_m2) == (
            tuple(s.omega_b_rad_s), tuple(s.att_var_rad2), tuple(s.p_var_m2),
        )  # fmt: skip
        assert p.flags == int(s.flags)
        aligned += bool(p.flags & 1)
    assert aligned > 0.5 * len(published)  # the comparison covers navigation, not only alignment


def test_the_recorded_poses_are_the_published_ones(run):
    recorded = {p.seq: p for p in mcapfile.read(run["own"]).poses()}
    for p in run["poses"]:
        r = recorded[p.seq]
        assert (r.t_ns, r.q_nb, r.p_n_m, r.flags) == (p.t_ns, p.q_nb, p.p_n_m, p.flags)


def test_sinsd_record_records_a_running_daemon(run, tmp_path):
    code, err = run["record"]
    assert code == 0, err
    # Publications are best effort (DROP on a congested link): a rare loss, counted.
    missing = re.search(r"missing by sequence: imu (\d+), mag (\d+), pose (\d+)", err)
    assert missing, err
    assert sum(map(int, missing.groups())) <= 10, err
    rec = mcapfile.read(run["outside"])
    meta = rec.metadata["sinsd"]
    assert (meta["recorder"], meta["from_start"]) == ("sinsd record", "false")
    assert meta["imu_period_s"] == repr(1 / 200)
    # Its configuration is the daemon's: the config queryable answered over the socket.
    assert rec.config_toml is not None and rec.calibration is not None
    imu = [s for s in rec.samples() if hasattr(s, "f_s_m_s2")]
    assert 2.5 * 200 < len(imu) < 5 * 200
    t = [s.t_ns for s in imu]
    # Consecutive samples 5 ms apart, but for the rare one lost on the way (best effort).
    steps = [(b - a) / 5_000_000 for a, b in itertools.pairwise(t)]
    assert all(abs(k - round(k)) < 0.2 and round(k) >= 1 for k in steps)
    assert sum(round(k) > 1 for k in steps) <= 10
    topics: dict[str, int] = {}
    for topic, *_ in rec.messages():
        topics[topic] = topics.get(topic, 0) + 1
    assert topics["/sinsd/pose"] == topics["/odom"]
    # /imu/data needs the pose's IMU sample; the last poses may end the recording
    # before theirs arrives (they travel at a higher priority).
    assert topics["/sinsd/pose"] - 64 <= topics["/imu/data"] <= topics["/sinsd/pose"]
    assert topics["/sinsd/mag_raw"] > 2.5 * 100
    assert topics.get("/sinsd/status", 0) >= 2
    assert main(["replay", str(run["outside"]), "--out", str(tmp_path / "p.csv")]) == 0


def test_status_says_where_the_daemon_records(run):
    rec = run["health"].recording
    assert rec is not None
    assert (rec.file, rec.files, rec.failed) == (str(run["own"]), 1, "")
    assert rec.bytes > 0
