"""Bring-up: where the buses, data-ready lines and clock come from, and the chips on them.

A factory gives what the drivers need, in the manner of gpiozero's pin factories:
:class:`HardwareFactory` opens spidev nodes and gpiod lines from ``[hardware]``;
:class:`SimFactory` gives the emulated chips, data-ready lines and clock of a simulated
world, and owns the world's fault injection. :func:`open_sensors` is the one code path
that builds the drivers on either, probes and configures the chips and starts the
magnetometer. ``sinsd.daemon.sensors.run_sync`` (re-exported here) is the synchronous
sampling loop (``sinsd simulate``, tools); the daemon's asyncio loop calls the same
:class:`Sensors` methods from its fd readers and timers, so both stamp samples alike.
"""

from __future__ import annotations

import contextlib
import time
from typing import TYPE_CHECKING, Any, Protocol

from sinsd.config import HardwareConfig, SimConfig
from sinsd.daemon.sensors import Sensors, run_sync
from sinsd.hw import adis16470, rm3100
from sinsd.hw.bus import (
    DataReady,
    GpiodDataReady,
    SpiBus,
)

if TYPE_CHECKING:
    from sinsd.sim.world import World

__all__ = [
    "Factory",
    "HardwareFactory",
    "Sensors",
    "SimFactory",
    "open_sensors",
    "run_sync",
]


class Factory(Protocol):
    """Where the chips' buses and data-ready lines come from, and the clock they share."""

    description: str

    def clock_ns(self) -> int: ...
    def sleep(self, seconds: float) -> None: ...
    def imu_bus(self) -> SpiBus: ...
    def imu_drdy(self) -> DataReady: ...
    def mag_bus(self) -> SpiBus: ...
    def mag_drdy(self) -> DataReady | None: ...
    def start(self) -> None:
        """Called once the drivers exist, before the chips are probed."""

    def close(self) -> None:
        """Release everything opened (idempotent)."""


class HardwareFactory:
    """spidev nodes and gpiod lines named in ``[hardware]``; CLOCK_MONOTONIC."""

    def __init__(self, hw: HardwareConfig) -> None:
        self.hw = hw
        self._stack = contextlib.ExitStack()
        mag = f" + {hw.mag_spi_device.path}" if hw.mag_enabled else ""
        self.description = hw.imu_spi_device.path + mag
        self.clock_ns = time.monotonic_ns
        self.sleep = time.sleep

    def imu_bus(self) -> SpiBus:
        d = self.hw.imu_spi_device
        return self._stack.enter_context(
            adis16470.open_spidev_bus(d.bus, d.cs, max_speed_hz=self.hw.imu_spi_speed_hz)
        )

    def imu_drdy(self) -> DataReady:
        hw = self.hw
        return self._stack.enter_context(
            GpiodDataReady(hw.imu_drdy_chip, hw.imu_drdy_line, "rising")
        )

    def mag_bus(self) -> SpiBus:
        d = self.hw.mag_spi_device
        return self._stack.enter_context(
            rm3100.open_spidev_bus(d.bus, d.cs, max_speed_hz=self.hw.mag_spi_speed_hz)
        )

    def mag_drdy(self) -> DataReady | None:
        hw = self.hw
        if hw.mag_drdy_line < 0:
            return None
        return self._stack.enter_context(
            GpiodDataReady(hw.mag_drdy_chip, hw.mag_drdy_line, "rising")
        )

    def start(self) -> None:
        pass

    def close(self) -> None:
        self._stack.close()


class SimFactory:
    """The emulated chips, data-ready lines and clock of a simulated :class:`World`.

    ``realtime`` runs the world on its own thread against CLOCK_MONOTONIC (the daemon);
    otherwise on a simulated clock that the drivers' waits advance (``simulate``). The
    faults of ``[sim]`` are set on the chips here, and ``[sim] inject`` is handed to the
    world, which injects those faults from its own event loop (counts in
    ``world.injected``). ``world_kwargs`` go to the world.
    """

    REALTIME_HISTORY = 4096
    """Event records a real-time world keeps (``World.history``): a daemon runs for months,
    and nothing reads more than the latest few seconds there."""

    def __init__(
        self,
        sim: SimConfig,
        *,
        realtime: bool,
        mag_drdy_line: bool | None = None,
        **world_kwargs: Any,
    ) -> None:
        from sinsd.sim.world import World

        defaults: dict[str, Any] = {"inject": sim.inject or None}
        if realtime:
            defaults["history"] = self.REALTIME_HISTORY
        self.world: World = World(
            sim.scenario,
            sim.duration_s,
            seed=sim.seed,
            realtime=realtime,
            mag_drdy_line=sim.mag_drdy_line if mag_drdy_line is None else mag_drdy_line,
            **(defaults | world_kwargs),
        )
        f = self.world.faults
        f.adis.dead = sim.imu_dead or None
        f.adis.prod_id = None if sim.imu_prod_id < 0 else sim.imu_prod_id
        f.rm3100.dead = sim.mag_dead or None
        f.rm3100.prod_id = None if sim.mag_revid < 0 else sim.mag_revid
        self.realtime = realtime
        self.description = f"simulated world '{sim.scenario}' (seed {sim.seed})"
        clock = self.world.clock
        self.clock_ns = clock.now_ns
        self.sleep = clock.sleep

    @property
    def ideal_calibration(self) -> tuple[Any, Any]:
        """(soft iron, hard iron) that undo the simulated magnetometer's errors."""
        return self.world.mag_errors.params.ideal_calibration()

    @property
    def world_thread_id(self) -> int | None:
        return self.world.thread_native_id

    def imu_bus(self) -> SpiBus:
        return self.world.imu_bus()

    def imu_drdy(self) -> DataReady:
        return self.world.imu_drdy

    def mag_bus(self) -> SpiBus:
        return self.world.mag_bus()

    def mag_drdy(self) -> DataReady | None:
        return self.world.mag_drdy

    def start(self) -> None:
        if self.realtime:
            self.world.start()

    def close(self) -> None:
        world = self.world
        try:
            world.close()
        finally:
            inj = world.injected
            if inj.started_ns >= 0:
                import logging

                logging.getLogger("sinsd").info("simulated faults injected in all: %s", inj)


def open_sensors(
    factory: Factory,
    hw: HardwareConfig,
    *,
    imu_low_words: bool = False,
    mag_self_test: bool = True,
) -> Sensors:
    """Drivers on the factory's buses and lines; both chips probed and configured, the
    magnetometer in continuous mode. Raises the drivers' errors (WrongChipError,
    ChipFaultError, BusError) and ValueError for a rate the chips cannot run; on any
    failure everything opened is closed."""
    try:
        clock, sleep = factory.clock_ns, factory.sleep
        imu = adis16470.Adis16470(
            factory.imu_bus(), drdy=factory.imu_drdy(), sleep=sleep, clock_ns=clock
        )
        mag = None
        if hw.mag_enabled:
            mag = rm3100.Rm3100(
                factory.mag_bus(),
                drdy=factory.mag_drdy(),
                sleep=sleep,
                clock_ns=clock,
                poll_interval_s=hw.mag_poll_interval_s,
            )
        factory.start()
        mag_rate = None
        if mag is not None:
            # The magnetometer first: its self test takes a while, and IMU edges would
            # pile up meanwhile if the IMU were already running.
            mag.probe(self_test=mag_self_test)
            mag.set_cycle_count(hw.mag_cycle_count)
            mag_rate = mag.set_rate(hw.mag_rate_hz)
        imu.probe()
        imu_rate = imu.configure(
            hw.imu_rate_hz, filter_size=hw.imu_filter_size, low_words=imu_low_words
        )
        if mag is not None:
            if mag.drdy is not None:
                mag.drdy.read_events()  # edges of the self test
            mag.start_continuous()
        assert imu.drdy is not None
        imu.drdy.read_events()  # edges of the bring-up belong to no sample
    except BaseException:
        factory.close()
        raise
    return Sensors(factory, hw, imu, mag, imu_rate, mag_rate, imu_low_words)
