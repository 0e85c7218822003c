"""The RM3100's continuous-mode time-stamping (``sinsd.hw.rm3100.ContinuousTiming``).

The chip has no timestamp: the driver infers when each measurement was made from STATUS
polls or DRDY edges. Oracles: a chip whose completions are known exactly (the pure state
machine below), and the simulated world's record of the middle of every measurement it
made (``World.mag_measurement_ns``), on its simulated clock, with the chip's own clock
running fast or slow.

A stamp is the completion estimate minus half the *driver's* conversion time (from the
data sheet); the emulated chip's conversion is a little different (and scales with its
clock), so the stamps carry a known bias of half that difference, which the checks
remove before comparing with ``t_sigma_ns``.
"""

from __future__ import annotations

import errno
import math

import numpy as np
import pytest

from sinsd.hw.emulated import rm3100_axis_time_ns
from sinsd.hw.rm3100 import ContinuousTiming, Rm3100
from sinsd.samples import MagSample
from sinsd.sim.world import World

NS = 1_000_000_000
PERIOD_NS = 6_846_667  # nominal period at 146 Hz (TMRC 0x94 capped by CC 200)
CONV_NS = 6_846_667
INTERVAL_NS = 500_000


# --- the state machine against a chip of known timing -----------------------------------------


def _run_polled(true_period_ns: int, n: int, *, read_ns: int = 40_000):
    """Poll a chip completing at 2 ms + k·true_period when the timing asks; per sample
    (k, stamp, sigma), and the STATUS polls made."""
    timing = ContinuousTiming(PERIOD_NS, CONV_NS, INTERVAL_NS, 0, line=False)
    first_ns = 2_000_000
    unread = 0  # index of the oldest completion not yet read
    out: list[tuple[int, int, int]] = []
    polls = 0
    while len(out) < n:
        now = timing.next_poll_ns
        polls += 1
        latest = (now - first_ns) // true_period_ns if now >= first_ns else -1
        if latest >= unread:
            t, sigma = timing.ready(now)
            out.append((latest, t, sigma))
            unread = latest + 1
            timing.read_done(now + read_ns)  # the read takes a while; it clears DRDY
        else:
            timing.not_ready(now)
    return timing, out, polls, first_ns


@pytest.mark.parametrize("clock_error", [-0.07, 0.0, 0.07])
def test_polled_stamps_bracket_the_true_completion(clock_error: float) -> None:
    true_period = round(PERIOD_NS * (1.0 + clock_error))
    timing, out, polls, first_ns = _run_polled(true_period, 400)
    ks = [k for k, _, _ in out]
    assert ks == list(range(len(ks)))  # every measurement, once, in order
    for k, t, sigma in out:
        done = first_ns + k * true_period
        # Stamped at the middle of the measurement, the completion known to ± sigma.
        assert abs(t + CONV_NS // 2 - done) <= sigma
    sigmas = np.array([s for _, _, s in out[3:]])
    assert sigmas.max() <= INTERVAL_NS // 2  # polled every 0.5 ms while due
    assert timing.period_ns == pytest.approx(true_period, rel=0.005)
    assert timing.early_windows == 0
    # Polls only in a window before the due time, not every 0.5 ms all along.
    assert polls / len(out) < 4.0


def test_a_window_that_opens_late_is_counted_and_widened() -> None:
    # 15 % fast: the first window opens after the measurement is done.
    true_period = round(PERIOD_NS * 0.85)
    timing, out, _, first_ns = _run_polled(true_period, 300)
    assert [k for k, _, _ in out] == list(range(300))
    for k, t, sigma in out:
        assert abs(t + CONV_NS // 2 - first_ns - k * true_period) <= sigma
    assert 1 <= timing.early_windows <= 3  # until the window widened and the estimate caught up
    assert timing.period_ns == pytest.approx(true_period, rel=0.005)
    assert max(s for _, _, s in out[-100:]) <= INTERVAL_NS // 2


def test_with_a_drdy_line_the_edge_is_the_completion() -> None:
    timing = ContinuousTiming(PERIOD_NS, CONV_NS, INTERVAL_NS, 1_000, line=True)
    # No STATUS polling while edges come: the only poll is the fallback 1.5 periods on.
    assert timing.next_poll_ns == 1_000 + 3 * PERIOD_NS // 2
    assert timing.edge(7_000_000) == (7_000_000 - CONV_NS // 2, 0)
    timing.read_done(7_020_000)
    assert timing.next_poll_ns == 7_020_000 + 3 * PERIOD_NS // 2
    timing.not_ready(9_000_000)  # a fallback poll that found nothing: look again later
    assert timing.next_poll_ns == 9_000_000 + 3 * PERIOD_NS // 2
    for k in range(1, 50):  # the period follows the chip's clock (3 % slow)
        timing.edge(7_000_000 + k * round(PERIOD_NS * 1.03))
    assert timing.period_ns == pytest.approx(PERIOD_NS * 1.03, rel=0.01)


def test_an_interval_far_from_nominal_does_not_move_the_period_estimate() -> None:
    timing = ContinuousTiming(PERIOD_NS, CONV_NS, INTERVAL_NS, 0, line=True)
    timing.edge(10_000_000)
    timing.edge(10_000_000 + 2 * PERIOD_NS)  # one measurement missed
    timing.edge(10_000_000 + 2 * PERIOD_NS + PERIOD_NS // 2)  # a spurious edge
    assert timing.period_ns == PERIOD_NS


# --- the driver on the emulated chip in a simulated world ---------------------------------------


class _FailingReads:
    """The chip's bus; the next ``fail`` measurement reads (0xA4 …) raise EIO."""

    def __init__(self, bus) -> None:
        self.bus = bus
        self.fail = 0

    def transfer(self, tx: bytes) -> bytes:
        if self.fail and tx[0] == 0xA4:
            self.fail -= 1
            raise OSError(errno.EIO, "injected failure of a measurement read")
        return self.bus.transfer(tx)


def _bring_up(*, line: bool, mag_clock_offset: float, seed: int = 3):
    world = World(
        "static",
        30.0,
        seed=seed,
        mag_drdy_line=line,
        mag_clock_offset=mag_clock_offset,
        edge_jitter_ns=0,  # latency exactly edge_latency_ns
    )
    clock = world.clock
    bus = _FailingReads(world.mag_bus())
    mag = Rm3100(bus, drdy=world.mag_drdy, sleep=clock.sleep, clock_ns=clock.now_ns)
    mag.probe()
    assert mag.set_rate(100.0) == pytest.approx(NS / mag.conversion_time_ns)  # 146 Hz
    mag.start_continuous()
    return world, mag, bus


def _sample(world: World, mag: Rm3100, duration_s: float, at_1_s=None):
    """The daemon's schedule: edges as they come, STATUS polls at ``next_poll_ns``.
    [(sample, read time, 'edge' or 'poll')]; ``at_1_s()`` runs once, a second in."""
    clock = world.clock
    end = clock.now_ns() + round(duration_s * NS)
    t_hook = clock.now_ns() + NS
    got: list[tuple[MagSample, int, str]] = []
    while clock.now_ns() < end:
        if at_1_s is not None and clock.now_ns() >= t_hook:
            at_1_s()
            at_1_s = None
        wake = min(end, t_hook if at_1_s else end, mag.next_poll_ns)
        if mag.drdy is not None:
            if mag.drdy.wait(max(wake - clock.now_ns(), 0) / NS):
                m = mag.on_edges()
                if m is not None:
                    got.append((m, clock.now_ns(), "edge"))
        else:
            world.advance_to(max(wake, clock.now_ns()))
        if clock.now_ns() >= mag.next_poll_ns:
            m = mag.poll()
            if m is not None:
                got.append((m, clock.now_ns(), "poll"))
    return got


def _errors(world: World, mag: Rm3100, samples: list[MagSample]):
    """(index of the true measurement, stamp error without the conversion bias, sigma)."""
    true_mid = np.array(world.mag_measurement_ns)
    t = np.array([s.t_ns for s in samples])
    sigma = np.array([s.t_sigma_ns for s in samples])
    diff = t[:, None] - true_mid[None, :]
    k = np.argmin(np.abs(diff), axis=1)
    chip_conv_ns = 3 * rm3100_axis_time_ns(mag.cycle_count) / (1.0 + world.mag_clock_offset)
    bias_ns = (chip_conv_ns - mag.conversion_time_ns) / 2
    return k, diff[np.arange(len(t)), k] - bias_ns, sigma


@pytest.mark.parametrize("offset", [-0.05, 0.0, 0.05])
def test_polled_stamps_are_within_their_sigma_of_the_true_measurement(offset: float) -> None:
    world, mag, _ = _bring_up(line=False, mag_clock_offset=offset)
    got = _sample(world, mag, 3.0)
    samples = [m for m, _, _ in got]
    k, err, sigma = _errors(world, mag, samples)
    assert np.all(np.diff(k) == 1)  # every measurement, once
    assert len(samples) == pytest.approx(3.0 * world.mag_output_rate_hz, abs=2)
    assert np.all(np.abs(err) <= sigma + 2)  # ±2 ns: the world's own rounding
    assert sigma[1:].max() <= INTERVAL_NS // 2
    assert np.all(np.diff([s.t_ns for s in samples]) > 0)
    # The polls are spent near the due times: a few per measurement.
    assert mag.timing.polls / len(samples) < 4.0
    assert mag.timing.period_ns == pytest.approx(NS / world.mag_output_rate_hz, rel=0.005)


@pytest.mark.parametrize("offset", [-0.05, 0.0, 0.05])
def test_drdy_stamps_are_the_edge_minus_half_a_conversion(offset: float) -> None:
    world, mag, _ = _bring_up(line=True, mag_clock_offset=offset)
    got = _sample(world, mag, 3.0)
    samples = [m for m, _, _ in got]
    k, err, sigma = _errors(world, mag, samples)
    assert np.all(np.diff(k) == 1)
    assert {how for _, _, how in got} == {"edge"}
    assert mag.timing.polls == 0  # no STATUS polling while the edges come
    assert np.all(sigma == 0)
    # Late by the kernel's edge latency only.
    assert np.all(np.abs(err - world.edge_latency_ns) <= 2)


@pytest.mark.parametrize("fault", ["missing", "dropped"])
def test_after_a_missed_drdy_edge_the_fallback_poll_recovers(fault: str) -> None:
    # DRDY is a level: unread, it stays high and never rises again. The poll 1.5 periods
    # after the last read finds the measurement, and the edges come back.
    world, mag, _ = _bring_up(line=True, mag_clock_offset=0.0)
    faults = world.faults.mag_drdy
    assert faults is not None

    def miss_one() -> None:
        setattr(faults, fault, 1)

    got = _sample(world, mag, 3.0, at_1_s=miss_one)
    k, _, _ = _errors(world, mag, [m for m, _, _ in got])
    assert np.all(np.diff(k) == 1)  # nothing lost: the chip had not overwritten it yet
    polls = [i for i, (_, _, how) in enumerate(got) if how == "poll"]
    assert len(polls) == 1 and mag.timing.polls == 1
    i = polls[0]
    waited_ns = got[i][1] - got[i - 1][1]
    assert waited_ns == pytest.approx(1.5 * PERIOD_NS, abs=INTERVAL_NS)
    assert len(got) - i > 200  # on edges again
    assert {how for _, _, how in got[i + 1 :]} == {"edge"}
    # A dropped edge is one the kernel saw: its sequence gap is counted.
    assert mag.stats.lost_edges == (1 if fault == "dropped" else 0)


def test_the_fallback_sample_after_a_missed_edge_is_stamped_within_its_sigma() -> None:
    world, mag, _ = _bring_up(line=True, mag_clock_offset=0.0)
    faults = world.faults.mag_drdy
    assert faults is not None

    def miss_one() -> None:
        faults.missing = 1

    got = _sample(world, mag, 2.0, at_1_s=miss_one)
    (i,) = [i for i, (_, _, how) in enumerate(got) if how == "poll"]
    _, err, sigma = _errors(world, mag, [got[i][0]])
    assert abs(err[0]) <= sigma[0] + world.edge_latency_ns


def test_a_failed_read_does_not_shrink_the_next_stamps_interval() -> None:
    world, mag, bus = _bring_up(line=False, mag_clock_offset=0.0)

    def fail_one() -> None:
        bus.fail = 1

    got = _sample(world, mag, 2.0, at_1_s=fail_one)
    assert mag.stats.bus_errors == 1
    _, err, sigma = _errors(world, mag, [m for m, _, _ in got])
    assert np.all(np.abs(err) <= sigma + 2)


def test_a_failed_read_loses_no_measurement_when_polled() -> None:
    world, mag, bus = _bring_up(line=False, mag_clock_offset=0.0)

    def fail_one() -> None:
        bus.fail = 1

    got = _sample(world, mag, 2.0, at_1_s=fail_one)
    assert mag.stats.bus_errors == 1
    k, _, _ = _errors(world, mag, [m for m, _, _ in got])
    assert np.all(np.diff(k) == 1)
    assert math.isclose(len(got), 2.0 * world.mag_output_rate_hz, abs_tol=2)
