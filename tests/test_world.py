"""The simulated world: clock, data-ready lines, chip clocks, busy chips, faults, real time.

Oracles are the world's own declared parameters (clock offsets, TMRC table), the chips'
DATA_CNTR as the drivers read it, and the operating system (select, asyncio) for the fds.
The later tests bring the world up as the daemon does (``SimFactory``, ``open_sensors``)
and sample it with ``run_sync`` into a ``Pipeline``.
"""

from __future__ import annotations

import asyncio
import itertools
import select
import sys
import time

import numpy as np
import pytest

from sinsd.config import HardwareConfig, SimConfig
from sinsd.daemon.factory import Sensors, SimFactory, open_sensors, run_sync
from sinsd.hw.adis16470 import Adis16470
from sinsd.hw.bus import DataReady, DataReadyTimeoutError
from sinsd.hw.emulated import ADIS_BUSY_NS, RM3100_TMRC_INTERVAL_NS
from sinsd.hw.rm3100 import Rm3100
from sinsd.pipeline import Pipeline
from sinsd.samples import ImuSample, MagSample, NavSolution
from sinsd.sim.world import SimClock, SimDataReady, World

NS = 1_000_000_000


def _imu_driver(world: World) -> Adis16470:
    clock = world.clock
    return Adis16470(world.imu_bus(), drdy=world.imu_drdy, sleep=clock.sleep, clock_ns=clock.now_ns)


def _readable(fd: int) -> bool:
    return bool(select.select([fd], [], [], 0)[0])


class _Collect:
    """A pipeline sink keeping the samples and when they were handed over (real time)."""

    def __init__(self) -> None:
        self.samples: list[ImuSample | MagSample] = []
        self.arrived_ns: list[int] = []

    def imu(self, s: ImuSample) -> None:
        self.samples.append(s)
        self.arrived_ns.append(time.monotonic_ns())

    def mag(self, s: MagSample) -> None:
        self.samples.append(s)
        self.arrived_ns.append(time.monotonic_ns())

    def solution(self, sol: NavSolution, s: ImuSample) -> None:
        pass

    @property
    def imus(self) -> list[ImuSample]:
        return [s for s in self.samples if isinstance(s, ImuSample)]

    @property
    def mags(self) -> list[MagSample]:
        return [s for s in self.samples if isinstance(s, MagSample)]


def _sensors(
    seed: int,
    duration_s: float = 20.0,
    *,
    realtime: bool = False,
    mag_drdy_line: bool = False,
    mag: bool = True,
) -> tuple[SimFactory, Sensors]:
    """The static scenario brought up as the daemon does; IMU 200 Hz, field 146 Hz."""
    sim = SimConfig(scenario="static", duration_s=duration_s, seed=seed)
    factory = SimFactory(sim, realtime=realtime, mag_drdy_line=mag_drdy_line)
    return factory, open_sensors(factory, HardwareConfig(mag_enabled=mag))


def _run(factory: SimFactory, sensors: Sensors, seconds: float, sink: _Collect) -> Pipeline:
    pipeline = Pipeline(None, sink, imu_period_s=1.0 / sensors.imu_rate_hz)
    run_sync(sensors, pipeline, factory.clock_ns() + round(seconds * NS))
    return pipeline


# --- clock and lines ----------------------------------------------------------------------------


def test_sim_clock_sleep_advances_and_refuses_bad_input() -> None:
    clock = SimClock(5 * NS)
    clock.sleep(0.25)
    assert clock.now_ns() == 5 * NS + NS // 4
    with pytest.raises(ValueError, match="non-negative"):
        clock.sleep(-1e-3)
    with pytest.raises(RuntimeError, match="go back"):
        clock._set(NS)


def test_data_ready_fd_is_pollable_and_edges_are_monotonic() -> None:
    world = World("static", 10.0, seed=3)
    fd = world.imu_drdy.fileno()
    assert isinstance(world.imu_drdy, DataReady)
    assert not _readable(fd)
    # At power-on the ADIS16470 runs at 2000 Hz: about 40 edges in 20 ms.
    world.advance_to(world.clock.now_ns() + 20_000_000)
    assert _readable(fd)
    edges = world.imu_drdy.read_events()
    assert not _readable(fd)
    assert world.imu_drdy.read_events() == []
    t = np.array([e.t_ns for e in edges])
    assert 38 <= len(edges) <= 41
    assert np.all(np.diff(t) > 0)
    assert [e.seq for e in edges] == list(range(1, len(edges) + 1))
    assert all(e.lost == 0 for e in edges)
    assert np.all(t <= world.clock.now_ns())
    period_ns = NS / (2000.0 * (1.0 + world.imu_clock_offset))
    assert np.mean(np.diff(t)) == pytest.approx(period_ns, rel=2e-3)


def test_wait_on_the_simulated_clock_runs_to_the_next_edge_or_the_timeout() -> None:
    world = World("static", 10.0, seed=4, edge_jitter_ns=0)
    line = world.imu_drdy
    start = world.clock.now_ns()
    assert line.wait(0.1)
    (edge,) = line.read_events()
    assert world.clock.now_ns() == edge.t_ns  # stopped at the edge, not at the timeout
    assert edge.t_ns - start < 600_000
    # A chip in reset gives no edges: the wait runs out, exactly at its timeout.
    world.adis.hardware_reset()
    t = world.clock.now_ns()
    assert not line.wait(0.05)
    assert world.clock.now_ns() == t + 50_000_000


def test_line_fd_works_with_asyncio_add_reader() -> None:
    clock = SimClock()
    line = SimDataReady(clock, name="test line")

    async def main() -> list:
        loop = asyncio.get_running_loop()
        got: asyncio.Future = loop.create_future()
        loop.add_reader(line.fileno(), lambda: got.done() or got.set_result(line.read_events()))
        loop.call_soon(line.raise_edge, 123_000)
        try:
            return await asyncio.wait_for(got, 2.0)
        finally:
            loop.remove_reader(line.fileno())

    (edge,) = asyncio.run(main())
    assert (edge.t_ns, edge.seq, edge.lost) == (123_000, 1, 0)
    with pytest.raises(ValueError, match="not after"):
        line.raise_edge(123_000)
    line.close()
    line.close()
    with pytest.raises(ValueError, match="closed"):
        line.fileno()


def test_line_buffer_overflow_drops_the_oldest_and_reports_the_gap() -> None:
    line = SimDataReady(SimClock(), buffer_size=4)
    for k in range(1, 11):
        line.raise_edge(k * 1000)
    edges = line.read_events()
    assert [e.seq for e in edges] == [7, 8, 9, 10]
    assert edges[0].lost == 6 and all(e.lost == 0 for e in edges[1:])
    assert line.edges_dropped == 6


# --- faults -----------------------------------------------------------------------------------


def test_missing_edges_become_driver_counted_missed_samples() -> None:
    world = World("static", 10.0, seed=5)
    imu = _imu_driver(world)
    imu.probe()
    imu.configure(200.0)
    for _ in range(20):
        assert imu.read_next(0.1) is not None
    world.faults.imu_drdy.missing = 3
    samples = [imu.read_next(0.1) for _ in range(20)]
    assert imu.stats.missed_samples == 3
    assert sum(s.missed for s in samples if s is not None) == 3
    assert imu.stats.lost_edges == 0  # the kernel never saw them
    # Every sample is still stamped with its own edge.
    edges = set(world.imu_edge_ns)
    assert all(s is not None and s.t_ns in edges for s in samples)


def test_random_edge_faults_match_the_drivers_counts_exactly() -> None:
    world = World("static", 30.0, seed=6)
    imu = _imu_driver(world)
    imu.probe()
    imu.configure(400.0)
    line = world.imu_drdy
    line.faults.missing_probability = 0.05
    line.faults.dropped_probability = 0.05
    stamps = []
    for _ in range(2000):
        s = imu.read_next(0.1)
        if s is not None:
            stamps.append(s.t_ns)
    assert 50 < line.edges_missing < 150 and 50 < line.edges_dropped < 150
    assert imu.stats.lost_edges == line.edges_dropped  # reported through Edge.lost
    # Each faulty edge leaves one sample unread, which DATA_CNTR reveals.
    assert imu.stats.missed_samples == line.edges_missing + line.edges_dropped
    assert set(stamps) <= set(world.imu_edge_ns)
    assert np.all(np.diff(stamps) > 0)


def test_chip_busy_gives_no_edges() -> None:
    world = World("static", 10.0, seed=7)
    world.advance_to(world.clock.now_ns() + 10_000_000)
    t_reset = world.clock.now_ns()
    skips_before = world.imu_busy_skips
    world.adis.hardware_reset()
    world.advance_to(t_reset + 300_000_000)
    busy_ns = ADIS_BUSY_NS["hardware_reset"]
    t = np.array(world.imu_edge_ns)
    assert not np.any((t > t_reset) & (t < t_reset + busy_ns))
    assert np.any(t > t_reset + busy_ns)  # and it comes back
    skipped = world.imu_busy_skips - skips_before
    expected = busy_ns / NS * 2000.0 * (1.0 + world.imu_clock_offset)
    assert abs(skipped - expected) <= 2


def test_unknown_scenario_and_bad_parameters_are_refused() -> None:
    with pytest.raises(ValueError, match="known scenarios: static, chair"):
        World("walk", 10.0)
    with pytest.raises(ValueError, match="imu_rate_hz"):
        World("static", 10.0, imu_rate_hz=0.0)
    with pytest.raises(ValueError, match="imu_clock_offset"):
        World("static", 10.0, imu_clock_offset=0.7)


# --- chip clocks ------------------------------------------------------------------------------


def test_imu_rate_carries_the_chip_clock_offset() -> None:
    world = World("static", 10.0, seed=8, imu_clock_offset=0.004)
    imu = _imu_driver(world)
    imu.probe()
    assert imu.configure(200.0) == 200.0
    t = np.array([imu.read_next(0.1).t_ns for _ in range(401)])
    assert world.imu_output_rate_hz == pytest.approx(200.0 * 1.004)
    measured_hz = 400 * NS / (t[-1] - t[0])
    assert measured_hz == pytest.approx(200.0 * 1.004, rel=2e-5)
    # Timestamps jitter (interrupt latency) but do not drift within a period.
    jitter = np.diff(t) - NS / (200.0 * 1.004)
    assert 0 < np.std(jitter) < 20_000


def test_default_clock_offsets_are_small_seeded_and_independent() -> None:
    a, b, c = (
        World("static", 5.0, seed=1),
        World("static", 5.0, seed=1),
        World("static", 5.0, seed=2),
    )
    assert (a.imu_clock_offset, a.mag_clock_offset) == (b.imu_clock_offset, b.mag_clock_offset)
    assert a.imu_clock_offset != c.imu_clock_offset
    offsets = [World("static", 5.0, seed=s).imu_clock_offset for s in range(20)]
    assert max(abs(x) for x in offsets) <= 0.005
    assert np.std(offsets) > 0.001
    assert a.imu_clock_offset != a.mag_clock_offset


def test_magnetometer_runs_at_its_tmrc_rate_on_its_own_clock() -> None:
    world = World(
        "static", 10.0, seed=9, imu_clock_offset=0.004, mag_clock_offset=-0.03, mag_drdy_line=True
    )
    clock = world.clock
    mag = Rm3100(world.mag_bus(), sleep=clock.sleep, clock_ns=clock.now_ns)
    imu = _imu_driver(world)
    mag.probe()
    assert mag.set_rate(100.0) > 100.0  # the driver rounds up to TMRC 0x94
    imu.probe()
    imu.configure(200.0)
    mag.start_continuous()
    line = world.mag_drdy
    assert line is not None
    line.read_events()  # the self test's completion
    t_mag: list[int] = []
    t_imu: list[int] = []
    while len(t_mag) < 301:
        sample = imu.read_next(0.1)  # runs the world; both chips keep their own time
        assert sample is not None
        t_imu.append(sample.t_ns)
        edges = line.read_events()
        if edges:
            assert len(edges) == 1 and edges[0].lost == 0
            t_mag.append(edges[0].t_ns)
            assert mag.read_measurement() is not None  # clears DRDY for the next edge
    interval_ns = RM3100_TMRC_INTERVAL_NS[0x94] / (1.0 - 0.03)  # the chip's clock runs slow
    assert world.mag_output_rate_hz == pytest.approx(NS / interval_ns)
    assert (t_mag[-1] - t_mag[0]) / 300 == pytest.approx(interval_ns, rel=2e-5)
    imu_period_ns = (t_imu[-1] - t_imu[0]) / (len(t_imu) - 1)
    assert imu_period_ns == pytest.approx(NS / (200.0 * 1.004), rel=2e-5)
    # Not locked to each other: the magnetometer's phase sweeps the whole IMU period.
    phase = np.mod(np.array(t_mag) - t_imu[0], imu_period_ns) / imu_period_ns
    assert np.histogram(phase, bins=4, range=(0.0, 1.0))[0].min() > 30


@pytest.mark.parametrize("mag_drdy_line", [False, True])
def test_magnetometer_timestamps_estimate_the_measurement_middle(mag_drdy_line: bool) -> None:
    factory, sensors = _sensors(12, mag_drdy_line=mag_drdy_line)
    sink = _Collect()
    with sensors:
        pipeline = _run(factory, sensors, 5.0, sink)
    world = factory.world
    # Each stream in time order; none dropped.
    c = pipeline.counters
    assert c.imu_duplicate == c.imu_out_of_order == c.mag_duplicate == c.mag_out_of_order == 0
    t_mag = np.array([s.t_ns for s in sink.mags])
    sigma = np.array([s.t_sigma_ns for s in sink.mags])
    true_mid = np.array(world.mag_measurement_ns)
    diff = t_mag[:, None] - true_mid[None, :]
    err_ns = diff[np.arange(len(t_mag)), np.argmin(np.abs(diff), axis=1)]
    # On its own schedule: at the chip's rate (TMRC 0x94 on its clock), not the IMU's.
    assert len(t_mag) == pytest.approx(5.0 * world.mag_output_rate_hz, abs=2)
    # Within the data sheet's conversion time against the chip's: < 0.1 ms either way.
    slack_ns = 100_000
    if mag_drdy_line:
        # Edge minus half the conversion: good to the interrupt latency.
        assert np.all(sigma == 0)
        assert np.max(np.abs(err_ns)) < 60_000 + slack_ns
    else:
        # Polled every 0.5 ms while due: within ± half of that, as t_sigma_ns says.
        assert 0 < sigma.max() <= 250_000
        assert np.all(np.abs(err_ns) <= sigma + slack_ns)
        assert sensors.mag is not None and sensors.mag.timing.polls < 4 * len(t_mag)


def test_world_faults_reach_the_driver_and_pipeline_counters() -> None:
    factory, sensors = _sensors(13)
    sink = _Collect()
    with sensors:
        _run(factory, sensors, 0.25, sink)
        imu, mag = sensors.imu, sensors.mag
        assert mag is not None
        assert imu.stats.missed_samples == imu.stats.corrupt_bursts == mag.stats.bus_errors == 0
        faults = factory.world.faults
        faults.adis.corrupt_checksum = 2
        faults.imu_drdy.missing = 1
        faults.rm3100.spi_error = 1
        pipeline = _run(factory, sensors, 0.25, sink)
    assert imu.stats.corrupt_bursts == 2
    assert imu.stats.missed_samples == 3  # the missing edge's sample and the two dropped ones
    assert mag.stats.bus_errors == 1
    # The next sample after the missed ones says so; the pipeline saw no time gap (3
    # periods is its threshold; one sample was lost at a time).
    assert sum(s.missed for s in sink.imus) == 3
    assert pipeline.counters.time_gaps == 0


@pytest.mark.parametrize(
    "mag",
    [True, False],
)
def test_a_silent_imu_ends_run_sync_with_a_timeout(mag: bool) -> None:
    factory, sensors = _sensors(16, mag=mag)
    with sensors:
        _run(factory, sensors, 0.1, _Collect())
        factory.world.faults.imu_drdy.missing = 10**9  # the line goes quiet
        t0 = factory.clock_ns()
        with pytest.raises(DataReadyTimeoutError, match=r"no IMU sample for 0\.0[5-9]"):
            _run(factory, sensors, 5.0, _Collect())
    assert factory.clock_ns() - t0 < 100_000_000  # ten periods (50 ms at 200 Hz), not 5 s


# --- real time --------------------------------------------------------------------------------


def test_realtime_world_delivers_at_about_wall_rate() -> None:
    factory, sensors = _sensors(10, 60.0, realtime=True)
    sink = _Collect()
    with sensors:
        _run(factory, sensors, 0.3, sink)
    assert 30 <= len(sink.imus) <= 90  # 60 expected in 0.3 s at 200 Hz
    assert 20 <= len(sink.mags) <= 70  # 43 at the chip's 143 Hz
    for stream in (sink.imus, sink.mags):
        t = [s.t_ns for s in stream]
        assert all(a < b for a, b in itertools.pairwise(t))
    # Stamped on CLOCK_MONOTONIC, in the past, and not long ago.
    assert all(
        0 <= now - s.t_ns < 100_000_000
        for s, now in zip(sink.samples, sink.arrived_ns, strict=True)
    )
    assert sensors.imu.stats.missed_samples == 0
    with pytest.raises(RuntimeError, match="real time"):
        factory.world.advance_to(time.monotonic_ns())


@pytest.mark.parametrize("fault", ["spi_error", "missing_edge"])
def test_magnetometer_on_its_drdy_line_survives_a_failed_read_or_a_missed_edge(fault) -> None:
    # DRDY is a level: after a failed read or a missed edge it stays high and never rises
    # again, so the driver looks at STATUS when no edge came for 1.5 periods.
    factory, sensors = _sensors(14, 12.0, mag_drdy_line=True)
    before, after = _Collect(), _Collect()
    with sensors:
        _run(factory, sensors, 1.0, before)
        if fault == "spi_error":
            factory.world.faults.rm3100.spi_error = 1
        else:
            faults = factory.world.faults.mag_drdy
            assert faults is not None
            faults.missing = 1
        _run(factory, sensors, 2.0, after)
        assert sensors.mag is not None
        polls = sensors.mag.timing.polls
    assert len(before.mags) > 130
    assert len(after.mags) > 2.0 * factory.world.mag_output_rate_hz - 3  # it came back
    assert polls <= 2  # and went back to its edges


def test_run_sync_stops_at_the_deadline_when_the_imu_gives_only_stale_samples() -> None:
    factory, sensors = _sensors(15, 6.0, mag=False)
    sink = _Collect()
    with sensors:
        factory.world.faults.adis.stuck_counter = True  # edges, but DATA_CNTR never moves
        end_ns = factory.clock_ns() + 1_000_000_000
        pipeline = Pipeline(None, sink, imu_period_s=1.0 / sensors.imu_rate_hz)
        run_sync(sensors, pipeline, end_ns)
    assert factory.clock_ns() >= end_ns
    assert all(s.t_ns <= end_ns for s in sink.samples)
    assert sensors.imu.stats.stale_samples > 100


def test_realtime_world_thread_id_is_known_while_it_runs() -> None:
    factory, sensors = _sensors(17, 10.0, realtime=True)
    with sensors:
        tid = factory.world_thread_id
        assert isinstance(tid, int) and tid > 0  # open_sensors started it
        if sys.platform.startswith("linux"):  # its waits end on time, not 50 µs late
            assert factory.world.timer_slack_ns == 1
    assert factory.world_thread_id is None  # closed with the sensors
    sim_factory = SimFactory(SimConfig(scenario="static", duration_s=5.0), realtime=False)
    assert sim_factory.world_thread_id is None  # a simulated world has no thread
    sim_factory.close()


@pytest.mark.parametrize(
    ("faults", "error"),
    [
        ({"imu_dead": "zeros"}, "ADIS16470: PROD_ID read 0x0000"),
        ({"imu_prod_id": 0x405B}, "PROD_ID read 0x405B, expected 0x4056"),
        ({"mag_dead": "ones"}, "RM3100: REVID read 0xFF"),
        ({"mag_revid": 0x21}, "RM3100: REVID read 0x21, expected 0x22"),
    ],
)
def test_sim_config_faults_reach_the_chips_and_a_failed_bring_up_closes_all(
    faults: dict, error: str
) -> None:
    from sinsd.hw.bus import HardwareError

    factory = SimFactory(SimConfig(scenario="static", duration_s=5.0, **faults), realtime=False)
    f = factory.world.faults
    assert (f.adis.dead, f.adis.prod_id, f.rm3100.dead, f.rm3100.prod_id) == (
        faults.get("imu_dead"),
        faults.get("imu_prod_id"),
        faults.get("mag_dead"),
        faults.get("mag_revid"),
    )
    with pytest.raises(HardwareError, match=error):
        open_sensors(factory, HardwareConfig())
    with pytest.raises(ValueError, match="closed"):  # the world's lines were released
        factory.world.imu_drdy.fileno()
