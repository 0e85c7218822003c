"""PNI RM3100 3-axis magnetometer over SPI (byte-oriented, mode 0 or 3, <= 1 MHz).

Layout as in Linux IIO: register map and bit fields, the chip constant table, the byte
link (command byte then auto-incrementing data), then the driver. Facts come from the
PNI RM3100 user manual r03 and the Linux, PX4 and ArduPilot drivers, as collected in
``shared/hardware/ADIS16470_RM3100_facts.md`` (section numbers below refer to it).

Outputs are flux density in µT in the chip's own axes (frame ``s``), uncalibrated.
Data-ready is STATUS bit 7 polled over SPI by default, or the DRDY pin through a
``DataReady`` line where wired. The driver is synchronous and takes its bus.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Final

from sinsd.conventions import NS_PER_S
from sinsd.hw.bus import (
    BusError,
    ChipFaultError,
    ChipNotFoundError,
    DataReady,
    DataReadyTimeoutError,
    HardwareError,
    SpiBus,
    SpidevBus,
    WrongChipError,
)
from sinsd.samples import MagSample

__all__ = [
    "CHIP",
    "Rm3100",
    "Rm3100Chip",
    "Rm3100Reading",
    "Rm3100SelfTest",
    "Rm3100Stats",
    "gain_lsb_per_uT",
    "open_spidev_bus",
]

# --- register map (UM-r03 Table 5-1) §2.2 -------------------------------------------------------

REG_POLL: Final = 0x00
REG_CMM: Final = 0x01
REG_CCX: Final = 0x04  # MSB; LSB at 0x05. CCY 0x06/0x07, CCZ 0x08/0x09
REG_CCY: Final = 0x06
REG_CCZ: Final = 0x08
REG_TMRC: Final = 0x0B
REG_MX: Final = 0x24  # MX2 MX1 MX0 MY2 ... MZ0: 9 bytes, auto-increment
REG_MY: Final = 0x27
REG_MZ: Final = 0x2A
REG_BIST: Final = 0x33
REG_STATUS: Final = 0x34
REG_HSHAKE: Final = 0x35
REG_REVID: Final = 0x36

READ: Final = 0x80
"""Command byte bit 7: 1 reads, 0 writes; bits 6..0 are the register address."""

# --- bit fields §2.3 ----------------------------------------------------------------------------

POLL_PMX: Final = 1 << 4
POLL_PMY: Final = 1 << 5
POLL_PMZ: Final = 1 << 6
POLL_XYZ: Final = POLL_PMX | POLL_PMY | POLL_PMZ

CMM_START: Final = 1 << 0
CMM_ALARM: Final = 1 << 1
CMM_DRDM_SHIFT: Final = 2
CMM_CMX: Final = 1 << 4
CMM_CMY: Final = 1 << 5
CMM_CMZ: Final = 1 << 6
CMM_XYZ_START: Final = CMM_CMX | CMM_CMY | CMM_CMZ | CMM_START
"""0x71, DRDM = 00: what Linux, PX4 and ArduPilot write; DRDY after all three axes."""

STATUS_DRDY: Final = 1 << 7

BIST_STE: Final = 1 << 7
BIST_ZOK: Final = 1 << 6
BIST_YOK: Final = 1 << 5
BIST_XOK: Final = 1 << 4
BIST_BW_SHIFT: Final = 2  # timeout: 01 = 30 µs, 10 = 60 µs, 11 = 120 µs
BIST_BP_SHIFT: Final = 0  # LR periods: 01 = 1, 10 = 2, 11 = 4
BIST_RUN: Final = BIST_STE | (0b11 << BIST_BW_SHIFT) | (0b11 << BIST_BP_SHIFT)
"""0x8F, as PX4 uses: longest timeout, most LR periods."""

HSHAKE_DRC0: Final = 1 << 0  # any register write clears DRDY
HSHAKE_DRC1: Final = 1 << 1  # reading the measurement registers clears DRDY
HSHAKE_NORMAL: Final = 0x08 | HSHAKE_DRC1 | HSHAKE_DRC0  # 0x0B; bit 3 reads as 1

# --- chip constants -----------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Rm3100Chip:
    """RM3100 constants: identity, SPI limits, cycle counts, TMRC rates, timings (s)."""

    name: str
    revid: int
    spi_mode: int
    spi_max_speed_hz: int
    cc_default: int
    cc_min: int
    cc_max: int
    gain_table: tuple[tuple[int, float], ...]
    """(cycle count, gain in LSB/µT), UM-r03 Table 3-1 and the PNI FAQ."""
    tmrc_first: int
    tmrc_default: int
    tmrc_fastest_rate_hz: float
    tmrc_count: int
    lr_osc_hz: float
    axis_overhead_s: float
    bist_timeout_s: float
    range_uT: float
    """Measurement range per axis, µT (UM-r03 Table 3-1): beyond it a reading is saturated."""


CHIP: Final = Rm3100Chip(
    name="RM3100",
    revid=0x22,  # PNI sample code and PX4; not printed in manual r03
    spi_mode=0,  # Linux forces mode 0; mode 3 works too
    spi_max_speed_hz=1_000_000,
    cc_default=200,
    cc_min=30,  # below: quantisation dominates (UM-r03 §5.1)
    cc_max=400,  # above: diminishing noise returns; the table ends here
    gain_table=((50, 20.0), (100, 38.0), (200, 75.0), (300, 113.0), (400, 150.0)),
    tmrc_first=0x92,
    tmrc_default=0x96,
    # TMRC 0x92..0x9F: each step halves the rate, ~600 Hz down to ~0.075 Hz (UM-r03 Table 5-4).
    tmrc_fastest_rate_hz=600.0,
    tmrc_count=14,
    # One axis takes 2 x CC periods of the ~180 kHz LR oscillator plus overhead; this gives
    # 0.62 / 1.17 / 2.28 ms at CC 50 / 100 / 200 against Table 3-1's 1/1600, 1/850, 1/440 s.
    lr_osc_hz=180_000.0,
    axis_overhead_s=60e-6,
    bist_timeout_s=0.050,
    range_uT=800.0,
)


def gain_lsb_per_uT(cycle_count: int) -> float:
    """Counts per µT at ``cycle_count``: Table 3-1 values, linear in between."""
    table = CHIP.gain_table
    if cycle_count <= table[0][0]:
        return table[0][1] * cycle_count / table[0][0]
    for (c0, g0), (c1, g1) in itertools.pairwise(table):
        if cycle_count <= c1:
            return g0 + (g1 - g0) * (cycle_count - c0) / (c1 - c0)
    return table[-1][1] * cycle_count / table[-1][0]


def tmrc_rate_hz(tmrc: int) -> float:
    """Nominal continuous-mode rate of a TMRC value (±7 %), before the cycle-count cap."""
    index = tmrc - CHIP.tmrc_first
    if not 0 <= index < CHIP.tmrc_count:
        raise ValueError(f"{CHIP.name}: TMRC must be 0x92..0x9F, got 0x{tmrc:02X}")
    return CHIP.tmrc_fastest_rate_hz / (1 << index)


# --- driver -------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Rm3100Reading:
    """One measurement: flux density (µT) and raw 24-bit counts, chip axes."""

    mag_s_uT: tuple[float, float, float]
    mag_s_lsb: tuple[int, int, int]


@dataclass(frozen=True, slots=True)
class Rm3100SelfTest:
    """Built-in self test result: whether each axis's LR oscillator is good."""

    x_ok: bool
    y_ok: bool
    z_ok: bool

    @property
    def passed(self) -> bool:
        return self.x_ok and self.y_ok and self.z_ok


@dataclass(slots=True)
class Rm3100Stats:
    """Counters of the data path."""

    reads: int = 0
    """Measurements read and returned."""
    bus_errors: int = 0
    """OSError from the bus on the data path (read dropped)."""
    timeouts: int = 0
    """Waits for data-ready that ran out."""
    lost_edges: int = 0
    """DRDY edges the kernel dropped (pin mode only)."""
    out_of_range: int = 0
    """Measurements with an axis beyond the ±800 µT range (saturated): read, not returned."""


class ContinuousTiming:
    """When an RM3100 in continuous mode measured, from STATUS polls or DRDY edges.

    The chip has no timestamp. It measures X, Y, Z one after the other for
    ``conversion_ns`` and then raises DRDY. Polled (no DRDY pin), the completion lies
    between the last poll that saw STATUS clear and the one that saw it set, no earlier
    than one period before: the middle of that interval, ± its half-width. On a DRDY
    edge it is the edge's kernel time. Either way the sample is stamped half a
    conversion before the completion, at the middle of the measurement. Polls run every
    ``interval_ns`` in a window that opens shortly before the next completion is due;
    the period estimate follows the chip's own clock (±7 %) from the completions seen.
    """

    __slots__ = (
        "_first_in_window",
        "_half_conv_ns",
        "_interval_ns",
        "_last_done_ns",
        "_line",
        "_margin_ns",
        "_nominal_ns",
        "_not_ready_ns",
        "early_windows",
        "last_t_ns",
        "next_poll_ns",
        "period_ns",
        "polls",
    )

    def __init__(
        self, period_ns: int, conversion_ns: int, interval_ns: int, now_ns: int, line: bool
    ) -> None:
        self._line = line
        self._nominal_ns = period_ns
        self.period_ns = float(period_ns)
        self._half_conv_ns = conversion_ns // 2
        self._interval_ns = interval_ns
        self._not_ready_ns = now_ns
        """Last time STATUS was seen clear (or the data were read, which clears it)."""
        self._last_done_ns: int | None = None
        self._margin_ns = max(2 * interval_ns, period_ns // 20)
        self._first_in_window = True
        self.next_poll_ns = now_ns + (3 * period_ns // 2 if line else interval_ns)
        self.last_t_ns = -1
        self.polls = 0
        """STATUS checks made."""
        self.early_windows = 0
        """Windows whose first poll already found data (the window opened late)."""

    def not_ready(self, now_ns: int) -> None:
        self._not_ready_ns = now_ns
        self._first_in_window = False
        self.next_poll_ns = now_ns + (
            3 * self._nominal_ns // 2 if self._line else self._interval_ns
        )

    def ready(self, now_ns: int) -> tuple[int, int]:
        """STATUS set at ``now_ns``: (measurement time, its half-width), ns."""
        if self._first_in_window:
            self.early_windows += 1
            self._margin_ns = min(2 * self._margin_ns, self._nominal_ns // 2)
        return self.found(now_ns)

    def found(self, now_ns: int) -> tuple[int, int]:
        """Data found ready at ``now_ns`` without its DRDY edge (missed, or a read failed):
        bracketed like a STATUS poll, but no sign of a late window."""
        lo = max(self._not_ready_ns, now_ns - round(self.period_ns))
        return self._done((lo + now_ns) // 2, (now_ns - lo) // 2)

    def read_failed(self, now_ns: int) -> None:
        """The read after a completion failed: poll again after one interval."""
        self._first_in_window = False
        self.next_poll_ns = now_ns + self._interval_ns

    def edge(self, edge_ns: int) -> tuple[int, int]:
        """Completion at a DRDY edge (or, after a missed edge, seen at ``edge_ns``)."""
        return self._done(edge_ns, 0)

    def _done(self, done_ns: int, sigma_ns: int) -> tuple[int, int]:
        last = self._last_done_ns
        if last is not None:
            dt = done_ns - last
            if 0.8 * self._nominal_ns < dt < 1.25 * self._nominal_ns:
                self.period_ns += 0.05 * (dt - self.period_ns)
        self._last_done_ns = done_ns
        return done_ns - self._half_conv_ns, sigma_ns

    def read_done(self, read_ns: int) -> None:
        """The data were read at ``read_ns`` (DRDY cleared): schedule the next window."""
        self._not_ready_ns = read_ns
        self._first_in_window = True
        if self._line:
            self.next_poll_ns = read_ns + 3 * self._nominal_ns // 2
            return
        done = self._last_done_ns if self._last_done_ns is not None else read_ns
        due = done + round(self.period_ns) - self._margin_ns
        self.next_poll_ns = max(due, read_ns + self._interval_ns)


class Rm3100:
    """RM3100 driver: probe, cycle count and rate, single and continuous measurements.

    ``sleep`` and ``clock_ns`` (CLOCK_MONOTONIC ns) are injected so tests can run on a
    simulated clock. ``drdy``, when given, is the DRDY pin (rising edge); STATUS bit 7
    still confirms every wake-up, so a stale or missed edge cannot return old data.
    ``poll_interval_s`` is the STATUS polling period. Not thread-safe.
    """

    def __init__(
        self,
        bus: SpiBus,
        *,
        drdy: DataReady | None = None,
        sleep: Callable[[float], None] = time.sleep,
        clock_ns: Callable[[], int] = time.monotonic_ns,
        poll_interval_s: float = 0.0005,
        max_consecutive_bus_errors: int = 5,
    ) -> None:
        if poll_interval_s <= 0:
            raise ValueError("poll_interval_s must be positive")
        if max_consecutive_bus_errors < 1:
            raise ValueError("max_consecutive_bus_errors must be >= 1")
        self.bus = bus
        self.drdy = drdy
        self._sleep = sleep
        self._clock_ns = clock_ns
        self.poll_interval_s = poll_interval_s
        self._max_bus_errors = max_consecutive_bus_errors
        self._bus_errors_in_row = 0
        self.stats = Rm3100Stats()
        self.cycle_count = CHIP.cc_default
        self.gain_lsb_per_uT = gain_lsb_per_uT(CHIP.cc_default)
        self.tmrc = CHIP.tmrc_default
        self.continuous = False
        self.timing = ContinuousTiming(1, 0, 1, 0, drdy is not None)
        """Time-stamping state of continuous mode (replaced by ``start_continuous``)."""

    # -- byte link: command byte (STATUS comes back during it), then auto-increment --

    def _read_regs(self, addr: int, n: int, what: str) -> bytes:
        try:
            return self.bus.transfer(bytes((READ | addr,)) + bytes(n))[1:]
        except OSError as e:
            raise BusError(f"{CHIP.name}: SPI transfer failed while {what}: {e}") from e

    def _write_regs(self, addr: int, data: bytes, what: str) -> None:
        try:
            self.bus.transfer(bytes((addr & 0x7F,)) + data)
        except OSError as e:
            raise BusError(f"{CHIP.name}: SPI transfer failed while {what}: {e}") from e

    def _data_xfer(self, tx: bytes) -> bytes | None:
        """A data-path transfer: transient OSError counted and None returned."""
        try:
            rx = self.bus.transfer(tx)
        except OSError as e:
            self.stats.bus_errors += 1
            self._bus_errors_in_row += 1
            if self._bus_errors_in_row >= self._max_bus_errors:
                raise BusError(
                    f"{CHIP.name}: {self._bus_errors_in_row} transfers in a row failed, last "
                    f"with {e}; check the SPI controller and wiring"
                ) from e
            return None
        self._bus_errors_in_row = 0
        return rx

    # -- identity and configuration --

    def revision_id(self) -> int:
        return self._read_regs(REG_REVID, 1, "reading REVID")[0]

    def probe(self, *, self_test: bool = True) -> None:
        """Check REVID, then put the chip in a known state: continuous mode off, normal
        DRDY handshake, cycle count 200, TMRC 0x96; optionally run the built-in self test.
        Raises WrongChipError / ChipNotFoundError / ChipFaultError."""
        revid = self.revision_id()
        if revid != CHIP.revid:
            raise _identity_error(revid)
        self.stop()
        self._write_regs(REG_HSHAKE, bytes((HSHAKE_NORMAL,)), "writing HSHAKE")
        self.set_cycle_count(CHIP.cc_default)
        self._write_tmrc(CHIP.tmrc_default)
        if self_test:
            result = self.self_test()
            if not result.passed:
                oks = (result.x_ok, result.y_ok, result.z_ok)
                bad = [axis for axis, ok in zip("xyz", oks, strict=True) if not ok]
                raise ChipFaultError(
                    f"{CHIP.name}: built-in self test failed on axis {', '.join(bad)} (LR "
                    "oscillator not good); check the sensor coil connections and R_EXT/R_b"
                )

    def set_cycle_count(self, cycle_count: int) -> float:
        """Set all three cycle counts; return the gain (LSB/µT) they imply.

        Higher counts lower noise and slow the measurement (``conversion_time_ns``).
        """
        if (
            isinstance(cycle_count, bool)
            or not isinstance(cycle_count, int)
            or not CHIP.cc_min <= cycle_count <= CHIP.cc_max
        ):
            raise ValueError(
                f"{CHIP.name}: cycle count must be an integer {CHIP.cc_min}..{CHIP.cc_max}, "
                f"got {cycle_count!r}"
            )
        cc = cycle_count.to_bytes(2, "big") * 3
        self._write_regs(REG_CCX, cc, "writing the cycle counts")
        back = self._read_regs(REG_CCX, 6, "reading back the cycle counts")
        if back != cc:
            raise BusError(
                f"{CHIP.name}: wrote cycle counts {cc.hex(' ')} but read back {back.hex(' ')}; "
                "check SPI wiring and signal integrity (mode 0/3, SCLK <= 1 MHz)"
            )
        self.cycle_count = cycle_count
        self.gain_lsb_per_uT = gain_lsb_per_uT(cycle_count)
        return self.gain_lsb_per_uT

    @property
    def conversion_time_ns(self) -> int:
        """Duration of one 3-axis measurement at the current cycle count, ns."""
        axis_s = 2.0 * self.cycle_count / CHIP.lr_osc_hz + CHIP.axis_overhead_s
        return round(3.0 * axis_s * NS_PER_S)

    @property
    def max_rate_hz(self) -> float:
        """Fastest 3-axis continuous rate the cycle count allows."""
        return NS_PER_S / self.conversion_time_ns

    @property
    def rate_hz(self) -> float:
        """Nominal continuous-mode rate: the TMRC rate, capped by the cycle count."""
        return min(tmrc_rate_hz(self.tmrc), self.max_rate_hz)

    def set_rate(self, rate_hz: float) -> float:
        """Choose the slowest TMRC at least as fast as ``rate_hz``; return the nominal rate.

        Writing TMRC ends continuous mode on the chip, so it is restarted if it was on.
        """
        if not math.isfinite(rate_hz) or rate_hz <= 0:
            raise ValueError(f"{CHIP.name}: rate must be positive, got {rate_hz}")
        if rate_hz > self.max_rate_hz * 1.0001:
            raise ValueError(
                f"{CHIP.name}: {rate_hz:g} Hz is faster than the {self.max_rate_hz:.0f} Hz a "
                f"3-axis measurement at cycle count {self.cycle_count} allows; lower the "
                "cycle count"
            )
        tmrc = CHIP.tmrc_first
        for index in range(CHIP.tmrc_count - 1, -1, -1):
            if CHIP.tmrc_fastest_rate_hz / (1 << index) >= rate_hz * 0.9999:
                tmrc = CHIP.tmrc_first + index
                break
        self._write_tmrc(tmrc)
        if self.continuous:
            self._write_regs(REG_CMM, bytes((CMM_XYZ_START,)), "restarting continuous mode")
        return self.rate_hz

    def _write_tmrc(self, tmrc: int) -> None:
        self._write_regs(REG_TMRC, bytes((tmrc,)), "writing TMRC")
        back = self._read_regs(REG_TMRC, 1, "reading back TMRC")[0]
        if back != tmrc:
            raise BusError(
                f"{CHIP.name}: wrote TMRC 0x{tmrc:02X} but read back 0x{back:02X}; check SPI "
                "wiring and signal integrity"
            )
        self.tmrc = tmrc

    def start_continuous(self) -> None:
        """Measure X, Y, Z every TMRC interval (CMM 0x71); DRDY after each full set.

        Then :meth:`poll` at :attr:`next_poll_ns` (and :meth:`on_edges` when the DRDY
        line is readable) gives the time-stamped samples."""
        self._drain_edges()
        # CMM is never read back: reading it ends continuous mode.
        self._write_regs(REG_CMM, bytes((CMM_XYZ_START,)), "starting continuous mode")
        self.continuous = True
        self.timing = ContinuousTiming(
            round(NS_PER_S / self.rate_hz),
            self.conversion_time_ns,
            round(self.poll_interval_s * NS_PER_S),
            self._clock_ns(),
            self.drdy is not None,
        )

    @property
    def next_poll_ns(self) -> int:
        """When :meth:`poll` should next run (CLOCK_MONOTONIC ns): within the window before
        a measurement is due (STATUS polling), or 1.5 periods after the last sample with a
        DRDY line (a level that stays high after a missed edge never rises again)."""
        return self.timing.next_poll_ns

    def poll(self) -> MagSample | None:
        """Check STATUS once; the sample, stamped at the middle of its measurement, if ready.

        Without a DRDY line the completion lies between the last poll that saw STATUS
        clear and this one (and no earlier than one period before): ``t_sigma_ns`` is the
        half-width of that interval."""
        now = self._clock_ns()
        timing = self.timing
        timing.polls += 1
        if not self.data_ready():
            timing.not_ready(now)
            return None
        if self.drdy is not None:
            # Its edge was missed: the completion lies between the last check and now.
            t_ns, sigma_ns = timing.found(now)
        else:
            t_ns, sigma_ns = timing.ready(now)
        return self._read_stamped(t_ns, sigma_ns)

    def on_edges(self) -> MagSample | None:
        """The DRDY line is readable: its edges, confirmed by STATUS, give the sample."""
        assert self.drdy is not None
        edges = self.drdy.read_events()
        if not edges:
            return None
        self.stats.lost_edges += sum(e.lost for e in edges)
        # STATUS confirms the edge, so a spurious edge cannot re-read old data.
        if not self.data_ready():
            return None
        t_ns, sigma_ns = self.timing.edge(edges[-1].t_ns)
        return self._read_stamped(t_ns, sigma_ns)

    def _read_stamped(self, t_ns: int, sigma_ns: int) -> MagSample | None:
        r = self.read_measurement()
        if r is None:
            # DRDY is still set: look again soon, with the completion interval as it was.
            self.timing.read_failed(self._clock_ns())
            return None
        self.timing.read_done(self._clock_ns())
        if max(abs(v) for v in r.mag_s_uT) > CHIP.range_uT:
            # Beyond the specified range the reading says nothing about the field.
            self.stats.out_of_range += 1
            return None
        t_ns = max(t_ns, self.timing.last_t_ns + 1)
        self.timing.last_t_ns = t_ns
        return MagSample(t_ns=t_ns, mag_s_uT=r.mag_s_uT, t_sigma_ns=sigma_ns)

    def stop(self) -> None:
        """Stop continuous mode (CMM 0)."""
        self._write_regs(REG_CMM, b"\x00", "stopping continuous mode")
        self.continuous = False

    # -- data path --

    def data_ready(self) -> bool:
        """STATUS bit 7; False (and counted) if the transfer failed transiently."""
        rx = self._data_xfer(bytes((READ | REG_STATUS, 0)))
        return rx is not None and bool(rx[1] & STATUS_DRDY)

    def wait_ready(self, timeout_s: float) -> bool:
        """Wait until a measurement is ready or ``timeout_s`` passes; True if ready."""
        return self._wait_ready(timeout_s, first_check_after_s=0.0)

    def _wait_ready(self, timeout_s: float, first_check_after_s: float) -> bool:
        deadline = self._clock_ns() + int(timeout_s * NS_PER_S)
        drdy = self.drdy
        if drdy is not None:
            # Edges up to now are covered by the STATUS check that follows.
            self._drain_edges()
            if self.data_ready():
                return True
            for _ in range(64):  # bounds spurious wake-ups
                remaining_s = (deadline - self._clock_ns()) / NS_PER_S
                if remaining_s <= 0 or not drdy.wait(remaining_s):
                    break
                self._drain_edges()
                if self.data_ready():
                    return True
            # Last look, in case the edge itself was lost.
            ready = self.data_ready()
        else:
            if first_check_after_s > 0:
                self._sleep(min(first_check_after_s, max(0.0, timeout_s)))
            step = self.poll_interval_s
            ready = False
            # Bounded as well as timed, so a clock that does not advance cannot hang us.
            for _ in range(math.ceil(max(0.0, timeout_s) / step) + 2):
                if self.data_ready():
                    ready = True
                    break
                now = self._clock_ns()
                if now >= deadline:
                    break
                self._sleep(min(step, (deadline - now) / NS_PER_S))
        if not ready:
            self.stats.timeouts += 1
        return ready

    def _drain_edges(self) -> None:
        if self.drdy is not None:
            for edge in self.drdy.read_events():
                self.stats.lost_edges += edge.lost

    def read_measurement(self) -> Rm3100Reading | None:
        """Read MX, MY, MZ (9 bytes from 0x24), scaled by the gain to µT.

        Reading clears DRDY. None (and counted) if the transfer failed transiently.
        """
        rx = self._data_xfer(bytes((READ | REG_MX,)) + bytes(9))
        if rx is None:
            return None
        x = int.from_bytes(rx[1:4], "big", signed=True)
        y = int.from_bytes(rx[4:7], "big", signed=True)
        z = int.from_bytes(rx[7:10], "big", signed=True)
        k = 1.0 / self.gain_lsb_per_uT
        self.stats.reads += 1
        return Rm3100Reading((x * k, y * k, z * k), (x, y, z))

    def read_sample(self, t_ns: int) -> MagSample | None:
        """``read_measurement`` as a ``MagSample`` stamped ``t_ns`` (CLOCK_MONOTONIC ns)."""
        r = self.read_measurement()
        return None if r is None else MagSample(t_ns=t_ns, mag_s_uT=r.mag_s_uT)

    def poll_measurement(self, timeout_s: float | None = None) -> Rm3100Reading | None:
        """One 3-axis measurement (POLL 0x70): start, wait for DRDY, read.

        ``timeout_s`` defaults to twice the conversion time plus 10 ms. Raises
        DataReadyTimeoutError when no data come; None if a transfer failed transiently.
        The measurement spans ``conversion_time_ns`` after the POLL write.
        """
        if self.continuous:
            raise HardwareError(
                f"{CHIP.name}: POLL is ignored in continuous mode (and sets NACK1); call "
                "stop() first"
            )
        conv_s = self.conversion_time_ns / NS_PER_S
        if timeout_s is None:
            timeout_s = 2.0 * conv_s + 0.010
        self._drain_edges()
        if self._data_xfer(bytes((REG_POLL, POLL_XYZ))) is None:
            return None
        if not self._wait_ready(timeout_s, first_check_after_s=conv_s):
            raise DataReadyTimeoutError(
                f"{CHIP.name}: no data ready {timeout_s * 1e3:.1f} ms after POLL (a 3-axis "
                f"measurement at cycle count {self.cycle_count} takes {conv_s * 1e3:.1f} ms); "
                "check that the chip is in SPI mode (I2CEN low) and powered"
                + ("" if self.drdy is None else ", and the DRDY wiring")
            )
        return self.read_measurement()

    def self_test(self) -> Rm3100SelfTest:
        """Built-in self test (BIST 0x8F, then POLL): checks each axis's LR oscillator."""
        if self.continuous:
            raise HardwareError(f"{CHIP.name}: stop continuous mode before the self test")
        self._write_regs(REG_BIST, bytes((BIST_RUN,)), "starting the self test")
        self._drain_edges()
        self._write_regs(REG_POLL, bytes((POLL_XYZ,)), "starting the self test")
        ready = self._wait_ready(CHIP.bist_timeout_s, first_check_after_s=0.0)
        # XOK/YOK/ZOK are valid only while STE is set: read before clearing it.
        bist = self._read_regs(REG_BIST, 1, "reading the self test result")[0]
        self._write_regs(REG_BIST, b"\x00", "ending the self test")
        if not ready:
            raise DataReadyTimeoutError(
                f"{CHIP.name}: self test did not finish within {CHIP.bist_timeout_s * 1e3:g} ms"
            )
        return Rm3100SelfTest(
            x_ok=bool(bist & BIST_XOK), y_ok=bool(bist & BIST_YOK), z_ok=bool(bist & BIST_ZOK)
        )


def _identity_error(revid: int) -> WrongChipError:
    if revid in (0x00, 0xFF):
        bits = "zeros" if revid == 0 else "ones"
        return ChipNotFoundError(
            CHIP.name,
            "REVID",
            revid,
            CHIP.revid,
            f"MISO reads all {bits}: no chip is answering. Check power (2.0-3.6 V), I2CEN "
            "tied low (SPI mode), the SSN/SCLK/MOSI/MISO wiring, and the bus and chip select",
        )
    return WrongChipError(
        CHIP.name,
        "REVID",
        revid,
        CHIP.revid,
        "a different part or MagI2C revision answers, or the bus is unreliable "
        "(SPI mode 0 or 3, SCLK <= 1 MHz)",
    )


def open_spidev_bus(bus: int, cs: int, *, max_speed_hz: int = CHIP.spi_max_speed_hz) -> SpidevBus:
    """``/dev/spidev<bus>.<cs>`` set up for the RM3100: mode 0, <= 1 MHz."""
    if not 0 < max_speed_hz <= CHIP.spi_max_speed_hz:
        raise ValueError(
            f"{CHIP.name}: SCLK must be at most {CHIP.spi_max_speed_hz} Hz, got {max_speed_hz}"
        )
    return SpidevBus(bus, cs, CHIP.spi_mode, max_speed_hz)
