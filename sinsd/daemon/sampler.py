"""The sampling loop in a process of its own (``[daemon] sampler = "process"``).

At 2 kHz a sample is due every 500 µs. Sharing one interpreter (one GIL) with the
navigator, the publishers and Zenoh's callbacks, the reader is sometimes later than that
and the ADIS16470 overwrites a sample. Here a child process (a fresh interpreter: no
threads, locks or Zenoh session inherited) brings the chips up
(:func:`~sinsd.daemon.factory.open_sensors`) and runs
:func:`~sinsd.daemon.sensors.run_sync` on CLOCK_MONOTONIC with the daemon's SCHED_FIFO
priority and CPU affinity: samples are read and stamped at their data-ready edges as in
the inline loop, a chip that fails is taken out and re-probed as there, and each sample
is written to a pipe as one record. The daemon's asyncio loop reads the pipe and hands
the samples to the pipeline in the order they were read. The chips' counters follow on
the same pipe every 0.1 s and whenever a chip leaves or rejoins service, so the status
reads them as from drivers in the same process.

Nothing is dropped between the processes: the pipe holds six seconds at 2 kHz (1 MiB
where the system allows it, else 64 KiB, 0.4 s), and should the daemon fall further
behind, the child's
write blocks, the chip counts the samples it overwrote (DATA_CNTR) and the stall shows
in the counters as for a late inline loop. The child ends with the daemon: SIGTERM from
:meth:`SamplerProcess.close`, ``PR_SET_PDEATHSIG`` if the daemon dies, a broken pipe
otherwise. A child that ends on its own (no IMU sample for ``imu_timeout_s``, a crash)
is a fatal error of the daemon, with the child's reason.

Records: ``<II`` (kind, payload bytes), then the payload, little-endian.
"""

from __future__ import annotations

import contextlib
import dataclasses
import fcntl
import logging
import os
import pickle
import select
import signal
import struct
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

from sinsd.config import DaemonConfig, HardwareConfig, SimConfig
from sinsd.conventions import NS_PER_S
from sinsd.daemon.sensors import SensorCounters
from sinsd.hw.adis16470 import Adis16470Stats, DiagStat
from sinsd.hw.bus import HardwareError
from sinsd.hw.rm3100 import Rm3100Stats
from sinsd.samples import ImuSample, MagSample
from sinsd.transport.status import Sched

__all__ = [
    "Receiver",
    "SamplerError",
    "SamplerProcess",
    "decode",
    "imu_record",
    "mag_record",
    "pack_imu",
    "pack_mag",
]

log = logging.getLogger("sinsd")

_HEAD = struct.Struct("<II")
KIND_IMU, KIND_MAG, KIND_STATS, KIND_STATE, KIND_FATAL = 1, 2, 3, 4, 5
# Chip axes; t_ns CLOCK_MONOTONIC. IMU: t_ns, ω rad/s (3), f m/s² (3), temperature °C,
# missed, DIAG_STAT. Field: t_ns, µT (3, uncalibrated), timestamp half-width ns.
_IMU = struct.Struct("<q7dIi")
_MAG = struct.Struct("<q3dq")
_MAX_RECORD = 1 << 12
"""No record is longer: a header claiming more means the stream is out of step."""
_STATE_HEAD = struct.Struct("<II")

STATS_PERIOD_S = 0.1
"""How often the child sends the chips' counters."""
_PIPE_BYTES = 1 << 20
_START_TIMEOUT_S = 60.0
"""Bring-up (imports, magnetometer self test, IMU configuration) must end within this."""
_STOP_TIMEOUT_S = 2.0
"""The child's stop must fit the unit's TimeoutStopSec (5 s) with the daemon's own."""
_READ_BYTES = 1 << 14
"""What the daemon reads from the pipe per wake: about 200 samples."""
_EXIT_TERMINATED = 128 + signal.SIGTERM
"""The child's exit status after a SIGTERM (the shell's convention)."""


class SamplerError(HardwareError):
    """The sampling process failed to start or ended."""


_FORMATS = {"int": "q", "float": "d", "DiagStat": "q"}


def _fields(cls: type) -> tuple[tuple[str, str], ...]:
    """(name, struct format) of a counters dataclass; a field of another type is an
    error here rather than a value truncated on the way."""
    out = []
    for f in dataclasses.fields(cls):
        t = f.type if isinstance(f.type, str) else getattr(f.type, "__name__", str(f.type))
        if t not in _FORMATS:
            raise TypeError(f"{cls.__name__}.{f.name}: {t} cannot cross the sampler's pipe")
        out.append((f.name, _FORMATS[t]))
    return tuple(out)


_TIMING_FIELDS = (("polls", "q"), ("early_windows", "q"))
_STATS_GROUPS = (
    ("imu", _fields(Adis16470Stats)),
    ("counters", _fields(SensorCounters)),
    ("mag", _fields(Rm3100Stats)),
    ("timing", _TIMING_FIELDS),
)
_STATS = struct.Struct("<" + "".join(fmt for _, fs in _STATS_GROUPS for _, fmt in fs))


def _record(kind: int, payload: bytes) -> bytes:
    return _HEAD.pack(kind, len(payload)) + payload


def imu_record() -> bytearray:
    """A buffer for one IMU record, to pack samples into with :func:`pack_imu`."""
    return bytearray(_record(KIND_IMU, bytes(_IMU.size)))


def mag_record() -> bytearray:
    """A buffer for one field record, to pack samples into with :func:`pack_mag`."""
    return bytearray(_record(KIND_MAG, bytes(_MAG.size)))


def pack_imu(rec: bytearray, s: ImuSample) -> bytearray:
    """``s`` into the IMU record ``rec`` (in place, nothing allocated); ``rec``."""
    w, f = s.omega_s_rad_s, s.f_s_m_s2
    _IMU.pack_into(
        rec, _HEAD.size, s.t_ns, w[0], w[1], w[2], f[0], f[1], f[2], s.temp_c, s.missed, s.diag
    )
    return rec


def pack_mag(rec: bytearray, m: MagSample) -> bytearray:
    """``m`` into the field record ``rec`` (in place); ``rec``."""
    b = m.mag_s_uT
    _MAG.pack_into(rec, _HEAD.size, m.t_ns, b[0], b[1], b[2], m.t_sigma_ns)
    return rec


def _encode_stats(objs: dict[str, Any]) -> bytes:
    values = []
    for group, fs in _STATS_GROUPS:
        obj = objs.get(group)
        for name, fmt in fs:
            v = getattr(obj, name) if obj is not None else 0
            values.append(float(v) if fmt == "d" else int(v))
    return _record(KIND_STATS, _STATS.pack(*values))


def _encode_state(imu_off: str, mag_off: str) -> bytes:
    a, b = imu_off.encode(), mag_off.encode()
    return _record(KIND_STATE, _STATE_HEAD.pack(len(a), len(b)) + a + b)


def _encode_fatal(reason: str) -> bytes:
    return _record(KIND_FATAL, reason.encode())


class Receiver(Protocol):
    """What :func:`decode` hands the records to."""

    def on_imu(self, s: ImuSample) -> None: ...
    def on_mag(self, m: MagSample) -> None: ...
    def on_stats(self, values: tuple[Any, ...]) -> None: ...
    def on_state(self, imu_off: str, mag_off: str) -> None: ...
    def on_fatal(self, reason: str) -> None: ...


def decode(buf: bytes | bytearray | memoryview, rx: Receiver) -> int:
    """Hand each whole record in ``buf`` to ``rx``; the bytes consumed (a partial record
    at the end is left). Raises SamplerError on a record of unknown kind or impossible
    length (the stream is then out of step)."""
    mv = memoryview(buf)
    n, pos = len(mv), 0
    head = _HEAD.size
    while n - pos >= head:
        kind, size = _HEAD.unpack_from(mv, pos)
        if size > _MAX_RECORD:
            raise SamplerError(f"sampler stream: record kind {kind} of {size} bytes")
        if n - pos - head < size:
            break
        p = pos + head
        if kind == KIND_IMU and size == _IMU.size:
            t, wx, wy, wz, fx, fy, fz, temp, missed, diag = _IMU.unpack_from(mv, p)
            rx.on_imu(ImuSample(t, (wx, wy, wz), (fx, fy, fz), temp, missed, diag))
        elif kind == KIND_MAG and size == _MAG.size:
            t, bx, by, bz, sigma = _MAG.unpack_from(mv, p)
            rx.on_mag(MagSample(t, (bx, by, bz), sigma))
        elif kind == KIND_STATS and size == _STATS.size:
            rx.on_stats(_STATS.unpack_from(mv, p))
        elif kind == KIND_STATE and size >= _STATE_HEAD.size:
            la, lb = _STATE_HEAD.unpack_from(mv, p)
            q = p + _STATE_HEAD.size
            if la + lb + _STATE_HEAD.size != size:
                raise SamplerError(
                    f"sampler stream: a state record of {size} bytes holds {la + lb}"
                )
            rx.on_state(bytes(mv[q : q + la]).decode(), bytes(mv[q + la : q + la + lb]).decode())
        elif kind == KIND_FATAL:
            rx.on_fatal(bytes(mv[p : p + size]).decode(errors="replace"))
        else:
            raise SamplerError(f"sampler stream: record kind {kind} of {size} bytes")
        pos = p + size
    return pos


# -- the parent's side --


@dataclass(slots=True)
class _TimingCounts:
    polls: int = 0
    early_windows: int = 0


@dataclass(slots=True, eq=False)
class _ImuView:
    stats: Adis16470Stats = field(default_factory=Adis16470Stats)
    drdy: None = None


@dataclass(slots=True, eq=False)
class _MagView:
    drdy: object | None
    stats: Rm3100Stats = field(default_factory=Rm3100Stats)
    timing: _TimingCounts = field(default_factory=_TimingCounts)


@dataclass(frozen=True, slots=True)
class _Spec:
    """What the child needs to bring the chips up."""

    hw: HardwareConfig
    sim: SimConfig | None
    daemon: DaemonConfig
    log_level: int


def _site_dirs() -> set[str]:
    import site

    dirs = set(site.getsitepackages())
    with contextlib.suppress(Exception):
        dirs.add(site.getusersitepackages())
    return {os.path.abspath(d) for d in dirs}


class SamplerProcess:
    """The daemon's handle on the sampling process. Stands in for
    :class:`~sinsd.daemon.sensors.Sensors` in the status (rates, counters, why a chip is
    out of service); :meth:`drain` hands the samples that arrived to the pipeline."""

    def __init__(self, hw: HardwareConfig, sim: SimConfig | None, daemon: DaemonConfig) -> None:
        """Start the child and wait for its bring-up. Raises SamplerError naming the
        chip's problem (the drivers' messages) if it fails, ValueError for a rate the
        chips cannot run."""
        spec = _Spec(hw, sim, daemon, logging.getLogger("sinsd").getEffectiveLevel())
        data_r, data_w = os.pipe()
        ctl_r, ctl_w = os.pipe()
        self._data_fd, self._ctl_fd = data_r, ctl_r
        self._buf = bytearray()
        self._closed = False
        self._ended = ""
        self.counters = SensorCounters()
        self.imu = _ImuView()
        self.mag: _MagView | None = None
        self.imu_off = ""
        self.mag_off = ""
        self.sched = Sched()
        self._on_imu: Callable[[ImuSample], None] | None = None
        self._on_mag: Callable[[MagSample], None] | None = None
        # The child imports this very tree: a source checkout is put on its path (an
        # installed one is on it already, and site-packages must not come before the
        # standard library).
        env = dict(os.environ)
        root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
        if root not in _site_dirs():
            env["PYTHONPATH"] = os.pathsep.join(filter(None, (root, env.get("PYTHONPATH"))))
        try:
            self._proc: subprocess.Popen[bytes] = subprocess.Popen(
                [sys.executable, "-c", _CHILD, str(data_w), str(ctl_w), str(os.getpid())],
                stdin=subprocess.PIPE,
                pass_fds=(data_w, ctl_w),
                env=env,
            )
        except BaseException:
            for fd in (data_r, data_w, ctl_r, ctl_w):
                os.close(fd)
            raise
        os.close(data_w)
        os.close(ctl_w)
        try:
            assert self._proc.stdin is not None
            try:
                data = pickle.dumps(spec)
                self._proc.stdin.write(len(data).to_bytes(4, "little") + data)
                self._proc.stdin.flush()
            except BrokenPipeError:
                raise SamplerError(self._exit_reason(starting=True)) from None
            info = self._await_ready()
        except BaseException:
            self.close()
            raise
        self.description: str = info["description"]
        self.imu_rate_hz: float = info["imu_rate_hz"]
        self.mag_rate_hz: float | None = info["mag_rate_hz"]
        if info["mag"]:
            self.mag = _MagView(drdy=True if info["mag_drdy"] else None)
        self.ideal_calibration: tuple[Any, Any] | None = info.get("ideal_calibration")
        self._world_tid: int | None = info.get("world_tid")
        for k, v in info["sched"].items():
            setattr(self.sched, k, v)
        os.set_blocking(self._data_fd, False)

    def _await_ready(self) -> dict[str, Any]:
        """The child's first message: its bring-up's result."""
        deadline = time.monotonic() + _START_TIMEOUT_S
        buf = b""
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise SamplerError(f"the sampling process did not start in {_START_TIMEOUT_S:g} s")
            if select.select([self._ctl_fd], [], [], min(left, 0.5))[0]:
                chunk = os.read(self._ctl_fd, 1 << 16)
                if not chunk:
                    raise SamplerError(self._exit_reason(starting=True))
                buf += chunk
                if len(buf) >= 4 and len(buf) >= 4 + int.from_bytes(buf[:4], "little"):
                    break
        what, *rest = pickle.loads(buf[4:])
        if what == "ready":
            return rest[0]
        kind, text = rest
        if kind == "ValueError":
            raise ValueError(text)
        raise SamplerError(text)

    @property
    def pid(self) -> int:
        return self._proc.pid

    def threads(self) -> dict[str, int]:
        """Native ids of the sampling process (its main thread) and of the simulated
        world's thread in it, for the status."""
        out = {"sampler": self._proc.pid}
        if self._world_tid:
            out["sim_world"] = self._world_tid
        return out

    def fileno(self) -> int:
        return self._data_fd

    def go(self) -> None:
        """Start sampling: the child holds back until the daemon reads, as the inline
        loop reads nothing before it runs (no backlog of the start-up's seconds)."""
        stdin = self._proc.stdin
        if stdin is not None and not stdin.closed:
            try:
                stdin.write(b"g")
                stdin.close()
            except BrokenPipeError:
                self._end(self._exit_reason())

    @property
    def ended(self) -> str:
        """Why the child ended ("" while it runs)."""
        return self._ended

    def drain(
        self, on_imu: Callable[[ImuSample], None], on_mag: Callable[[MagSample], None]
    ) -> bool:
        """Hand the samples that have arrived to ``on_imu`` / ``on_mag``, in order, and
        take the counters; at most one read's worth (about 200 samples) per call, so that
        the loop's other work goes on while a backlog is worked off (the fd stays
        readable). False once the child has ended (see :attr:`ended`)."""
        if self._ended:
            return False
        self._on_imu, self._on_mag = on_imu, on_mag
        try:
            chunk = os.read(self._data_fd, _READ_BYTES)
        except BlockingIOError:
            return True
        except OSError as exc:
            self._end(f"the sampling process's pipe failed: {exc}")
            return False
        if not chunk:
            self._end(self._exit_reason())
            return False
        buf = self._buf
        buf += chunk
        try:
            used = decode(buf, self)
        except (SamplerError, UnicodeDecodeError) as exc:
            self._end(f"the sampling process's stream is corrupt: {exc}")
            return False
        del buf[:used]
        return not self._ended

    def _exit_reason(self, *, starting: bool = False) -> str:
        """Why the child is gone, from its exit status."""
        with contextlib.suppress(subprocess.TimeoutExpired):
            self._proc.wait(5.0)
        code = self._proc.poll()
        if code is None:
            how = "it closed its pipe"
        elif code < 0:
            how = f"killed by signal {-code}"
        elif code == _EXIT_TERMINATED:
            how = "stopped by SIGTERM"
        else:
            how = f"exit code {code}"
        return f"the sampling process ended{' while starting' if starting else ''} ({how})"

    def _end(self, reason: str) -> None:
        if not self._ended:
            self._ended = reason

    # Receiver

    def on_imu(self, s: ImuSample) -> None:
        assert self._on_imu is not None
        self._on_imu(s)

    def on_mag(self, m: MagSample) -> None:
        assert self._on_mag is not None
        self._on_mag(m)

    def on_stats(self, values: tuple[Any, ...]) -> None:
        it = iter(values)
        targets = {
            "imu": self.imu.stats,
            "counters": self.counters,
            "mag": self.mag.stats if self.mag is not None else None,
            "timing": self.mag.timing if self.mag is not None else None,
        }
        for group, fs in _STATS_GROUPS:
            obj = targets[group]
            for name, _ in fs:
                v = next(it)
                if obj is not None:
                    setattr(obj, name, DiagStat(v) if name == "diag_flags" else v)

    def on_state(self, imu_off: str, mag_off: str) -> None:
        if imu_off and not self.imu_off:
            log.warning("ADIS16470 out of service, re-probing: %s", imu_off)
        elif self.imu_off and not imu_off:
            log.info("ADIS16470 back in service")
        if mag_off and not self.mag_off:
            log.warning("RM3100 off, re-probing: %s", mag_off)
        elif self.mag_off and not mag_off:
            log.info("RM3100 back in service")
        self.imu_off, self.mag_off = imu_off, mag_off

    def on_fatal(self, reason: str) -> None:
        self._end(reason)

    def close(self) -> None:
        """Stop the child (SIGTERM: it stops the magnetometer and releases the chips),
        killing it if it does not end in 2 s. Idempotent."""
        if self._closed:
            return
        self._closed = True
        proc = self._proc
        # The read end first: a child blocked writing to a full pipe then gets EPIPE.
        os.close(self._data_fd)
        try:
            if proc.stdin is not None and not proc.stdin.closed:
                with contextlib.suppress(OSError):
                    proc.stdin.close()
            if proc.poll() is None:
                proc.terminate()
                try:
                    proc.wait(_STOP_TIMEOUT_S)
                except subprocess.TimeoutExpired:
                    log.warning(
                        "the sampling process did not stop in %g s: killed", _STOP_TIMEOUT_S
                    )
                    proc.kill()
                    proc.wait(5.0)
        finally:
            os.close(self._ctl_fd)


# -- the child's side --


_stopping = False
"""SIGTERM came: the sampling loop ends at its next wake and releases the chips."""


def _on_sigterm(signum: int, frame: object) -> None:
    global _stopping
    _stopping = True
    signal.signal(signal.SIGTERM, signal.SIG_IGN)  # once is enough (systemd, then close())


def _die_with_parent() -> None:
    """PR_SET_PDEATHSIG: SIGTERM when the daemon's thread that started us ends."""
    with contextlib.suppress(Exception):
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGTERM, 0, 0, 0)  # PR_SET_PDEATHSIG


class _PipeSink:
    """run_sync's pipeline in the child: each sample a record on the pipe, the counters
    every STATS_PERIOD_S and whenever a chip leaves or rejoins service."""

    def __init__(self, fd: int, sensors: Any, clock_ns: Callable[[], int]) -> None:
        self.fd = fd
        self.sensors = sensors
        self.clock_ns = clock_ns
        self.last_imu_ns = -1
        self._next_stats_ns = 0
        self._imu_off = self._mag_off = ""
        # One record buffer per kind, packed in place: nothing allocated per sample.
        self._imu_rec = imu_record()
        self._mag_rec = mag_record()

    def _write(self, rec: bytes | bytearray) -> None:
        # Blocking: a daemon that is seconds behind holds the reader up, and the chip
        # counts what it overwrote meanwhile. A record is far below PIPE_BUF, so one
        # write takes it whole.
        n = os.write(self.fd, rec)
        if n != len(rec):  # pragma: no cover - POSIX: a blocking write below PIPE_BUF
            raise SamplerError(f"short write to the daemon's pipe: {n} of {len(rec)} bytes")

    def imu(self, s: ImuSample) -> None:
        self.last_imu_ns = s.t_ns
        self._write(pack_imu(self._imu_rec, s))

    def mag(self, m: MagSample) -> None:
        self._write(pack_mag(self._mag_rec, m))

    def tick(self) -> bool:
        """At every wake of the loop: the counters if due, the service state if changed."""
        sensors = self.sensors
        changed = sensors.imu_off != self._imu_off or sensors.mag_off != self._mag_off
        now = self.clock_ns()
        if changed or now >= self._next_stats_ns:
            self._next_stats_ns = now + round(STATS_PERIOD_S * NS_PER_S)
            mag = sensors.mag
            self._write(
                _encode_stats(
                    {
                        "imu": sensors.imu.stats,
                        "counters": sensors.counters,
                        "mag": None if mag is None else mag.stats,
                        "timing": None if mag is None else mag.timing,
                    }
                )
            )
            if changed:
                self._imu_off, self._mag_off = sensors.imu_off, sensors.mag_off
                self._write(_encode_state(self._imu_off, self._mag_off))
        return _stopping


_CHILD = "from sinsd.daemon.sampler import child_main; child_main()"


def _send(fd: int, msg: tuple[Any, ...]) -> None:
    data = pickle.dumps(msg)
    os.write(fd, len(data).to_bytes(4, "little") + data)


def _read_exact(fd: int, n: int) -> bytes:
    data = b""
    while len(data) < n:
        chunk = os.read(fd, n - len(data))
        if not chunk:
            raise EOFError("the daemon closed the sampling process's input")
        data += chunk
    return data


def _await_go(fd: int) -> bool:
    """Wait for the daemon's go (True); False if it closed our input or SIGTERM came."""
    while not _stopping:
        if select.select([fd], [], [], 0.2)[0]:
            return os.read(fd, 1) == b"g"
    return False


def child_main() -> None:
    """The sampling process (argv: data fd, control fd, the daemon's pid; on stdin the
    spec, length-prefixed pickle, then the go): bring-up, then run_sync until SIGTERM."""
    signal.signal(signal.SIGTERM, _on_sigterm)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the daemon, which stops us
    fd, ctl, parent = (int(a) for a in sys.argv[1:4])
    _die_with_parent()
    if os.getppid() != parent:  # the daemon died before the line above
        return
    import faulthandler

    faulthandler.enable()
    spec: _Spec = pickle.loads(_read_exact(0, int.from_bytes(_read_exact(0, 4), "little")))
    logging.basicConfig(level=spec.log_level, format="sinsd: sampler: %(levelname)s: %(message)s")
    try:
        fcntl.fcntl(fd, getattr(fcntl, "F_SETPIPE_SZ", 1031), _PIPE_BYTES)
    except OSError as exc:
        log.warning("the pipe to the daemon stays at 64 KiB (%s): 0.4 s of samples at 2 kHz", exc)
    sys.exit(_sample(spec, fd, ctl))


def _sample(spec: _Spec, fd: int, ctl: int) -> int:
    """Bring-up (its result on ``ctl``), the daemon's go, then the sampling loop; the
    process's exit status."""
    import gc

    from sinsd.daemon import realtime
    from sinsd.daemon.factory import HardwareFactory, SimFactory, open_sensors
    from sinsd.daemon.sensors import run_sync, stall_hook

    sensors = None
    try:
        try:
            factory: Any = (
                SimFactory(spec.sim, realtime=True)
                if spec.sim is not None
                else HardwareFactory(spec.hw)
            )
            sensors = open_sensors(factory, spec.hw)
            sched = Sched()
            realtime.apply(spec.daemon, sched)
            mag = sensors.mag
            info: dict[str, Any] = {
                "description": sensors.description,
                "imu_rate_hz": sensors.imu_rate_hz,
                "mag_rate_hz": sensors.mag_rate_hz,
                "mag": mag is not None,
                "mag_drdy": mag is not None and mag.drdy is not None,
                "sched": dataclasses.asdict(sched),
            }
            if spec.sim is not None:
                info["ideal_calibration"] = factory.ideal_calibration
                info["world_tid"] = factory.world_thread_id
        except Exception as exc:  # all of it is the bring-up's: the daemon says why
            if not isinstance(exc, HardwareError | ValueError | OSError):
                log.exception("bring-up failed")
            _send(ctl, ("error", type(exc).__name__, str(exc)))
            return 1
        _send(ctl, ("ready", info))
        os.close(ctl)
        if not _await_go(0):
            return _EXIT_TERMINATED if _stopping else 0
        assert sensors.imu.drdy is not None
        sensors.imu.drdy.read_events()  # edges while the daemon got ready belong to no sample
        sink = _PipeSink(fd, sensors, factory.clock_ns)
        on_imu = stall_hook(spec.sim, factory.clock_ns)
        gc.collect()
        gc.freeze()
        run_sync(
            sensors,
            sink,  # type: ignore[arg-type]
            2**62,
            # The daemon's own timeout comes first and names the cause from the counters.
            imu_timeout_s=2.0 * spec.daemon.imu_timeout_s,
            stall_s=spec.daemon.stall_s,
            on_imu=on_imu,
            tick=sink.tick,
        )
        return _EXIT_TERMINATED if _stopping else 0
    except BrokenPipeError:
        return 0  # the daemon is gone
    except Exception as exc:  # whatever it was, the daemon is told
        with contextlib.suppress(OSError):
            os.write(fd, _encode_fatal(f"sampling failed: {exc}"))
        if not isinstance(exc, HardwareError):
            log.exception("sampling failed")
        return 1
    finally:
        if sensors is not None:
            sensors.close()
