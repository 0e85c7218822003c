"""Byte-exact SPI model of the ADIS16470 IMU: register map, constants and ``Adis16470Model``.

Physical inputs are in the chip's axes (frame ``s``): angular rate in rad/s, specific force
in m/s², die temperature in °C. Busy periods are in ns on the injected clock.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Sequence
from typing import Final, Literal, NamedTuple

import numpy as np

from sinsd.conventions import DEG, G0_M_S2
from sinsd.hw.emulated._common import ClockNs, _round_half_up, _vector3
from sinsd.hw.emulated.faults import Adis16470Faults

# =================================================================================================
# ADIS16470: register map (DS-A Table 8). Byte address of the low byte; 16-bit registers.
# =================================================================================================


class AdisRegister(NamedTuple):
    """One 16-bit ADIS16470 register: name, low-byte address, access, flash-backed, reset value."""

    name: str
    addr: int
    access: Literal["r", "rw", "w"]
    flash: bool
    default: int


ADIS16470_REGISTERS: Final[tuple[AdisRegister, ...]] = (
    AdisRegister("DIAG_STAT", 0x02, "r", False, 0x0000),
    AdisRegister("X_GYRO_LOW", 0x04, "r", False, 0x0000),
    AdisRegister("X_GYRO_OUT", 0x06, "r", False, 0x0000),
    AdisRegister("Y_GYRO_LOW", 0x08, "r", False, 0x0000),
    AdisRegister("Y_GYRO_OUT", 0x0A, "r", False, 0x0000),
    AdisRegister("Z_GYRO_LOW", 0x0C, "r", False, 0x0000),
    AdisRegister("Z_GYRO_OUT", 0x0E, "r", False, 0x0000),
    AdisRegister("X_ACCL_LOW", 0x10, "r", False, 0x0000),
    AdisRegister("X_ACCL_OUT", 0x12, "r", False, 0x0000),
    AdisRegister("Y_ACCL_LOW", 0x14, "r", False, 0x0000),
    AdisRegister("Y_ACCL_OUT", 0x16, "r", False, 0x0000),
    AdisRegister("Z_ACCL_LOW", 0x18, "r", False, 0x0000),
    AdisRegister("Z_ACCL_OUT", 0x1A, "r", False, 0x0000),
    AdisRegister("TEMP_OUT", 0x1C, "r", False, 0x0000),
    AdisRegister("TIME_STAMP", 0x1E, "r", False, 0x0000),
    AdisRegister("DATA_CNTR", 0x22, "r", False, 0x0000),
    AdisRegister("X_DELTANG_LOW", 0x24, "r", False, 0x0000),
    AdisRegister("X_DELTANG_OUT", 0x26, "r", False, 0x0000),
    AdisRegister("Y_DELTANG_LOW", 0x28, "r", False, 0x0000),
    AdisRegister("Y_DELTANG_OUT", 0x2A, "r", False, 0x0000),
    AdisRegister("Z_DELTANG_LOW", 0x2C, "r", False, 0x0000),
    AdisRegister("Z_DELTANG_OUT", 0x2E, "r", False, 0x0000),
    AdisRegister("X_DELTVEL_LOW", 0x30, "r", False, 0x0000),
    AdisRegister("X_DELTVEL_OUT", 0x32, "r", False, 0x0000),
    AdisRegister("Y_DELTVEL_LOW", 0x34, "r", False, 0x0000),
    AdisRegister("Y_DELTVEL_OUT", 0x36, "r", False, 0x0000),
    AdisRegister("Z_DELTVEL_LOW", 0x38, "r", False, 0x0000),
    AdisRegister("Z_DELTVEL_OUT", 0x3A, "r", False, 0x0000),
    AdisRegister("XG_BIAS_LOW", 0x40, "rw", True, 0x0000),
    AdisRegister("XG_BIAS_HIGH", 0x42, "rw", True, 0x0000),
    AdisRegister("YG_BIAS_LOW", 0x44, "rw", True, 0x0000),
    AdisRegister("YG_BIAS_HIGH", 0x46, "rw", True, 0x0000),
    AdisRegister("ZG_BIAS_LOW", 0x48, "rw", True, 0x0000),
    AdisRegister("ZG_BIAS_HIGH", 0x4A, "rw", True, 0x0000),
    AdisRegister("XA_BIAS_LOW", 0x4C, "rw", True, 0x0000),
    AdisRegister("XA_BIAS_HIGH", 0x4E, "rw", True, 0x0000),
    AdisRegister("YA_BIAS_LOW", 0x50, "rw", True, 0x0000),
    AdisRegister("YA_BIAS_HIGH", 0x52, "rw", True, 0x0000),
    AdisRegister("ZA_BIAS_LOW", 0x54, "rw", True, 0x0000),
    AdisRegister("ZA_BIAS_HIGH", 0x56, "rw", True, 0x0000),
    AdisRegister("FILT_CTRL", 0x5C, "rw", True, 0x0000),
    AdisRegister("MSC_CTRL", 0x60, "rw", True, 0x00C1),
    AdisRegister("UP_SCALE", 0x62, "rw", True, 0x07D0),
    AdisRegister("DEC_RATE", 0x64, "rw", True, 0x0000),
    AdisRegister("NULL_CNFG", 0x66, "rw", True, 0x070A),
    AdisRegister("GLOB_CMD", 0x68, "w", False, 0x0000),
    # Identification words: the data sheet gives formats, not values; these are this model's.
    AdisRegister("FIRM_REV", 0x6C, "r", False, 0x0104),
    AdisRegister("FIRM_DM", 0x6E, "r", False, 0x0621),
    AdisRegister("FIRM_Y", 0x70, "r", False, 0x2017),
    AdisRegister("PROD_ID", 0x72, "r", False, 0x4056),
    AdisRegister("SERIAL_NUM", 0x74, "r", False, 0x0A5D),
    AdisRegister("USER_SCR_1", 0x76, "rw", True, 0x0000),
    AdisRegister("USER_SCR_2", 0x78, "rw", True, 0x0000),
    AdisRegister("USER_SCR_3", 0x7A, "rw", True, 0x0000),
    AdisRegister("FLSHCNT_LOW", 0x7C, "r", False, 0x0000),
    AdisRegister("FLSHCNT_HIGH", 0x7E, "r", False, 0x0000),
)
"""ADIS16470 register map. Addresses not listed are reserved: they read 0x0000, ignore writes."""

ADIS16470_ADDR: Final[dict[str, int]] = {r.name: r.addr for r in ADIS16470_REGISTERS}
"""Register name -> byte address of its low byte."""

_ADIS_BY_WORD: Final[dict[int, AdisRegister]] = {r.addr >> 1: r for r in ADIS16470_REGISTERS}
_N_ADIS_WORDS: Final = 64  # byte addresses 0x00..0x7F


def _aw(name: str) -> int:
    """Word index (byte address / 2) of an ADIS16470 register."""
    return ADIS16470_ADDR[name] >> 1


_W_DIAG: Final = _aw("DIAG_STAT")
_W_GYRO_LOW: Final = (_aw("X_GYRO_LOW"), _aw("Y_GYRO_LOW"), _aw("Z_GYRO_LOW"))
_W_ACCL_LOW: Final = (_aw("X_ACCL_LOW"), _aw("Y_ACCL_LOW"), _aw("Z_ACCL_LOW"))
_W_DELTANG_LOW: Final = (_aw("X_DELTANG_LOW"), _aw("Y_DELTANG_LOW"), _aw("Z_DELTANG_LOW"))
_W_DELTVEL_LOW: Final = (_aw("X_DELTVEL_LOW"), _aw("Y_DELTVEL_LOW"), _aw("Z_DELTVEL_LOW"))
_W_BIAS_LOW: Final = tuple(  # channel order XG, YG, ZG, XA, YA, ZA (NULL_CNFG bits 8..13)
    _aw(f"{axis}{kind}_BIAS_LOW") for kind in "GA" for axis in "XYZ"
)
_W_TEMP: Final = _aw("TEMP_OUT")
_W_TIME_STAMP: Final = _aw("TIME_STAMP")
_W_DATA_CNTR: Final = _aw("DATA_CNTR")
_W_FILT_CTRL: Final = _aw("FILT_CTRL")
_W_MSC_CTRL: Final = _aw("MSC_CTRL")
_W_UP_SCALE: Final = _aw("UP_SCALE")
_W_DEC_RATE: Final = _aw("DEC_RATE")
_W_NULL_CNFG: Final = _aw("NULL_CNFG")
_W_GLOB_CMD: Final = _aw("GLOB_CMD")
_W_PROD_ID: Final = _aw("PROD_ID")
_W_FLSHCNT_LOW: Final = _aw("FLSHCNT_LOW")
_W_FLSHCNT_HIGH: Final = _aw("FLSHCNT_HIGH")
_W_FLASH_BACKED: Final = tuple(r.addr >> 1 for r in ADIS16470_REGISTERS if r.flash)

# Bit fields (DS-A Tables 10, 99, 101, 105, 107, 109).
ADIS_DIAG_CLOCK_ERROR: Final = 1 << 7
ADIS_DIAG_MEMORY_FAILURE: Final = 1 << 6
ADIS_DIAG_SENSOR_FAILURE: Final = 1 << 5
ADIS_DIAG_STANDBY: Final = 1 << 4
ADIS_DIAG_SPI_ERROR: Final = 1 << 3
ADIS_DIAG_FLASH_UPDATE_FAILURE: Final = 1 << 2
ADIS_DIAG_DATA_PATH_OVERRUN: Final = 1 << 1
_DIAG_DEFINED: Final = 0x00FE

_GLOB_SOFTWARE_RESET: Final = 1 << 7
_GLOB_FLASH_TEST: Final = 1 << 4
_GLOB_FLASH_UPDATE: Final = 1 << 3
_GLOB_SELF_TEST: Final = 1 << 2
_GLOB_FACTORY_RESTORE: Final = 1 << 1
_GLOB_BIAS_UPDATE: Final = 1 << 0

_MSC_DR_ACTIVE_HIGH: Final = 1 << 0
_MSC_SYNC_SHIFT: Final = 2
ADIS_SYNC_INTERNAL: Final = 0b000
ADIS_SYNC_DIRECT: Final = 0b001
ADIS_SYNC_SCALED: Final = 0b010
ADIS_SYNC_OUTPUT: Final = 0b011
ADIS_SYNC_PULSE: Final = 0b101

# Chip constants (DS-A §1.4, §1.6, §1.7).
ADIS_PROD_ID: Final = 0x4056
ADIS_INTERNAL_RATE_HZ: Final = 2000.0
ADIS_DEC_RATE_MAX: Final = 1999
ADIS_GYRO_LSB_PER_DPS: Final = 10.0  # *_OUT; 32-bit OUT:LOW is this times 2^16
ADIS_ACCL_LSB_PER_G: Final = 800.0
ADIS_TEMP_LSB_PER_C: Final = 10.0
ADIS_DELTANG_RANGE_DEG: Final = 2160.0
ADIS_DELTVEL_RANGE_M_S: Final = 400.0
ADIS_TIME_STAMP_S_PER_LSB: Final = 49.02e-6
ADIS_NULL_TBC_MAX: Final = 12
ADIS_NULL_BLOCKS: Final = 64  # tA = 64 tB
_GYRO_LSB32_PER_DPS: Final = ADIS_GYRO_LSB_PER_DPS * 65536.0
_ACCL_LSB32_PER_G: Final = ADIS_ACCL_LSB_PER_G * 65536.0
_DELTANG_LSB32_PER_DEG: Final = 2.0**31 / ADIS_DELTANG_RANGE_DEG
_DELTVEL_LSB32_PER_M_S: Final = 2.0**31 / ADIS_DELTVEL_RANGE_M_S

ADIS_BUSY_NS: Final[dict[str, int]] = {
    "software_reset": 193_000_000,
    "hardware_reset": 193_000_000,
    "flash_test": 32_000_000,
    "flash_update": 72_000_000,
    "self_test": 14_000_000,
    "factory_restore": 142_000_000,
    "bias_update": 0,  # not given in DS-A; modelled as immediate
}
"""Typical GLOB_CMD/reset execution times (DS-A Table 109, §1.7), during which SPI is dead."""

ADIS_BURST_WORDS: Final = 10
_ADIS_NAME: Final = "emulated ADIS16470"


def _saturate(value: int, bits: int) -> int:
    lo = -(1 << (bits - 1))
    hi = (1 << (bits - 1)) - 1
    return lo if value < lo else hi if value > hi else value


# =================================================================================================
# ADIS16470 model
# =================================================================================================


class Adis16470Model:
    """ADIS16470 IMU as an SPI device (mode 3, 16-bit frames, replies one frame late).

    Physical inputs are in the chip's axes: ``omega_s_rad_s`` (rad/s), ``f_s_m_s2`` (specific
    force, m/s²), ``temp_c`` (°C). The default is level and still: f = [0, 0, +g], 25 °C.
    Filter dynamics are not modelled: each output sample is the input present at ``tick()``.
    """

    def __init__(self, clock_ns: ClockNs | None = None) -> None:
        self._clock_ns: ClockNs = clock_ns if clock_ns is not None else time.monotonic_ns
        self.faults = Adis16470Faults()
        self._omega_s_rad_s = np.zeros(3)
        self._f_s_m_s2 = np.array([0.0, 0.0, G0_M_S2])
        self.temp_c: float = 25.0
        """Die temperature, °C."""
        self.sync_input_hz: float | None = None
        """Frequency of the signal on the SYNC pin, Hz (None: nothing connected)."""
        self.sync_age_s: float = 0.0
        """Time since the last SYNC edge at the next tick, s (TIME_STAMP, scaled sync only)."""
        self._flash: dict[int, int] = {w: _ADIS_BY_WORD[w].default for w in _W_FLASH_BACKED}
        self._flash_count = 0
        self._busy_until_ns: int | None = None
        self._regs = [0] * _N_ADIS_WORDS
        self._reply = 0
        self._prev_rate_dps: list[float] | None = None
        self._prev_accl_m_s2: list[float] | None = None
        self._null_blocks: deque[list[float]] = deque(maxlen=ADIS_NULL_BLOCKS)
        self._null_sum = [0.0] * 6
        self._null_count = 0
        self._restore_registers()

    # ---- physical inputs ------------------------------------------------------------------------

    @property
    def omega_s_rad_s(self) -> np.ndarray:
        """Angular rate in chip axes, rad/s (the array itself; in-place edits take effect)."""
        return self._omega_s_rad_s

    @omega_s_rad_s.setter
    def omega_s_rad_s(self, value: Sequence[float] | np.ndarray) -> None:
        self._omega_s_rad_s[:] = _vector3(value, "omega_s_rad_s")

    @property
    def f_s_m_s2(self) -> np.ndarray:
        """Specific force in chip axes, m/s² (the array itself; in-place edits take effect)."""
        return self._f_s_m_s2

    @f_s_m_s2.setter
    def f_s_m_s2(self, value: Sequence[float] | np.ndarray) -> None:
        self._f_s_m_s2[:] = _vector3(value, "f_s_m_s2")

    # ---- configuration as seen from outside -----------------------------------------------------

    @property
    def busy(self) -> bool:
        """A reset or GLOB_CMD is running: no data, no DR pulses, SPI does not answer."""
        if self._busy_until_ns is None:
            return False
        if self._clock_ns() >= self._busy_until_ns:
            self._busy_until_ns = None
            return False
        return True

    @property
    def busy_until_ns(self) -> int | None:
        """Clock time at which the running command ends, or None when idle."""
        return self._busy_until_ns if self.busy else None

    @property
    def dec_rate(self) -> int:
        """Effective decimation D (DEC_RATE[10:0], capped at 1999); D+1 samples per output."""
        return min(self._regs[_W_DEC_RATE] & 0x07FF, ADIS_DEC_RATE_MAX)

    @property
    def filter_bartlett_b(self) -> int:
        """FILT_CTRL[2:0] = B; each of the two moving-average stages has 2^B taps."""
        return self._regs[_W_FILT_CTRL] & 0x7

    @property
    def sync_mode(self) -> int:
        """MSC_CTRL[4:2] (ADIS_SYNC_*)."""
        return (self._regs[_W_MSC_CTRL] >> _MSC_SYNC_SHIFT) & 0x7

    @property
    def data_ready_active_high(self) -> bool:
        """DR pin polarity from MSC_CTRL bit 0: True = high while data are valid."""
        return bool(self._regs[_W_MSC_CTRL] & _MSC_DR_ACTIVE_HIGH)

    @property
    def pre_decimation_rate_hz(self) -> float:
        """Sample rate f_S ahead of the decimation filter, Hz (0 if an absent SYNC clocks it)."""
        mode = self.sync_mode
        sync_hz = self.sync_input_hz or 0.0
        if mode in (ADIS_SYNC_DIRECT, ADIS_SYNC_PULSE):
            return sync_hz
        if mode == ADIS_SYNC_SCALED:
            return sync_hz * self._regs[_W_UP_SCALE]
        # Internal and output sync; unspecified: the reserved codes 100/110/111 act as internal.
        return ADIS_INTERNAL_RATE_HZ

    @property
    def output_rate_hz(self) -> float:
        """Output-register update (DR) rate, Hz: f_S / (DEC_RATE + 1)."""
        return self.pre_decimation_rate_hz / (self.dec_rate + 1)

    def peek(self, name: str) -> int:
        """Register word by name, without the side effects of an SPI read (test/world use)."""
        try:
            addr = ADIS16470_ADDR[name]
        except KeyError:
            raise KeyError(f"{_ADIS_NAME}: no register named {name!r}") from None
        return self._regs[addr >> 1]

    # ---- world interface ------------------------------------------------------------------------

    def hardware_reset(self) -> None:
        """Pulse RST̄: registers reload from flash, then the part is busy for ~193 ms."""
        self._restore_registers()
        self._busy_until_ns = self._clock_ns() + ADIS_BUSY_NS["hardware_reset"]

    def tick(self) -> bool:
        """Produce one output sample from the present inputs; False if the chip produces none.

        Call at each data-ready instant (period 1 / output_rate_hz). Latches gyro, accel,
        temperature, delta angle/velocity and TIME_STAMP, and advances DATA_CNTR.
        """
        if self.busy:
            return False
        f_pre_hz = self.pre_decimation_rate_hz
        if f_pre_hz <= 0.0:
            return False
        n_pre = self.dec_rate + 1
        period_s = n_pre / f_pre_hz
        regs = self._regs
        bias32 = [self._bias32(i) for i in range(6)]
        rate_dps = [
            w / DEG + bias32[i] / _GYRO_LSB32_PER_DPS
            for i, w in enumerate(self._omega_s_rad_s.tolist())
        ]
        accl_g = [
            f / G0_M_S2 + bias32[3 + i] / _ACCL_LSB32_PER_G
            for i, f in enumerate(self._f_s_m_s2.tolist())
        ]
        accl_m_s2 = [a * G0_M_S2 for a in accl_g]
        # *_LOW carry resolution only once filtering or decimation averages samples together.
        high_res = n_pre > 1 or self.filter_bartlett_b > 0
        prev_rate = self._prev_rate_dps if self._prev_rate_dps is not None else rate_dps
        prev_accl = self._prev_accl_m_s2 if self._prev_accl_m_s2 is not None else accl_m_s2
        for axis in range(3):
            self._latch(_W_GYRO_LOW[axis], rate_dps[axis] * _GYRO_LSB32_PER_DPS, high_res)
            self._latch(_W_ACCL_LOW[axis], accl_g[axis] * _ACCL_LSB32_PER_G, high_res)
            # Trapezoidal sum over the D+1 samples, inputs taken as linear between ticks.
            dtheta_deg = 0.5 * (prev_rate[axis] + rate_dps[axis]) * period_s
            dv_m_s = 0.5 * (prev_accl[axis] + accl_m_s2[axis]) * period_s
            self._latch(_W_DELTANG_LOW[axis], dtheta_deg * _DELTANG_LSB32_PER_DEG, True)
            self._latch(_W_DELTVEL_LOW[axis], dv_m_s * _DELTVEL_LSB32_PER_M_S, True)
        self._prev_rate_dps = rate_dps
        self._prev_accl_m_s2 = accl_m_s2
        temp_lsb = _saturate(_round_half_up(self.temp_c * ADIS_TEMP_LSB_PER_C), 16)
        regs[_W_TEMP] = temp_lsb & 0xFFFF
        stamp = _round_half_up(max(self.sync_age_s, 0.0) / ADIS_TIME_STAMP_S_PER_LSB)
        regs[_W_TIME_STAMP] = min(stamp, 0xFFFF)
        self._null_accumulate(
            [r * _GYRO_LSB32_PER_DPS for r in rate_dps] + [a * _ACCL_LSB32_PER_G for a in accl_g],
            n_pre,
        )
        faults = self.faults
        if not faults.stuck_counter:
            regs[_W_DATA_CNTR] = (regs[_W_DATA_CNTR] + 1 + faults.counter_jump) & 0xFFFF
            faults.counter_jump = 0
        regs[_W_DIAG] |= faults.diag_conditions & _DIAG_DEFINED
        return True

    # ---- SPI ------------------------------------------------------------------------------------

    def transfer(self, tx: bytes) -> bytes:
        """One CS assertion: clock ``tx`` in as 16-bit frames, return what DOUT carried."""
        data = bytes(tx)
        self.faults._check_spi_error(_ADIS_NAME)
        fill = self.faults._dead_fill(_ADIS_NAME)
        if fill is not None:
            return bytes([fill]) * len(data)
        if self.busy:
            return bytes(len(data))
        out = bytearray()
        burst: list[int] | None = None
        burst_pos = 0
        for k in range(len(data) // 2):
            din = (data[2 * k] << 8) | data[2 * k + 1]
            if burst is not None:
                # Inside a burst DIN is ignored; past the 10 words DOUT is unspecified: 0x0000.
                out += self._emit_burst_word(burst, burst_pos).to_bytes(2, "big")
                burst_pos += 1
                continue
            out += self._reply.to_bytes(2, "big")
            # Unspecified: DOUT in the frame after a write is 0x0000.
            self._reply = 0
            addr = (din >> 8) & 0x7F
            if din & 0x8000:
                self._write_byte(addr, din & 0xFF)
                if self._busy_until_ns is not None:
                    # The command has started; the SPI stops answering mid-transaction.
                    out += bytes(len(data) - len(out))
                    return bytes(out)
            elif (addr >> 1) == _W_GLOB_CMD:
                burst = self._burst_snapshot()
                burst_pos = 0
            else:
                self._reply = self._read_word(addr >> 1)
        if len(data) % 2:
            # Half a frame: the first byte of the outgoing word leaves, the command is lost.
            if burst is None:
                word = self._reply
            else:
                word = burst[burst_pos] if burst_pos < len(burst) else 0
            out.append(word >> 8)
            self._reply = 0
            self._regs[_W_DIAG] |= ADIS_DIAG_SPI_ERROR
        return bytes(out)

    # ---- internals ------------------------------------------------------------------------------

    def _restore_registers(self) -> None:
        """Reset/power-on state: defaults, flash-backed registers from flash, pipeline empty."""
        regs = [0] * _N_ADIS_WORDS
        for reg in ADIS16470_REGISTERS:
            regs[reg.addr >> 1] = reg.default
        for w, value in self._flash.items():
            regs[w] = value
        regs[_W_FLSHCNT_LOW] = self._flash_count & 0xFFFF
        regs[_W_FLSHCNT_HIGH] = (self._flash_count >> 16) & 0xFFFF
        self._regs = regs
        self._reply = 0
        self._prev_rate_dps = None
        self._prev_accl_m_s2 = None
        self._null_reset()

    def _latch(self, low_word: int, value_lsb32: float, high_res: bool) -> None:
        """Store a 32-bit quantity (in OUT:LOW LSB) into its *_LOW / *_OUT register pair."""
        if high_res:
            v = _saturate(_round_half_up(value_lsb32), 32)
            self._regs[low_word] = v & 0xFFFF
            self._regs[low_word + 1] = (v >> 16) & 0xFFFF
        else:
            v16 = _saturate(_round_half_up(value_lsb32 / 65536.0), 16)
            self._regs[low_word] = 0
            self._regs[low_word + 1] = v16 & 0xFFFF

    def _bias32(self, channel: int) -> int:
        w = _W_BIAS_LOW[channel]
        v = (self._regs[w + 1] << 16) | self._regs[w]
        return v - (1 << 32) if v & 0x8000_0000 else v

    def _set_bias32(self, channel: int, value: int) -> None:
        v = _saturate(value, 32) & 0xFFFF_FFFF
        w = _W_BIAS_LOW[channel]
        self._regs[w] = v & 0xFFFF
        self._regs[w + 1] = v >> 16

    def _read_word(self, word: int) -> int:
        reg = _ADIS_BY_WORD.get(word)
        if reg is None or reg.access == "w":
            return 0  # unspecified: reserved and write-only addresses read 0x0000
        if word == _W_DIAG:
            value = self._regs[_W_DIAG]
            self._regs[_W_DIAG] = 0
            return value
        if word == _W_PROD_ID and self.faults.prod_id is not None:
            return self.faults.prod_id & 0xFFFF
        return self._regs[word]

    def _write_byte(self, addr: int, value: int) -> None:
        word = addr >> 1
        reg = _ADIS_BY_WORD.get(word)
        if reg is None or reg.access == "r":
            return
        if word == _W_GLOB_CMD:
            if not addr & 1:  # commands fire on the low-byte write; the high byte is unused
                self._global_command(value)
            return
        shift = 8 if addr & 1 else 0
        old = self._regs[word]
        self._regs[word] = (old & ~(0xFF << shift) & 0xFFFF) | (value << shift)
        if word == _W_NULL_CNFG and (old ^ self._regs[word]) & 0x000F:
            self._null_reset()  # a new time base starts a new average

    def _global_command(self, bits: int) -> None:
        """Run GLOB_CMD functions. Unspecified: several bits run in ascending bit order."""
        if bits & _GLOB_SOFTWARE_RESET:
            self._restore_registers()
            busy_ns = ADIS_BUSY_NS["software_reset"]
        else:
            busy_ns = 0
            if bits & _GLOB_BIAS_UPDATE:
                self._null_apply()
                busy_ns += ADIS_BUSY_NS["bias_update"]
            if bits & _GLOB_FACTORY_RESTORE:
                for w in (_W_MSC_CTRL, _W_DEC_RATE, _W_FILT_CTRL):
                    self._regs[w] = _ADIS_BY_WORD[w].default
                for channel in range(6):
                    self._set_bias32(channel, 0)
                busy_ns += ADIS_BUSY_NS["factory_restore"]
            if bits & _GLOB_SELF_TEST:
                if self.faults.self_test_fail:
                    self._regs[_W_DIAG] |= ADIS_DIAG_SENSOR_FAILURE
                busy_ns += ADIS_BUSY_NS["self_test"]
            if bits & _GLOB_FLASH_UPDATE:
                if self.faults.flash_fail:
                    self._regs[_W_DIAG] |= ADIS_DIAG_FLASH_UPDATE_FAILURE
                else:
                    self._flash = {w: self._regs[w] for w in _W_FLASH_BACKED}
                    self._flash_count = (self._flash_count + 1) & 0xFFFF_FFFF
                    self._regs[_W_FLSHCNT_LOW] = self._flash_count & 0xFFFF
                    self._regs[_W_FLSHCNT_HIGH] = self._flash_count >> 16
                busy_ns += ADIS_BUSY_NS["flash_update"]
            if bits & _GLOB_FLASH_TEST:
                if self.faults.flash_fail:
                    self._regs[_W_DIAG] |= ADIS_DIAG_MEMORY_FAILURE
                busy_ns += ADIS_BUSY_NS["flash_test"]
        if busy_ns > 0:
            self._busy_until_ns = self._clock_ns() + busy_ns

    def _burst_snapshot(self) -> list[int]:
        """The 10 burst words (DS-A p.14), latched when the 0x6800 command completes."""
        regs = self._regs
        words = [regs[_W_DIAG]]
        words += [regs[w + 1] for w in _W_GYRO_LOW]
        words += [regs[w + 1] for w in _W_ACCL_LOW]
        words.append(regs[_W_TEMP])
        scaled = self.sync_mode == ADIS_SYNC_SCALED
        words.append(regs[_W_TIME_STAMP] if scaled else regs[_W_DATA_CNTR])
        words.append(sum((w >> 8) + (w & 0xFF) for w in words) & 0xFFFF)
        return words

    def _emit_burst_word(self, burst: list[int], pos: int) -> int:
        """The burst word clocked out at ``pos``, with the side effects of clocking it out."""
        if pos >= len(burst):
            return 0
        word = burst[pos]
        if pos == 0:
            self._regs[_W_DIAG] = 0  # the burst's DIAG_STAT word is a read of DIAG_STAT
        elif pos == ADIS_BURST_WORDS - 1 and self.faults.corrupt_checksum > 0:
            self.faults.corrupt_checksum -= 1
            word ^= 0x0100
        return word

    # Continuous bias estimator (NULL_CNFG): 64 block means of 2^TBC samples each (tA = 64 tB).

    def _null_reset(self) -> None:
        self._null_blocks.clear()
        self._null_sum = [0.0] * 6
        self._null_count = 0

    def _null_accumulate(self, values_lsb32: list[float], n_samples: int) -> None:
        block = 1 << min(self._regs[_W_NULL_CNFG] & 0xF, ADIS_NULL_TBC_MAX)
        while n_samples > 0:
            take = min(n_samples, block - self._null_count)
            self._null_sum = [
                s + v * take for s, v in zip(self._null_sum, values_lsb32, strict=True)
            ]
            self._null_count += take
            n_samples -= take
            if self._null_count == block:
                self._null_blocks.append([s / block for s in self._null_sum])
                self._null_sum = [0.0] * 6
                self._null_count = 0
                whole = n_samples // block  # further blocks of the same constant input
                for _ in range(min(whole, ADIS_NULL_BLOCKS)):
                    self._null_blocks.append(list(values_lsb32))
                n_samples -= whole * block

    def _null_apply(self) -> None:
        """GLOB_CMD bit 0: subtract the estimated bias from the enabled BIAS registers."""
        if not self._null_blocks:
            return
        enable = self._regs[_W_NULL_CNFG] >> 8
        n = len(self._null_blocks)
        for channel in range(6):
            if enable & (1 << channel):
                mean = sum(b[channel] for b in self._null_blocks) / n
                self._set_bias32(channel, self._bias32(channel) - _round_half_up(mean))
        self._null_reset()
