"""Byte-exact SPI model of the PNI RM3100 magnetometer: register map, constants, gain and
timing helpers, and ``Rm3100Model``.

Physical input: flux density in the chip's axes (frame ``s``), µT. Conversion times and
continuous-mode intervals are in ns on the injected clock.
"""

from __future__ import annotations

import itertools
import time
from collections import deque
from collections.abc import Sequence
from typing import Final, Literal, NamedTuple

import numpy as np

from sinsd.hw.emulated._common import ClockNs, _round_half_up, _vector3
from sinsd.hw.emulated.faults import Rm3100Faults

# =================================================================================================
# RM3100: register map (UM-r03 Table 5-1).
# =================================================================================================


class Rm3100Register(NamedTuple):
    """One 8-bit RM3100 register: name, address, access, reset value."""

    name: str
    addr: int
    access: Literal["r", "rw"]
    default: int


def _rm_alarm_registers() -> tuple[Rm3100Register, ...]:
    regs: list[Rm3100Register] = []
    addr = 0x0C
    for axis in "XYZ":  # ALLx (3 bytes) then AULx (3 bytes), r03 only
        for kind in ("ALL", "AUL"):
            for byte in (2, 1, 0):
                regs.append(Rm3100Register(f"{kind}{axis}{byte}", addr, "rw", 0x00))
                addr += 1
    for axis in "XYZ":  # ADLx, 2 bytes each
        for byte in (1, 0):
            regs.append(Rm3100Register(f"ADL{axis}{byte}", addr, "rw", 0x00))
            addr += 1
    return tuple(regs)


RM3100_REGISTERS: Final[tuple[Rm3100Register, ...]] = (
    Rm3100Register("POLL", 0x00, "rw", 0x00),
    Rm3100Register("CMM", 0x01, "rw", 0x00),
    Rm3100Register("CCX1", 0x04, "rw", 0x00),
    Rm3100Register("CCX0", 0x05, "rw", 0xC8),
    Rm3100Register("CCY1", 0x06, "rw", 0x00),
    Rm3100Register("CCY0", 0x07, "rw", 0xC8),
    Rm3100Register("CCZ1", 0x08, "rw", 0x00),
    Rm3100Register("CCZ0", 0x09, "rw", 0xC8),
    Rm3100Register("NOS", 0x0A, "rw", 0x01),  # undocumented in r03; stored only
    Rm3100Register("TMRC", 0x0B, "rw", 0x96),
    *_rm_alarm_registers(),  # 0x0C..0x23, stored only (alarm logic is r03-only, not modelled)
    Rm3100Register("MX2", 0x24, "r", 0x00),
    Rm3100Register("MX1", 0x25, "r", 0x00),
    Rm3100Register("MX0", 0x26, "r", 0x00),
    Rm3100Register("MY2", 0x27, "r", 0x00),
    Rm3100Register("MY1", 0x28, "r", 0x00),
    Rm3100Register("MY0", 0x29, "r", 0x00),
    Rm3100Register("MZ2", 0x2A, "r", 0x00),
    Rm3100Register("MZ1", 0x2B, "r", 0x00),
    Rm3100Register("MZ0", 0x2C, "r", 0x00),
    Rm3100Register("BIST", 0x33, "rw", 0x00),
    Rm3100Register("STATUS", 0x34, "r", 0x00),
    Rm3100Register("HSHAKE", 0x35, "rw", 0x1B),
    Rm3100Register("REVID", 0x36, "r", 0x22),
)
"""RM3100 register map. Undefined addresses read 0x00; writing one sets HSHAKE.NACK0."""

RM3100_ADDR: Final[dict[str, int]] = {r.name: r.addr for r in RM3100_REGISTERS}
_RM_BY_ADDR: Final[dict[int, Rm3100Register]] = {r.addr: r for r in RM3100_REGISTERS}

_RM_POLL: Final = RM3100_ADDR["POLL"]
_RM_CMM: Final = RM3100_ADDR["CMM"]
_RM_CC_MSB: Final = (RM3100_ADDR["CCX1"], RM3100_ADDR["CCY1"], RM3100_ADDR["CCZ1"])
_RM_TMRC: Final = RM3100_ADDR["TMRC"]
_RM_MEAS_FIRST: Final = RM3100_ADDR["MX2"]
_RM_MEAS_LAST: Final = RM3100_ADDR["MZ0"]
_RM_BIST: Final = RM3100_ADDR["BIST"]
_RM_STATUS: Final = RM3100_ADDR["STATUS"]
_RM_HSHAKE: Final = RM3100_ADDR["HSHAKE"]
_RM_REVID: Final = RM3100_ADDR["REVID"]

_RM_READ: Final = 0x80
_RM_STATUS_DRDY: Final = 0x80
_RM_AXIS_BITS: Final = (1 << 4, 1 << 5, 1 << 6)  # PMX/PMY/PMZ in POLL, CMX/CMY/CMZ in CMM
_RM_CMM_START: Final = 1 << 0
_RM_CMM_ALARM: Final = 1 << 1
_RM_CMM_DRDM_SHIFT: Final = 2
_RM_DRDM_EACH_AXIS: Final = 0b01
_RM_BIST_STE: Final = 1 << 7
_RM_BIST_OK: Final = (1 << 4, 1 << 5, 1 << 6)  # XOK/YOK/ZOK
_RM_BIST_WRITABLE: Final = 0x8F
_RM_HSHAKE_DRC0: Final = 1 << 0
_RM_HSHAKE_DRC1: Final = 1 << 1
_RM_HSHAKE_FIXED_ONE: Final = 1 << 3
RM3100_NACK0: Final = 1 << 4  # write to an undefined register
RM3100_NACK1: Final = 1 << 5  # POLL during CMM, or CMM during a POLL measurement
RM3100_NACK2: Final = 1 << 6  # measurement registers read while DRDY = 0
_RM_NACK_ALL: Final = RM3100_NACK0 | RM3100_NACK1 | RM3100_NACK2

# Chip constants (UM-r03 Table 3-1, Table 5-4, §5.6.1; PNI FAQ).
RM3100_REVID: Final = 0x22
RM3100_LR_OSC_HZ: Final = 180_000.0
RM3100_AXIS_OVERHEAD_NS: Final = 50_000
"""Per-axis conversion overhead on top of 2·CC LR cycles (fits 0.63/1.18/2.27 ms per axis)."""
RM3100_GAIN_TABLE: Final[tuple[tuple[int, float], ...]] = (
    (0, 0.0),
    (50, 20.0),
    (100, 38.0),
    (200, 75.0),
    (300, 113.0),
    (400, 150.0),
)
"""(cycle count, gain in LSB/µT); piecewise-linear between, 0.375·CC above the last point."""
RM3100_TMRC_INTERVAL_NS: Final[dict[int, int]] = {
    0x92: 1_700_000,
    0x93: 3_000_000,
    0x94: 7_000_000,
    0x95: 13_000_000,
    0x96: 27_000_000,
    0x97: 55_000_000,
    0x98: 110_000_000,
    0x99: 220_000_000,
    0x9A: 440_000_000,
    0x9B: 800_000_000,
    0x9C: 1_600_000_000,
    0x9D: 3_300_000_000,
    0x9E: 6_700_000_000,
    0x9F: 13_000_000_000,
}
"""Continuous-mode interval per TMRC value (UM-r03 Table 5-4)."""
RM3100_BIST_TIMEOUT_NS: Final = {0b01: 30_000, 0b10: 60_000, 0b11: 120_000}  # BW field
RM3100_BIST_PERIODS: Final = {0b01: 1, 0b10: 2, 0b11: 4}  # BP field, LR periods counted
_RM3100_COUNTS_MIN: Final = -(1 << 23)
_RM3100_COUNTS_MAX: Final = (1 << 23) - 1
_RM_NAME: Final = "emulated RM3100"


def rm3100_gain_lsb_per_uT(cycle_count: int) -> float:
    """RM3100 gain in counts per µT at a cycle count, from the manual's table."""
    if cycle_count < 0:
        raise ValueError(f"RM3100 cycle count must be >= 0, got {cycle_count}")
    for (cc0, g0), (cc1, g1) in itertools.pairwise(RM3100_GAIN_TABLE):
        if cycle_count <= cc1:
            return g0 + (g1 - g0) * (cycle_count - cc0) / (cc1 - cc0)
    cc_last, g_last = RM3100_GAIN_TABLE[-1]
    return g_last / cc_last * cycle_count


def rm3100_axis_time_ns(cycle_count: int) -> int:
    """Duration of one RM3100 single-axis conversion at a cycle count, ns."""
    return round(2 * cycle_count / RM3100_LR_OSC_HZ * 1e9) + RM3100_AXIS_OVERHEAD_NS


# =================================================================================================
# RM3100 model
# =================================================================================================


class _Conversion(NamedTuple):
    """One scheduled completion: an axis conversion, or the end of a self test (axis = -1)."""

    t_ns: int
    axis: int
    cycle_count: int
    sets_drdy: bool
    ends_cycle: bool


_MODE_IDLE: Final = 0
_MODE_POLL: Final = 1
_MODE_CMM: Final = 2
_MODE_BIST: Final = 3


class Rm3100Model:
    """PNI RM3100 magnetometer as an SPI device (mode 0/3, command byte then data bytes).

    Physical input: ``field_s_uT``, flux density in the chip's axes, µT. A conversion samples
    the field when the model first notices it has completed (any call at or after its
    completion time: transfer, drdy, next_ready_ns, update).
    """

    def __init__(self, clock_ns: ClockNs | None = None) -> None:
        self._clock_ns: ClockNs = clock_ns if clock_ns is not None else time.monotonic_ns
        self.faults = Rm3100Faults()
        self._field_s_uT = np.array([20.0, 0.0, -45.0])
        self._regs = bytearray(128)
        self._drdy = False
        self._mode = _MODE_IDLE
        self._pending: deque[_Conversion] = deque()
        self._next_cycle_ns: int | None = None
        self._bist_axes = 0
        self.power_cycle()

    @property
    def field_s_uT(self) -> np.ndarray:
        """Magnetic flux density in chip axes, µT (the array itself; in-place edits work)."""
        return self._field_s_uT

    @field_s_uT.setter
    def field_s_uT(self, value: Sequence[float] | np.ndarray) -> None:
        self._field_s_uT[:] = _vector3(value, "field_s_uT")

    def power_cycle(self) -> None:
        """Power-on state: reset values, idle, DRDY low."""
        self._regs = bytearray(128)
        for reg in RM3100_REGISTERS:
            self._regs[reg.addr] = reg.default
        self._drdy = False
        self._stop()

    @property
    def drdy(self) -> bool:
        """DRDY pin level (= STATUS bit 7) at the current clock time."""
        self.update()
        return self._drdy

    def next_ready_ns(self) -> int | None:
        """Clock time of the next DRDY-setting completion, or None if nothing is scheduled."""
        self.update()
        for conv in self._pending:
            if conv.sets_drdy:
                return conv.t_ns
        if self._mode == _MODE_CMM and self._next_cycle_ns is not None:
            plan = self._plan(self._next_cycle_ns, self._cmm_axes(), self._cmm_each_axis())
            for conv in plan:
                if conv.sets_drdy:
                    return conv.t_ns
        return None

    def cycle_count(self, axis: int) -> int:
        """Cycle count register of axis 0/1/2 (x/y/z)."""
        msb = _RM_CC_MSB[axis]
        return (self._regs[msb] << 8) | self._regs[msb + 1]

    @property
    def cmm_period_ns(self) -> int:
        """Continuous-mode sample period: the TMRC interval, but no shorter than a conversion."""
        tmrc = self._regs[_RM_TMRC]
        # Unspecified: values outside 0x92..0x9F use the nearest interval in the table.
        interval = RM3100_TMRC_INTERVAL_NS[0x90 | min(max(tmrc & 0x0F, 0x2), 0xF)]
        conversion = sum(rm3100_axis_time_ns(self.cycle_count(a)) for a in self._cmm_axes())
        return max(interval, conversion)

    def update(self) -> None:
        """Bring the model up to the clock: complete every conversion that is due."""
        self._advance(self._clock_ns())

    # ---- SPI ------------------------------------------------------------------------------------

    def transfer(self, tx: bytes) -> bytes:
        """One SSN assertion: command byte (bit 7 = read) then data, auto-incrementing."""
        data = bytes(tx)
        self.faults._check_spi_error(_RM_NAME)
        fill = self.faults._dead_fill(_RM_NAME)
        if fill is not None:
            return bytes([fill]) * len(data)
        if not data:
            return b""
        now = self._clock_ns()
        self._advance(now)
        out = bytearray([self._status()])  # shifted out while the command byte comes in
        command = data[0]
        addr = command & 0x7F
        hshake = self._regs[_RM_HSHAKE]
        if command & _RM_READ:
            n = len(data) - 1
            if n > 0 and _RM_MEAS_FIRST <= addr <= _RM_MEAS_LAST:
                if not self._drdy:
                    self._regs[_RM_HSHAKE] |= RM3100_NACK2
                if hshake & _RM_HSHAKE_DRC1:
                    self._drdy = False  # cleared as the first data byte goes out
            for i in range(n):
                out.append(self._read_register(addr + i))
        else:
            if hshake & _RM_HSHAKE_DRC0:
                self._drdy = False  # cleared while the address byte of a write comes in
            for i, value in enumerate(data[1:]):
                self._write_register(addr + i, value, now)
        return bytes(out)

    # ---- internals ------------------------------------------------------------------------------

    def _status(self) -> int:
        return _RM_STATUS_DRDY if self._drdy else 0x00  # bits 6..0 indeterminate: read as 0

    def _stop(self) -> None:
        self._mode = _MODE_IDLE
        self._pending.clear()
        self._next_cycle_ns = None

    def _cmm_axes(self) -> list[int]:
        cmm = self._regs[_RM_CMM]
        return [a for a in range(3) if cmm & _RM_AXIS_BITS[a]]

    def _cmm_each_axis(self) -> bool:
        drdm = (self._regs[_RM_CMM] >> _RM_CMM_DRDM_SHIFT) & 0x3
        # r03 and later manuals disagree on DRDM; 00, 10 and 11 all mean "after the sequence".
        return drdm == _RM_DRDM_EACH_AXIS

    def _plan(self, start_ns: int, axes: list[int], each_axis: bool) -> list[_Conversion]:
        """Conversions of one measurement sequence (x, then y, then z) starting at start_ns."""
        plan: list[_Conversion] = []
        t = start_ns
        for i, axis in enumerate(axes):
            cc = self.cycle_count(axis)
            t += rm3100_axis_time_ns(cc)
            last = i == len(axes) - 1
            plan.append(_Conversion(t, axis, cc, each_axis or last, last))
        return plan

    def _advance(self, now_ns: int) -> None:
        while True:
            if self._pending:
                conv = self._pending[0]
                if conv.t_ns > now_ns:
                    return
                self._pending.popleft()
                self._complete(conv)
                continue
            if self._mode == _MODE_CMM and self._next_cycle_ns is not None:
                if self._next_cycle_ns > now_ns:
                    return
                period = self.cmm_period_ns
                behind = (now_ns - self._next_cycle_ns) // period
                if behind >= 2:
                    # Only the newest sequences can still matter; skip the others in one step.
                    self._next_cycle_ns += (behind - 1) * period
                start = self._next_cycle_ns
                self._pending.extend(self._plan(start, self._cmm_axes(), self._cmm_each_axis()))
                self._next_cycle_ns = start + period
                continue
            return

    def _complete(self, conv: _Conversion) -> None:
        if conv.axis >= 0:
            gain = rm3100_gain_lsb_per_uT(conv.cycle_count)
            counts = _round_half_up(float(self._field_s_uT[conv.axis]) * gain)
            counts = min(max(counts, _RM3100_COUNTS_MIN), _RM3100_COUNTS_MAX)
            base = _RM_MEAS_FIRST + 3 * conv.axis
            self._regs[base : base + 3] = (counts & 0xFFFFFF).to_bytes(3, "big")
        else:
            self._finish_bist()
        if conv.sets_drdy:
            self._drdy = True
        if conv.ends_cycle and self._mode in (_MODE_POLL, _MODE_BIST):
            # Unspecified: POLL reads back 0 once its single measurement is done.
            self._regs[_RM_POLL] = 0
            self._mode = _MODE_IDLE

    def _bist_axis_passes(self, axis: int) -> bool:
        bist = self._regs[_RM_BIST]
        configured = (bist >> 2) & 0x3 != 0 and bist & 0x3 != 0  # BW and BP 00 are "unused"
        return configured and "xyz"[axis] not in self.faults.bist_fail_axes.lower()

    def _start_bist(self, now_ns: int, axes: list[int]) -> None:
        """Self test of the LR oscillators: BP periods each, or the BW timeout if one fails."""
        bist = self._regs[_RM_BIST]
        timeout_ns = RM3100_BIST_TIMEOUT_NS.get((bist >> 2) & 0x3, RM3100_BIST_TIMEOUT_NS[0b01])
        periods = RM3100_BIST_PERIODS.get(bist & 0x3, 1)
        duration = 0
        for axis in axes:
            if self._bist_axis_passes(axis):
                duration += round(periods / RM3100_LR_OSC_HZ * 1e9)
            else:
                duration += timeout_ns
        self._mode = _MODE_BIST
        self._bist_axes = sum(_RM_AXIS_BITS[a] for a in axes)
        self._pending = deque([_Conversion(now_ns + duration, -1, 0, True, True)])
        self._next_cycle_ns = None

    def _finish_bist(self) -> None:
        ok = 0
        for axis in range(3):
            if self._bist_axes & _RM_AXIS_BITS[axis] and self._bist_axis_passes(axis):
                ok |= _RM_BIST_OK[axis]
        self._regs[_RM_BIST] = (self._regs[_RM_BIST] & _RM_BIST_WRITABLE) | ok

    def _read_register(self, addr: int) -> int:
        reg = _RM_BY_ADDR.get(addr)
        if reg is None:
            return 0x00  # undefined; bytes past the map "have no relevance"
        value = self._regs[addr]
        if addr == _RM_STATUS:
            return self._status()
        if addr == _RM_REVID:
            return (self.faults.prod_id if self.faults.prod_id is not None else value) & 0xFF
        if addr == _RM_BIST and not value & _RM_BIST_STE:
            return value & _RM_BIST_WRITABLE  # XOK/YOK/ZOK are valid only while STE = 1
        if addr == _RM_HSHAKE:
            # Unspecified: NACK flags clear once HSHAKE has been read.
            self._regs[_RM_HSHAKE] &= ~_RM_NACK_ALL & 0xFF
        if addr == _RM_CMM and self._mode == _MODE_CMM:
            self._stop()  # reading CMM ends continuous mode
            self._regs[_RM_CMM] &= ~_RM_CMM_START & 0xFF
        return value

    def _write_register(self, addr: int, value: int, now_ns: int) -> None:
        reg = _RM_BY_ADDR.get(addr)
        if reg is None:
            self._regs[_RM_HSHAKE] |= RM3100_NACK0
            return
        if reg.access == "r":
            return
        if addr == _RM_POLL:
            self._write_poll(value, now_ns)
        elif addr == _RM_CMM:
            self._write_cmm(value, now_ns)
        elif addr == _RM_TMRC:
            self._regs[addr] = value
            if self._mode == _MODE_CMM:
                self._stop()  # writing TMRC ends continuous mode
                self._regs[_RM_CMM] &= ~_RM_CMM_START & 0xFF
        elif addr == _RM_BIST:
            self._regs[addr] = value & _RM_BIST_WRITABLE  # old XOK/YOK/ZOK results are dropped
        elif addr == _RM_HSHAKE:
            keep = self._regs[addr] & _RM_NACK_ALL
            self._regs[addr] = keep | _RM_HSHAKE_FIXED_ONE | (value & 0x03)
        else:
            self._regs[addr] = value  # cycle counts apply from the next sequence

    def _write_poll(self, value: int, now_ns: int) -> None:
        if self._mode == _MODE_CMM:
            self._regs[_RM_HSHAKE] |= RM3100_NACK1
            return
        self._regs[_RM_POLL] = value & 0x70
        axes = [a for a in range(3) if value & _RM_AXIS_BITS[a]]
        if not axes:
            return  # nothing requested; a conversion already running carries on
        if self._regs[_RM_BIST] & _RM_BIST_STE:
            self._start_bist(now_ns, axes)
            return
        # Unspecified: a POLL during a POLL restarts the measurement with the new axes.
        self._mode = _MODE_POLL
        self._pending = deque(self._plan(now_ns, axes, each_axis=False))
        self._next_cycle_ns = None

    def _write_cmm(self, value: int, now_ns: int) -> None:
        if self._mode in (_MODE_POLL, _MODE_BIST):
            self._regs[_RM_HSHAKE] |= RM3100_NACK1
            return
        self._regs[_RM_CMM] = value & ~_RM_CMM_ALARM & 0xFF  # ALARM is set by the chip only
        self._stop()
        if value & _RM_CMM_START and self._cmm_axes():
            self._mode = _MODE_CMM
            self._next_cycle_ns = now_ns  # the first sequence starts at once
