"""The daemon's per-sample pieces, in process: the one pipeline, its Zenoh sink, the status.

``sinsd.pipeline.Pipeline`` admits each stream in time order (duplicates and earlier
samples counted and dropped), finds IMU time gaps, steps the navigator and calls its
sink; the navigator drops a field sample older than its age limit (``mag_stale``).
``sinsd.daemon.publish.Publisher`` is the sink that packs records for Zenoh, decimates
poses and keeps a ring of latencies. ``sinsd.transport.status.Status`` is the typed
status tree that goes out as JSON and comes back through ``from_json``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time

import numpy as np
import pytest

from alloc_counter import count_array_allocations
from sinsd.daemon.publish import LATENCY_RING, Publisher
from sinsd.nav.navigator import Navigator, NavigatorParams
from sinsd.pipeline import GAPS_KEPT, Gap, Pipeline
from sinsd.samples import ImuSample, MagSample, NavFlags, NavSolution
from sinsd.transport import status as st
from sinsd.transport import wire

MS = 1_000_000
T0 = 10**9
W, F = (0.01, 0.02, 0.03), (0.0, 0.0, 9.81)


def imu(t_ns: int, missed: int = 0) -> ImuSample:
    return ImuSample(t_ns, W, F, 25.0, missed)


def mag(t_ns: int, sigma_ns: int = 0) -> MagSample:
    return MagSample(t_ns, (20.0, 0.0, -40.0), sigma_ns)


class Recorder:
    """A sink recording every call, in order."""

    def __init__(self) -> None:
        self.calls: list[tuple] = []

    def imu(self, s: ImuSample) -> None:
        self.calls.append(("imu", s))

    def mag(self, s: MagSample) -> None:
        self.calls.append(("mag", s))

    def solution(self, sol: NavSolution, s: ImuSample) -> None:
        self.calls.append(("solution", sol, s))


class StubNav:
    """Returns its one preallocated solution per step, as the navigator does."""

    def __init__(self, log: list[tuple] | None = None) -> None:
        self.solution = NavSolution()
        self.log = log if log is not None else []

    def step_imu(self, s: ImuSample) -> NavSolution:
        self.log.append(("step", s))
        sol = self.solution
        sol.t_ns = s.t_ns
        sol.q_nb[0] = 1.0
        sol.flags = NavFlags.ALIGNED
        return sol

    def push_mag(self, s: MagSample) -> None:
        self.log.append(("push", s))


# --- the pipeline -------------------------------------------------------------------------------


def test_pipeline_admits_each_stream_in_order_and_counts_what_it_drops() -> None:
    sink = Recorder()
    p = Pipeline(None, sink, imu_period_s=0.005)
    for t in (100, 100, 90, 105):
        p.imu(imu(t * MS))
    # Field samples have their own order: one older than the newest IMU sample is fine.
    for t in (80, 80, 70, 81):
        p.mag(mag(t * MS))
    c = p.counters
    assert (c.imu_in, c.imu_duplicate, c.imu_out_of_order, c.imu_admitted) == (4, 1, 1, 2)
    assert (c.mag_in, c.mag_duplicate, c.mag_out_of_order, c.mag_admitted) == (4, 1, 1, 2)
    assert [(kind, s.t_ns // MS) for kind, s in sink.calls] == [
        ("imu", 100),
        ("imu", 105),
        ("mag", 80),
        ("mag", 81),
    ]
    assert (p.last_imu_ns, p.last_mag_ns) == (105 * MS, 81 * MS)


def test_pipeline_steps_the_navigator_and_hands_its_solution_to_the_sink() -> None:
    sink = Recorder()
    nav = StubNav()
    p = Pipeline(nav, sink, imu_period_s=0.001)  # type: ignore[arg-type]
    m = mag(T0 - 3 * MS, 250_000)
    p.mag(m)
    s = imu(T0)
    assert p.imu(s) is nav.solution
    assert p.imu(s) is None  # a duplicate reaches neither the navigator nor the sink
    assert nav.log == [("push", m), ("step", s)]
    assert sink.calls == [("mag", m), ("imu", s), ("solution", nav.solution, s)]
    # Without a navigator, samples still reach the sink; there are no solutions.
    bare = Recorder()
    q = Pipeline(None, bare, imu_period_s=0.001)
    assert q.imu(s) is None
    q.mag(m)
    assert [c[0] for c in bare.calls] == ["imu", "mag"]


def test_pipeline_finds_gaps_and_marks_the_sample_after_one() -> None:
    sink = Recorder()
    p = Pipeline(None, sink, imu_period_s=0.010)
    t = [0, 10, 20, 50, 60, 160, 170, 270]  # ms: 30 is three periods (no gap), 100 is one
    for k, ms in enumerate(t):
        p.imu(imu(T0 + ms * MS, missed=4 if k == 7 else 0))
    c = p.counters
    assert c.time_gaps == 2 and c.longest_gap_s == pytest.approx(0.100)
    assert p.gaps == [Gap(T0 + 160 * MS, 0.100), Gap(T0 + 270 * MS, 0.100)]
    missed = [s.missed for kind, s in sink.calls]
    # Nine periods unseen before 160 ms; the chip's own count wins where it has one.
    assert missed == [0, 0, 0, 0, 0, 9, 0, 4]


def test_pipeline_learns_the_period_when_none_is_given() -> None:
    p = Pipeline(None, Recorder())
    assert p.imu_period_s is None
    t = T0
    for k in range(40):
        t += 5 * MS + (k % 3) * 10_000  # 5 ms with a little jitter
        p.imu(imu(t))
    assert p.imu_period_s == pytest.approx(0.005, abs=2e-5)
    p.imu(imu(t + 16 * MS))  # > 3 periods
    assert p.counters.time_gaps == 1
    assert p.gaps[0].length_s == pytest.approx(0.016)


def test_pipeline_keeps_a_bounded_list_of_gaps_but_counts_them_all() -> None:
    p = Pipeline(None, Recorder(), imu_period_s=0.001)
    for k in range(GAPS_KEPT + 5):
        p.imu(imu(T0 + k * 10 * MS))
    assert p.counters.time_gaps == GAPS_KEPT + 4
    assert len(p.gaps) == GAPS_KEPT


def test_pipeline_sums_the_field_samples_timing_uncertainty() -> None:
    p = Pipeline(None, Recorder(), imu_period_s=0.005)
    for k, sigma in enumerate((100_000, 250_000, 0, 250_000)):
        p.mag(mag(T0 + k * 7 * MS, sigma))
    p.mag(mag(T0, 999_999))  # dropped: not counted
    c = p.counters
    assert (c.mag_sigma_sum_ns, c.mag_sigma_max_ns, c.mag_admitted) == (600_000, 250_000, 4)


def test_pipeline_feed_takes_a_recording_in_its_order() -> None:
    sink = Recorder()
    p = Pipeline(StubNav(), sink, imu_period_s=0.01)  # type: ignore[arg-type]
    p.feed([mag(T0), imu(T0), imu(T0 + 10 * MS), mag(T0 + 5 * MS), imu(T0 + 20 * MS)])
    assert [c[0] for c in sink.calls] == [
        "mag",
        "imu",
        "solution",
        "imu",
        "solution",
        "mag",
        "imu",
        "solution",
    ]


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [({"imu_period_s": 0.0}, "imu_period_s"), ({"gap_factor": 1.0}, "gap_factor")],
)
def test_pipeline_refuses_bad_settings(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        Pipeline(None, **kwargs)


def _aligned_navigator(max_age_s: float) -> tuple[Pipeline, Navigator, int]:
    params = NavigatorParams(align_min_s=0.5, align_max_s=1.0, mag_max_age_s=max_age_s)
    nav = Navigator(params)
    p = Pipeline(nav, Recorder(), imu_period_s=0.01)
    t = T0
    for k in range(150):  # 1.5 s at rest, a field sample with every other IMU sample
        t = T0 + k * 10 * MS
        if k % 2 == 0:
            p.mag(MagSample(t, (20.0, 0.0, -45.0)))
        p.imu(ImuSample(t, (0.0, 0.0, 0.0), (0.0, 0.0, 9.81)))
    assert nav.aligned
    return p, nav, t


def test_the_navigator_drops_a_field_sample_older_than_its_age_limit() -> None:
    p, nav, t = _aligned_navigator(0.05)
    c = nav.counters
    applied, stale = c.mag_applied, c.mag_stale
    assert stale == 0 and applied > 0
    # Admitted by the pipeline (newer than the last field sample), too old at its step.
    p.mag(MagSample(t + 5 * MS, (20.0, 0.0, -45.0)))
    for k in range(1, 7):
        p.imu(ImuSample(t + k * 10 * MS, (0.0, 0.0, 0.0), (0.0, 0.0, 9.81)))
    assert (c.mag_applied, c.mag_stale) == (applied + 1, 0)  # 5 ms old at t + 10 ms
    p.mag(MagSample(t + 3 * MS, (20.0, 0.0, -45.0)))  # older than the last: dropped
    assert p.counters.mag_out_of_order == 1
    # One field sample stamped 55 ms before the next IMU step: stale, not applied.
    t_imu = t + 70 * MS
    p.mag(MagSample(t_imu - 55 * MS, (20.0, 0.0, -45.0)))
    p.imu(ImuSample(t_imu, (0.0, 0.0, 0.0), (0.0, 0.0, 9.81)))
    assert (c.mag_applied, c.mag_stale) == (applied + 1, 1)
    assert nav.solution.flags & NavFlags.MAG_STALE


def test_the_hot_path_allocates_no_numpy_arrays() -> None:
    poses: list[bytes] = []
    pub = Publisher("enu", pose_put=lambda b: poses.append(bytes(b)), decimation=4)
    p = Pipeline(StubNav(), pub, imu_period_s=0.001)  # type: ignore[arg-type]
    samples = [imu(T0 + k * MS) for k in range(408)]
    fields = [mag(T0 + k * MS - 3 * MS, 250_000) for k in range(408)]
    for k in range(8):  # warm-up: first calls may allocate caches
        p.imu(samples[k])
    with count_array_allocations() as c:
        for k in range(8, 408):
            p.imu(samples[k])
            if k % 2 == 0:
                p.mag(fields[k])
    assert c.count == 0
    assert len(poses) == 102


# --- the publisher ------------------------------------------------------------------------------


def test_publisher_decimates_poses_and_packs_every_sample() -> None:
    poses: list[bytes] = []
    imus: list[bytes] = []
    mags: list[bytes] = []
    pub = Publisher(
        "ned",
        pose_put=lambda b: poses.append(bytes(b)),
        imu_put=lambda b: imus.append(bytes(b)),
        mag_put=lambda b: mags.append(bytes(b)),
        decimation=4,
    )
    pub.wall_offset_ns = 1_700_000_000 * 10**9
    p = Pipeline(StubNav(), pub, imu_period_s=0.001)  # type: ignore[arg-type]
    for k in range(10):
        p.imu(imu(T0 + k * MS, missed=1 if k == 3 else 0))
        p.mag(mag(T0 + k * MS - 2 * MS, 125_000))
    decoded = [wire.decode_pose(b) for b in poses]
    assert [d.seq for d in decoded] == [0, 1, 2] and pub.pose_seq == 3
    assert [d.t_ns for d in decoded] == [T0, T0 + 4 * MS, T0 + 8 * MS]  # the 1st of every 4
    assert all(d.wall_ns - d.t_ns == pub.wall_offset_ns and d.frame == "ned" for d in decoded)
    i = wire.decode_imu(imus[3])
    assert (i.t_ns, i.missed, i.omega_s_rad_s, i.f_s_m_s2, i.temp_c) == (T0 + 3 * MS, 1, W, F, 25.0)
    m = wire.decode_mag(mags[-1])
    assert (m.t_ns, m.t_sigma_ns, m.mag_s_uT) == (T0 + 7 * MS, 125_000, (20.0, 0.0, -40.0))
    assert (pub.counters.pose, pub.counters.imu, pub.counters.mag) == (3, 10, 10)


def test_publisher_leaves_out_streams_it_has_no_put_for() -> None:
    pub = Publisher("enu", pose_put=None)
    p = Pipeline(StubNav(), pub, imu_period_s=0.001)  # type: ignore[arg-type]
    p.imu(imu(T0))
    p.mag(mag(T0))
    assert (pub.counters.pose, pub.counters.imu, pub.counters.mag) == (0, 0, 0)
    assert pub.latency_count == 1  # latency is measured all the same
    with pytest.raises(ValueError, match="decimation"):
        Publisher("enu", pose_put=None, decimation=0)


def test_publisher_latency_ring_percentiles_since_a_count() -> None:
    now = [0]
    pub = Publisher("enu", pose_put=None, clock_ns=lambda: now[0])
    sol = NavSolution()

    def step(k: int, latency_us: int, wake_us: int | None) -> None:
        s = imu(T0 + k * MS)
        now[0] = s.t_ns + latency_us * 1000
        pub.t_wake_ns = 0 if wake_us is None else now[0] - wake_us * 1000
        pub.solution(sol, s)

    assert pub.latency(0, pub.latency_ns) == st.Latency()  # nothing yet: all None, n 0
    for k in range(100):
        step(k, k + 1, 7)  # latencies 1..100 µs, 7 µs since the wake-up
    lat = pub.latency(0, pub.latency_ns)
    assert (lat.p50, lat.p99, lat.max, lat.n) == (51.0, 100.0, 100.0, 100)
    proc = pub.latency(0, pub.processing_ns)
    assert (proc.p50, proc.max, proc.n) == (7.0, 7.0, 100)
    since = pub.latency(90, pub.latency_ns)  # only what came after the 90th
    assert (since.p50, since.max, since.n) == (96.0, 100.0, 10)
    assert pub.latency(100, pub.latency_ns) == st.Latency()
    step(100, 5, None)  # no wake-up time given: processing 0
    assert pub.processing_ns[100] == 0 and pub.latency_ns[100] == 5000


def test_publisher_latency_ring_wraps_around() -> None:
    now = [0]
    pub = Publisher("enu", pose_put=None, clock_ns=lambda: now[0])
    sol = NavSolution()
    total = LATENCY_RING + 100
    for k in range(total):  # latency k µs
        s = imu(T0 + k * MS)
        now[0] = s.t_ns + k * 1000
        pub.solution(sol, s)
    assert pub.latency_count == total
    # More than the ring holds: the newest LATENCY_RING entries (k from 100 on).
    lat = pub.latency(0, pub.latency_ns)
    assert lat.n == LATENCY_RING and lat.max == total - 1
    assert lat.p50 == 100 + LATENCY_RING // 2
    # A window across the ring's end (50 before it, 100 after it) and one inside it.
    lat = pub.latency(total - 150, pub.latency_ns)
    assert (lat.n, lat.p50, lat.max) == (150, total - 75, total - 1)
    lat = pub.latency(total - 50, pub.latency_ns)
    assert (lat.n, lat.p50, lat.max) == (50, total - 25, total - 1)


# --- status -------------------------------------------------------------------------------------


def _status() -> st.Status:
    return st.Status(
        t_ns=123_456_789_000,
        wall_ns=1_700_000_000_000_000_000,
        uptime_s=12.5,
        state="running",
        aligned=True,
        flags=int(NavFlags.ALIGNED | NavFlags.MAG_USED),
        frame="ned",
        prefix="sinsd/robot",
        sensors="simulated world 'static' (seed 0)",
        rates_hz=st.Rates(imu=199.9, mag=142.8, pose=50.0, imu_nominal=200.0, mag_nominal=146.1),
        missed_samples=3,
        imu=st.ImuHealth(samples=2500, missed=3, corrupt=1, time_gaps=1, longest_gap_s=0.02),
        mag=st.MagHealth(mode="drdy", samples=1800, polls=2, t_sigma_us_mean=None),
        navigator={"imu_steps": 2500, "mag_stale": 4},
        gating=st.Gating(acc_rejected=0.01, mag_applied=None),
        latency_us=st.Latency(p50=80.0, p99=210.5, max=900.0, n=1000),
        processing_us=st.Latency(),
        published=st.Published(pose=625, imu=2500, mag=1800, pose_decimation=4),
        calibration=st.Calibration(
            source="configuration (magcal.toml)",
            hard_iron_uT=[1.0, -2.0, 3.5],
            soft_iron=[[1.01, 0.0, 0.0], [0.0, 0.99, 0.01], [0.0, 0.01, 1.0]],
        ),
        sched=st.Sched(policy="fifo", priority=40, affinity=[2, 3]),
        threads={"loop": 1234, "sim_world": 1235},
    )


def test_status_round_trips_through_json() -> None:
    s = _status()
    payload = s.to_json()
    doc = json.loads(payload)
    assert next(iter(doc)) == "version" and doc["version"] == st.STATUS_VERSION
    assert doc["imu"]["time_gaps"] == 1 and doc["mag"]["t_sigma_us_mean"] is None
    back = st.Status.from_json(payload)
    assert back == s
    assert isinstance(back.imu, st.ImuHealth) and isinstance(back.mag, st.MagHealth)
    assert isinstance(back.latency_us, st.Latency) and back.processing_us.p50 is None
    assert st.Status.from_json(payload.decode()) == s  # text as well as bytes
    assert st.Status.from_dict(s.to_dict()) == s
    # Without a magnetometer the subtree is null, and stays so.
    bare = dataclasses.replace(s, mag=None)
    assert json.loads(bare.to_json())["mag"] is None
    assert st.Status.from_json(bare.to_json()).mag is None
    # What clients without sinsd.transport.status get is the same document.
    assert wire.decode_status(payload) == doc


def test_status_ignores_unknown_keys_and_defaults_missing_ones() -> None:
    doc = _status().to_dict()
    # A later daemon: a version 2 with keys this one does not know, at any depth.
    doc["version"] = 2
    doc["power"] = {"volts": 5.1}
    doc["imu"]["temperature_c"] = 41.0
    doc["rates_hz"]["baro"] = 25.0
    # An earlier one: keys that did not exist yet.
    del doc["threads"]
    del doc["imu"]["corrupt"]
    del doc["latency_us"]
    back = st.Status.from_json(json.dumps(doc))
    assert back.version == 2
    assert back.threads == {} and back.imu.corrupt == 0 and back.latency_us == st.Latency()
    assert back.imu.samples == 2500 and back.rates_hz.mag_nominal == pytest.approx(146.1)
    assert not hasattr(back, "power") and not hasattr(back.imu, "temperature_c")
    minimal = st.Status.from_json(b'{"version": 1}')
    assert minimal == st.Status() and minimal.mag is None


@pytest.mark.parametrize(
    ("payload", "match"),
    [
        ('{"uptime_s": 1}', "no version"),
        ('{"version": "1"}', "no version"),
        ('{"version": 0}', "version 0 is not supported"),
        ("[1, 2]", "no version"),
    ],
)
def test_status_refuses_what_is_not_a_status_document(payload: str, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        st.Status.from_json(payload)


def test_status_is_finite_json() -> None:
    # Rates and ratios are rounded floats or null: the payload is strict JSON.
    text = _status().to_json().decode()
    json.loads(text, parse_constant=lambda c: pytest.fail(f"non-JSON constant {c}"))
    assert not any(isinstance(v, float) and not math.isfinite(v) for v in _walk(json.loads(text)))


def _walk(x):
    if isinstance(x, dict):
        for v in x.values():
            yield from _walk(v)
    elif isinstance(x, list):
        for v in x:
            yield from _walk(v)
    else:
        yield x


# --- the daemon's health and start-up pieces ---------------------------------------------------


def test_health_gathers_every_counter_into_one_status(tmp_path) -> None:
    """The daemon's parts on the simulated clock (no Zenoh): Health reads them all."""
    from sinsd.config import SimConfig
    from sinsd.daemon.control import Settings
    from sinsd.daemon.factory import SimFactory, open_sensors, run_sync
    from sinsd.daemon.health import Health

    factory = SimFactory(SimConfig(scenario="static", duration_s=10.0, seed=5), realtime=False)
    settings = Settings(None, sim=True, environ={"STATE_DIRECTORY": str(tmp_path)})
    settings.use_ideal_calibration(factory.ideal_calibration)
    poses: list[bytes] = []
    with open_sensors(factory, settings.cfg.hardware) as sensors:
        pub = Publisher("enu", pose_put=lambda b: poses.append(bytes(b)), decimation=4)
        nav = Navigator(settings.cfg.navigation)
        pipeline = Pipeline(nav, pub, imu_period_s=1.0 / sensors.imu_rate_hz)
        health = Health(sensors, pipeline, pub, settings, "sinsd/core", st.Sched())
        health.restart(time.monotonic_ns())
        run_sync(sensors, pipeline, factory.clock_ns() + 3 * 10**9)
        s = health.status(advance=True)
        imu_stats, timing = sensors.imu.stats, sensors.mag.timing if sensors.mag else None
    pc = pipeline.counters
    assert s.prefix == "sinsd/core" and s.sensors == factory.description
    assert s.imu.samples == imu_stats.samples == pc.imu_in > 550
    assert s.missed_samples == s.imu.missed == 0 and s.imu.time_gaps == 0
    assert s.mag is not None and timing is not None
    assert (s.mag.mode, s.mag.samples, s.mag.polls) == ("polled", pc.mag_in, timing.polls)
    assert s.mag.t_sigma_us_max <= 250.0 and s.mag.t_sigma_us_mean is not None
    assert s.rates_hz.imu_nominal == 200.0 and s.rates_hz.mag_nominal == pytest.approx(146.06, 1e-3)
    assert s.published.pose == len(poses) == math.ceil(pc.imu_admitted / 4)
    assert s.published.pose_decimation == 4
    assert s.navigator == nav.counter_values() and s.navigator["imu_steps"] == pc.imu_in
    assert dataclasses.asdict(nav.counters).items() <= s.navigator.items()
    assert s.aligned is nav.aligned and s.state == ("running" if nav.aligned else "aligning")
    assert s.calibration.source == "the simulated world's ideal calibration"
    soft, hard = factory.ideal_calibration
    np.testing.assert_allclose(s.calibration.hard_iron_uT, hard)
    np.testing.assert_allclose(s.calibration.soft_iron, soft)
    assert s.latency_us.n == pc.imu_in  # one latency per solution since the restart
    assert set(s.threads) == {"loop"}  # no world thread on the simulated clock
    assert st.Status.from_json(s.to_json()) == s


def test_realtime_setup_warns_and_falls_back_when_refused(monkeypatch, caplog) -> None:
    import os
    import sys

    from sinsd.config import DaemonConfig
    from sinsd.daemon import realtime

    def refuse(*args):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    monkeypatch.setattr(os, "sched_setaffinity", refuse)
    d = DaemonConfig(sched_priority=50, cpu_affinity=(0,), switch_interval_s=0.002)
    sched = st.Sched()
    interval = sys.getswitchinterval()
    try:
        with caplog.at_level("WARNING", logger="sinsd"):
            realtime.apply(d, sched)
        assert sys.getswitchinterval() == pytest.approx(0.002)
    finally:
        sys.setswitchinterval(interval)
    assert sched == st.Sched(policy="other", priority=0, affinity=[])
    text = caplog.text
    assert "cannot set SCHED_FIFO priority 50" in text and "staying at SCHED_OTHER" in text
    assert "cannot pin the sampling thread to CPUs [0]" in text
