"""Analog Devices ADIS16470 6-axis IMU over SPI (16-bit words, mode 3).

Layout as in Linux IIO: register map and bit fields, the chip constant table, the link
layer (16-bit framing, one-word read latency), then the driver. Facts come from the
ADIS16470 data sheet Rev. A and the Linux adis16475/adis drivers, as collected in
``shared/hardware/ADIS16470_RM3100_facts.md`` (section numbers below refer to it).

Outputs are in the chip's own axes (frame ``s``): angular rate in rad/s, specific force
in m/s², temperature in °C. The driver is synchronous and takes its bus (and optionally
its data-ready line); it never reads a global.
"""

from __future__ import annotations

import datetime
import enum
import math
import struct
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Final, Literal

from sinsd.conventions import DEG, G0_M_S2, NS_PER_S
from sinsd.hw.bus import (
    BusError,
    ChipFaultError,
    ChipNotFoundError,
    DataReady,
    DataReadyTimeoutError,
    HardwareError,
    SpiBus,
    SpiBusWithSpeed,
    SpidevBus,
    WrongChipError,
)
from sinsd.samples import ImuSample

__all__ = [
    "CHIP",
    "Adis16470",
    "Adis16470Chip",
    "Adis16470Link",
    "Adis16470Reading",
    "Adis16470Stats",
    "DiagStat",
    "open_spidev_bus",
]

# --- register map (byte addresses; a 16-bit register spans addr, addr+1) §1.2 -------------------

REG_DIAG_STAT: Final = 0x02
REG_X_GYRO_LOW: Final = 0x04
REG_X_GYRO_OUT: Final = 0x06
REG_Y_GYRO_LOW: Final = 0x08
REG_Y_GYRO_OUT: Final = 0x0A
REG_Z_GYRO_LOW: Final = 0x0C
REG_Z_GYRO_OUT: Final = 0x0E
REG_X_ACCL_LOW: Final = 0x10
REG_X_ACCL_OUT: Final = 0x12
REG_Y_ACCL_LOW: Final = 0x14
REG_Y_ACCL_OUT: Final = 0x16
REG_Z_ACCL_LOW: Final = 0x18
REG_Z_ACCL_OUT: Final = 0x1A
REG_TEMP_OUT: Final = 0x1C
REG_TIME_STAMP: Final = 0x1E
REG_DATA_CNTR: Final = 0x22
REG_FILT_CTRL: Final = 0x5C
REG_MSC_CTRL: Final = 0x60
REG_UP_SCALE: Final = 0x62
REG_DEC_RATE: Final = 0x64
REG_NULL_CNFG: Final = 0x66
REG_GLOB_CMD: Final = 0x68
REG_FIRM_REV: Final = 0x6C
REG_FIRM_DM: Final = 0x6E
REG_FIRM_Y: Final = 0x70
REG_PROD_ID: Final = 0x72
REG_SERIAL_NUM: Final = 0x74
REG_FLSHCNT_LOW: Final = 0x7C
REG_FLSHCNT_HIGH: Final = 0x7E

LOW_WORD_REGS: Final = (
    REG_X_GYRO_LOW,
    REG_Y_GYRO_LOW,
    REG_Z_GYRO_LOW,
    REG_X_ACCL_LOW,
    REG_Y_ACCL_LOW,
    REG_Z_ACCL_LOW,
)
"""The *_LOW words in burst channel order (gyro x, y, z, accel x, y, z)."""

# --- bit fields §1.3 ----------------------------------------------------------------------------


class DiagStat(enum.IntFlag):
    """DIAG_STAT error flags; sticky until DIAG_STAT is read (the burst reads it too)."""

    NONE = 0
    DATA_PATH_OVERRUN = 1 << 1
    """Too many SPI reads between DR pulses; only a reset recovers."""
    FLASH_UPDATE_FAILURE = 1 << 2
    SPI_ERROR = 1 << 3
    """A CS assertion carried an SCLK count that is not a multiple of 16."""
    STANDBY = 1 << 4
    """VDD < 2.8 V; processing stopped."""
    SENSOR_FAILURE = 1 << 5
    """The self test failed (motion during the test can cause this)."""
    MEMORY_FAILURE = 1 << 6
    """The flash CRC test failed."""
    CLOCK_ERROR = 1 << 7
    """The sample clock cannot lock to SYNC (scaled sync only)."""


DIAG_ERROR_MASK: Final = 0x00FE
"""Bits 1..7; the kernel fails the self test on any of them."""

MSC_CTRL_DR_POL: Final = 1 << 0
"""1: DR high while data are valid (new data on the rising edge); 0: low while valid."""
MSC_CTRL_SYNC_POL: Final = 1 << 1
MSC_CTRL_SYNC_MASK: Final = 0b111 << 2
"""SYNC function; 000 is the internal clock, the only mode this driver runs."""
MSC_CTRL_POP_ALIGN: Final = 1 << 6
MSC_CTRL_LINEAR_G: Final = 1 << 7
MSC_CTRL_DEFAULT: Final = 0x00C1

FILT_CTRL_MASK: Final = 0x0007
DEC_RATE_MASK: Final = 0x07FF

GLOB_CMD_BIAS_UPDATE: Final = 1 << 0
GLOB_CMD_FACTORY_RESTORE: Final = 1 << 1
GLOB_CMD_SELF_TEST: Final = 1 << 2
GLOB_CMD_FLASH_UPDATE: Final = 1 << 3
GLOB_CMD_FLASH_TEST: Final = 1 << 4
GLOB_CMD_SW_RESET: Final = 1 << 7

# --- chip constants -----------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Adis16470Chip:
    """ADIS16470 constants: identity, SPI limits, rates, waits (s), scale factors (SI/LSB)."""

    name: str
    prod_id: int
    spi_mode: int
    spi_min_speed_hz: int
    spi_max_speed_hz: int
    burst_max_speed_hz: int
    t_stall_ns: int
    internal_rate_hz: float
    dec_rate_max: int
    filter_size_max: int
    sw_reset_s: float
    reset_poll_s: float
    self_test_s: float
    msc_ctrl_s: float
    filt_dec_s: float
    gyro_rad_s_per_lsb32: float
    accel_m_s2_per_lsb32: float
    temp_c_per_lsb: float
    max_low_words_rate_hz: float


CHIP: Final = Adis16470Chip(
    name="ADIS16470",
    prod_id=0x4056,  # 16470 decimal
    spi_mode=3,
    spi_min_speed_hz=100_000,
    spi_max_speed_hz=2_000_000,
    burst_max_speed_hz=1_000_000,
    t_stall_ns=16_000,
    internal_rate_hz=2000.0,
    dec_rate_max=1999,
    filter_size_max=6,  # kernel and no-OS accept B = 0..6
    sw_reset_s=0.200,  # data sheet 193 ms typ; kernel 200 ms
    reset_poll_s=0.300,  # then poll PROD_ID this long (no-OS waits up to 255 ms, no max given)
    self_test_s=0.020,  # data sheet 14 ms typ; kernel 20 ms
    msc_ctrl_s=260e-6,  # kernel 250-260 µs
    filt_dec_s=30e-6,  # no-OS 30 µs
    gyro_rad_s_per_lsb32=0.1 * DEG / 65536.0,  # 0.1 °/s per 16-bit LSB
    accel_m_s2_per_lsb32=1.25e-3 * G0_M_S2 / 65536.0,  # 1.25 mg per 16-bit LSB
    temp_c_per_lsb=0.1,  # 0x0000 = 0 °C
    # Reading the six *_LOW words adds 7 normal-mode frames (>= 24 µs each plus Python
    # overhead) per sample and counts against the chip's per-DR read budget (§1.1).
    max_low_words_rate_hz=1000.0,
)

# --- link layer ---------------------------------------------------------------------------------

_BURST_CMD: Final = 0x6800  # a read request to GLOB_CMD
_BURST_TX: Final = _BURST_CMD.to_bytes(2, "big") + bytes(20)
_BURST_WORDS: Final = struct.Struct(">H6hhHH")  # DIAG, 6 channels, TEMP, DATA_CNTR, checksum
_ZERO_WORD: Final = bytes(2)


def _read_cmd(addr: int) -> bytes:
    return bytes((addr & 0x7F, 0))


class Adis16470Link:
    """16-bit word framing over an ``SpiBus``: one CS assertion per word, MSB first.

    A read request in word N is answered in word N+1, so reading n registers takes n+1
    words (the answer pipeline survives CS toggles). Writes carry one byte each. The bus
    must keep CS high for tSTALL (16 µs) between words, as ``open_spidev_bus`` arranges;
    inside the burst there is no stall. OSError from the bus propagates.
    """

    def __init__(self, bus: SpiBus) -> None:
        self.bus = bus
        if isinstance(bus, SpiBusWithSpeed):
            speed = CHIP.burst_max_speed_hz
            self._burst_xfer: Callable[[bytes], bytes] = lambda tx: bus.transfer_at(tx, speed)
        else:
            self._burst_xfer = bus.transfer

    def _word(self, tx: bytes) -> int:
        rx = self.bus.transfer(tx)
        return (rx[0] << 8) | rx[1]

    def read_regs(self, addrs: Sequence[int]) -> list[int]:
        """Read the 16-bit registers at ``addrs`` (pipelined: len(addrs)+1 words)."""
        self._word(_read_cmd(addrs[0]))  # answers whatever came before: ignored
        values = [self._word(_read_cmd(addr)) for addr in addrs[1:]]
        values.append(self._word(_ZERO_WORD))
        return values

    def read(self, addr: int) -> int:
        return self.read_regs((addr,))[0]

    def write8(self, addr: int, value: int) -> None:
        self.bus.transfer(bytes((0x80 | (addr & 0x7F), value & 0xFF)))

    def write16(self, addr: int, value: int) -> None:
        """Low byte first, then high byte (§1.1)."""
        self.write8(addr, value)
        self.write8(addr + 1, value >> 8)

    def burst(self) -> bytes:
        """The 20 bytes after the burst command, read in one CS assertion at <= 1 MHz."""
        return self._burst_xfer(_BURST_TX)[2:]


# --- driver -------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Adis16470Reading:
    """One burst: scaled values in chip axes, DIAG_STAT flags, and the raw counts.

    Raw gyro/accel counts are 32-bit (``*_OUT`` << 16 | ``*_LOW``); the low half is zero
    unless the driver reads the *_LOW words.
    """

    omega_s_rad_s: tuple[float, float, float]
    f_s_m_s2: tuple[float, float, float]
    temp_c: float
    diag: DiagStat
    data_cntr: int
    missed: int
    """Samples the chip produced since the previous reading that were never read."""
    omega_s_lsb: tuple[int, int, int]
    f_s_lsb: tuple[int, int, int]
    temp_lsb: int


@dataclass(slots=True)
class Adis16470Stats:
    """Counters of everything that went wrong (or was merely noted) while reading."""

    bursts: int = 0
    """Burst reads attempted."""
    samples: int = 0
    """Valid, new samples returned."""
    corrupt_bursts: int = 0
    """Checksum mismatch, or an all-zero payload (MISO stuck low, chip busy): dropped."""
    stale_samples: int = 0
    """DATA_CNTR unchanged since the previous sample (same sample read twice): dropped."""
    stuck_counter_samples: int = 0
    """Samples taken although DATA_CNTR did not move, because data-ready kept pulsing."""
    missed_samples: int = 0
    """Samples skipped according to DATA_CNTR."""
    counter_restarts: int = 0
    """DATA_CNTR went backwards (chip reset or brown-out); configuration may be lost."""
    diag_errors: int = 0
    """Bursts whose DIAG_STAT carried an error flag."""
    diag_flags: DiagStat = DiagStat.NONE
    """Every DIAG_STAT flag seen since the stats were created."""
    bus_errors: int = 0
    """OSError from the bus during a read (sample dropped)."""
    lost_edges: int = 0
    """Data-ready edges the kernel dropped (event FIFO overflow)."""
    drdy_timeouts: int = 0
    unmatched_edges: int = 0
    """Samples whose data-ready edge was not found; stamped with the newest edge or now."""
    skipped_edges: int = 0
    """Edges queued before a burst beyond its DATA_CNTR step (a glitch on the line, edges
    delivered late together): passed over, the sample stamped with the newest of them,
    so that a stamp that fell behind its sample does not stay behind (lost ones are in
    ``lost_edges``)."""


_Values = tuple[
    tuple[float, float, float],
    tuple[float, float, float],
    float,
    DiagStat,
    int,
    int,
    tuple[int, int, int],
    tuple[int, int, int],
    int,
]


def _bcd(value: int, digits: int, what: str, raw: int) -> int:
    out = 0
    for shift in range(4 * (digits - 1), -1, -4):
        nibble = (value >> shift) & 0xF
        if nibble > 9:
            raise HardwareError(f"{CHIP.name}: {what} read 0x{raw:04X}, which is not BCD")
        out = out * 10 + nibble
    return out


class Adis16470:
    """ADIS16470 driver: probe, configure, burst reads scaled to SI in chip axes.

    ``sleep`` and ``clock_ns`` (CLOCK_MONOTONIC ns) are injected so tests can run on a
    simulated clock. ``drdy``, when given, is the DR line (edge matching ``dr_polarity``)
    used by ``read_next``. Not thread-safe.
    """

    def __init__(
        self,
        bus: SpiBus,
        *,
        drdy: DataReady | None = None,
        sleep: Callable[[float], None] = time.sleep,
        clock_ns: Callable[[], int] = time.monotonic_ns,
        max_consecutive_bus_errors: int = 5,
    ) -> None:
        if max_consecutive_bus_errors < 1:
            raise ValueError("max_consecutive_bus_errors must be >= 1")
        self.link = Adis16470Link(bus)
        self.drdy = drdy
        self._sleep = sleep
        self._clock_ns = clock_ns
        self._max_bus_errors = max_consecutive_bus_errors
        self._bus_errors_in_row = 0
        self.stats = Adis16470Stats()
        self._last_cntr: int | None = None
        # Data-ready timestamps not yet matched to a sample; None marks an edge the kernel lost.
        self._edges: deque[int | None] = deque(maxlen=256)
        self._need_new_edge = False
        self._step = 0
        self._stale_run = 0
        self._half_lsb32 = 0
        self._set_defaults()

    def _set_defaults(self) -> None:
        self.dec_rate = 0
        self.filter_size = 0
        self.dr_polarity: Literal["rising", "falling"] = "rising"
        self.low_words = False
        self.output_rate_hz = CHIP.internal_rate_hz
        self._last_cntr = None

    # -- register access for setup paths: OSError becomes BusError naming the operation --

    def _read_regs(self, addrs: Sequence[int], what: str) -> list[int]:
        try:
            return self.link.read_regs(addrs)
        except OSError as e:
            raise BusError(f"{CHIP.name}: SPI transfer failed while {what}: {e}") from e

    def _write16(self, addr: int, value: int, what: str) -> None:
        try:
            self.link.write16(addr, value)
        except OSError as e:
            raise BusError(f"{CHIP.name}: SPI transfer failed while {what}: {e}") from e

    def _command(self, bit: int, what: str) -> None:
        # Commands fire on the low-byte write (the kernel's reset is this one frame); the
        # SPI does not answer while the command runs.
        try:
            self.link.write8(REG_GLOB_CMD, bit)
        except OSError as e:
            raise BusError(f"{CHIP.name}: SPI transfer failed while {what}: {e}") from e

    # -- identity and bring-up --

    def product_id(self) -> int:
        return self._read_regs((REG_PROD_ID,), "reading PROD_ID")[0]

    def serial_number(self) -> int:
        """SERIAL_NUM, the lot-specific serial number."""
        return self._read_regs((REG_SERIAL_NUM,), "reading SERIAL_NUM")[0]

    def firmware_revision(self) -> str:
        """FIRM_REV as "major.minor" (BCD: 0x0104 is "1.04")."""
        raw = self._read_regs((REG_FIRM_REV,), "reading FIRM_REV")[0]
        major = _bcd(raw >> 8, 2, "FIRM_REV", raw)
        minor = _bcd(raw & 0xFF, 2, "FIRM_REV", raw)
        return f"{major}.{minor:02d}"

    def firmware_date(self) -> datetime.date:
        """Firmware date from FIRM_DM (month, day in BCD) and FIRM_Y (year in BCD)."""
        dm, y = self._read_regs((REG_FIRM_DM, REG_FIRM_Y), "reading FIRM_DM/FIRM_Y")
        month = _bcd(dm >> 8, 2, "FIRM_DM", dm)
        day = _bcd(dm & 0xFF, 2, "FIRM_DM", dm)
        year = _bcd(y, 4, "FIRM_Y", y)
        try:
            return datetime.date(year, month, day)
        except ValueError as e:
            raise HardwareError(
                f"{CHIP.name}: FIRM_DM 0x{dm:04X} / FIRM_Y 0x{y:04X} is not a valid date"
            ) from e

    def flash_count(self) -> int:
        """FLSHCNT, flash write cycles so far (endurance 10,000)."""
        lo, hi = self._read_regs((REG_FLSHCNT_LOW, REG_FLSHCNT_HIGH), "reading FLSHCNT")
        return (hi << 16) | lo

    def reset(self) -> int:
        """Software reset, then wait until PROD_ID answers; return the last PROD_ID read.

        Restores the flash-backed configuration and restarts DATA_CNTR; also the only
        recovery from a data-path overrun.
        """
        self._command(GLOB_CMD_SW_RESET, "commanding a software reset")
        self._sleep(CHIP.sw_reset_s)
        self._set_defaults()
        self._edges.clear()
        self._need_new_edge = False
        step_s = 0.010
        deadline = self._clock_ns() + int(CHIP.reset_poll_s * NS_PER_S)
        prod_id = self.product_id()
        # The data sheet gives only a typical reset time: keep asking, with a bounded loop
        # so a clock that does not advance cannot hang us.
        for _ in range(math.ceil(CHIP.reset_poll_s / step_s)):
            if prod_id == CHIP.prod_id or self._clock_ns() >= deadline:
                break
            self._sleep(step_s)
            prod_id = self.product_id()
        return prod_id

    def self_test(self) -> DiagStat:
        """Run the sensor self test; return the DIAG_STAT error flags afterwards."""
        self._command(GLOB_CMD_SELF_TEST, "commanding the self test")
        self._sleep(CHIP.self_test_s)
        diag = self._read_regs((REG_DIAG_STAT,), "reading DIAG_STAT")[0]
        return DiagStat(diag & DIAG_ERROR_MASK)

    def probe(self) -> None:
        """Reset, check PROD_ID, self test, read the configuration the reset restored.

        Raises WrongChipError (ChipNotFoundError for all zeros/ones) or ChipFaultError.
        """
        prod_id = self.reset()
        if prod_id != CHIP.prod_id:
            raise _identity_error(prod_id)
        flags = self.self_test()
        if flags:
            names = ", ".join(f.name or hex(f.value) for f in DiagStat if f and f in flags)
            raise ChipFaultError(
                f"{CHIP.name}: self test failed, DIAG_STAT flags {names} "
                f"(0x{int(flags):04X}); keep the unit still during the test, check the "
                "supply (3.0-3.6 V), then power-cycle"
            )
        # The reset reloaded the flash-backed registers, which need not be the defaults.
        filt, dec, msc = self._read_regs(
            (REG_FILT_CTRL, REG_DEC_RATE, REG_MSC_CTRL), "reading the configuration"
        )
        self.filter_size = filt & FILT_CTRL_MASK
        self.dec_rate = min(dec & DEC_RATE_MASK, CHIP.dec_rate_max)
        self._half_lsb32 = 0x8000 if (self.dec_rate or self.filter_size) else 0
        self.dr_polarity = "rising" if msc & MSC_CTRL_DR_POL else "falling"
        self.output_rate_hz = CHIP.internal_rate_hz / (self.dec_rate + 1)

    def configure(
        self,
        output_rate_hz: float,
        *,
        filter_size: int = 0,
        dr_polarity: Literal["rising", "falling"] = "rising",
        low_words: bool = False,
    ) -> float:
        """Set output rate (DEC_RATE), Bartlett filter and DR polarity; return the rate.

        The rate is 2000 / (DEC_RATE + 1) Hz on the internal clock (nominal: the clock is
        within ±3 %). ``filter_size`` is FILT_CTRL's B: two cascaded 2**B-tap averages.
        ``dr_polarity`` is the DR edge marking new data, which the GPIO edge must match.
        ``low_words`` also reads the six *_LOW registers after each burst for 32-bit
        resolution (useful only when DEC_RATE > 0 or B > 0; allowed up to 1000 Hz).
        """
        if not math.isfinite(output_rate_hz) or not (
            CHIP.internal_rate_hz / (CHIP.dec_rate_max + 1)
            <= output_rate_hz
            <= CHIP.internal_rate_hz
        ):
            raise ValueError(f"{CHIP.name}: output rate must be 1..2000 Hz, got {output_rate_hz}")
        if not 0 <= filter_size <= CHIP.filter_size_max:
            raise ValueError(
                f"{CHIP.name}: filter_size must be 0..{CHIP.filter_size_max}, got {filter_size}"
            )
        if dr_polarity not in ("rising", "falling"):
            raise ValueError(f"dr_polarity must be 'rising' or 'falling', got {dr_polarity!r}")
        dec = min(CHIP.dec_rate_max, max(0, round(CHIP.internal_rate_hz / output_rate_hz) - 1))
        rate_hz = CHIP.internal_rate_hz / (dec + 1)
        if low_words and rate_hz > CHIP.max_low_words_rate_hz:
            raise ValueError(
                f"{CHIP.name}: low_words costs 7 SPI words per sample; allowed up to "
                f"{CHIP.max_low_words_rate_hz:g} Hz, requested {rate_hz:g} Hz"
            )
        msc = self._read_regs((REG_MSC_CTRL,), "reading MSC_CTRL")[0]
        msc &= ~(MSC_CTRL_SYNC_MASK | MSC_CTRL_DR_POL) & 0xFFFF
        if dr_polarity == "rising":
            msc |= MSC_CTRL_DR_POL
        self._write16(REG_FILT_CTRL, filter_size, "writing FILT_CTRL")
        self._sleep(CHIP.filt_dec_s)
        self._write16(REG_DEC_RATE, dec, "writing DEC_RATE")
        self._sleep(CHIP.filt_dec_s)
        self._write16(REG_MSC_CTRL, msc, "writing MSC_CTRL")
        self._sleep(CHIP.msc_ctrl_s)
        # Read back; DIAG_STAT last so the first burst sees only flags raised from now on.
        filt_rb, dec_rb, msc_rb, _ = self._read_regs(
            (REG_FILT_CTRL, REG_DEC_RATE, REG_MSC_CTRL, REG_DIAG_STAT), "reading back config"
        )
        for name, wrote, read, mask in (
            ("FILT_CTRL", filter_size, filt_rb, FILT_CTRL_MASK),
            ("DEC_RATE", dec, dec_rb, DEC_RATE_MASK),
            ("MSC_CTRL", msc, msc_rb, 0x00FF),
        ):
            if (read & mask) != (wrote & mask):
                raise BusError(
                    f"{CHIP.name}: wrote {name} = 0x{wrote:04X} but read back 0x{read:04X}; "
                    "check SPI wiring and signal integrity (MOSI, SCLK <= 2 MHz, mode 3)"
                )
        self.dec_rate = dec
        self.filter_size = filter_size
        self._half_lsb32 = 0x8000 if (dec or filter_size) else 0
        self.dr_polarity = dr_polarity
        self.low_words = low_words
        self.output_rate_hz = rate_hz
        # The first sample at the new setting starts a new DATA_CNTR baseline, and edges
        # from before (including DR transients) belong to no sample we will read.
        self._last_cntr = None
        self._edges.clear()
        self._need_new_edge = False
        if self.drdy is not None:
            self.drdy.read_events()
        return rate_hz

    # -- data path --

    def _read(self, accept_stale: bool = False) -> _Values | None:
        """One burst (plus *_LOW words if enabled); None when the sample must be dropped.

        Sets ``_step``: DATA_CNTR periods since the previous sample, 0 if unknown, -1 if
        the counter did not move. ``accept_stale`` takes a sample whose counter did not
        move (the counter is stuck but data-ready is not).
        """
        stats = self.stats
        stats.bursts += 1
        self._step = 0
        try:
            payload = self.link.burst()
            # Should a new sample land between the burst and these reads, the mix of OUT
            # and LOW words is off by less than one 16-bit LSB.
            lows = self.link.read_regs(LOW_WORD_REGS) if self.low_words else None
        except OSError as e:
            stats.bus_errors += 1
            self._bus_errors_in_row += 1
            if self._bus_errors_in_row >= self._max_bus_errors:
                raise BusError(
                    f"{CHIP.name}: {self._bus_errors_in_row} burst reads in a row failed, "
                    f"last with {e}; check the SPI controller and wiring"
                ) from e
            return None
        self._bus_errors_in_row = 0
        if len(payload) != 20 or not any(payload):
            stats.corrupt_bursts += 1
            return None
        diag, gx, gy, gz, ax, ay, az, temp, cntr, checksum = _BURST_WORDS.unpack(payload)
        if sum(payload[:18]) != checksum:
            stats.corrupt_bursts += 1
            return None
        flags = DiagStat(diag & DIAG_ERROR_MASK)
        if flags:
            stats.diag_errors += 1
            stats.diag_flags |= flags
        last = self._last_cntr
        missed = 0
        self._step = 0
        if last is not None:
            step = (cntr - last) & 0xFFFF
            if step == 0 and not accept_stale:
                stats.stale_samples += 1
                self._stale_run += 1
                self._step = -1
                return None
            if step == 0:
                # A counter stuck while data-ready keeps pulsing: take the sample, count it.
                stats.stuck_counter_samples += 1
                step = 1
            if step >= 0x8000:
                # More than half the counter range: it went back, the chip restarted it.
                stats.counter_restarts += 1
            else:
                missed = step - 1
                stats.missed_samples += missed
                self._step = step
        self._last_cntr = cntr
        self._stale_run = 0
        stats.samples += 1
        if lows is None:
            # *_OUT alone is the 32-bit value floored to 16 bits whenever the low words
            # carry resolution (DEC_RATE or FILT_CTRL > 0): add half an LSB, unbiased.
            h = self._half_lsb32
            g = ((gx << 16) + h, (gy << 16) + h, (gz << 16) + h)
            a = ((ax << 16) + h, (ay << 16) + h, (az << 16) + h)
        else:
            g = ((gx << 16) | lows[0], (gy << 16) | lows[1], (gz << 16) | lows[2])
            a = ((ax << 16) | lows[3], (ay << 16) | lows[4], (az << 16) | lows[5])
        kg = CHIP.gyro_rad_s_per_lsb32
        ka = CHIP.accel_m_s2_per_lsb32
        return (
            (g[0] * kg, g[1] * kg, g[2] * kg),
            (a[0] * ka, a[1] * ka, a[2] * ka),
            temp * CHIP.temp_c_per_lsb,
            flags,
            cntr,
            missed,
            g,
            a,
            temp,
        )

    def read_burst(self) -> Adis16470Reading | None:
        """Burst-read the latest sample. None (and counted in ``stats``) when the checksum
        fails, the counter did not advance, or the bus failed transiently; raises BusError
        after ``max_consecutive_bus_errors`` failed transfers in a row."""
        v = self._read()
        if v is None:
            return None
        return Adis16470Reading(v[0], v[1], v[2], v[3], v[4], v[5], v[6], v[7], v[8])

    def read_sample(self, t_ns: int) -> ImuSample | None:
        """``read_burst`` as an ``ImuSample`` stamped ``t_ns`` (CLOCK_MONOTONIC ns)."""
        v = self._read()
        if v is None:
            return None
        return ImuSample(t_ns, v[0], v[1], v[2], v[5], int(v[3]))

    def read_next(self, timeout_s: float) -> ImuSample | None:
        """Wait for a data-ready edge, read the sample, stamp it with its own edge.

        DATA_CNTR says how many DR periods passed since the previous sample, so the
        sample is matched to the edge that many places further on, even when an edge
        arrives between waking and reading. Returns None for a dropped sample; raises
        DataReadyTimeoutError when no edge comes within ``timeout_s``.
        """
        drdy = self.drdy
        if drdy is None:
            raise HardwareError(f"{CHIP.name}: read_next needs a data-ready line (drdy)")
        taken = self._take_edges(drdy)
        # Queued edges left over from the previous call are samples not read yet, unless
        # that call's read failed: then wait for a fresh edge instead of re-reading at once.
        if not self._edges or (self._need_new_edge and not taken):
            deadline = self._clock_ns() + int(timeout_s * NS_PER_S)
            for _ in range(64):  # bounds spurious wake-ups
                remaining_s = (deadline - self._clock_ns()) / NS_PER_S
                if remaining_s <= 0 or not drdy.wait(remaining_s):
                    break
                taken = self._take_edges(drdy)
                if taken:
                    break
            if not taken:
                self.stats.drdy_timeouts += 1
                raise DataReadyTimeoutError(
                    f"{CHIP.name}: no data-ready edge within {timeout_s:g} s (expected every "
                    f"{1.0 / self.output_rate_hz:g} s); check the DR wiring, that the GPIO "
                    f"edge is {self.dr_polarity!r} like MSC_CTRL bit 0, and that the chip is "
                    "not held in reset"
                )
        self._need_new_edge = False
        queued = len(self._edges)
        v = self._read(accept_stale=self._stale_run >= _STUCK_COUNTER_READS and taken > 0)
        if v is None:
            if self._step < 0:
                # Stale: DATA_CNTR did not move, so no queued edge belongs to a new sample.
                self._edges.clear()
            else:
                # Corrupt or bus error: keep the edges; the next sample's counter step
                # accounts for this period.
                self._need_new_edge = True
            return None
        t_ns = self._match_edge(drdy, self._step, queued)
        return ImuSample(t_ns, v[0], v[1], v[2], v[5], int(v[3]))

    def _take_edges(self, drdy: DataReady) -> int:
        events = drdy.read_events()
        for edge in events:
            if edge.lost:
                self.stats.lost_edges += edge.lost
                self._edges.extend([None] * min(edge.lost, self._edges.maxlen or 0))
            self._edges.append(edge.t_ns)
        return len(events)

    def _match_edge(self, drdy: DataReady, step: int, queued: int) -> int:
        """Consume the ``step`` edges up to this sample's and return its timestamp.

        ``step`` 0 means unknown (first sample at a setting, counter restart): the newest
        edge is taken and the queue emptied. Edges queued before the burst (``queued``)
        beyond the step are this sample's or older ones' (a glitch on the line, edges an
        interrupt or a world delivered late together), for the chip's registers hold the
        sample of its newest edge: the newest of them is taken. Counted off by the step
        alone, one extra edge would hold every later stamp a period behind.
        """
        edges = self._edges
        if step > len(edges):
            self._take_edges(drdy)  # its edge may have come after we woke
        if step <= 0 or step > len(edges):
            newest = next((t for t in reversed(edges) if t is not None), None)
            edges.clear()
            if newest is None or step > 0:
                self.stats.unmatched_edges += 1
            return newest if newest is not None else self._clock_ns()
        t: int | None = None
        for _ in range(step):
            t = edges.popleft()
        if queued > step:
            for _ in range(queued - step):
                e = edges.popleft()
                if e is not None:
                    t = e
                    self.stats.skipped_edges += 1
        if t is None:
            self.stats.unmatched_edges += 1
            return self._clock_ns()
        return t


_STUCK_COUNTER_READS = 3
"""Stale reads in a row, each after a fresh data-ready edge, that mean DATA_CNTR is stuck."""


def _identity_error(prod_id: int) -> WrongChipError:
    if prod_id in (0x0000, 0xFFFF):
        bits = "zeros" if prod_id == 0 else "ones"
        return ChipNotFoundError(
            CHIP.name,
            "PROD_ID",
            prod_id,
            CHIP.prod_id,
            f"MISO reads all {bits}: no chip is answering. Check power (3.0-3.6 V), the "
            "CS/SCLK/MOSI/MISO wiring, and that this is the right SPI bus and chip select",
        )
    if prod_id in (CHIP.prod_id >> 1, (CHIP.prod_id << 1) & 0xFFFF):
        cause = (
            "that is the expected ID shifted by one bit: wrong SPI mode or clock edge "
            "(the ADIS16470 needs mode 3, CPOL=1 CPHA=1) or SCLK too fast (<= 2 MHz)"
        )
    elif 16000 <= prod_id <= 16999:
        cause = f"this looks like a different part, an ADIS{prod_id}"
    else:
        cause = (
            "a different part answers, or the bus is unreliable (SPI mode 3, SCLK <= 2 MHz, wiring)"
        )
    return WrongChipError(CHIP.name, "PROD_ID", prod_id, CHIP.prod_id, cause)


def open_spidev_bus(bus: int, cs: int, *, max_speed_hz: int = CHIP.spi_max_speed_hz) -> SpidevBus:
    """``/dev/spidev<bus>.<cs>`` set up for the ADIS16470: mode 3, tSTALL between words."""
    if not CHIP.spi_min_speed_hz <= max_speed_hz <= CHIP.spi_max_speed_hz:
        raise ValueError(
            f"{CHIP.name}: SCLK must be {CHIP.spi_min_speed_hz}..{CHIP.spi_max_speed_hz} Hz, "
            f"got {max_speed_hz}"
        )
    return SpidevBus(bus, cs, CHIP.spi_mode, max_speed_hz, cs_inactive_ns=CHIP.t_stall_ns)
