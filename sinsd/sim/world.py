"""The clocked simulated world: a trajectory driving the emulated ADIS16470 and RM3100.

The world owns the ground truth (a :class:`~sinsd.sim.trajectory.Trajectory`, nav frame
ENU, body FLU), the sensor error models, the two chip models and their data-ready lines,
and a clock. Body axes are the chips' axes (identity mounting).

**Time.** :class:`SimClock` is the world's CLOCK_MONOTONIC in integer ns. On the simulated
clock nothing happens between events: the clock jumps from one to the next whenever a
driver sleeps or waits on a data-ready line, so a run goes as fast as the drivers can
read. In real-time mode the clock is ``time.monotonic_ns`` and a background thread
performs each event when its time comes. Scenario time is ``(t_ns - t0_ns) / 1e9``.

**ADIS16470.** Its internal sample clock runs at 2000 Hz · (1 + ``imu_clock_offset``) from
power-on (the data sheet allows ±3 %; the default draws a few 0.1 %). Each internal sample
is the true rate and specific force with the error model applied at that rate; an output
sample (DR pulse) is the mean of the ``DEC_RATE + 1`` internal samples since the previous
one, which is what the chip's decimation filter does. At each output instant the world
sets the model's inputs, calls ``tick()`` and, if the chip produced a sample (it does not
while busy), raises an edge on its data-ready line, timestamped the way the kernel would:
the DR instant plus an interrupt latency with jitter. The output rate follows the chip's
DEC_RATE, so the world runs whatever rate a driver configures.

**RM3100.** The model runs on its own clock, world time scaled by 1 + ``mag_clock_offset``
(the TMRC interval has a tolerance of about 7 %, 1σ), so its conversions drift against
the IMU's. Before each 3-axis measurement starts, the world sets ``field_s_uT`` to the
field at the middle of that measurement (true field in body axes, then hard and soft
iron and noise); the model takes it when each axis completes. With ``mag_drdy_line`` the
DRDY pin is a second data-ready line with an edge at each completion that raises it.

Fault injection: ``world.faults`` gathers the chip models' ``faults`` and the lines'
:class:`EdgeFaults` (missing and dropped edges), to be set by hand. ``inject`` (an
:class:`InjectionSpec`, e.g. ``sinsd.config.InjectSpec``) has the world inject faults
itself, from its own event loop: at each IMU output instant and each magnetometer
measurement it draws from the injector's own seeded RNG (a fixed number of draws per
event, so a run on the simulated clock is reproduced exactly), and timed episodes start
and end at the events nearest their times. Injection starts at the first IMU burst read
(the drivers are up by then; a fault during bring-up would only stop the start-up), and
every time in the spec counts from then. :attr:`World.injected` counts what was injected
and what of it reached a driver, so that tests and the soak can hold the drivers'
counters against it. In real time the counts are also logged every 10 s.
"""

from __future__ import annotations

import contextlib
import ctypes
import dataclasses
import logging
import math
import os
import select
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Final, Protocol

import numpy as np

from sinsd.conventions import NS_PER_S
from sinsd.hw.bus import Edge
from sinsd.hw.emulated import (
    ADIS_INTERNAL_RATE_HZ,
    Adis16470Faults,
    Adis16470Model,
    Rm3100Faults,
    Rm3100Model,
    rm3100_axis_time_ns,
)
from sinsd.hw.emulated.adis16470 import ADIS16470_ADDR
from sinsd.hw.emulated.rm3100 import RM3100_ADDR
from sinsd.sim.sensor_errors import (
    Adis16470ErrorParams,
    Adis16470Errors,
    FieldOffset,
    MagneticEnvironment,
    Rm3100ErrorParams,
    Rm3100Errors,
)
from sinsd.sim.trajectory import (
    SCENARIOS,
    Trajectory,
    TruthState,
    earth_rate_b_rad_s,
    make_trajectory,
)

if TYPE_CHECKING:
    from types import TracebackType

__all__ = [
    "COUNTER_JUMP_SAMPLES",
    "DEFAULT_START_NS",
    "MAG_DISTURBANCE_UT",
    "TIME_JUMP_NS",
    "EdgeFaults",
    "Injected",
    "InjectionSpec",
    "SimClock",
    "SimDataReady",
    "World",
    "WorldFaults",
]

DEFAULT_START_NS: Final = 1_000_000_000
"""Where the simulated CLOCK_MONOTONIC starts (1 s, so that no timestamp is 0)."""

_BLOCK_SAMPLES: Final = 250
"""Internal IMU samples generated per block (125 ms at 2 kHz, about 1 ms to make): small,
so that making one never holds up the real-time thread's events for long."""
_KEEP_BLOCKS: Final = 2 + -(-2000 // _BLOCK_SAMPLES)
"""Blocks kept: a decimation window (at most 2000 samples) or an interpolation, plus slack."""
_RT_RECHECK_S: Final = 0.02
"""Longest real-time sleep before the schedule is looked at again (a driver may reconfigure)."""
_RT_JOIN_S: Final = 2.0
_RT_PREPARE_S: Final = 100e-6
"""How long before an output the real-time thread makes its inputs: after the drivers'
read of the previous one, before its own time."""
_PR_SET_TIMERSLACK: Final = 29
_PR_GET_TIMERSLACK: Final = 30

COUNTER_JUMP_SAMPLES: Final = 3
"""Samples an injected ``counter_jump`` makes DATA_CNTR skip (it advances by 1 + this)."""
TIME_JUMP_NS: Final = 50_000_000
"""How far back an injected ``time_jump`` stamps one IMU data-ready edge."""
MAG_DISTURBANCE_UT: Final = (30.0, 0.0, 0.0)
MAG_SATURATION_UT: Final = (0.0, 0.0, 2000.0)
"""Field offset of an injected ``mag_saturation``, body frame: beyond the ±800 µT range."""
"""Field offset of an injected ``mag_disturbance``: 30 µT, nav frame (ENU: east)."""
_INJECT_LOG_S: Final = 10.0
"""Period of the injected-counts log line in real time."""

log = logging.getLogger("sinsd")


# --- clock ---------------------------------------------------------------------------------------


class SimClock:
    """The world's CLOCK_MONOTONIC, integer ns: simulated (jumps on demand) or real time.

    ``now_ns`` and ``sleep`` are what the drivers get as ``clock_ns`` and ``sleep``. On the
    simulated clock ``sleep`` hands the target time to the bound world, which performs
    every event up to it; unbound, it just moves the clock. Real-time mode reads
    ``time.monotonic_ns`` and sleeps for real.
    """

    def __init__(self, start_ns: int = DEFAULT_START_NS, *, realtime: bool = False) -> None:
        if not realtime and (isinstance(start_ns, bool) or int(start_ns) != start_ns):
            raise ValueError(f"start_ns must be an integer, got {start_ns!r}")
        self.realtime = realtime
        self._t_ns = int(start_ns)
        self._advance: Callable[[int], None] | None = None

    def bind(self, advance: Callable[[int], None]) -> None:
        """Have ``sleep`` call ``advance(target_ns)`` (the world) instead of jumping directly."""
        self._advance = advance

    def now_ns(self) -> int:
        """Current time, ns."""
        return time.monotonic_ns() if self.realtime else self._t_ns

    def sleep(self, seconds: float) -> None:
        """Let ``seconds`` pass (the world runs its events up to then on the simulated clock)."""
        if not math.isfinite(seconds) or seconds < 0:
            raise ValueError(f"sleep needs a finite, non-negative duration, got {seconds!r}")
        if self.realtime:
            time.sleep(seconds)
            return
        target = self._t_ns + math.ceil(seconds * NS_PER_S)
        if self._advance is not None:
            self._advance(target)
        else:
            self._set(target)

    def _set(self, t_ns: int) -> None:
        """Move the simulated clock to ``t_ns`` (world use); it never goes back."""
        if self.realtime:
            raise RuntimeError("a real-time SimClock cannot be set")
        if t_ns < self._t_ns:
            raise RuntimeError(f"SimClock cannot go back from {self._t_ns} to {t_ns} ns")
        self._t_ns = t_ns


# --- data-ready lines ----------------------------------------------------------------------------


@dataclass
class EdgeFaults:
    """Faults of one simulated data-ready line; fields may be changed at any time.

    *Missing* edges never reach the kernel (a glitch on the wire): no sequence number is
    used, so only the chip's own counter can reveal them. *Dropped* edges are seen by the
    kernel but lost before they are read (event FIFO overflow): they leave a gap in the
    sequence numbers, reported in ``Edge.lost``.
    """

    missing: int = 0
    """Upcoming edges that go missing (consumed as they fire)."""
    missing_probability: float = 0.0
    """Chance that any other edge goes missing."""
    dropped: int = 0
    """Upcoming edges the kernel drops (consumed as they fire)."""
    dropped_probability: float = 0.0
    """Chance that any other edge is dropped."""


class SimDataReady:
    """A simulated data-ready line implementing ``DataReady`` with a real pollable fd.

    The fd (an eventfd, or a pipe where there is none) is readable exactly while edges are
    pending, so ``select``/``poll``/``loop.add_reader`` work as on gpiod. Edges carry the
    simulated kernel timestamp and a sequence number starting at 1; like the kernel, the
    line keeps at most ``buffer_size`` pending edges and drops the oldest. On the
    simulated clock ``wait`` runs the world up to the next edge or the timeout, whichever
    comes first; in real time it blocks on the fd. Thread-safe: the world thread raises
    edges while the reader reads them.
    """

    def __init__(
        self,
        clock: SimClock,
        *,
        name: str = "data-ready",
        buffer_size: int = 1024,
        seed: int = 0,
        run_until: Callable[[int, Callable[[], bool]], bool] | None = None,
    ) -> None:
        if buffer_size < 1:
            raise ValueError(f"buffer_size must be >= 1, got {buffer_size}")
        self.name = name
        self.faults = EdgeFaults()
        self.buffer_size = buffer_size
        self.edges_raised = 0
        """Edges the line saw, including missing and dropped ones."""
        self.edges_missing = 0
        self.edges_dropped = 0
        """Edges dropped by fault injection or by buffer overflow."""
        self._clock = clock
        self._run_until = run_until
        self._rng = np.random.default_rng(seed)
        self._lock = threading.Lock()
        self._pending: deque[Edge] = deque()
        self._seq = 0
        self._last_read_seq = 0
        self._last_t_ns = -1
        self._closed = False
        if hasattr(os, "eventfd"):
            self._rfd = self._wfd = os.eventfd(0, os.EFD_NONBLOCK | os.EFD_CLOEXEC)
        else:  # pragma: no cover - eventfd is Linux-only
            self._rfd, self._wfd = os.pipe()
            os.set_blocking(self._rfd, False)
            os.set_blocking(self._wfd, False)

    # -- world side --

    def raise_edge(self, t_ns: int, *, stamp_ns: int | None = None) -> bool:
        """An edge with kernel timestamp ``t_ns``; True if it will be delivered.

        Timestamps must increase. ``stamp_ns`` is a different timestamp to deliver (an
        injected glitch; the order is still checked on ``t_ns``). After ``close`` edges
        are ignored.
        """
        with self._lock:
            if self._closed:
                return False
            if t_ns <= self._last_t_ns:
                raise ValueError(
                    f"{self.name}: edge at {t_ns} ns is not after the previous one "
                    f"({self._last_t_ns} ns)"
                )
            self._last_t_ns = t_ns
            self.edges_raised += 1
            f = self.faults
            if f.missing > 0 or (
                f.missing_probability > 0 and self._rng.random() < f.missing_probability
            ):
                f.missing = max(0, f.missing - 1)
                self.edges_missing += 1
                return False
            self._seq += 1
            if f.dropped > 0 or (
                f.dropped_probability > 0 and self._rng.random() < f.dropped_probability
            ):
                f.dropped = max(0, f.dropped - 1)
                self.edges_dropped += 1
                return False
            was_empty = not self._pending
            self._pending.append(Edge(t_ns if stamp_ns is None else stamp_ns, self._seq))
            if len(self._pending) > self.buffer_size:
                self._pending.popleft()  # the kernel drops the oldest event
                self.edges_dropped += 1
            if was_empty:
                self._signal()
            return True

    def _signal(self) -> None:
        if self._rfd == self._wfd:
            os.eventfd_write(self._wfd, 1)
        else:  # pragma: no cover
            os.write(self._wfd, b"\x01")

    def _drain(self) -> None:
        with contextlib.suppress(BlockingIOError):
            if self._rfd == self._wfd:
                os.eventfd_read(self._rfd)
            else:  # pragma: no cover
                while os.read(self._rfd, 4096):
                    pass

    def pending(self) -> int:
        """Edges waiting to be read."""
        with self._lock:
            return len(self._pending)

    # -- DataReady --

    def _check_open(self) -> None:
        if self._closed:
            raise ValueError(f"{self.name}: line is closed")

    def fileno(self) -> int:
        self._check_open()
        return self._rfd

    def read_events(self) -> list[Edge]:
        """All pending edges, oldest first, each with the count of edges lost before it."""
        with self._lock:
            self._check_open()
            if not self._pending:
                return []
            out = []
            for edge in self._pending:
                out.append(Edge(edge.t_ns, edge.seq, edge.seq - self._last_read_seq - 1))
                self._last_read_seq = edge.seq
            self._pending.clear()
            self._drain()
            return out

    def _has_pending(self) -> bool:
        return bool(self._pending)

    def wait(self, timeout_s: float) -> bool:
        self._check_open()
        if self._pending:
            return True
        if not timeout_s > 0:
            return False
        if self._clock.realtime:
            poller = select.poll()
            poller.register(self._rfd, select.POLLIN)
            return bool(poller.poll(math.ceil(timeout_s * 1000.0)))
        if self._run_until is None:
            self._clock.sleep(timeout_s)
            return bool(self._pending)
        deadline = self._clock.now_ns() + math.ceil(timeout_s * NS_PER_S)
        return self._run_until(deadline, self._has_pending)

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._pending.clear()
            os.close(self._rfd)
            if self._wfd != self._rfd:  # pragma: no cover
                os.close(self._wfd)

    def __enter__(self) -> SimDataReady:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"SimDataReady({self.name}, seq={self._seq}, pending={len(self._pending)})"


def _fine_timers() -> int | None:
    """The calling thread's timed waits end on time, not up to 50 µs late (Linux timer
    slack, a tenth of a 2 kHz period): the chips' outputs are due to the microsecond.
    Returns the slack in force afterwards, ns (None where there is none to set)."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None
    prctl.restype = ctypes.c_int
    prctl.argtypes = [ctypes.c_int] + [ctypes.c_ulong] * 4
    if prctl(_PR_SET_TIMERSLACK, 1, 0, 0, 0) != 0:
        log.debug("timer slack stays: %s", os.strerror(ctypes.get_errno()))
    return prctl(_PR_GET_TIMERSLACK, 0, 0, 0, 0)


# --- internal IMU sample stream -------------------------------------------------------------------


class _ImuStream:
    """The ADIS16470's internal samples: true motion through the error model, a block ahead.

    Sample j is taken at world time ``first_ns + j · period_ns``. Blocks also carry the true
    field in body axes at the same instants, which the magnetometer interpolates.
    """

    def __init__(
        self,
        world: World,
        first_ns: int,
        period_ns: float,
        errors: Adis16470Errors,
    ) -> None:
        self._world = world
        self.first_ns = first_ns
        self.period_ns = period_ns
        self._errors = errors
        self._blocks: deque[tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = deque()
        self._next_j = 0

    def time_ns(self, j: int) -> int:
        return self.first_ns + round(j * self.period_ns)

    def _generate(self) -> None:
        j0 = self._next_j
        j = np.arange(j0, j0 + _BLOCK_SAMPLES, dtype=np.float64)
        t_ns = self.first_ns + np.round(j * self.period_ns)
        truth = self._world.truth_at(t_ns)
        omega = truth.omega_b_rad_s
        if self._world.latitude_rad is not None:
            omega = omega + earth_rate_b_rad_s(truth.q_nb, self._world.latitude_rad)
        omega_m, f_m = self._errors.apply(omega, truth.f_b_m_s2)
        field = self._world.environment.field_b_uT(truth.t_s, truth.q_nb, truth.p_n_m)
        self._blocks.append((j0, t_ns, omega_m, f_m, field))
        self._next_j = j0 + _BLOCK_SAMPLES
        # Consumers only move forward; keep what the longest window can reach back to.
        while len(self._blocks) > _KEEP_BLOCKS:
            self._blocks.popleft()

    def prefetch(self, j: int) -> bool:
        """Make the block holding internal sample ``j`` if it is not made yet; True if so."""
        if self._next_j > j:
            return False
        self._generate()
        return True

    def _ensure(self, j0: int, j1: int) -> None:
        while self._next_j <= j1:
            self._generate()
        if j0 < self._blocks[0][0]:
            raise RuntimeError(f"internal IMU sample {j0} is no longer kept")

    def _rows(self, j0: int, j1: int, column: int) -> np.ndarray:
        """Rows j0..j1 inclusive of one block column, across block boundaries."""
        self._ensure(j0, j1)
        parts = []
        for start, *cols in self._blocks:
            end = start + _BLOCK_SAMPLES - 1
            if end < j0 or start > j1:
                continue
            a, b = max(j0, start) - start, min(j1, end) - start
            parts.append(cols[column][a : b + 1])
        return parts[0] if len(parts) == 1 else np.concatenate(parts)

    def window_mean(self, j0: int, j1: int) -> tuple[np.ndarray, np.ndarray]:
        """Mean measured rate (rad/s) and specific force (m/s²) of samples j0..j1."""
        j0 = max(j0, 0)
        return self._rows(j0, j1, 1).mean(axis=0), self._rows(j0, j1, 2).mean(axis=0)

    def field_at(self, t_ns: int) -> np.ndarray:
        """True field in body axes at world time ``t_ns``, µT (linear between samples)."""
        x = max(0.0, (t_ns - self.first_ns) / self.period_ns)
        j = math.floor(x)
        rows = self._rows(j, j + 1, 3)
        w = x - j
        return (1.0 - w) * rows[0] + w * rows[1]


# --- world --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class WorldFaults:
    """Fault-injection handles of a world: the chip models' faults and the lines' faults."""

    adis: Adis16470Faults
    rm3100: Rm3100Faults
    imu_drdy: EdgeFaults
    mag_drdy: EdgeFaults | None


class _LockedBus:
    """A chip model behind the world's lock (real-time mode: the world thread also uses it)."""

    def __init__(self, model: Adis16470Model | Rm3100Model, lock: threading.RLock) -> None:
        self.model = model
        self._lock = lock

    def transfer(self, tx: bytes) -> bytes:
        with self._lock:
            return self.model.transfer(tx)


# --- fault injection -----------------------------------------------------------------------------


class InjectionSpec(Protocol):
    """What the world injects (``sinsd.config.InjectSpec`` is one; sim does not import it).

    Probabilities per IMU output sample (``mag_spi_error``: per magnetometer measurement);
    episodes (start, duration) and times in s after injection starts."""

    checksum: float
    counter_jump: float
    drdy_miss: float
    drdy_drop: float
    imu_spi_error: float
    mag_spi_error: float
    mag_spi_burst: int
    imu_dead: tuple[tuple[float, float], ...]
    mag_dead: tuple[tuple[float, float], ...]
    mag_disturbance: tuple[tuple[float, float], ...]
    time_jump: tuple[float, ...]
    seed: int


@dataclass(slots=True)
class Injected:
    """What the world's fault injection did since it started; :attr:`World.injected` is a
    copy. Each ``*_read`` / ``*_failed*`` count is the part that reached a driver, which
    is what a driver's counter can be held against (``imu.stats.corrupt_bursts >=
    checksum_read + imu_dead_bursts``, ``imu.stats.bus_errors >= imu_spi_failed_burst``,
    ``mag.stats.bus_errors >= mag_spi_failed_data``)."""

    started_ns: int = -1
    """Clock time injection started (the first IMU burst read); -1: not yet."""
    checksum: int = 0
    """Bursts set to carry a bad checksum (at most one pending at a time)."""
    checksum_read: int = 0
    """Of those, bursts clocked out to a driver with the bad checksum."""
    counter_jump: int = 0
    """DATA_CNTR jumps, each skipping COUNTER_JUMP_SAMPLES samples."""
    drdy_miss: int = 0
    """IMU data-ready edges lost on the wire."""
    drdy_drop: int = 0
    """IMU data-ready edges the kernel dropped."""
    imu_spi_error: int = 0
    """IMU SPI transfers set to fail (at most one pending at a time)."""
    imu_spi_failed: int = 0
    """Of those, transfers that failed (a driver saw EIO)."""
    imu_spi_failed_burst: int = 0
    """Of those, burst reads (the data path, where the driver counts bus errors)."""
    mag_spi_error: int = 0
    """Magnetometer SPI error bursts (``mag_spi_burst`` transfers each, one at a time)."""
    mag_spi_failed: int = 0
    """Magnetometer transfers that failed."""
    mag_spi_failed_data: int = 0
    """Of those, STATUS and measurement reads (the data path)."""
    imu_dead: int = 0
    """Dead-IMU episodes begun."""
    imu_dead_bursts: int = 0
    """Burst reads answered by the stuck MISO (all zeros)."""
    mag_dead: int = 0
    """Dead-magnetometer episodes begun."""
    mag_disturbance: int = 0
    mag_saturation: int = 0
    """Field disturbance episodes begun."""
    time_jump: int = 0
    """IMU edges stamped TIME_JUMP_NS back."""

    def __str__(self) -> str:
        """``name=count`` for every count (what the daemon logs)."""
        counts = dataclasses.asdict(self)
        del counts["started_ns"]
        return " ".join(f"{k}={v}" for k, v in counts.items())


_ADIS_BURST_CMD: Final = ADIS16470_ADDR["GLOB_CMD"]
"""First byte of the ADIS16470 burst command (0x6800)."""
_RM_DATA_READS: Final = frozenset(0x80 | RM3100_ADDR[r] for r in ("STATUS", "MX2"))
"""First bytes of the RM3100 reads on a driver's data path (STATUS, MX..MZ)."""
_N_IMU_DRAWS: Final = 5


def _active(episodes: tuple[tuple[float, float], ...], t_s: float) -> bool:
    return any(start <= t_s < start + length for start, length in episodes)


class _Injector:
    """The world's fault injection; every method runs under the world's lock (or on the
    simulated clock's single thread)."""

    def __init__(self, world: World, spec: InjectionSpec) -> None:
        self.world = world
        self.spec = spec
        imu_seq, mag_seq = np.random.SeedSequence(int(spec.seed)).spawn(2)
        self._imu_rng = np.random.default_rng(imu_seq)
        self._mag_rng = np.random.default_rng(mag_seq)
        self.counts = Injected()
        self._jumps = sorted(spec.time_jump)
        self._imu_dead_on = False
        self._mag_dead_on = False
        self._disturbed_on = False
        self._saturated_on = False
        self._dead_before: dict[str, str | None] = {}
        """Each chip's fault before its dead episode, while one lasts."""
        self._checksum_pending = 0
        self._imu_spi_pending = 0
        self._mag_spi_pending = 0
        self._jump_now = False
        self._miss = False
        self._drop = False
        self._next_log_ns = 0

    @property
    def started(self) -> bool:
        return self.counts.started_ns >= 0

    def start(self, now_ns: int) -> None:
        w, spec = self.world, self.spec
        self.counts.started_ns = now_ns
        self._next_log_ns = now_ns + round(_INJECT_LOG_S * NS_PER_S)
        t0_s = float(w.time_s(now_ns))
        offsets = tuple(
            FieldOffset(t0_s + a, t0_s + a + d, MAG_DISTURBANCE_UT, "n", min(0.5, d / 2))
            for a, d in spec.mag_disturbance
        ) + tuple(
            FieldOffset(t0_s + a, t0_s + a + d, MAG_SATURATION_UT, "b", min(0.05, d / 2))
            for a, d in spec.mag_saturation
        )
        if offsets:
            env = w.environment
            w.environment = dataclasses.replace(env, disturbances=env.disturbances + offsets)
        log.info("simulated faults: injecting %s from now (CLOCK_MONOTONIC %d ns)", spec, now_ns)

    def _t_s(self, now_ns: int) -> float:
        return (now_ns - self.counts.started_ns) / NS_PER_S

    def _toggle_dead(self, f: Any, chip: str, t: float) -> bool:
        """Start (MISO stuck at zeros) or end a chip's dead episode; True when it starts."""
        before = self._dead_before
        if chip not in before:
            before[chip], f.dead = f.dead, "zeros"
            log.warning("simulated faults: %s MISO stuck at zeros (t = %.3f s)", chip, t)
            return True
        f.dead = before.pop(chip)
        log.warning("simulated faults: %s answers again (t = %.3f s)", chip, t)
        return False

    def episodes(self, now_ns: int) -> None:
        """Start and end the timed episodes due at ``now_ns``."""
        spec, c = self.spec, self.counts
        t = self._t_s(now_ns)
        if spec.imu_dead and _active(spec.imu_dead, t) != self._imu_dead_on:
            self._imu_dead_on = self._toggle_dead(self.world.adis.faults, "ADIS16470", t)
            c.imu_dead += self._imu_dead_on
        if spec.mag_dead and _active(spec.mag_dead, t) != self._mag_dead_on:
            self._mag_dead_on = self._toggle_dead(self.world.rm3100.faults, "RM3100", t)
            c.mag_dead += self._mag_dead_on
        if spec.mag_saturation and _active(spec.mag_saturation, t) != self._saturated_on:
            self._saturated_on = not self._saturated_on
            c.mag_saturation += self._saturated_on
            log.warning(
                "simulated faults: magnetometer saturation (2000 µT) %s (t = %.3f s)",
                "begins" if self._saturated_on else "ends",
                t,
            )
        if spec.mag_disturbance and _active(spec.mag_disturbance, t) != self._disturbed_on:
            self._disturbed_on = not self._disturbed_on
            if self._disturbed_on:
                c.mag_disturbance += 1
            log.warning(
                "simulated faults: magnetic disturbance of 30 µT %s (t = %.3f s)",
                "begins" if self._disturbed_on else "ends",
                t,
            )

    def before_imu_tick(self, now_ns: int) -> None:
        """An IMU output instant: episodes, this instant's draws, the chip's faults set."""
        self.episodes(now_ns)
        spec, c, f = self.spec, self.counts, self.world.adis.faults
        u = self._imu_rng.random(_N_IMU_DRAWS)
        # A due time jump takes this instant alone, so that its sample reaches the
        # pipeline with the stamp that went back (while the chip answers).
        self._jump_now = bool(self._jumps) and self._t_s(now_ns) >= self._jumps[0]
        self._jump_now = self._jump_now and not self._imu_dead_on
        if self._jump_now:
            self._miss = self._drop = False
            return
        if u[0] < spec.checksum and self._checksum_pending == 0:
            f.corrupt_checksum += 1
            self._checksum_pending += 1
            c.checksum += 1
        if u[1] < spec.counter_jump:
            f.counter_jump += COUNTER_JUMP_SAMPLES
            c.counter_jump += 1
        if u[2] < spec.imu_spi_error and self._imu_spi_pending == 0 and f.spi_error >= 0:
            f.spi_error += 1
            self._imu_spi_pending += 1
            c.imu_spi_error += 1
        self._miss = bool(u[3] < spec.drdy_miss)
        self._drop = bool(u[4] < spec.drdy_drop) and not self._miss

    def imu_edge(self, t_edge_ns: int) -> int | None:
        """The chip produced a sample with an edge at ``t_edge_ns``: the line's faults for
        it set; the timestamp to deliver instead, if any."""
        c, f = self.counts, self.world.imu_drdy.faults
        if self._jump_now:
            self._jumps.pop(0)
            c.time_jump += 1
            return t_edge_ns - TIME_JUMP_NS
        if self._miss:
            f.missing += 1
            c.drdy_miss += 1
        elif self._drop:
            f.dropped += 1
            c.drdy_drop += 1
        return None

    def mag_measurement(self, now_ns: int) -> None:
        """A magnetometer measurement completed: episodes, its draw."""
        self.episodes(now_ns)
        spec, f = self.spec, self.world.rm3100.faults
        u = self._mag_rng.random()
        if u < spec.mag_spi_error and self._mag_spi_pending == 0 and f.spi_error >= 0:
            n = int(spec.mag_spi_burst)
            f.spi_error += n
            self._mag_spi_pending += n
            self.counts.mag_spi_error += 1

    def imu_transfer(self, model: Adis16470Model, tx: bytes) -> bytes:
        """A transfer to the ADIS16470, watched: start at the first burst; count what the
        injected faults did to it."""
        burst = len(tx) >= 2 and tx[0] == _ADIS_BURST_CMD and tx[1] == 0
        if burst and not self.started:
            self.start(self.world.clock.now_ns())
        c, f = self.counts, model.faults
        corrupt_before = f.corrupt_checksum
        dead = self._imu_dead_on and f.dead is not None
        try:
            rx = model.transfer(tx)
        except OSError:
            if self._imu_spi_pending > 0:
                self._imu_spi_pending -= 1
                c.imu_spi_failed += 1
                c.imu_spi_failed_burst += burst
            raise
        if burst:
            if dead:
                c.imu_dead_bursts += 1
            elif f.corrupt_checksum < corrupt_before and self._checksum_pending > 0:
                self._checksum_pending -= 1
                c.checksum_read += 1
        return rx

    def mag_transfer(self, model: Rm3100Model, tx: bytes) -> bytes:
        try:
            return model.transfer(tx)
        except OSError:
            if self._mag_spi_pending > 0:
                c = self.counts
                self._mag_spi_pending -= 1
                c.mag_spi_failed += 1
                c.mag_spi_failed_data += bool(tx) and tx[0] in _RM_DATA_READS
            raise

    def log_due(self, now_ns: int) -> str | None:
        """The counts as a log line, once every _INJECT_LOG_S (real time)."""
        if not self.started or now_ns < self._next_log_ns:
            return None
        self._next_log_ns = now_ns + round(_INJECT_LOG_S * NS_PER_S)
        return f"simulated faults injected by {now_ns} ns: {self.counts}"


class _InjectedBus:
    """A chip model's SpiBus with the injector watching (behind the world's lock in real
    time)."""

    def __init__(
        self,
        model: Adis16470Model | Rm3100Model,
        transfer: Callable[[bytes], bytes],
        lock: threading.RLock | None,
    ) -> None:
        self.model = model
        self._transfer = transfer
        self._lock = lock

    def transfer(self, tx: bytes) -> bytes:
        if self._lock is None:
            return self._transfer(tx)
        with self._lock:
            return self._transfer(tx)


class World:
    """A scenario's truth driving the emulated chips on a simulated or real-time clock.

    ``imu_rate_hz`` and ``mag_rate_hz`` are the rates the acquisition is to configure (the
    chips power up at 2000 Hz and idle); the world itself follows whatever the chips are
    set to. ``imu_clock_offset`` / ``mag_clock_offset`` are fractional frequency errors of
    the two chips' clocks (None: drawn from the seed, uniform within
    ``±imu_clock_offset_max`` / ``±mag_clock_offset_max``). Data-ready timestamps are the
    true instant plus a latency of ``edge_latency_ns`` with ``edge_jitter_ns`` rms jitter
    (never negative). ``latitude_rad`` adds the Earth's rotation to the gyro input.
    ``history`` bounds the records of event times (``imu_edge_ns``, ``mag_measurement_ns``).
    ``inject`` has the world inject faults itself (see the module's notes; counts in
    :attr:`injected`).
    Error models default to the data-sheet figures with a representative hard and soft
    iron (``Rm3100ErrorParams()``); pass ``*.ideal()`` for error-free sensors.
    """

    def __init__(
        self,
        scenario: str | Trajectory,
        duration_s: float,
        *,
        seed: int = 0,
        imu_rate_hz: float = 200.0,
        mag_rate_hz: float = 100.0,
        realtime: bool = False,
        mag_drdy_line: bool = False,
        imu_errors: Adis16470ErrorParams | None = None,
        mag_errors: Rm3100ErrorParams | None = None,
        environment: MagneticEnvironment | None = None,
        imu_clock_offset: float | None = None,
        imu_clock_offset_max: float = 0.005,
        mag_clock_offset: float | None = None,
        mag_clock_offset_max: float = 0.02,
        edge_latency_ns: int = 15_000,
        edge_jitter_ns: int = 5_000,
        temp_c: float = 25.0,
        latitude_rad: float | None = None,
        start_ns: int = DEFAULT_START_NS,
        history: int = 100_000,
        inject: InjectionSpec | None = None,
    ) -> None:
        if isinstance(scenario, Trajectory):
            self.trajectory = scenario
        elif scenario in SCENARIOS:
            self.trajectory = make_trajectory(scenario, duration_s, seed)
        else:
            raise ValueError(
                f"unknown scenario {scenario!r}; known scenarios: {', '.join(SCENARIOS)}"
            )
        for name, rate in (("imu_rate_hz", imu_rate_hz), ("mag_rate_hz", mag_rate_hz)):
            if not (math.isfinite(rate) and rate > 0):
                raise ValueError(f"{name} must be a positive finite rate, got {rate!r}")
        for name, value in (
            ("imu_clock_offset_max", imu_clock_offset_max),
            ("mag_clock_offset_max", mag_clock_offset_max),
        ):
            if not 0.0 <= value < 0.5:
                raise ValueError(f"{name} must be in [0, 0.5), got {value!r}")
        if edge_latency_ns < 0 or edge_jitter_ns < 0:
            raise ValueError("edge_latency_ns and edge_jitter_ns must be >= 0")
        if history < 1:
            raise ValueError(f"history must be >= 1, got {history!r}")
        self.duration_s = float(duration_s)
        self.seed = seed
        self.imu_rate_hz = float(imu_rate_hz)
        self.mag_rate_hz = float(mag_rate_hz)
        self.realtime = realtime
        self.latitude_rad = latitude_rad
        self.environment = environment if environment is not None else MagneticEnvironment()
        self.edge_latency_ns = int(edge_latency_ns)
        self.edge_jitter_ns = int(edge_jitter_ns)

        seeds = [int(s.generate_state(1)[0]) for s in np.random.SeedSequence(seed).spawn(7)]
        draw = np.random.default_rng(seeds[0])
        self.imu_clock_offset = (
            float(draw.uniform(-imu_clock_offset_max, imu_clock_offset_max))
            if imu_clock_offset is None
            else float(imu_clock_offset)
        )
        self.mag_clock_offset = (
            float(draw.uniform(-mag_clock_offset_max, mag_clock_offset_max))
            if mag_clock_offset is None
            else float(mag_clock_offset)
        )
        for name, value in (
            ("imu_clock_offset", self.imu_clock_offset),
            ("mag_clock_offset", self.mag_clock_offset),
        ):
            if not (math.isfinite(value) and -0.5 < value < 0.5):
                raise ValueError(f"{name} must be a fraction in (-0.5, 0.5), got {value!r}")
        self._timing_rng = np.random.default_rng(seeds[1])

        self.clock = SimClock(start_ns, realtime=realtime)
        self.t0_ns = self.clock.now_ns()
        """Clock time of scenario time 0 (power-on of both chips)."""
        self._lock = threading.RLock()

        internal_hz = ADIS_INTERNAL_RATE_HZ * (1.0 + self.imu_clock_offset)
        self.imu_errors = Adis16470Errors(imu_errors, rate_hz=internal_hz, seed=seeds[2])
        self.mag_errors = Rm3100Errors(mag_errors, seed=seeds[3])
        self.adis = Adis16470Model(self.clock.now_ns)
        self.adis.temp_c = float(temp_c)
        self.rm3100 = Rm3100Model(self._mag_chip_ns)
        self.imu_drdy = SimDataReady(
            self.clock, name="ADIS16470 DR", seed=seeds[4], run_until=self.run_until
        )
        self.mag_drdy = (
            SimDataReady(self.clock, name="RM3100 DRDY", seed=seeds[5], run_until=self.run_until)
            if mag_drdy_line
            else None
        )
        self.clock.bind(self.advance_to)
        self._injector = _Injector(self, inject) if inject else None

        period_ns = NS_PER_S / internal_hz
        phase_ns = int(np.random.default_rng(seeds[6]).uniform(0.0, period_ns))
        self._stream = _ImuStream(self, self.t0_ns + phase_ns, period_ns, self.imu_errors)
        self._imu_j = 0  # internal sample of the next output
        self._imu_means: tuple[int, int, np.ndarray, np.ndarray] | None = None
        """(last internal sample, samples, mean rate, mean specific force) of the next
        output, made ahead in real time (see ``_realtime_loop``)."""
        self._imu_event_ns = self._edge_time(self._stream.time_ns(0))
        self._last_imu_edge_ns = -1
        self._mag_prepared_for: int | None = None  # chip time of the DRDY the field is set for
        self._mag_prepared_mid_ns = 0
        self._last_mag_edge_ns = -1

        self.imu_outputs = 0
        """Output instants so far (DR pulses the chip would give when not busy)."""
        self.imu_busy_skips = 0
        """Output instants at which the chip was busy and produced no sample."""
        self.mag_completions = 0
        """3-axis measurements completed (DRDY set)."""
        self.imu_edge_ns: deque[int] = deque(maxlen=history)
        """Kernel timestamps of the IMU samples the chip produced (the latest ``history``)."""
        self.mag_measurement_ns: deque[int] = deque(maxlen=history)
        """World times of the middle of each completed magnetometer measurement, where its
        field was taken (the latest ``history``; the self test's end appears too)."""

        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._running = threading.Event()
        self.timer_slack_ns: int | None = None
        """The real-time thread's timer slack once it runs, ns (None: not known)."""
        self._thread_error: BaseException | None = None

    # -- public --

    @property
    def faults(self) -> WorldFaults:
        return WorldFaults(
            self.adis.faults,
            self.rm3100.faults,
            self.imu_drdy.faults,
            None if self.mag_drdy is None else self.mag_drdy.faults,
        )

    def imu_bus(self) -> Adis16470Model | _LockedBus | _InjectedBus:
        """The ADIS16470's SpiBus: the model itself, behind the world's lock in real time
        (and watched by the injector when injecting)."""
        inj, adis = self._injector, self.adis
        lock = self._lock if self.realtime else None
        if inj is not None:
            return _InjectedBus(adis, lambda tx: inj.imu_transfer(adis, tx), lock)
        return _LockedBus(adis, self._lock) if self.realtime else adis

    def mag_bus(self) -> Rm3100Model | _LockedBus | _InjectedBus:
        """The RM3100's SpiBus: the model itself, behind the world's lock in real time
        (and watched by the injector when injecting)."""
        inj, rm = self._injector, self.rm3100
        lock = self._lock if self.realtime else None
        if inj is not None:
            return _InjectedBus(rm, lambda tx: inj.mag_transfer(rm, tx), lock)
        return _LockedBus(rm, self._lock) if self.realtime else rm

    @property
    def injected(self) -> Injected:
        """A copy of the injection's counts (all zero without ``inject``)."""
        if self._injector is None:
            return Injected()
        with self._lock:
            return dataclasses.replace(self._injector.counts)

    @property
    def imu_output_rate_hz(self) -> float:
        """The ADIS16470's true output rate at its present DEC_RATE, world clock, Hz."""
        return self.adis.output_rate_hz * (1.0 + self.imu_clock_offset)

    @property
    def mag_output_rate_hz(self) -> float:
        """The RM3100's true continuous-mode rate at its present TMRC, world clock, Hz."""
        return NS_PER_S / self.rm3100.cmm_period_ns * (1.0 + self.mag_clock_offset)

    @property
    def end_ns(self) -> int:
        """Clock time at which the scenario's designed motion ends."""
        return self.t0_ns + round(self.duration_s * NS_PER_S)

    def time_s(self, t_ns: int | np.ndarray) -> float | np.ndarray:
        """Scenario time of clock time(s) ``t_ns``, s."""
        return (np.asarray(t_ns, dtype=np.float64) - self.t0_ns) / NS_PER_S

    def truth_at(self, t_ns: int | np.ndarray) -> TruthState:
        """True state at clock time(s) ``t_ns``: ENU, body = chip axes, ``t_s`` scenario time."""
        return self.trajectory.truth(self.time_s(t_ns))

    def truth_field_s_uT(self, t_ns: int) -> np.ndarray:
        """True field at the magnetometer, chip axes, µT (before sensor errors)."""
        return self._stream.field_at(t_ns)

    def advance_to(self, t_ns: int) -> None:
        """Perform every event up to ``t_ns`` and leave the simulated clock there."""
        self.run_until(t_ns)

    def run_until(self, deadline_ns: int, until: Callable[[], bool] | None = None) -> bool:
        """Perform events in time order up to ``deadline_ns``; stop early once ``until()``.

        Returns ``until()`` (False without a condition). The clock is left at the event
        that satisfied the condition, else at the deadline. Simulated clock only.
        """
        if self.realtime:
            raise RuntimeError(
                "World.run_until drives the simulated clock; this world runs in real time"
            )
        clock = self.clock
        while True:
            if until is not None and until():
                return True
            t_next = self._next_event_ns()
            if t_next > deadline_ns:
                break
            self._perform_due(t_next)  # each event moves the clock to its own time
        clock._set(max(clock.now_ns(), deadline_ns))
        return until() if until is not None else False

    @property
    def thread_native_id(self) -> int | None:
        """The real-time thread's native id while it runs (for status and ``top -H``)."""
        t = self._thread
        return None if t is None else t.native_id

    def start(self) -> None:
        """Real-time mode: start the thread that performs events as their time comes."""
        if not self.realtime:
            raise RuntimeError(
                "World.start is for real-time worlds; a simulated one runs on demand"
            )
        if self._thread is not None:
            return
        self._stop.clear()
        self._running.clear()
        self._thread = threading.Thread(
            target=self._realtime_loop, name="sinsd-sim-world", daemon=True
        )
        self._thread.start()
        self._running.wait(_RT_JOIN_S)  # its timers are set before the first event

    def stop(self) -> None:
        """Stop the real-time thread (if any); re-raise an error it died of."""
        thread = self._thread
        if thread is not None:
            self._stop.set()
            thread.join(_RT_JOIN_S)
            self._thread = None
        err, self._thread_error = self._thread_error, None
        if err is not None:
            raise RuntimeError("the simulated world's thread failed") from err

    def close(self) -> None:
        """Stop the world and close its data-ready lines."""
        try:
            self.stop()
        finally:
            self.imu_drdy.close()
            if self.mag_drdy is not None:
                self.mag_drdy.close()

    def __enter__(self) -> World:
        if self.realtime:
            self.start()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # -- RM3100 clock --

    def _mag_chip_ns(self) -> int:
        """The RM3100's own time base: world time since power-on scaled by 1 + offset."""
        return self.t0_ns + math.floor(
            (self.clock.now_ns() - self.t0_ns) * (1.0 + self.mag_clock_offset)
        )

    def _mag_world_ns(self, chip_ns: int) -> int:
        """Earliest world time at which the RM3100's clock reads at least ``chip_ns``."""
        k = 1.0 + self.mag_clock_offset
        t = self.t0_ns + math.ceil((chip_ns - self.t0_ns) / k)
        while self.t0_ns + math.floor((t - self.t0_ns) * k) < chip_ns:
            t += 1
        return t

    # -- events --

    def _edge_time(self, t_ns: int) -> int:
        """Kernel timestamp of a data-ready edge whose true instant is ``t_ns``."""
        if self.edge_jitter_ns == 0:
            return t_ns + self.edge_latency_ns
        lat = self.edge_latency_ns + self.edge_jitter_ns * float(self._timing_rng.standard_normal())
        return t_ns + max(0, round(lat))

    def _next_mag_ns(self) -> int | None:
        """World time of the next RM3100 DRDY-setting completion; its field made ready."""
        chip_ns = self.rm3100.next_ready_ns()
        prepared = self._mag_prepared_for
        if prepared is not None and chip_ns != prepared and prepared <= self._mag_chip_ns():
            # The measurement prepared for completed without the world's event: in real time
            # the thread woke after it (or a driver's transfer got there first).
            self._mag_completed(self._mag_world_ns(prepared), was_high=False)
        if chip_ns is None:
            return None
        if chip_ns != self._mag_prepared_for:
            # The measurement ending at chip_ns started no earlier than the previous
            # completion, which has been performed: its axes have not sampled yet.
            axes_ns = sum(rm3100_axis_time_ns(self.rm3100.cycle_count(a)) for a in range(3))
            mid_ns = self._mag_world_ns(chip_ns - axes_ns // 2)
            true_uT = self._stream.field_at(mid_ns)
            self.rm3100.field_s_uT = self.mag_errors.apply(true_uT[None, :])[0]
            self._mag_prepared_for = chip_ns
            self._mag_prepared_mid_ns = mid_ns
        return self._mag_world_ns(chip_ns)

    def _next_event_ns(self) -> int:
        t_mag = self._next_mag_ns()
        return self._imu_event_ns if t_mag is None else min(self._imu_event_ns, t_mag)

    def _perform_due(self, now_ns: int) -> None:
        """Perform every event due at or before ``now_ns``, in time order.

        On the simulated clock each event first moves the clock to its own time.
        """
        for _ in range(1_000_000):
            t_mag = self._next_mag_ns()
            if t_mag is not None and t_mag <= now_ns and t_mag <= self._imu_event_ns:
                self._mag_event(t_mag)
            elif self._imu_event_ns <= now_ns:
                self._imu_event()
            else:
                return
        raise RuntimeError("simulated world: too many events at one instant")

    def _imu_event(self) -> None:
        adis = self.adis
        t_edge = self._imu_event_ns
        if not self.realtime:
            self.clock._set(max(self.clock.now_ns(), t_edge))
        n = adis.dec_rate + 1
        omega, f = self._means_ahead(self._imu_j, n) or self._stream.window_mean(
            self._imu_j - n + 1, self._imu_j
        )
        adis.omega_s_rad_s = omega
        adis.f_s_m_s2 = f
        self.imu_outputs += 1
        inj = self._injector
        if inj is not None and inj.started:
            inj.before_imu_tick(t_edge)
        if adis.tick():
            # Timestamps must increase even when jitter exceeds a 2 kHz period's margin.
            t_edge = max(t_edge, self._last_imu_edge_ns + 1)
            self._last_imu_edge_ns = t_edge
            stamp = inj.imu_edge(t_edge) if inj is not None and inj.started else None
            self.imu_edge_ns.append(t_edge if stamp is None else stamp)
            self.imu_drdy.raise_edge(t_edge, stamp_ns=stamp)
        else:
            self.imu_busy_skips += 1
        self._imu_j += adis.dec_rate + 1
        self._imu_event_ns = max(
            self._edge_time(self._stream.time_ns(self._imu_j)), self._last_imu_edge_ns + 1
        )

    def _means_ahead(self, j: int, n: int) -> tuple[np.ndarray, np.ndarray] | None:
        """The means (rate, specific force) of the ``n`` internal samples ending at ``j``
        if ``_prepare_imu`` made them, else None."""
        ahead = self._imu_means
        if ahead is not None and ahead[0] == j and ahead[1] == n:
            return ahead[2], ahead[3]
        return None

    def _prepare_imu(self) -> bool:
        """Make the next output's inputs (its internal samples' means) ahead, so that its
        edge waits for nothing but the tick; False if they are made already."""
        j, n = self._imu_j, self.adis.dec_rate + 1
        if self._means_ahead(j, n) is not None:
            return False
        self._imu_means = (j, n, *self._stream.window_mean(j - n + 1, j))
        return True

    def _mag_event(self, t_ns: int) -> None:
        rm = self.rm3100
        line = self.mag_drdy
        # On the simulated clock nothing touched the chip since the last event, so its DRDY
        # level now is the level just before the completion: an edge only if it rises. In
        # real time a read may have raced the wake-up; every completion then gets an edge,
        # which is harmless because the driver confirms each one over SPI.
        was_high = rm.drdy if line is not None and not self.realtime else False
        if not self.realtime:
            self.clock._set(max(self.clock.now_ns(), t_ns))
        rm.update()
        self._mag_completed(t_ns, was_high)

    def _mag_completed(self, t_ns: int, was_high: bool) -> None:
        """Book a DRDY-setting completion at ``t_ns``; raise the DRDY line if it rose."""
        self.mag_completions += 1
        self.mag_measurement_ns.append(self._mag_prepared_mid_ns)
        self._mag_prepared_for = None
        inj = self._injector
        if inj is not None and inj.started:
            inj.mag_measurement(t_ns)
        line = self.mag_drdy
        if line is not None and not was_high:
            t_edge = max(self._edge_time(t_ns), self._last_mag_edge_ns + 1)
            self._last_mag_edge_ns = t_edge
            line.raise_edge(t_edge)

    # -- real time --

    def _realtime_loop(self) -> None:
        self.timer_slack_ns = _fine_timers()
        self._running.set()
        try:
            while not self._stop.is_set():
                with self._lock:
                    t_next = self._next_event_ns()
                delay_s = (t_next - time.monotonic_ns()) / NS_PER_S
                if delay_s > 0:
                    # Make upcoming samples while idle and outside the lock (the stream is
                    # this thread's alone): inside it, the drivers' transfers would wait.
                    if self._stream.prefetch(self._imu_j + _BLOCK_SAMPLES // 2):
                        continue
                    if delay_s > _RT_PREPARE_S:
                        self._stop.wait(min(delay_s - _RT_PREPARE_S, _RT_RECHECK_S))
                    elif not self._prepare_imu():
                        self._stop.wait(delay_s)
                    continue
                with self._lock:
                    now = time.monotonic_ns()
                    self._perform_due(now)
                    line = None if self._injector is None else self._injector.log_due(now)
                if line is not None:
                    log.info("%s", line)
        except BaseException as e:  # surfaced by stop(); the lines then simply go quiet
            self._thread_error = e
