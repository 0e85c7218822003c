"""Drivers against the emulated chips, data-sheet byte sequences and faked host bindings.

Everything runs on a fake CLOCK_MONOTONIC: the drivers get a ``sleep`` that advances it
and the chip models read it, so no test waits for real.
"""

from __future__ import annotations

import contextlib
import datetime
import errno
import math
import os
import subprocess
import sys
import time
from collections import deque
from pathlib import Path
from typing import ClassVar

import numpy as np
import pytest

from sinsd.conventions import DEG, G0_M_S2
from sinsd.hw import adis16470, rm3100
from sinsd.hw.adis16470 import Adis16470, DiagStat
from sinsd.hw.bus import (
    BusError,
    ChipFaultError,
    ChipNotFoundError,
    DataReady,
    DataReadyTimeoutError,
    DeviceUnavailableError,
    Edge,
    GpiodDataReady,
    HardwareError,
    SpiBus,
    SpiBusWithSpeed,
    SpidevBus,
    WrongChipError,
)
from sinsd.hw.emulated import SPI_ERROR_ALWAYS, Adis16470Model, Rm3100Model
from sinsd.hw.rm3100 import Rm3100
from sinsd.samples import ImuSample, MagSample

GYRO_LSB_RAD_S = 0.1 * DEG  # data sheet: 0.1 °/s per 16-bit LSB
ACCEL_LSB_M_S2 = 1.25e-3 * G0_M_S2  # 1.25 mg per 16-bit LSB
NS = 1_000_000_000


# --- the simulated world: clock, recording buses, data-ready lines ------------------------------


class FakeClock:
    """CLOCK_MONOTONIC stand-in; ``sleep`` advances it."""

    def __init__(self, t_ns: int = 5 * NS) -> None:
        self.t_ns = t_ns

    def __call__(self) -> int:
        return self.t_ns

    def sleep(self, seconds: float) -> None:
        assert seconds >= 0, f"negative sleep {seconds}"
        self.t_ns += round(seconds * NS)


class RecordingBus:
    """Passes transfers to a model and keeps every TX."""

    def __init__(self, model: SpiBus) -> None:
        self.model = model
        self.tx: list[bytes] = []

    def transfer(self, tx: bytes) -> bytes:
        self.tx.append(bytes(tx))
        return self.model.transfer(tx)


class SpeedBus(RecordingBus):
    """A bus with per-transaction clock caps, recording the speed of each transfer."""

    def __init__(self, model: SpiBus) -> None:
        super().__init__(model)
        self.speeds: list[int | None] = []

    def transfer(self, tx: bytes) -> bytes:
        self.speeds.append(None)
        return super().transfer(tx)

    def transfer_at(self, tx: bytes, speed_hz: int) -> bytes:
        self.speeds.append(speed_hz)
        return super().transfer(tx)


class FixedReplyBus:
    """Answers every transfer with prepared bytes (padded with zeros)."""

    def __init__(self, reply: bytes) -> None:
        self.reply = reply

    def transfer(self, tx: bytes) -> bytes:
        return (self.reply + bytes(len(tx)))[: len(tx)]


class FakeDrdy:
    """A data-ready line with a real pollable fd; ``schedule`` yields edge times.

    ``schedule()`` returns the next edge time (ns) or None; ``on_edge`` runs as the edge
    happens (e.g. the chip model's tick). Edges are emitted as the fake clock passes them;
    ``wait`` advances the clock to the next edge or by the whole timeout.
    """

    def __init__(self, clock: FakeClock, schedule, on_edge=None) -> None:
        self.clock = clock
        self.schedule = schedule
        self.on_edge = on_edge
        self.pending: deque[Edge] = deque()
        self.seq = 0
        self.emitted_seq = 0
        self.drop_next = 0
        self.held = False
        """Edges (and the chip's samples) fall due but are not produced: a world behind."""
        self._r, self._w = os.pipe()
        os.set_blocking(self._r, False)
        self.closed = False

    def _catch_up(self) -> None:
        if self.held:
            return
        for _ in range(100_000):
            t = self.schedule()
            if t is None or t > self.clock.t_ns:
                return
            self.seq += 1
            if self.on_edge is not None:
                self.on_edge(t)
            if self.drop_next:
                self.drop_next -= 1
                continue
            self.pending.append(Edge(t, self.seq, self.seq - self.emitted_seq - 1))
            self.emitted_seq = self.seq
            os.write(self._w, b"x")

    def fileno(self) -> int:
        return self._r

    def read_events(self) -> list[Edge]:
        self._catch_up()
        out = list(self.pending)
        self.pending.clear()
        with contextlib.suppress(BlockingIOError):
            os.read(self._r, 65536)
        return out

    def wait(self, timeout_s: float) -> bool:
        self._catch_up()
        if self.pending:
            return True
        t = self.schedule()
        end = self.clock.t_ns + round(timeout_s * NS)
        if t is not None and t <= end:
            self.clock.t_ns = max(self.clock.t_ns, t)
            self._catch_up()
            return bool(self.pending)
        self.clock.t_ns = end
        return False

    def glitch(self, t_ns: int) -> None:
        """A spurious edge at ``t_ns`` (noise on the line): no sample goes with it."""
        self.seq += 1
        self.pending.append(Edge(t_ns, self.seq, self.seq - self.emitted_seq - 1))
        self.emitted_seq = self.seq
        os.write(self._w, b"x")

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            os.close(self._r)
            os.close(self._w)


class AdisWorld:
    """An ADIS16470 model ticked at its output rate on the fake clock, with its DR line."""

    def __init__(self, clock: FakeClock, model: Adis16470Model) -> None:
        self.clock = clock
        self.model = model
        self.next_ns = clock.t_ns + self.period_ns()
        self.drdy = FakeDrdy(clock, self._next, self._tick)

    def period_ns(self) -> int:
        return round(NS / self.model.output_rate_hz)

    def _next(self) -> int:
        return self.next_ns

    def _tick(self, t_ns: int) -> None:
        self.model.tick()
        self.next_ns = t_ns + self.period_ns()


class BurstHook:
    """The chip model's bus that, once ``armed``, calls ``action`` just before the next
    burst read goes out (``after``: just after the model answered it), then no more."""

    def __init__(self, model: Adis16470Model, action, after: bool = False) -> None:
        self.model, self.action, self.after, self.armed = model, action, after, False

    def transfer(self, tx: bytes) -> bytes:
        hook = self.armed and tx[:2] == b"\x68\x00"
        if hook:
            self.armed = False
            if not self.after:
                self.action()
        rx = self.model.transfer(tx)
        if hook and self.after:
            self.action()
        return rx


def adis_on_world(model: Adis16470Model, clock: FakeClock) -> tuple[Adis16470, AdisWorld]:
    """A probed driver at 1000 Hz on the model ticked by its world, with its DR line."""
    dev = Adis16470(model, sleep=clock.sleep, clock_ns=clock)
    dev.probe()
    world = AdisWorld(clock, model)
    dev.drdy = world.drdy
    dev.configure(1000.0)
    return dev, world


def assert_own_edges(dev: Adis16470, world: AdisWorld, n: int = 5, late_ns: int = 0) -> None:
    """The next ``n`` samples each come stamped with their own edge, none missed
    (``late_ns``: each read ``late_ns`` after its edge, else as soon as it comes)."""
    for _ in range(n):
        expected = world.next_ns
        if late_ns:
            world.clock.t_ns = expected + late_ns
        s = dev.read_next(0.01)
        assert s is not None and s.missed == 0 and s.t_ns == expected


def never() -> None:
    return None


@pytest.fixture
def clock() -> FakeClock:
    return FakeClock()


@pytest.fixture
def imu_model(clock: FakeClock) -> Adis16470Model:
    return Adis16470Model(clock_ns=clock)


@pytest.fixture
def imu(imu_model: Adis16470Model, clock: FakeClock) -> Adis16470:
    dev = Adis16470(imu_model, sleep=clock.sleep, clock_ns=clock)
    dev.probe()
    return dev


@pytest.fixture
def mag_model(clock: FakeClock) -> Rm3100Model:
    return Rm3100Model(clock_ns=clock)


@pytest.fixture
def mag(mag_model: Rm3100Model, clock: FakeClock) -> Rm3100:
    dev = Rm3100(mag_model, sleep=clock.sleep, clock_ns=clock)
    dev.probe()
    return dev


def words(txs: list[bytes]) -> list[int]:
    return [int.from_bytes(tx, "big") for tx in txs if len(tx) == 2]


def burst_reply(ws: list[int], checksum: int | None = None) -> bytes:
    """DOUT of a burst transaction: the command frame, nine words and the checksum."""
    body = b"".join(w.to_bytes(2, "big") for w in ws)
    if checksum is None:
        checksum = sum(body)
    return bytes(2) + body + checksum.to_bytes(2, "big")


# --- protocols ----------------------------------------------------------------------------------


def test_models_and_fakes_satisfy_the_protocols(clock: FakeClock) -> None:
    assert isinstance(Adis16470Model(clock_ns=clock), SpiBus)
    assert isinstance(Rm3100Model(clock_ns=clock), SpiBus)
    assert not isinstance(Adis16470Model(clock_ns=clock), SpiBusWithSpeed)
    line = FakeDrdy(clock, never)
    assert isinstance(line, DataReady)
    line.close()


def test_bus_module_imports_without_the_host_bindings() -> None:
    code = (
        "import sys, sinsd.hw.bus, sinsd.hw.adis16470, sinsd.hw.rm3100\n"
        "assert 'spidev' not in sys.modules and 'gpiod' not in sys.modules, sys.modules.keys()"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


# --- ADIS16470: probe and identity --------------------------------------------------------------


def test_adis_probe_sequence_and_identity(imu_model: Adis16470Model, clock: FakeClock) -> None:
    bus = RecordingBus(imu_model)
    dev = Adis16470(bus, sleep=clock.sleep, clock_ns=clock)
    t0 = clock.t_ns
    dev.probe()
    ws = words(bus.tx)
    # Software reset is the single frame 0xE880 (kernel), self test a GLOB_CMD bit-2 write.
    assert ws[0] == 0xE880
    assert 0x7200 in ws  # PROD_ID read request
    assert 0xE804 in ws
    assert ws.index(0xE804) > ws.index(0x7200)
    assert clock.t_ns - t0 >= 193_000_000 + 14_000_000  # reset and self-test times waited
    assert not imu_model.busy
    assert dev.product_id() == 0x4056
    assert dev.firmware_revision() == "1.04"
    assert dev.firmware_date() == datetime.date(2017, 6, 21)
    assert dev.serial_number() == imu_model.peek("SERIAL_NUM")
    assert dev.flash_count() == 0
    assert dev.output_rate_hz == 2000.0 and dev.dec_rate == 0 and dev.dr_polarity == "rising"


def test_adis_register_read_is_pipelined_one_word_late(clock: FakeClock) -> None:
    # Data sheet Fig. 28: DIN 0x7200 repeated returns 0x4056 from the second frame on.
    model = Adis16470Model(clock_ns=clock)
    link = adis16470.Adis16470Link(RecordingBus(model))
    assert link.read_regs([0x72, 0x72, 0x72]) == [0x4056, 0x4056, 0x4056]
    assert link.bus.tx == [b"\x72\x00"] * 3 + [b"\x00\x00"]


@pytest.mark.parametrize(
    ("prod_id", "exc", "needle"),
    [
        (0x4057, WrongChipError, "different part"),
        (0x4053, WrongChipError, "ADIS16467"),
        (0x202B, WrongChipError, "shifted by one bit"),
    ],
)
def test_adis_wrong_product_id_names_the_value(
    imu_model: Adis16470Model, clock: FakeClock, prod_id: int, exc: type, needle: str
) -> None:
    imu_model.faults.prod_id = prod_id
    dev = Adis16470(imu_model, sleep=clock.sleep, clock_ns=clock)
    with pytest.raises(exc) as info:
        dev.probe()
    assert not isinstance(info.value, ChipNotFoundError)
    assert f"0x{prod_id:04X}" in str(info.value) and "0x4056" in str(info.value)
    assert needle in str(info.value)
    assert info.value.value == prod_id


@pytest.mark.parametrize(("dead", "value"), [("zeros", "0x0000"), ("ones", "0xFFFF")])
def test_adis_dead_bus_is_chip_not_found(
    imu_model: Adis16470Model, clock: FakeClock, dead: str, value: str
) -> None:
    imu_model.faults.dead = dead
    dev = Adis16470(imu_model, sleep=clock.sleep, clock_ns=clock)
    t0 = clock.t_ns
    with pytest.raises(ChipNotFoundError) as info:
        dev.probe()
    msg = str(info.value)
    assert value in msg and f"all {dead}" in msg and "wiring" in msg
    assert clock.t_ns - t0 < 1 * NS  # the post-reset PROD_ID poll is bounded


def test_adis_self_test_failure(imu_model: Adis16470Model, clock: FakeClock) -> None:
    imu_model.faults.self_test_fail = True
    dev = Adis16470(imu_model, sleep=clock.sleep, clock_ns=clock)
    with pytest.raises(ChipFaultError, match="SENSOR_FAILURE"):
        dev.probe()


def test_adis_spi_failure_during_probe_is_bus_error(
    imu_model: Adis16470Model, clock: FakeClock
) -> None:
    imu_model.faults.spi_error = SPI_ERROR_ALWAYS
    dev = Adis16470(imu_model, sleep=clock.sleep, clock_ns=clock)
    with pytest.raises(BusError, match="software reset") as info:
        dev.probe()
    assert isinstance(info.value.__cause__, OSError)


def test_adis_probe_reads_back_flash_configuration(
    imu_model: Adis16470Model, clock: FakeClock
) -> None:
    dev = Adis16470(imu_model, sleep=clock.sleep, clock_ns=clock)
    dev.probe()
    dev.configure(200.0, filter_size=3, dr_polarity="falling")
    dev.link.write8(adis16470.REG_GLOB_CMD, adis16470.GLOB_CMD_FLASH_UPDATE)
    clock.sleep(0.1)
    fresh = Adis16470(imu_model, sleep=clock.sleep, clock_ns=clock)
    fresh.probe()
    assert (fresh.dec_rate, fresh.filter_size, fresh.dr_polarity) == (9, 3, "falling")
    assert fresh.output_rate_hz == 200.0


# --- ADIS16470: configuration -------------------------------------------------------------------


@pytest.mark.parametrize(
    ("rate_hz", "dec"), [(2000.0, 0), (1000.0, 1), (100.0, 19), (300.0, 6), (1.0, 1999)]
)
def test_adis_configure_rate_sets_dec_rate(
    imu: Adis16470, imu_model: Adis16470Model, rate_hz: float, dec: int
) -> None:
    achieved = imu.configure(rate_hz)
    assert imu_model.peek("DEC_RATE") == dec
    assert achieved == pytest.approx(2000.0 / (dec + 1))
    assert imu.output_rate_hz == achieved == pytest.approx(imu_model.output_rate_hz)


def test_adis_configure_byte_sequences(imu_model: Adis16470Model, clock: FakeClock) -> None:
    bus = RecordingBus(imu_model)
    dev = Adis16470(bus, sleep=clock.sleep, clock_ns=clock)
    dev.probe()
    bus.tx.clear()
    dev.configure(100.0, filter_size=4, dr_polarity="falling")
    ws = words(bus.tx)
    # Data sheet examples: FILT_CTRL = 4 is 0xDC04, 0xDD00; DEC_RATE = 19 is 0xE413, 0xE500.
    i = ws.index(0xDC04)
    assert ws[i + 1] == 0xDD00
    j = ws.index(0xE413)
    assert ws[j + 1] == 0xE500
    # MSC_CTRL default 0x00C1 with bit 0 cleared: 0xE0C0, 0xE100.
    k = ws.index(0xE0C0)
    assert ws[k + 1] == 0xE100
    assert imu_model.filter_bartlett_b == 4
    assert not imu_model.data_ready_active_high
    dev.configure(100.0, dr_polarity="rising")
    assert imu_model.data_ready_active_high and imu_model.filter_bartlett_b == 0


@pytest.mark.parametrize(
    "kwargs",
    [
        {"output_rate_hz": 0.5},
        {"output_rate_hz": 2500.0},
        {"output_rate_hz": math.nan},
        {"output_rate_hz": 100.0, "filter_size": 7},
        {"output_rate_hz": 100.0, "dr_polarity": "high"},
        {"output_rate_hz": 2000.0, "low_words": True},
    ],
)
def test_adis_configure_rejects_bad_settings(imu: Adis16470, kwargs: dict) -> None:
    with pytest.raises(ValueError):
        imu.configure(**kwargs)


def test_adis_configure_detects_writes_that_do_not_stick(
    imu_model: Adis16470Model, clock: FakeClock
) -> None:
    class DropWrites:
        """Loses the data byte of DEC_RATE writes on the wire once armed."""

        armed = False

        def transfer(self, tx: bytes) -> bytes:
            if self.armed and tx[0] & 0x80 and tx[0] & 0x7F == adis16470.REG_DEC_RATE:
                tx = bytes(2)
            return imu_model.transfer(tx)

    bus = DropWrites()
    dev = Adis16470(bus, sleep=clock.sleep, clock_ns=clock)
    dev.probe()
    bus.armed = True
    with pytest.raises(BusError, match="DEC_RATE"):
        dev.configure(100.0)


# --- ADIS16470: burst ---------------------------------------------------------------------------


def test_adis_burst_round_trip_within_one_lsb(imu: Adis16470, imu_model: Adis16470Model) -> None:
    rng = np.random.default_rng(7)
    imu.configure(2000.0)
    for k in range(20):
        omega = rng.uniform(-30.0, 30.0, 3)  # rad/s, inside ±2000 °/s
        f = rng.uniform(-350.0, 350.0, 3)  # m/s², inside ±40 g
        temp = rng.uniform(-20.0, 80.0)
        imu_model.omega_s_rad_s = omega
        imu_model.f_s_m_s2 = f
        imu_model.temp_c = temp
        assert imu_model.tick()
        r = imu.read_burst()
        assert r is not None
        np.testing.assert_allclose(r.omega_s_rad_s, omega, rtol=0, atol=GYRO_LSB_RAD_S)
        np.testing.assert_allclose(r.f_s_m_s2, f, rtol=0, atol=ACCEL_LSB_M_S2)
        assert abs(r.temp_c - temp) <= 0.1
        assert r.diag == DiagStat.NONE
        assert r.missed == 0
        assert r.data_cntr == k + 1
        # Raw counts are 32-bit with an empty low half (no *_LOW reads).
        assert all(v & 0xFFFF == 0 for v in r.omega_s_lsb + r.f_s_lsb)
    assert imu.stats.samples == 20 and imu.stats.corrupt_bursts == 0


def test_adis_burst_matches_the_checksum_worked_example() -> None:
    # facts §1.5: DIAG 0, XG 1, YG 0xFFFF, ZG 0, XA 0, YA 0, ZA 0x0320, TEMP 0x00FA,
    # CNTR 0x1234 has checksum 0x0362.
    ws = [0x0000, 0x0001, 0xFFFF, 0x0000, 0x0000, 0x0000, 0x0320, 0x00FA, 0x1234]
    dev = Adis16470(FixedReplyBus(burst_reply(ws, 0x0362)))
    r = dev.read_burst()
    assert r is not None
    assert r.omega_s_rad_s == pytest.approx((GYRO_LSB_RAD_S, -GYRO_LSB_RAD_S, 0.0))
    assert r.f_s_m_s2 == pytest.approx((0.0, 0.0, G0_M_S2))  # 0x0320 = 800 LSB = 1 g
    assert r.temp_c == pytest.approx(25.0)
    assert r.data_cntr == 0x1234
    bad = Adis16470(FixedReplyBus(burst_reply(ws, 0x0363)))
    assert bad.read_burst() is None
    assert bad.stats.corrupt_bursts == 1


def test_adis_burst_runs_as_one_transaction_at_one_mhz(
    imu_model: Adis16470Model, clock: FakeClock
) -> None:
    bus = SpeedBus(imu_model)
    dev = Adis16470(bus, sleep=clock.sleep, clock_ns=clock)
    dev.probe()
    dev.configure(100.0, low_words=True)
    bus.tx.clear()
    bus.speeds.clear()
    imu_model.tick()
    assert dev.read_burst() is not None
    assert bus.tx[0] == b"\x68\x00" + bytes(20)
    assert bus.speeds[0] == 1_000_000
    # The *_LOW words follow as normal register reads at the bus's own speed.
    assert all(len(tx) == 2 for tx in bus.tx[1:]) and len(bus.tx) == 1 + 7
    assert bus.speeds[1:] == [None] * 7


def test_adis_low_words_give_32_bit_resolution(imu: Adis16470, imu_model: Adis16470Model) -> None:
    imu.configure(100.0, low_words=True)
    omega = np.array([0.012345, -0.0054321, 1.2345678])
    f = np.array([0.0123, -9.7001, 3.33333])
    imu_model.omega_s_rad_s = omega
    imu_model.f_s_m_s2 = f
    imu_model.tick()
    r = imu.read_burst()
    assert r is not None
    np.testing.assert_allclose(r.omega_s_rad_s, omega, rtol=0, atol=GYRO_LSB_RAD_S / 65536)
    np.testing.assert_allclose(r.f_s_m_s2, f, rtol=0, atol=ACCEL_LSB_M_S2 / 65536)


def test_adis_bad_checksum_is_dropped_and_counted(
    imu: Adis16470, imu_model: Adis16470Model
) -> None:
    imu_model.tick()
    assert imu.read_burst() is not None
    imu_model.faults.corrupt_checksum = 1
    imu_model.tick()
    assert imu.read_burst() is None
    assert imu.stats.corrupt_bursts == 1
    imu_model.tick()
    r = imu.read_burst()
    assert r is not None
    # The dropped sample shows up as a missed one at the next good burst.
    assert r.missed == 1 and imu.stats.missed_samples == 1


def test_adis_all_zero_burst_is_dropped(imu: Adis16470, imu_model: Adis16470Model) -> None:
    imu_model.faults.dead = "zeros"  # a zero payload has a "valid" zero checksum
    assert imu.read_burst() is None
    assert imu.stats.corrupt_bursts == 1
    imu_model.faults.dead = "ones"
    assert imu.read_burst() is None
    assert imu.stats.corrupt_bursts == 2


def test_adis_counter_gaps_are_missed_samples(imu: Adis16470, imu_model: Adis16470Model) -> None:
    imu_model.tick()
    assert imu.read_burst().missed == 0
    for _ in range(4):
        imu_model.tick()
    assert imu.read_burst().missed == 3
    imu_model.faults.counter_jump = 5
    imu_model.tick()
    assert imu.read_burst().missed == 5
    assert imu.stats.missed_samples == 8


def test_adis_counter_wraps_without_false_gaps(imu: Adis16470, imu_model: Adis16470Model) -> None:
    imu_model.tick()
    first = imu.read_burst().data_cntr
    total = 0
    for jump in (30000, 30000, 5530, 0, 0):  # crosses 0xFFFF -> 0x0000
        imu_model.faults.counter_jump = jump
        imu_model.tick()
        r = imu.read_burst()
        assert r.missed == jump
        total += jump
    assert (first + total + 5) & 0xFFFF == r.data_cntr < first + 10
    assert imu.stats.counter_restarts == 0


def test_adis_counter_restart_is_not_counted_as_missed(
    imu: Adis16470, imu_model: Adis16470Model, clock: FakeClock
) -> None:
    imu_model.faults.counter_jump = 999
    imu_model.tick()
    assert imu.read_burst().data_cntr == 1000
    # A reset behind the driver's back (brown-out, RST pin): DATA_CNTR starts again at 0.
    imu_model.hardware_reset()
    clock.sleep(0.25)
    imu_model.tick()
    r = imu.read_burst()
    assert r is not None and r.data_cntr == 1 and r.missed == 0
    assert imu.stats.counter_restarts == 1 and imu.stats.missed_samples == 0


def test_adis_stuck_counter_drops_stale_samples(imu: Adis16470, imu_model: Adis16470Model) -> None:
    imu_model.tick()
    assert imu.read_burst() is not None
    imu_model.faults.stuck_counter = True
    for _ in range(3):
        imu_model.tick()
        assert imu.read_burst() is None
    assert imu.stats.stale_samples == 3
    imu_model.faults.stuck_counter = False
    imu_model.tick()
    r = imu.read_burst()
    assert r is not None and r.missed == 0


def test_adis_diag_flags_are_decoded_and_counted(imu: Adis16470, imu_model: Adis16470Model) -> None:
    imu_model.faults.diag_conditions = 1 << 1  # data path overrun, persisting
    imu_model.tick()
    r = imu.read_burst()
    assert r is not None and r.diag == DiagStat.DATA_PATH_OVERRUN
    imu_model.faults.diag_conditions = 0
    imu_model.tick()
    assert imu.read_burst().diag == DiagStat.NONE  # the burst read cleared it
    assert imu.stats.diag_errors == 1 and imu.stats.diag_flags == DiagStat.DATA_PATH_OVERRUN


def test_adis_transient_spi_errors_drop_samples(imu: Adis16470, imu_model: Adis16470Model) -> None:
    imu_model.tick()
    imu_model.faults.spi_error = 2
    assert imu.read_burst() is None
    assert imu.read_burst() is None
    assert imu.read_burst() is not None
    assert imu.stats.bus_errors == 2


def test_adis_persistent_spi_errors_raise_bus_error(
    imu: Adis16470, imu_model: Adis16470Model
) -> None:
    imu_model.faults.spi_error = SPI_ERROR_ALWAYS
    for _ in range(4):
        assert imu.read_burst() is None
    with pytest.raises(BusError, match="5 burst reads in a row") as info:
        imu.read_burst()
    assert isinstance(info.value.__cause__, OSError)


def test_adis_read_sample_fills_an_imu_sample(imu: Adis16470, imu_model: Adis16470Model) -> None:
    imu_model.omega_s_rad_s = [0.5, -0.25, 0.125]
    imu_model.tick()
    s = imu.read_sample(123_456_789)
    assert isinstance(s, ImuSample)
    assert s.t_ns == 123_456_789
    assert all(type(v) is float for v in s.omega_s_rad_s + s.f_s_m_s2)
    np.testing.assert_allclose(s.omega_s_rad_s, [0.5, -0.25, 0.125], atol=GYRO_LSB_RAD_S)
    np.testing.assert_allclose(s.f_s_m_s2, [0.0, 0.0, G0_M_S2], atol=ACCEL_LSB_M_S2)


# --- ADIS16470: data-ready ----------------------------------------------------------------------


def test_adis_read_next_stamps_each_sample_with_its_edge(
    imu_model: Adis16470Model, clock: FakeClock
) -> None:
    dev, world = adis_on_world(imu_model, clock)
    world.next_ns = clock.t_ns + world.period_ns()
    assert world.period_ns() == 1_000_000
    assert_own_edges(dev, world)
    # Fall behind by three periods: the latest sample, stamped with the latest edge.
    latest = world.next_ns + 2 * world.period_ns()
    clock.sleep(0.0035)
    s = dev.read_next(0.01)
    assert s.missed == 2 and s.t_ns == latest
    world.drdy.close()


def test_adis_read_next_matches_an_edge_that_arrives_while_reading(
    imu_model: Adis16470Model, clock: FakeClock
) -> None:
    world = AdisWorld(clock, imu_model)

    def late_edge() -> None:  # the clock moves onto the next DR edge
        clock.t_ns = world.next_ns
        world.drdy._catch_up()

    bus = BurstHook(imu_model, late_edge)
    dev = Adis16470(bus, drdy=world.drdy, sleep=clock.sleep, clock_ns=clock)
    dev.probe()
    dev.configure(2000.0)
    assert dev.read_next(0.01) is not None
    bus.armed = True
    woke_for = world.next_ns
    s = dev.read_next(0.01)
    assert s.missed == 1  # the woken-for sample was overwritten before we read
    assert s.t_ns == woke_for + world.period_ns()
    # Its edge was consumed: the next call waits for a new one, no stale re-read.
    nxt = world.next_ns
    s = dev.read_next(0.01)
    assert s is not None and s.missed == 0 and s.t_ns == nxt
    assert dev.stats.stale_samples == 0 and dev.stats.unmatched_edges == 0
    world.drdy.close()


@pytest.mark.parametrize("before", [True, False], ids=["before its read", "after it"])
def test_adis_read_next_edges_delivered_late_during_a_first_burst(
    imu_model: Adis16470Model, clock: FakeClock, before: bool
) -> None:
    """The first sample at a setting has no DATA_CNTR step: it takes the newest edge
    queued before its burst. Edges that fell due earlier but come during that burst (a
    world, or an interrupt, catching up) are the sample's own if they came before its
    registers were read (its stamp is then behind, once), else samples it did not read;
    either way each later sample gets its own edge."""
    world = AdisWorld(clock, imu_model)

    def catch_up() -> None:  # the world makes the samples and edges that fell due
        world.drdy.held = False
        world.drdy._catch_up()

    bus = BurstHook(imu_model, catch_up, after=not before)
    dev = Adis16470(bus, drdy=world.drdy, sleep=clock.sleep, clock_ns=clock)
    dev.probe()
    dev.configure(1000.0)
    world.next_ns = clock.t_ns + world.period_ns()
    clock.sleep(0.0035)
    world.drdy._catch_up()  # three edges pending, ...
    third = world.next_ns - world.period_ns()
    world.drdy.held = True
    clock.sleep(0.005)  # ... and five more due
    bus.armed = True
    s = dev.read_next(0.01)
    assert s is not None and s.t_ns == third
    ninth = world.next_ns
    clock.t_ns = ninth + 100_000  # the reader comes after the next edge
    s = dev.read_next(0.01)
    assert s is not None and s.t_ns == ninth and s.missed == (0 if before else 5)
    assert_own_edges(dev, world)
    assert dev.stats.skipped_edges == (5 if before else 0)
    assert dev.stats.unmatched_edges == 0
    world.drdy.close()


def test_adis_read_next_passes_over_a_spurious_edge(
    imu_model: Adis16470Model, clock: FakeClock
) -> None:
    """A glitch on the data-ready line is an edge with no sample. A reader that comes
    after each edge finds it queued with the next sample's: counted off by DATA_CNTR
    alone, it would stamp that sample and every later one with its predecessor's edge."""
    dev, world = adis_on_world(imu_model, clock)
    assert dev.read_next(0.01) is not None
    world.drdy.glitch(world.next_ns - 500_000)  # between two samples
    assert_own_edges(dev, world, late_ns=100_000)
    assert dev.stats.skipped_edges == 1
    world.drdy.close()


def test_adis_read_next_times_out_when_dr_never_fires(imu: Adis16470, clock: FakeClock) -> None:
    imu.drdy = FakeDrdy(clock, never)
    t0 = clock.t_ns
    with pytest.raises(DataReadyTimeoutError, match=r"no data-ready edge within 0\.05 s") as info:
        imu.read_next(0.05)
    assert "'rising'" in str(info.value)
    assert clock.t_ns - t0 == 50_000_000
    assert imu.stats.drdy_timeouts == 1
    imu.drdy.close()


def test_adis_read_next_needs_a_line(imu: Adis16470) -> None:
    with pytest.raises(HardwareError, match="drdy"):
        imu.read_next(0.01)


def test_adis_read_next_counts_lost_edges(imu_model: Adis16470Model, clock: FakeClock) -> None:
    dev, world = adis_on_world(imu_model, clock)
    assert dev.read_next(0.01) is not None
    world.drdy.drop_next = 2  # the kernel FIFO overflowed
    latest = world.next_ns + 2 * world.period_ns()
    clock.sleep(0.0030)
    s = dev.read_next(0.01)
    assert s.missed == 2 and dev.stats.lost_edges == 2
    assert s.t_ns == latest
    world.drdy.close()


def test_adis_read_next_survives_a_stuck_counter(
    imu_model: Adis16470Model, clock: FakeClock
) -> None:
    dev, world = adis_on_world(imu_model, clock)
    assert dev.read_next(0.01) is not None
    imu_model.faults.stuck_counter = True
    t0 = clock.t_ns
    for _ in range(3):
        assert dev.read_next(0.01) is None
    assert clock.t_ns - t0 >= 3_000_000  # each call waited for its own edge
    # Still stuck while data-ready keeps pulsing: the samples are taken and counted.
    assert dev.read_next(0.01) is not None
    assert dev.stats.stuck_counter_samples == 1
    imu_model.faults.stuck_counter = False
    nxt = world.next_ns
    s = dev.read_next(0.01)
    assert s is not None and s.t_ns == nxt
    world.drdy.close()


def test_adis_16_bit_words_are_centred_when_the_chip_decimates(
    imu_model: Adis16470Model, clock: FakeClock
) -> None:
    dev = Adis16470(imu_model, sleep=clock.sleep, clock_ns=clock)
    dev.probe()
    dev.configure(200.0)  # DEC_RATE 9: the low words carry resolution the burst drops
    lsb = math.radians(0.1)
    errs = []
    for frac in np.linspace(0.0, 0.95, 20):
        imu_model.omega_s_rad_s = np.array([(3 + frac) * lsb, 0.0, 0.0])
        imu_model.tick()
        errs.append(dev.read_burst().omega_s_rad_s[0] / lsb - (3 + frac))
    assert abs(np.mean(errs)) < 0.05  # floored words alone would be −0.5 LSB on average
    assert max(abs(e) for e in errs) <= 0.5 + 1e-9


def test_adis_read_next_after_a_corrupt_burst_waits_for_a_new_edge(
    imu_model: Adis16470Model, clock: FakeClock
) -> None:
    dev, world = adis_on_world(imu_model, clock)
    assert dev.read_next(0.01) is not None
    imu_model.faults.corrupt_checksum = 1
    assert dev.read_next(0.01) is None
    nxt = world.next_ns
    s = dev.read_next(0.01)
    assert s.t_ns == nxt and s.missed == 1
    assert dev.stats.unmatched_edges == 0
    world.drdy.close()


# --- RM3100 -------------------------------------------------------------------------------------


def rm_read(model: Rm3100Model, addr: int, n: int = 1) -> bytes:
    return model.transfer(bytes((0x80 | addr,)) + bytes(n))[1:]


def test_rm3100_probe_leaves_a_known_state(mag_model: Rm3100Model, clock: FakeClock) -> None:
    bus = RecordingBus(mag_model)
    dev = Rm3100(bus, sleep=clock.sleep, clock_ns=clock)
    rm_write = mag_model.transfer
    rm_write(bytes((0x04, 0, 50, 0, 50, 0, 50)))  # a previous run's settings
    rm_write(bytes((0x0B, 0x92)))
    dev.probe()
    assert bus.tx[0] == b"\xb6\x00"  # REVID read
    assert b"\x33\x8f" in bus.tx  # BIST STE with the longest timeout and most periods
    assert [mag_model.cycle_count(a) for a in range(3)] == [200, 200, 200]
    assert rm_read(mag_model, 0x0B) == b"\x96"
    assert rm_read(mag_model, 0x33) == b"\x00"  # self test mode left
    assert dev.cycle_count == 200 and dev.gain_lsb_per_uT == 75.0 and dev.tmrc == 0x96


@pytest.mark.parametrize(("revid", "exc"), [(0x23, WrongChipError), (0x21, WrongChipError)])
def test_rm3100_wrong_revid_names_the_value(
    mag_model: Rm3100Model, clock: FakeClock, revid: int, exc: type
) -> None:
    mag_model.faults.prod_id = revid
    with pytest.raises(exc) as info:
        Rm3100(mag_model, sleep=clock.sleep, clock_ns=clock).probe()
    assert not isinstance(info.value, ChipNotFoundError)
    assert f"REVID read 0x{revid:02X}, expected 0x22" in str(info.value)


@pytest.mark.parametrize(("dead", "value"), [("zeros", "0x00"), ("ones", "0xFF")])
def test_rm3100_dead_bus_is_chip_not_found(
    mag_model: Rm3100Model, clock: FakeClock, dead: str, value: str
) -> None:
    mag_model.faults.dead = dead
    with pytest.raises(ChipNotFoundError, match=f"REVID read {value}.*all {dead}"):
        Rm3100(mag_model, sleep=clock.sleep, clock_ns=clock).probe()


def test_rm3100_self_test(mag_model: Rm3100Model, clock: FakeClock) -> None:
    dev = Rm3100(mag_model, sleep=clock.sleep, clock_ns=clock)
    dev.probe(self_test=False)
    result = dev.self_test()
    assert result.passed and (result.x_ok, result.y_ok, result.z_ok) == (True, True, True)
    mag_model.faults.bist_fail_axes = "y"
    result = dev.self_test()
    assert (result.x_ok, result.y_ok, result.z_ok) == (True, False, True)
    assert not result.passed
    with pytest.raises(ChipFaultError, match="axis y"):
        dev.probe()


@pytest.mark.parametrize(
    ("cc", "gain"), [(50, 20.0), (100, 38.0), (200, 75.0), (300, 113.0), (400, 150.0)]
)
def test_rm3100_cycle_count_and_gain(mag: Rm3100, mag_model: Rm3100Model, cc, gain) -> None:
    assert mag.set_cycle_count(cc) == gain  # UM-r03 Table 3-1, PNI FAQ
    assert [mag_model.cycle_count(a) for a in range(3)] == [cc] * 3
    assert mag.gain_lsb_per_uT == gain


def test_rm3100_cycle_count_byte_sequence(mag_model: Rm3100Model, clock: FakeClock) -> None:
    bus = RecordingBus(mag_model)
    dev = Rm3100(bus, sleep=clock.sleep, clock_ns=clock)
    dev.set_cycle_count(100)
    # PNI's example: 0x00 0x64 three times from address 0x04.
    assert bus.tx[0] == bytes((0x04, 0x00, 0x64, 0x00, 0x64, 0x00, 0x64))
    assert rm3100.gain_lsb_per_uT(250) == pytest.approx(94.0)  # between the table points
    assert rm3100.gain_lsb_per_uT(40) == pytest.approx(16.0)


@pytest.mark.parametrize("cc", [0, 29, 401, 200.0, True])
def test_rm3100_cycle_count_rejects_bad_values(mag: Rm3100, cc) -> None:
    with pytest.raises(ValueError, match="cycle count"):
        mag.set_cycle_count(cc)


def test_rm3100_conversion_time(mag: Rm3100, mag_model: Rm3100Model, clock: FakeClock) -> None:
    # facts §2.5: about 2.27 ms per axis at CC 200, 6.8 ms for three axes.
    assert mag.conversion_time_ns == pytest.approx(6.8e6, rel=0.03)
    mag.set_cycle_count(100)
    assert mag.conversion_time_ns == pytest.approx(3 * 1.18e6, rel=0.03)
    t0 = clock.t_ns
    mag_model.transfer(bytes((0x00, 0x70)))
    model_conv = mag_model.next_ready_ns() - t0
    assert model_conv == pytest.approx(mag.conversion_time_ns, rel=0.03)


@pytest.mark.parametrize(
    ("cc", "rate", "tmrc", "achieved"),
    [
        (200, 37.5, 0x96, 37.5),
        (200, 30.0, 0x96, 37.5),
        (200, 100.0, 0x94, None),  # 150 Hz TMRC capped by the 3-axis conversion time
        (100, 200.0, 0x93, None),
        (200, 0.1, 0x9E, 600.0 / 2**12),
        (200, 0.01, 0x9F, 600.0 / 2**13),
    ],
)
def test_rm3100_set_rate_chooses_tmrc(
    mag: Rm3100, mag_model: Rm3100Model, cc, rate, tmrc, achieved
) -> None:
    mag.set_cycle_count(cc)
    got = mag.set_rate(rate)
    assert rm_read(mag_model, 0x0B) == bytes((tmrc,))
    assert mag.tmrc == tmrc
    if achieved is None:
        achieved = NS / mag.conversion_time_ns
    assert got == pytest.approx(achieved)
    assert got >= rate * 0.999 or got == pytest.approx(mag.max_rate_hz)


def test_rm3100_set_rate_rejects_rates_the_cycle_count_cannot_reach(mag: Rm3100) -> None:
    with pytest.raises(ValueError, match="lower the cycle count"):
        mag.set_rate(200.0)
    with pytest.raises(ValueError):
        mag.set_rate(0.0)


def test_rm3100_poll_measurement(mag: Rm3100, mag_model: Rm3100Model, clock: FakeClock) -> None:
    field = np.array([12.34, -45.61, 7.83])
    mag_model.field_s_uT = field
    bus = RecordingBus(mag_model)
    mag.bus = bus
    t0 = clock.t_ns
    r = mag.poll_measurement(0.05)
    assert r is not None
    assert bus.tx[0] == b"\x00\x70"  # POLL all three axes
    # STATUS is first checked once the conversion should be done, not hammered meanwhile.
    assert 1 <= bus.tx.count(b"\xb4\x00") <= 2
    np.testing.assert_allclose(r.mag_s_uT, field, rtol=0, atol=1.0 / 75.0)
    assert np.max(np.abs(np.array(r.mag_s_lsb) - field * 75.0)) <= 0.5 + 1e-9
    assert clock.t_ns - t0 >= mag.conversion_time_ns * 0.97
    assert clock.t_ns - t0 < mag.conversion_time_ns + 2_000_000
    mag.set_cycle_count(50)
    r = mag.poll_measurement()
    np.testing.assert_allclose(r.mag_s_uT, field, rtol=0, atol=1.0 / 20.0)


def test_rm3100_read_measurement_scales_24_bit_counts() -> None:
    # facts §2.4: FF FF B5 is -75 counts, -1.00 µT at CC 200; also the 24-bit extremes.
    reply = bytes((0x80, 0xFF, 0xFF, 0xB5, 0x7F, 0xFF, 0xFF, 0x80, 0x00, 0x00))
    dev = Rm3100(FixedReplyBus(reply))
    r = dev.read_measurement()
    assert r.mag_s_lsb == (-75, 2**23 - 1, -(2**23))
    assert r.mag_s_uT[0] == pytest.approx(-1.0)
    s = dev.read_sample(42)
    assert isinstance(s, MagSample) and s.t_ns == 42 and s.mag_s_uT == r.mag_s_uT


def test_rm3100_poll_times_out_with_a_clear_error(
    mag: Rm3100, mag_model: Rm3100Model, clock: FakeClock
) -> None:
    mag_model.faults.dead = "zeros"  # STATUS never shows DRDY
    t0 = clock.t_ns
    with pytest.raises(DataReadyTimeoutError, match=r"no data ready 20\.0 ms after POLL"):
        mag.poll_measurement(0.02)
    assert 20_000_000 <= clock.t_ns - t0 <= 21_000_000
    assert mag.stats.timeouts == 1


def test_rm3100_poll_is_refused_in_continuous_mode(mag: Rm3100) -> None:
    mag.start_continuous()
    with pytest.raises(HardwareError, match="stop"):
        mag.poll_measurement()
    with pytest.raises(HardwareError, match="stop"):
        mag.self_test()


def test_rm3100_continuous_mode(mag_model: Rm3100Model, clock: FakeClock) -> None:
    bus = RecordingBus(mag_model)
    dev = Rm3100(bus, sleep=clock.sleep, clock_ns=clock)
    dev.probe()
    assert dev.set_rate(37.5) == 37.5
    bus.tx.clear()
    dev.start_continuous()
    assert bus.tx == [b"\x01\x71"]  # CMX|CMY|CMZ|START, as Linux, PX4 and ArduPilot write
    assert not dev.data_ready()
    times = []
    for k in range(4):
        mag_model.field_s_uT = [10.0 * k, -5.0, 30.0]
        assert dev.wait_ready(0.1)
        times.append(clock.t_ns)
        r = dev.read_measurement()
        np.testing.assert_allclose(r.mag_s_uT, [10.0 * k, -5.0, 30.0], atol=1.0 / 75.0)
    period = np.diff(times)
    assert np.all(np.abs(period - mag_model.cmm_period_ns) <= 1_000_000)
    # A TMRC write ends continuous mode on the chip; set_rate restarts it.
    dev.set_rate(75.0)
    assert dev.wait_ready(0.1) and dev.read_measurement() is not None
    dev.stop()
    assert not dev.continuous
    assert not dev.wait_ready(0.1)
    assert dev.stats.timeouts == 1


def test_rm3100_wait_ready_with_a_drdy_line(mag_model: Rm3100Model, clock: FakeClock) -> None:
    line = FakeDrdy(clock, lambda: mag_model.next_ready_ns())
    dev = Rm3100(mag_model, drdy=line, sleep=clock.sleep, clock_ns=clock)
    dev.probe()
    mag_model.field_s_uT = [1.0, 2.0, 3.0]
    r = dev.poll_measurement(0.05)
    np.testing.assert_allclose(r.mag_s_uT, [1.0, 2.0, 3.0], atol=1.0 / 75.0)
    dev.set_rate(37.5)
    dev.start_continuous()
    for _ in range(3):
        expected = mag_model.next_ready_ns()
        assert dev.wait_ready(0.1)
        assert clock.t_ns == expected  # woken by the edge, not by polling
        assert dev.read_measurement() is not None
    line.close()


def test_rm3100_wait_ready_confirms_over_spi_when_the_edge_is_missed(
    mag: Rm3100, mag_model: Rm3100Model, clock: FakeClock
) -> None:
    mag.drdy = FakeDrdy(clock, never)
    mag.start_continuous()
    clock.sleep(0.03)  # a measurement completed; its edge never came
    assert mag.wait_ready(0.0)
    assert mag.read_measurement() is not None
    mag.drdy.close()


def test_rm3100_poll_reads_status_once_and_the_data_only_when_ready(
    mag_model: Rm3100Model, clock: FakeClock
) -> None:
    # Continuous-mode sampling: one STATUS read per poll, at the times the driver asks
    # for; the 9 data bytes once it is set. Time-stamping itself: test_mag_timing.py.
    bus = RecordingBus(mag_model)
    dev = Rm3100(bus, sleep=clock.sleep, clock_ns=clock)
    dev.probe()
    dev.set_rate(100.0)
    dev.start_continuous()
    t0 = clock.t_ns
    assert dev.next_poll_ns == t0 + 500_000  # poll_interval_s, no DRDY line
    bus.tx.clear()
    polls = 0
    while True:
        clock.t_ns = dev.next_poll_ns
        polls += 1
        sample = dev.poll()
        if sample is not None:
            break
        assert bus.tx[-1] == b"\xb4\x00" and len(bus.tx) == polls
    assert bus.tx[-2:] == [b"\xb4\x00", bytes((0xA4,)) + bytes(9)]
    assert dev.timing.polls == polls and dev.stats.reads == 1
    # Done between the last two polls: stamped half a conversion before their middle.
    assert sample.t_sigma_ns == 250_000
    assert sample.t_ns == clock.t_ns - 250_000 - dev.conversion_time_ns // 2
    np.testing.assert_allclose(sample.mag_s_uT, mag_model.field_s_uT, atol=1.0 / 75.0)
    # The next window opens shortly before the next measurement is due, not at once.
    assert dev.next_poll_ns - clock.t_ns > dev.conversion_time_ns // 2


def test_rm3100_on_edges_confirms_each_edge_over_spi(
    mag_model: Rm3100Model, clock: FakeClock
) -> None:
    edges: list[int] = []
    line = FakeDrdy(clock, lambda: edges[0] if edges else None, lambda t: edges.pop(0))
    bus = RecordingBus(mag_model)
    dev = Rm3100(bus, drdy=line, sleep=clock.sleep, clock_ns=clock)
    dev.probe()
    dev.set_rate(100.0)
    dev.start_continuous()
    period_ns = round(NS / dev.rate_hz)
    fallback = dev.next_poll_ns
    assert fallback == clock.t_ns + 3 * period_ns // 2  # with a line: only a fallback poll
    edges.append(clock.t_ns + 1_000_000)  # an edge long before a measurement completes
    assert line.wait(0.01)
    bus.tx.clear()
    assert dev.on_edges() is None  # STATUS clear: a spurious edge reads no data
    assert bus.tx == [b"\xb4\x00"] and dev.stats.reads == 0
    assert dev.next_poll_ns == fallback
    assert dev.on_edges() is None and bus.tx == [b"\xb4\x00"]  # no edge: not even STATUS
    line.close()


def test_rm3100_spi_errors(mag: Rm3100, mag_model: Rm3100Model) -> None:
    mag_model.faults.spi_error = 1
    assert mag.read_measurement() is None
    assert mag.read_measurement() is not None
    assert mag.stats.bus_errors == 1
    mag_model.faults.spi_error = SPI_ERROR_ALWAYS
    for _ in range(4):
        assert not mag.data_ready()
    with pytest.raises(BusError, match="5 transfers in a row"):
        mag.read_measurement()
    with pytest.raises(BusError, match="cycle counts"):
        mag.set_cycle_count(100)


def test_rm3100_set_cycle_count_detects_a_bad_bus(mag: Rm3100, mag_model: Rm3100Model) -> None:
    mag_model.faults.dead = "ones"
    with pytest.raises(BusError, match="read back ff ff"):
        mag.set_cycle_count(100)


# --- spidev back end ----------------------------------------------------------------------------


class FakeSpiDev:
    """py-spidev 3.8 surface: xfer2 overwrites its list argument in place and returns it."""

    instances: ClassVar[list[FakeSpiDev]] = []
    open_error: ClassVar[OSError | None] = None

    def __init__(self) -> None:
        self.mode = 0
        self.bits_per_word = 0
        self.max_speed_hz = 0
        self.opened: tuple[int, int] | None = None
        self.calls: list[tuple[int, list[int], int, int]] = []
        self.seen_lists: list[list[int]] = []  # kept alive so identities stay unique
        self.closed = False
        FakeSpiDev.instances.append(self)

    def open(self, bus: int, dev: int) -> None:
        if FakeSpiDev.open_error is not None:
            raise FakeSpiDev.open_error
        self.opened = (bus, dev)

    def xfer2(self, values: list[int], speed_hz: int = 0, delay_usecs: int = 0) -> list[int]:
        assert self.opened and isinstance(values, list)
        # A list reused after being clobbered would carry the previous reply.
        assert all(values is not seen for seen in self.seen_lists)
        self.seen_lists.append(values)
        self.calls.append((time.monotonic_ns(), list(values), speed_hz, self.mode))
        values[:] = [(v + 1) & 0xFF for v in values]
        return values

    def fileno(self) -> int:
        return 99

    def close(self) -> None:
        self.closed = True


@pytest.fixture
def fake_spidev(monkeypatch: pytest.MonkeyPatch):
    module = type(sys)("spidev")
    module.SpiDev = FakeSpiDev
    FakeSpiDev.instances = []
    FakeSpiDev.open_error = None
    monkeypatch.setitem(sys.modules, "spidev", module)
    return FakeSpiDev


def test_spidev_bus_transfers(fake_spidev) -> None:
    bus = adis16470.open_spidev_bus(1, 2)
    dev = fake_spidev.instances[0]
    assert dev.opened == (1, 2) and dev.mode == 3 and dev.bits_per_word == 8
    assert dev.max_speed_hz == 2_000_000
    assert bus.path == "/dev/spidev1.2"
    tx = b"\x72\x00"
    assert bus.transfer(tx) == b"\x73\x01" and tx == b"\x72\x00"
    assert bus.transfer(tx) == b"\x73\x01"
    assert bus.transfer_at(bytes(22), 1_000_000) == b"\x01" * 22
    assert bus.transfer_at(b"\x00\x00", 5_000_000) == b"\x01\x01"
    speeds = [c[2] for c in dev.calls]
    assert speeds == [0, 0, 1_000_000, 2_000_000]
    # CS stays high >= tSTALL between words: the gap between ioctls is at least 16 µs.
    starts = [c[0] for c in dev.calls]
    assert min(np.diff(starts)) >= 16_000
    assert isinstance(bus, SpiBusWithSpeed)
    with pytest.raises(ValueError, match="4096"):
        bus.transfer(bytes(4097))
    bus.close()
    assert dev.closed


def test_spidev_bus_for_the_rm3100(fake_spidev) -> None:
    bus = rm3100.open_spidev_bus(0, 1)
    dev = fake_spidev.instances[0]
    assert (dev.mode, dev.max_speed_hz, bus.cs_inactive_ns) == (0, 1_000_000, 0)
    with pytest.raises(ValueError):
        rm3100.open_spidev_bus(0, 1, max_speed_hz=2_000_000)
    with pytest.raises(ValueError):
        adis16470.open_spidev_bus(0, 0, max_speed_hz=4_000_000)


@pytest.mark.parametrize(
    ("error", "needles"),
    [
        (FileNotFoundError(errno.ENOENT, "No such file"), ["no such SPI device", "dtparam=spi"]),
        (PermissionError(errno.EACCES, "Permission denied"), ["permission denied", "group"]),
    ],
)
def test_spidev_bus_open_errors_name_the_device(fake_spidev, error, needles) -> None:
    fake_spidev.open_error = error
    with pytest.raises(DeviceUnavailableError) as info:
        SpidevBus(3, 1, 0, 1_000_000)
    assert str(info.value).startswith("/dev/spidev3.1: ")
    for needle in needles:
        assert needle in str(info.value)
    assert info.value.path == "/dev/spidev3.1"


def test_spidev_bus_missing_device_with_the_real_binding() -> None:
    pytest.importorskip("spidev")
    if Path("/dev/spidev7.3").exists():
        pytest.skip("/dev/spidev7.3 exists here")
    with pytest.raises(DeviceUnavailableError, match=r"/dev/spidev7\.3: no such SPI device"):
        SpidevBus(7, 3, 3, 1_000_000)


# --- gpiod back end -----------------------------------------------------------------------------


class FakeLineRequest:
    """libgpiod 2.x LineRequest surface: pollable fd, read_edge_events blocks when empty."""

    def __init__(self, config, consumer, event_buffer_size) -> None:
        self.config = config
        self.consumer = consumer
        self.event_buffer_size = event_buffer_size
        self._r, self._w = os.pipe()
        self.queue: deque = deque()
        self.released = False

    @property
    def fd(self) -> int:
        return self._r

    def inject(self, ts_ns: int, line_seqno: int) -> None:
        import gpiod

        rising = gpiod.EdgeEvent.Type.RISING_EDGE.value
        self.queue.append(gpiod.EdgeEvent(rising, ts_ns, 17, line_seqno, line_seqno))
        os.write(self._w, b"e")

    def read_edge_events(self, max_events: int | None = None):
        if not self.queue:
            raise AssertionError("read_edge_events() would block: nothing pending")
        n = min(max_events or 64, len(self.queue))
        out = [self.queue.popleft() for _ in range(n)]
        os.read(self._r, n)
        return out

    def release(self) -> None:
        assert not self.released
        self.released = True
        os.close(self._r)
        os.close(self._w)


class FakeChip:
    requests: ClassVar[list[FakeLineRequest]] = []

    def __init__(self, path: str) -> None:
        self.path = path

    def __enter__(self) -> FakeChip:
        return self

    def __exit__(self, *exc) -> None:
        pass

    def get_info(self):
        import gpiod

        return gpiod.ChipInfo(name="gpiochip9", label="fake", num_lines=32)

    def request_lines(self, config, consumer=None, event_buffer_size=None):
        req = FakeLineRequest(config, consumer, event_buffer_size)
        FakeChip.requests.append(req)
        return req


@pytest.fixture
def fake_gpiod(monkeypatch: pytest.MonkeyPatch):
    gpiod = pytest.importorskip("gpiod")
    FakeChip.requests = []
    monkeypatch.setattr(gpiod, "Chip", FakeChip)
    return gpiod


def test_gpiod_data_ready_requests_a_timestamped_input(fake_gpiod) -> None:
    from gpiod.line import Clock, Direction
    from gpiod.line import Edge as GpiodEdge

    line = GpiodDataReady("/dev/gpiochip9", 17, "falling", event_buffer_size=512)
    req = FakeChip.requests[0]
    settings = req.config[17]
    assert settings.direction == Direction.INPUT
    assert settings.edge_detection == GpiodEdge.FALLING
    assert settings.event_clock == Clock.MONOTONIC
    assert req.event_buffer_size == 512 and req.consumer == "sinsd"
    assert isinstance(line, DataReady) and line.fileno() == req.fd
    line.close()
    line.close()
    assert req.released


def test_gpiod_data_ready_reads_without_blocking_and_reports_gaps(fake_gpiod) -> None:
    line = GpiodDataReady("/dev/gpiochip9", 17)
    req = FakeChip.requests[0]
    assert line.read_events() == []  # nothing pending: must not call read_edge_events
    assert not line.wait(0.0)
    req.inject(1000, 1)
    req.inject(2000, 2)
    req.inject(5000, 5)  # the kernel dropped 3 and 4
    assert line.wait(0.0)
    assert line.read_events() == [Edge(1000, 1, 0), Edge(2000, 2, 0), Edge(5000, 5, 2)]
    assert line.lost_edges == 2
    for k in range(100):  # more than one read_edge_events() chunk
        req.inject(10_000 + k, 6 + k)
    edges = line.read_events()
    assert len(edges) == 100 and edges[-1].seq == 105 and sum(e.lost for e in edges) == 0
    assert line.read_events() == []
    line.close()


def test_gpiod_data_ready_rejects_a_missing_line(fake_gpiod) -> None:
    with pytest.raises(DeviceUnavailableError, match=r"line 40 does not exist.*0\.\.31"):
        GpiodDataReady("/dev/gpiochip9", 40)


def test_gpiod_data_ready_errors_with_the_real_binding(tmp_path: Path) -> None:
    pytest.importorskip("gpiod")
    missing = tmp_path / "gpiochip42"
    with pytest.raises(DeviceUnavailableError, match="no such GPIO chip") as info:
        GpiodDataReady(str(missing), 3)
    assert str(missing) in str(info.value)
    with pytest.raises(DeviceUnavailableError, match="not a GPIO character device"):
        GpiodDataReady("/dev/null", 3)
