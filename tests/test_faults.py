"""A failing chip is taken out of service and re-probed; navigation goes on without the
magnetometer; only an IMU that stays silent ends the sampling, naming the cause."""

from __future__ import annotations

import pytest

from sinsd.config import HardwareConfig, SimConfig
from sinsd.conventions import NS_PER_S
from sinsd.daemon.factory import SimFactory, open_sensors, run_sync
from sinsd.hw.bus import DataReadyTimeoutError
from sinsd.hw.emulated import SPI_ERROR_ALWAYS
from sinsd.nav.navigator import Navigator, NavigatorParams
from sinsd.pipeline import NullSink, Pipeline
from sinsd.samples import NavFlags


class Collect(NullSink):
    def __init__(self) -> None:
        self.imu_t: list[int] = []
        self.mag_t: list[int] = []
        self.flags: list[int] = []

    def imu(self, s) -> None:
        self.imu_t.append(s.t_ns)

    def mag(self, s) -> None:
        self.mag_t.append(s.t_ns)

    def solution(self, sol, s) -> None:
        self.flags.append(int(sol.flags))


def bring_up(duration_s: float = 60.0):
    factory = SimFactory(
        SimConfig(scenario="static", duration_s=duration_s, seed=3), realtime=False
    )
    sensors = open_sensors(factory, HardwareConfig(imu_rate_hz=100.0, mag_rate_hz=37.0))
    sink = Collect()
    # A static world never moves: the alignment ends at its maximum.
    pipe = Pipeline(Navigator(NavigatorParams(align_max_s=2.0)), sink, imu_period_s=0.01)
    return factory, sensors, sink, pipe


def test_a_magnetometer_that_fails_is_switched_off_and_brought_back():
    factory, sensors, sink, pipe = bring_up()
    world = factory.world
    with sensors:
        t0 = factory.clock_ns()
        run_sync(sensors, pipe, t0 + 3 * NS_PER_S)
        n_before = len(sink.mag_t)
        assert n_before > 50 and not sensors.mag_off
        world.faults.rm3100.spi_error = SPI_ERROR_ALWAYS  # MISO gone
        run_sync(sensors, pipe, t0 + 6 * NS_PER_S)
        assert sensors.mag_off and sensors.counters.mag_failures >= 1
        n_off = len(sink.mag_t)
        imu_during = len(sink.imu_t)
        # Navigation went on at the IMU rate without the field.
        run_sync(sensors, pipe, t0 + 7 * NS_PER_S)
        assert len(sink.imu_t) - imu_during > 90
        assert len(sink.mag_t) == n_off
        assert sink.flags[-1] & int(NavFlags.MAG_STALE)
        world.faults.rm3100.spi_error = 0  # the chip is back
        run_sync(sensors, pipe, t0 + 45 * NS_PER_S // 2 + 40 * NS_PER_S)
    assert not sensors.mag_off and sensors.counters.mag_restarts >= 1
    assert len(sink.mag_t) > n_off + 50
    assert any(f & int(NavFlags.MAG_USED) for f in sink.flags[-100:])


def test_an_imu_that_fails_briefly_is_reprobed_and_navigation_resumes():
    factory, sensors, sink, pipe = bring_up()
    world = factory.world
    with sensors:
        t0 = factory.clock_ns()
        run_sync(sensors, pipe, t0 + 2 * NS_PER_S)
        world.faults.adis.spi_error = 7  # the driver gives up after 5; two re-probes fail
        run_sync(sensors, pipe, t0 + 20 * NS_PER_S, imu_timeout_s=30.0)
        assert sensors.counters.imu_failures >= 1
        assert sensors.counters.imu_restarts >= 1 and not sensors.imu_off
        n = len(sink.imu_t)
        run_sync(sensors, pipe, t0 + 21 * NS_PER_S, imu_timeout_s=30.0)
    assert len(sink.imu_t) - n > 90


def test_an_imu_that_stays_dead_ends_sampling_with_its_cause():
    factory, sensors, _, pipe = bring_up()
    world = factory.world
    with sensors:
        t0 = factory.clock_ns()
        run_sync(sensors, pipe, t0 + 2 * NS_PER_S)
        world.faults.adis.spi_error = SPI_ERROR_ALWAYS
        with pytest.raises(DataReadyTimeoutError, match=r"no IMU sample for .*SPI transfer failed"):
            run_sync(sensors, pipe, t0 + 30 * NS_PER_S, imu_timeout_s=3.0)
    assert sensors.imu_off


def test_a_magnetometer_whose_status_never_sets_is_taken_out():
    factory, sensors, _, pipe = bring_up()
    world = factory.world
    with sensors:
        t0 = factory.clock_ns()
        run_sync(sensors, pipe, t0 + 3 * NS_PER_S)
        world.faults.rm3100.dead = "zeros"  # STATUS reads 0: "not ready" forever
        run_sync(sensors, pipe, t0 + 6 * NS_PER_S)
        # Taken out for its silence; the re-probes since then find no chip answering.
        assert sensors.counters.mag_failures >= 2
        assert "MISO reads all zeros" in sensors.mag_off
        world.faults.rm3100.dead = None
        run_sync(sensors, pipe, t0 + 40 * NS_PER_S)
    assert not sensors.mag_off and sensors.counters.mag_restarts >= 1


def test_samples_lost_while_the_chip_answered_zeros_are_not_a_loop_stall():
    factory, sensors, _, pipe = bring_up()
    world = factory.world
    with sensors:
        t0 = factory.clock_ns()
        run_sync(sensors, pipe, t0 + 2 * NS_PER_S)
        world.faults.adis.dead = "zeros"
        run_sync(sensors, pipe, t0 + 3 * NS_PER_S, imu_timeout_s=30.0)
        world.faults.adis.dead = None
        run_sync(sensors, pipe, t0 + 4 * NS_PER_S, imu_timeout_s=30.0)
    assert sensors.imu.stats.corrupt_bursts > 50
    assert sensors.counters.loop_stalls == 0
    assert pipe.counters.time_gaps >= 1


def test_a_saturated_magnetometer_is_not_used_and_says_so():
    from sinsd.config import InjectSpec

    sim = SimConfig(
        scenario="static", duration_s=60.0, seed=3, inject=InjectSpec.parse("mag_saturation=3+3")
    )
    factory = SimFactory(sim, realtime=False)
    sensors = open_sensors(factory, HardwareConfig(imu_rate_hz=100.0, mag_rate_hz=37.0))
    sink = Collect()
    pipe = Pipeline(Navigator(NavigatorParams(align_max_s=2.0)), sink, imu_period_s=0.01)
    with sensors:
        t0 = factory.clock_ns()
        run_sync(sensors, pipe, t0 + 4 * NS_PER_S)
        n_before = len(sink.mag_t)
        run_sync(sensors, pipe, t0 + 5 * NS_PER_S)
        # Saturated readings are read and counted, never handed on, and not a chip fault.
        assert sensors.mag.stats.out_of_range > 20
        assert len(sink.mag_t) - n_before < 5
        assert not sensors.mag_off
        run_sync(sensors, pipe, t0 + 12 * NS_PER_S)
    assert factory.world.injected.mag_saturation == 1
    assert len(sink.mag_t) - n_before > 150  # back after the episode
