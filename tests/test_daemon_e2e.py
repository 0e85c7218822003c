"""End to end: `sinsd run --sim` in one process, sinsd.client in this one, over Zenoh.

One daemon runs for the module (its own free port and state directory). The simulated
world is the `static` scenario: level, body x east, so q_nb is the identity in ENU and
the attitude after alignment is checked against it with the world's own calibration.
Status comes back as the typed ``sinsd.transport.status.Status`` (``client.query_status``
and the periodic publication on ``<prefix>/status``).
"""

from __future__ import annotations

import itertools
import json
import math
import threading
import time

import pytest
from daemon_helpers import free_port, start_daemon, stop, write_config

from sinsd import client
from sinsd.samples import NavFlags
from sinsd.transport.session import Keys, ZenohSettings, open_session
from sinsd.transport.status import Status

IMU_RATE_HZ = 100.0
POSE_RATE_HZ = 50.0
COLLECT_S = 10.5


@pytest.fixture(scope="module")
def daemon(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("e2e")
    port = free_port()
    cfg = write_config(
        tmp / "sinsd.toml",
        port,
        tmp / "state",
        f"publish_rate_hz = {POSE_RATE_HZ}\n[hardware]\nimu_rate_hz = {IMU_RATE_HZ}\n",
    )
    proc = start_daemon(cfg)
    info = {
        "proc": proc,
        "connect": f"tcp/127.0.0.1:{port}",
        "prefix": f"sinsd/test{port}",
        "state": tmp / "state" / "sim",
    }
    try:
        yield info
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()


@pytest.fixture(scope="module")
def poses(daemon):
    """Ten and a half seconds of poses, received in this process."""
    got = []
    t_rx = []
    with client.subscribe_poses(daemon["prefix"], daemon["connect"]) as sub:
        deadline = time.monotonic() + 20.0
        # Wait for the first pose (start-up: imports, probe, alignment not needed).
        first = sub.get(timeout=15.0)
        assert first is not None, "no pose within 15 s of starting the daemon"
        got.append(first)
        t_rx.append(time.monotonic_ns())
        t_end = time.monotonic() + COLLECT_S
        while time.monotonic() < min(t_end, deadline):
            p = sub.get(timeout=1.0)
            if p is not None:
                got.append(p)
                t_rx.append(time.monotonic_ns())
        gaps, dropped, malformed = sub.gaps, sub.dropped, sub.malformed
    return got, t_rx, gaps, dropped, malformed


def test_poses_arrive_at_the_configured_rate_without_gaps(poses):
    got, t_rx, gaps, dropped, malformed = poses
    assert (gaps, dropped, malformed) == (0, 0, 0)
    seqs = [p.seq for p in got]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
    span_s = (got[-1].t_ns - got[0].t_ns) * 1e-9
    assert span_s >= 10.0
    # Sample times follow the chip's clock (within its tolerance of the nominal rate).
    assert (len(got) - 1) / span_s == pytest.approx(POSE_RATE_HZ, rel=0.01)
    period_ns = 1e9 / POSE_RATE_HZ
    steps = [b.t_ns - a.t_ns for a, b in itertools.pairwise(got)]
    assert min(steps) > 0.9 * period_ns and max(steps) < 1.1 * period_ns
    # Arrival keeps up with production: no backlog builds over the run.
    lag_ms = [(r - p.t_ns) / 1e6 for p, r in zip(got, t_rx, strict=True)]
    assert sorted(lag_ms)[len(lag_ms) // 2] < 20.0
    # Wall time is the same instant on CLOCK_REALTIME.
    offset_s = (got[-1].wall_ns - got[-1].t_ns) * 1e-9
    assert offset_s == pytest.approx(time.time() - time.monotonic(), abs=0.5)


def test_attitude_is_right_out_of_the_box(poses):
    got = poses[0]
    aligned = [p for p in got if p.flags & NavFlags.ALIGNED]
    assert len(aligned) > 0.8 * len(got)
    p = aligned[-1]
    assert p.frame == "enu"
    # Not every step has a field sample due (146 Hz polled against 100 Hz steps).
    assert any(q.flags & (NavFlags.MAG_USED | NavFlags.TILT_ONLY) for q in aligned[-10:])
    w = p.q_nb[0]
    assert math.fsum(x * x for x in p.q_nb) == pytest.approx(1.0, abs=1e-9)
    assert w >= 0.0
    angle_deg = math.degrees(2.0 * math.acos(min(1.0, w)))
    assert angle_deg < 2.0
    assert max(map(abs, p.v_n_m_s)) < 0.5  # at rest


def test_status_reports_no_missed_samples(daemon, poses):
    st = client.query_status(daemon["prefix"], daemon["connect"], timeout_s=3.0)
    assert isinstance(st, Status)
    assert st.version == 1
    assert st.missed_samples == 0
    imu = st.imu
    assert imu.missed == imu.lost_edges == imu.corrupt == imu.bus_errors == 0
    assert imu.duplicate == imu.out_of_order == 0
    assert imu.samples >= IMU_RATE_HZ * 10
    assert st.aligned is True and st.state == "running", st.reasons
    # A query's rates are over the time since the last periodic report, which may be short
    # (the published status, below, is over a whole period).
    assert st.rates_hz.imu == pytest.approx(IMU_RATE_HZ, rel=0.3)
    assert st.rates_hz.imu_nominal == IMU_RATE_HZ
    assert st.published.pose_decimation == round(IMU_RATE_HZ / POSE_RATE_HZ)
    mag = st.mag
    assert mag is not None
    assert mag.mode == "polled" and mag.samples > 100 and mag.polls > mag.samples
    # On its own schedule at the chip's rate (146 Hz nominal, 143 Hz on the emulated chip
    # within its clock's ±2 %), not at the IMU's 100 Hz.
    assert st.rates_hz.mag_nominal == pytest.approx(146.06, abs=0.01)
    assert st.rates_hz.mag > 1.1 * IMU_RATE_HZ
    # Polled every 0.5 ms while due (±0.25 ms when the timers run on time; asyncio's run
    # late, by its ~1 ms poll resolution and the IMU's handlers): known to about a ms,
    # never worse than half a period (a poll sees the newest measurement only).
    assert mag.t_sigma_us_mean is not None and mag.t_sigma_us_mean < 1500.0
    # The period estimate follows the chip's clock within its ±7 % band.
    assert mag.t_sigma_us_max <= 0.5e6 / (146.06 * 0.93)
    assert mag.out_of_order == mag.duplicate == 0
    assert st.navigator["mag_stale"] == 0 and st.gating.mag_stale in (0.0, None)
    assert st.calibration.source == "the simulated world's ideal calibration"
    assert st.latency_us.p50 is not None and st.latency_us.n > 0
    assert st.threads["loop"] > 0 and st.threads["sim_world"] > 0


def test_published_status_decodes_as_the_typed_tree(daemon, poses):
    got: list[bytes] = []
    arrived = threading.Event()

    def on_sample(sample) -> None:
        got.append(sample.payload.to_bytes())
        arrived.set()

    session = open_session(ZenohSettings.for_client(daemon["connect"]))
    try:
        sub = session.declare_subscriber(Keys(daemon["prefix"]).status, on_sample)
        assert arrived.wait(5.0), "no status published within 5 s (status_period_s is 1 s)"
        sub.undeclare()
    finally:
        session.close()
    st = Status.from_json(got[0])
    assert st.prefix == daemon["prefix"] and st.state == "running", st.reasons
    # Over a whole status period: the chips' rates on their own clocks (±0.5 % for the
    # IMU, ±2 % for the magnetometer, whose TMRC 0x94 interval is 7.0 ms on the model).
    assert st.rates_hz.imu == pytest.approx(IMU_RATE_HZ, rel=0.03)
    assert st.rates_hz.mag == pytest.approx(1e9 / 7e6, rel=0.04)
    assert st.rates_hz.pose == pytest.approx(POSE_RATE_HZ, rel=0.05)
    assert st.mag is not None and st.mag.samples > 0
    assert json.loads(got[0])["version"] == 1


def test_queryables_validate_persist_and_reload(daemon, poses):
    kw = {"prefix": daemon["prefix"], "connect": daemon["connect"], "timeout_s": 3.0}
    # Restart-only sections are refused, nothing is written.
    [(ok, reply)] = client.query("config", '{"hardware": {"imu_rate_hz": 400.0}}', **kw)
    assert not ok and "restart" in reply["error"]
    [(ok, reply)] = client.query("config", '{"gating": {"mag_norm_tol_uT": -1}}', **kw)
    assert not ok and "gating.mag_norm_tol_uT" in reply["error"]
    assert not (daemon["state"] / "overrides.toml").exists()
    [(ok, reply)] = client.query("config", "[gating]\nmag_norm_tol_uT = 5.5\n", **kw)
    assert ok and reply["values"]["gating"]["mag_norm_tol_uT"] == 5.5
    assert "5.5" in (daemon["state"] / "overrides.toml").read_text()
    [(ok, got)] = client.query("config", **kw)
    assert ok and got["overrides"] == {"gating": {"mag_norm_tol_uT": 5.5}}

    [(ok, cal)] = client.query("calibration", **kw)
    assert ok and len(cal["soft_iron"]) == 3
    singular = json.dumps(
        {"hard_iron_uT": [0, 0, 0], "soft_iron": [[1, 0, 0], [0, 1, 0], [0, 0, 0]]}
    )
    [(ok, reply)] = client.query("calibration", singular, **kw)
    assert not ok and "soft_iron" in reply["error"]
    assert not (daemon["state"] / "magcal.toml").exists()
    new = {"hard_iron_uT": cal["hard_iron_uT"], "soft_iron": cal["soft_iron"]}
    [(ok, reply)] = client.query("calibration", json.dumps(new), **kw)
    assert ok and reply["source"].startswith("set over zenoh")
    assert (daemon["state"] / "magcal.toml").exists()

    [(ok, reply)] = client.query("reset", **kw)
    assert ok and reply == {"reset": True}
    st = client.query_status(daemon["prefix"], daemon["connect"], timeout_s=3.0)
    assert st is not None and st.calibration.source.startswith("set over zenoh")
    assert st.calibration.soft_iron == new["soft_iron"]


def test_sigterm_ends_the_daemon_cleanly(daemon, poses):
    # Runs last in this module (pytest keeps file order): the daemon is gone afterwards.
    proc = daemon["proc"]
    assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
    alive = Keys(daemon["prefix"]).alive
    session = open_session(ZenohSettings.for_client(daemon["connect"]))
    try:
        tokens = []
        for _ in range(20):  # a fresh peer needs a moment to learn the daemon's token
            tokens = [str(r.ok.key_expr) for r in session.liveliness().get(alive, timeout=1.0)]
            if tokens:
                break
            time.sleep(0.05)
        assert tokens == [alive]
    finally:
        session.close()
    rc, took_s, err = stop(proc)
    assert rc == 0, err
    assert took_s < 2.0, err
    assert "stopped" in err
    assert client.query_status(daemon["prefix"], daemon["connect"], timeout_s=0.5) is None
