"""The brought-up chips and the synchronous sampling loop.

:class:`Sensors` holds the drivers and takes a failing chip out of service and back
(re-probe with back-off); :func:`run_sync` reads them on the factory's clock into a
pipeline, with the same driver calls as the daemon's asyncio loop (``sinsd simulate``,
tools and tests use it).
"""

from __future__ import annotations

import contextlib
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol

from sinsd.config import DaemonConfig, HardwareConfig, SimConfig
from sinsd.conventions import NS_PER_S
from sinsd.hw import adis16470, rm3100
from sinsd.hw.bus import ClosesOnExit, DataReadyTimeoutError, HardwareError
from sinsd.samples import ImuSample, MagSample

if TYPE_CHECKING:
    from sinsd.daemon.factory import Factory
    from sinsd.pipeline import Pipeline

__all__ = ["SampleConsumer", "SensorCounters", "Sensors", "run_sync", "stall_hook"]

log = logging.getLogger("sinsd")


@dataclass(slots=True)
class SensorCounters:
    """What went wrong above the drivers' own counters."""

    spurious_wakeups: int = 0
    """IMU fd readable, yet no edge to read."""
    imu_failures: int = 0
    """IMU reads that raised (the driver gave up after its retries): the chip re-probed."""
    imu_restarts: int = 0
    mag_failures: int = 0
    """Magnetometer reads that raised: the magnetometer turned off and re-probed later."""
    mag_restarts: int = 0
    loop_stalls: int = 0
    """Times the reader fell behind the data-ready edges by more than a stall (samples
    the chip produced were never read)."""
    longest_stall_s: float = 0.0


_BACKOFF_FIRST_S = 0.5
_BACKOFF_MAX_S = 30.0


@dataclass(eq=False)
class Sensors(ClosesOnExit):
    """The brought-up chips and what they were set to; ``close()`` releases everything.

    A chip whose reads fail is not the end: :meth:`imu_failed` / :meth:`mag_failed` take
    it out of service with the reason, and :meth:`restart_imu` / :meth:`restart_mag`
    re-probe and reconfigure it, with a back-off that doubles up to 30 s. Navigation goes
    on without the magnetometer; without the IMU it stops until the IMU is back.
    """

    factory: Factory
    hw: HardwareConfig
    imu: adis16470.Adis16470
    mag: rm3100.Rm3100 | None
    imu_rate_hz: float
    mag_rate_hz: float | None
    imu_low_words: bool = False
    counters: SensorCounters = field(default_factory=SensorCounters)
    imu_off: str = ""
    """Why the IMU is out of service ("" while it is read)."""
    mag_off: str = ""
    """Why the magnetometer is out of service ("" while it is read)."""
    imu_retry_ns: int = 0
    mag_retry_ns: int = 0
    _imu_backoff_s: float = _BACKOFF_FIRST_S
    _mag_backoff_s: float = _BACKOFF_FIRST_S
    _bad_bursts: int = 0
    _mag_last_ns: int = 0
    _mag_reads: int = 0
    """When the magnetometer last gave a sample (or was started)."""
    _closed: bool = False

    @property
    def description(self) -> str:
        return self.factory.description

    def threads(self) -> dict[str, int]:
        """Native ids of threads that stand in for the chips (the simulated world's)."""
        tid = getattr(self.factory, "world_thread_id", None)
        return {"sim_world": tid} if tid else {}

    def read_imu(self) -> ImuSample | None:
        """The IMU sample of a pending data-ready edge (None: spurious wake-up or a dropped
        burst, counted). Raises HardwareError when the driver gives up on the chip."""
        try:
            return self.imu.read_next(0.0)
        except DataReadyTimeoutError:
            self.counters.spurious_wakeups += 1
            return None

    def imu_failed(self, exc: BaseException) -> None:
        """The IMU's reads failed: out of service until :meth:`restart_imu` succeeds."""
        self.counters.imu_failures += 1
        self.imu_off = str(exc)
        self.imu_retry_ns = self.factory.clock_ns() + round(self._imu_backoff_s * NS_PER_S)
        self._imu_backoff_s = min(2 * self._imu_backoff_s, _BACKOFF_MAX_S)

    def mag_failed(self, exc: BaseException) -> None:
        """The magnetometer's reads failed: off until :meth:`restart_mag` succeeds."""
        self.counters.mag_failures += 1
        self.mag_off = str(exc)
        self.mag_retry_ns = self.factory.clock_ns() + round(self._mag_backoff_s * NS_PER_S)
        self._mag_backoff_s = min(2 * self._mag_backoff_s, _BACKOFF_MAX_S)

    def mag_sample(self, m: MagSample | None) -> MagSample | None:
        """Note a magnetometer result; one silent for ten periods (at least 1 s) is a
        fault: a chip whose STATUS never sets (MISO stuck, chip gone) is taken out too."""
        now = self.factory.clock_ns()
        assert self.mag is not None
        reads = self.mag.stats.reads  # a saturated reading is read, not returned: not silence
        if m is not None or reads != self._mag_reads or not self._mag_last_ns:
            self._mag_last_ns, self._mag_reads = now, reads
            return m
        silent_ns = now - self._mag_last_ns
        limit_ns = max(NS_PER_S, round(10 * NS_PER_S / (self.mag_rate_hz or 1.0)))
        if silent_ns > limit_ns:
            self.mag_failed(
                HardwareError(f"RM3100: no measurement for {silent_ns / NS_PER_S:.1f} s")
            )
            self._mag_last_ns = 0
        return None

    def restart_imu(self) -> bool:
        """Re-probe and reconfigure the IMU; False (and the next try scheduled) on failure."""
        imu, hw = self.imu, self.hw
        try:
            imu.probe()
            imu.configure(
                hw.imu_rate_hz, filter_size=hw.imu_filter_size, low_words=self.imu_low_words
            )
            assert imu.drdy is not None
            imu.drdy.read_events()  # edges of the re-probe belong to no sample
        except HardwareError as exc:
            self.imu_failed(exc)
            return False
        self.imu_off = ""
        self._imu_backoff_s = _BACKOFF_FIRST_S
        self.counters.imu_restarts += 1
        return True

    def restart_mag(self) -> bool:
        """Re-probe the magnetometer and start continuous mode again; False (and the next
        try scheduled) on failure."""
        mag, hw = self.mag, self.hw
        assert mag is not None
        try:
            mag.probe(self_test=False)
            mag.set_cycle_count(hw.mag_cycle_count)
            mag.set_rate(hw.mag_rate_hz)
            if mag.drdy is not None:
                mag.drdy.read_events()
            mag.start_continuous()
        except HardwareError as exc:
            self.mag_failed(exc)
            return False
        self.mag_off = ""
        self._mag_backoff_s = _BACKOFF_FIRST_S
        self._mag_last_ns = self.factory.clock_ns()
        self.counters.mag_restarts += 1
        return True

    def note_missed(self, s: ImuSample, prev_t_ns: int, stall_s: float) -> float:
        """The chip counted samples we never read (``s.missed``) in the gap since
        ``prev_t_ns``, s (returned). Without failed bursts in it the reader was late: a gap
        over ``stall_s`` counts as a stall, and is logged; with them the chip was (they are
        counted)."""
        gap_s = (s.t_ns - prev_t_ns) / NS_PER_S
        st = self.imu.stats
        bad = st.corrupt_bursts + st.bus_errors + st.stale_samples
        chip_failed, self._bad_bursts = bad != self._bad_bursts, bad
        if gap_s > stall_s and not chip_failed:
            c = self.counters
            c.loop_stalls += 1
            c.longest_stall_s = max(c.longest_stall_s, gap_s)
            log.warning("sampling loop stalled %.3f s: %d samples missed", gap_s, s.missed)
        return gap_s

    def close(self) -> None:
        """Stop the magnetometer's continuous mode (best effort), release buses and lines."""
        if self._closed:
            return
        self._closed = True
        try:
            if self.mag is not None and self.mag.continuous:
                with contextlib.suppress(HardwareError):  # the chip may be gone
                    self.mag.stop()
        finally:
            self.factory.close()


class SampleConsumer(Protocol):
    """Where :func:`run_sync` hands the samples (a Pipeline, or the sampling process's
    pipe)."""

    last_imu_ns: int

    def imu(self, s: ImuSample) -> None: ...
    def mag(self, m: MagSample) -> None: ...


def run_sync(
    sensors: Sensors,
    pipeline: Pipeline | SampleConsumer,
    until_ns: int,
    *,
    imu_timeout_s: float | None = None,
    stall_s: float | None = None,
    on_imu: Callable[[ImuSample], None] | None = None,
    tick: Callable[[], bool] | None = None,
) -> None:
    """Sample until ``until_ns`` (CLOCK_MONOTONIC of the factory): IMU samples at their
    data-ready edges, the magnetometer at its poll times or DRDY edges, each handed to
    ``pipeline`` as it is read; a failing chip taken out and re-probed as in the daemon,
    whose asyncio loop makes the same calls.

    ``tick`` is called at every wake (a sample, a poll, a timeout); True from it ends the
    run. Raises DataReadyTimeoutError when no IMU sample comes within ``imu_timeout_s``
    (default ten periods)."""
    imu, mag = sensors.imu, sensors.mag
    assert imu.drdy is not None
    clock = sensors.factory.clock_ns
    if stall_s is None:
        stall_s = DaemonConfig().stall_s
    timeout_ns = round((imu_timeout_s or max(0.05, 10.0 / sensors.imu_rate_hz)) * NS_PER_S)
    last_imu_ns = clock()
    while (now := clock()) < until_ns:
        if tick is not None and tick():
            return
        if now - last_imu_ns > timeout_ns:
            raise DataReadyTimeoutError(
                f"no IMU sample for {(now - last_imu_ns) / NS_PER_S:.2f} s"
                + (f" ({sensors.imu_off})" if sensors.imu_off else "")
            )
        mag_on = mag is not None and not sensors.mag_off
        wake_ns = min(until_ns, mag.next_poll_ns) if mag_on else until_ns
        wake_ns = min(wake_ns, last_imu_ns + timeout_ns + 1)  # a silent IMU is noticed
        if sensors.imu_off:
            wake_ns = min(wake_ns, sensors.imu_retry_ns)
            sensors.factory.sleep(max(wake_ns - now, 0) / NS_PER_S)
            if clock() >= sensors.imu_retry_ns:
                sensors.restart_imu()
        elif imu.drdy.wait(max(wake_ns - now, 0) / NS_PER_S):
            try:
                s = sensors.read_imu()
            except HardwareError as exc:
                sensors.imu_failed(exc)
                s = None
            if s is not None:
                if s.missed and pipeline.last_imu_ns >= 0:
                    sensors.note_missed(s, pipeline.last_imu_ns, stall_s)
                last_imu_ns = clock()  # the reader's clock: a stamp may step back
                pipeline.imu(s)
                if on_imu is not None:
                    on_imu(s)
        if mag is None:
            continue
        if sensors.mag_off:
            if clock() >= sensors.mag_retry_ns:
                sensors.restart_mag()
            continue
        try:
            if mag.drdy is not None and mag.drdy.wait(0.0):
                m: MagSample | None = sensors.mag_sample(mag.on_edges())
                if m is not None:
                    pipeline.mag(m)
            if clock() >= mag.next_poll_ns:
                m = sensors.mag_sample(mag.poll())
                if m is not None:
                    pipeline.mag(m)
        except HardwareError as exc:
            sensors.mag_failed(exc)


def stall_hook(
    sim: SimConfig | None, clock_ns: Callable[[], int]
) -> Callable[[ImuSample], None] | None:
    """``[sim] loop_stall_s`` (a test hook): stall the sampling loop once, for that long,
    ``loop_stall_after_s`` after now; call it with each IMU sample. None when unset."""
    if sim is None or sim.loop_stall_s <= 0:
        return None
    due_ns = clock_ns() + round(sim.loop_stall_after_s * NS_PER_S)
    done = False

    def hook(s: ImuSample) -> None:
        nonlocal done
        if not done and s.t_ns >= due_ns:
            done = True
            log.warning("test hook: stalling the sampling loop for %g s", sim.loop_stall_s)
            time.sleep(sim.loop_stall_s)

    return hook
