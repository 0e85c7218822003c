"""Soak: the simulated daemon under random injected faults, checked against invariants.

    python tools/soak.py                      # 600 s, every kind of fault
    python tools/soak.py --quick              # about 20 s (what the test suite runs)
    python tools/soak.py --duration 3600 --seed 7 --inject checksum=0.01,imu_dead=600+2

Starts ``sinsd run --sim SCENARIO --inject SPEC`` as a subprocess on a private port,
prefix and state directory, subscribes to its poses (``sinsd.client.subscribe_poses``),
polls its status (``sinsd.client.query``) and its resident memory (``/proc/PID/status``),
and reads its log. The default spec has every kind the simulated world injects; its
episodes are placed at fixed fractions of the duration. Invariants:

- **running**: the daemon is still running at the end, and exits 0 on SIGTERM;
- **pose rate**: every whole second of poses (by their ``t_ns``) within 10 % of the
  nominal rate, except from 0.5 s before an injected dead-IMU episode to
  ``--recovery`` s after it (and the first ``--warmup`` s);
- **finite poses**: no NaN in any pose field, no infinity in attitude, position,
  velocity or rate;
- **unit quaternions**: ``| |q| − 1 | <= 1e-6``;
- **pose sequence**: no gap in the sequence numbers (the daemon counts no lost
  publication, so any gap is one it did not count) and none going back;
- **memory**: the daemon's VmRSS over the last minute within 5 MB of the first minute
  after warm-up (windows of min(60 s, duration / 5); judged from 60 s on, shorter runs
  only report it), less RssShmem: Zenoh's shared-memory pool (16 MB), which it creates
  once a reply to a client on this host exceeds 3 KB (a status with long reasons);
- **counters**: where the relationship with what the world injected is exact (the
  world logs its counts every 10 s; a status carrying ``injected`` is used instead):
  ``imu.corrupt >= checksum_read + imu_dead_bursts``, ``imu.bus_errors >=
  imu_spi_failed_burst``, ``mag.bus_errors >= mag_spi_failed_data``, and, while the IMU
  was never re-probed (a re-probe starts its counter afresh), ``imu.lost_edges >=
  drdy_drop`` and ``imu.missed >= drdy_miss + drdy_drop + 3 counter_jump``. Expected
  effects that are not exact (a time jump shows as an out-of-order sample, a field
  disturbance as rejected field samples, the magnetometer coming back after its
  episodes) are reported as notes.

Prints a summary (duration, faults injected per kind, the daemon's counters, each
invariant) and exits 1 on any violation; ``--json`` writes it as well. A daemon that dies
on an injected fault is a violation that quotes its last log lines.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import random
import re
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

NS = 1_000_000_000
RATE_TOLERANCE = 0.10
QUAT_TOLERANCE = 1e-6
RSS_TOLERANCE_KB = 5 * 1024
MEMORY_MIN_S = 60.0
PAIR_MARGIN_NS = NS // 2
"""An injected-count snapshot is held against a status taken at least this much later,
so that what it counts has reached the driver's counters."""
COUNTER_JUMP_SAMPLES = 3  # sinsd.sim.world.COUNTER_JUMP_SAMPLES (not imported: no sim here)

_INJECTING = re.compile(r"simulated faults: injecting (\S*) from now \(CLOCK_MONOTONIC (\d+) ns\)")
_INJECTED = re.compile(r"simulated faults injected by (\d+) ns: (.*)$")
_INJECTED_ALL = re.compile(r"simulated faults injected in all: (.*)$")


def default_spec(duration_s: float, quick: bool, seed: int) -> str:
    """Every kind of fault, episodes at fixed fractions of the run (dead IMU shorter than
    the daemon's 5 s imu_timeout_s, after which it would rightly give up)."""
    d = duration_s
    rates = (
        "checksum=0.01,counter_jump=0.002,drdy_miss=0.002,drdy_drop=0.002,"
        "imu_spi_error=0.002,mag_spi_error=0.002"
        if quick
        else "checksum=0.005,counter_jump=0.0005,drdy_miss=0.001,drdy_drop=0.0005,"
        "imu_spi_error=0.0005,mag_spi_error=0.0003"
    )
    dead = min(2.0, d / 12)
    episodes = [
        f"imu_dead={d / 6:.3g}+{dead:.3g}",
        f"imu_dead={2 * d / 3:.3g}+{dead:.3g}",
        f"mag_dead={d / 3:.3g}+{min(5.0, d / 12):.3g}",
        f"mag_disturbance={d / 2:.3g}+{min(20.0, d / 6):.3g}",
        f"mag_saturation={5 * d / 6:.3g}+{min(3.0, d / 20):.3g}",
        # Not at d/4 and 3d/4: for d ≤ 24 s the dead IMU ends exactly there, and a
        # stamp 50 ms back at that instant starts the episode again (counted twice).
        f"time_jump={0.3 * d:.3g}",
        f"time_jump={0.8 * d:.3g}",
    ]
    return ",".join([rates, *episodes, f"seed={seed}"])


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _memory_kb(pid: int) -> tuple[int, int] | None:
    """(VmRSS, RssShmem) of a process, kB."""
    try:
        text = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return None
    rss = re.search(r"^VmRSS:\s+(\d+) kB", text, re.MULTILINE)
    shm = re.search(r"^RssShmem:\s+(\d+) kB", text, re.MULTILINE)
    if rss is None:
        return None
    return int(rss.group(1)), int(shm.group(1)) if shm else 0


def _counts(text: str) -> dict[str, int]:
    return {k: int(v) for k, v in (item.split("=", 1) for item in text.split())}


# -- what the daemon says ---------------------------------------------------------------------


class DaemonLog:
    """The daemon's stderr, read on a thread: every line, the injection's start, the
    world's periodic counts (``(t_ns, counts)``) and its final ones."""

    def __init__(self, stream: Any) -> None:
        self.t0 = time.monotonic()
        self.lines: list[str] = []
        self.arrived_s: list[float] = []
        self.started_ns: int | None = None
        self.snapshots: list[tuple[int, dict[str, int]]] = []
        self.final: dict[str, int] | None = None
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._read, args=(stream,), daemon=True)
        self._thread.start()

    def _read(self, stream: Any) -> None:
        for raw in stream:
            line = raw.rstrip("\n")
            with self._lock:
                self.lines.append(line)
                self.arrived_s.append(time.monotonic() - self.t0)
                if (m := _INJECTING.search(line)) is not None:
                    self.started_ns = int(m.group(2))
                elif (m := _INJECTED.search(line)) is not None:
                    self.snapshots.append((int(m.group(1)), _counts(m.group(2))))
                elif (m := _INJECTED_ALL.search(line)) is not None:
                    self.final = _counts(m.group(1))

    def join(self, timeout_s: float) -> None:
        self._thread.join(timeout_s)

    def snapshot_before(self, t_ns: int) -> dict[str, int] | None:
        with self._lock:
            older = [c for t, c in self.snapshots if t <= t_ns]
        return older[-1] if older else None

    def tail(self, n: int = 30) -> list[str]:
        with self._lock:
            return self.lines[-n:]


@dataclass
class PoseCheck:
    """Every pose, checked as it is taken from the subscription (on a thread)."""

    per_second: Counter[int] = field(default_factory=Counter)
    n: int = 0
    first_t_ns: int | None = None
    last_t_ns: int | None = None
    last_seq: int | None = None
    backwards: int = 0
    gaps: list[tuple[int, int]] = field(default_factory=list)
    """(t_ns of the pose after the gap, poses missing) as taken from the queue."""
    nan: int = 0
    infinite: int = 0
    not_unit: int = 0
    worst_norm_error: float = 0.0
    first_bad: str = ""

    def take(self, pose: Any) -> None:
        self.n += 1
        t = pose.t_ns
        self.per_second[t // NS] += 1
        self.first_t_ns = t if self.first_t_ns is None else self.first_t_ns
        self.last_t_ns = t
        if self.last_seq is not None and pose.seq <= self.last_seq:
            self.backwards += 1
            self._bad(f"seq {pose.seq} after {self.last_seq}")
        elif self.last_seq is not None and pose.seq > self.last_seq + 1:
            self.gaps.append((t, pose.seq - self.last_seq - 1))
        self.last_seq = pose.seq
        state = (*pose.q_nb, *pose.p_n_m, *pose.v_n_m_s, *pose.omega_b_rad_s)
        every = (*state, *pose.att_var_rad2, *pose.p_var_m2)
        if any(math.isnan(x) for x in every):
            self.nan += 1
            self._bad(f"NaN in pose seq {pose.seq}: {pose}")
        elif any(math.isinf(x) for x in state):
            self.infinite += 1
            self._bad(f"infinite value in pose seq {pose.seq}: {pose}")
        err = abs(math.sqrt(sum(x * x for x in pose.q_nb)) - 1.0)
        if not math.isnan(err):
            self.worst_norm_error = max(self.worst_norm_error, err)
            if err > QUAT_TOLERANCE:
                self.not_unit += 1
                self._bad(f"|q| - 1 = {err:.3g} in pose seq {pose.seq}")

    def _bad(self, what: str) -> None:
        if not self.first_bad:
            self.first_bad = what


@dataclass
class Poll:
    t_ns: int
    """CLOCK_MONOTONIC of the report (the daemon's)."""
    status: Any
    injected: dict[str, int] | None
    """``injected`` of the status itself, when the daemon reports it."""


# -- the run --------------------------------------------------------------------------------


@dataclass
class Soak:
    args: argparse.Namespace
    spec: str
    violations: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    polls: list[Poll] = field(default_factory=list)
    rss: list[tuple[float, int, int]] = field(default_factory=list)
    anchor_s: float = 0.0
    """When the first pose came, s after the launch: where the soak's duration begins."""
    """(s since start, VmRSS kB, RssShmem kB) of the daemon."""
    status_misses: int = 0
    sub_gaps: int = 0
    sub_dropped: int = 0
    rate_seconds_checked: int = 0
    rate_min: int | None = None
    rss_first_kb: int = 0
    rss_last_kb: int = 0
    shm_first_kb: int = 0
    shm_last_kb: int = 0
    counter_pairs: int = 0
    summary: dict[str, Any] = field(default_factory=dict)

    def fail(self, what: str) -> None:
        self.violations.append(what)

    def run(self) -> int:
        from sinsd.client import query, subscribe_poses
        from sinsd.config import InjectSpec
        from sinsd.transport.status import Status

        args = self.args
        self.inject = InjectSpec.parse(self.spec)
        port = _free_port()
        prefix = f"sinsd/soak{port}"
        connect = f"tcp/127.0.0.1:{port}"
        with tempfile.TemporaryDirectory(prefix="sinsd-soak-") as tmp:
            cfg = Path(tmp) / "sinsd.toml"
            cfg.write_text(
                f'[zenoh]\nlisten = ["{connect}"]\nprefix = "{prefix}"\n'
                f'[daemon]\nstate_directory = "{Path(tmp) / "state"}"\n'
                f"status_period_s = {args.status_period}\n",
                encoding="utf-8",
            )
            cmd = [sys.executable, "-m", "sinsd", "run", "--sim", args.scenario]
            cmd += ["--config", str(cfg), "--inject", self.spec]
            env = {**os.environ, "PYTHONUNBUFFERED": "1"}
            print(f"soak: {' '.join(cmd[1:])}", file=sys.stderr)
            t_start = time.monotonic()
            proc = subprocess.Popen(
                cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env
            )
            self.log = log = DaemonLog(proc.stderr)
            poses = PoseCheck()
            stop = threading.Event()
            try:
                with subscribe_poses(prefix, connect, capacity=1 << 16) as sub:
                    taker = threading.Thread(
                        target=self._take_poses, args=(sub, poses, stop), daemon=True
                    )
                    taker.start()
                    # The duration counts from the first pose: the daemon's start (imports,
                    # a compiled kernel loaded, the alignment) is not the soak's to spend.
                    deadline, anchored = t_start + args.duration, False
                    while time.monotonic() < deadline and proc.poll() is None:
                        if not anchored and poses.n:
                            deadline, anchored = time.monotonic() + args.duration, True
                            self.anchor_s = time.monotonic() - t_start
                        raw = self._query_status(query, prefix, connect)
                        if raw is None:
                            self.status_misses += 1
                        else:
                            status = Status.from_dict(raw)
                            inj = getattr(status, "injected", None) or raw.get("injected")
                            self.polls.append(Poll(status.t_ns, status, inj))
                        mem = _memory_kb(proc.pid)
                        if mem is not None:
                            self.rss.append((time.monotonic() - t_start, *mem))
                        time.sleep(max(0.0, min(args.poll, deadline - time.monotonic())))
                    running_at_end = proc.poll() is None
                    if running_at_end:
                        raw = self._query_status(query, prefix, connect)
                        if raw is not None:
                            status = Status.from_dict(raw)
                            inj = getattr(status, "injected", None) or raw.get("injected")
                            self.polls.append(Poll(status.t_ns, status, inj))
                    stop.set()
                    taker.join(5.0)
                    self.sub_gaps, self.sub_dropped = sub.gaps, sub.dropped
            finally:
                stop.set()
                if proc.poll() is None:
                    proc.send_signal(signal.SIGTERM)
                try:
                    code = proc.wait(15.0)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    code = proc.wait()
                log.join(5.0)
        elapsed = time.monotonic() - t_start
        self.check_running(running_at_end, code, elapsed)
        self.check_poses(poses)
        self.check_memory()
        self.check_counters()
        self.report(poses, elapsed, code)
        return 1 if self.violations else 0

    @staticmethod
    def _query_status(query: Any, prefix: str, connect: str) -> dict[str, Any] | None:
        try:
            replies = query("status", prefix=prefix, connect=connect, timeout_s=2.0)
        except Exception:  # a transport error while the daemon starts or stops
            return None
        for ok, value in replies:
            if ok and isinstance(value, dict) and isinstance(value.get("version"), int):
                return value
        return None

    @staticmethod
    def _take_poses(sub: Any, poses: PoseCheck, stop: threading.Event) -> None:
        while not stop.is_set():
            pose = sub.get(0.25)
            if pose is not None:
                poses.take(pose)
        while (pose := sub.get(0.0)) is not None:
            poses.take(pose)

    # -- invariants --

    def check_running(self, running_at_end: bool, code: int, elapsed: float) -> None:
        if not running_at_end:
            tail = "\n    ".join(self.log.tail())
            self.fail(
                f"running: the daemon exited with status {code} after {elapsed:.1f} s; its "
                f"last log lines:\n    {tail}"
            )
        elif code != 0:
            self.fail(f"running: the daemon exited with status {code} on SIGTERM")

    def _dead_windows_ns(self) -> list[tuple[int, int]]:
        t0 = self.log.started_ns
        if t0 is None:
            return []
        rec = round(self.args.recovery * NS)
        return [
            (t0 + round((a - 0.5) * NS), t0 + round((a + d) * NS) + rec)
            for a, d in self.inject.imu_dead
        ]

    def nominal_pose_hz(self) -> float | None:
        if not self.polls:
            return None
        s = self.polls[-1].status
        return s.rates_hz.imu_nominal / max(1, s.published.pose_decimation)

    def check_poses(self, poses: PoseCheck) -> None:
        if poses.n == 0 or poses.first_t_ns is None or poses.last_t_ns is None:
            self.fail("pose rate: no pose received")
            return
        nominal = self.nominal_pose_hz()
        if nominal is None:
            self.fail("pose rate: no status answered, so the nominal rate is unknown")
            return
        dead = self._dead_windows_ns()
        first = poses.first_t_ns // NS + 1 + math.ceil(self.args.warmup)
        last = poses.last_t_ns // NS - 1
        bad = []
        rates = []
        checked = 0
        for sec in range(first, last + 1):
            lo, hi = sec * NS, (sec + 1) * NS
            if any(lo < b and hi > a for a, b in dead):
                continue
            checked += 1
            n = poses.per_second.get(sec, 0)
            rates.append(n)
            if abs(n - nominal) > RATE_TOLERANCE * nominal:
                t_rel = (lo - (self.log.started_ns or poses.first_t_ns)) / NS
                bad.append(f"{n} Hz at t = {t_rel:.0f} s")
        self.rate_seconds_checked = checked
        self.rate_min = min(rates) if rates else None
        if bad:
            self.fail(
                f"pose rate: {len(bad)} of {checked} seconds outside {nominal:g} Hz ± 10 % "
                f"(outside dead-IMU episodes): {', '.join(bad[:10])}"
                + (" ..." if len(bad) > 10 else "")
            )
        if poses.nan:
            self.fail(f"finite poses: {poses.nan} poses with NaN; first: {poses.first_bad}")
        if poses.infinite:
            self.fail(f"finite poses: {poses.infinite} poses with an infinite value")
        if poses.not_unit:
            self.fail(
                f"unit quaternions: {poses.not_unit} poses with | |q| - 1 | > 1e-6 (worst "
                f"{poses.worst_norm_error:.3g})"
            )
        if self.sub_gaps:
            t0 = self.log.started_ns or poses.first_t_ns
            where = ", ".join(f"{n} before t = {(t - t0) / NS:.2f} s" for t, n in poses.gaps[:10])
            self.fail(
                f"pose sequence: {self.sub_gaps} poses missing between sequence numbers "
                f"(the daemon counts no lost publication): {where or 'in the dropped part'}"
            )
        if poses.backwards:
            self.fail(f"pose sequence: {poses.backwards} times back; first: {poses.first_bad}")
        if self.sub_dropped:
            self.notes.append(
                f"this client fell behind and dropped {self.sub_dropped} poses from its own "
                "queue (not the daemon's doing; those were not checked)"
            )

    def check_memory(self) -> None:
        """Median VmRSS over the last window against the one after warm-up (itself one
        window long), less RssShmem: Zenoh's shared-memory pool, which is not the
        daemon's heap. Judged from MEMORY_MIN_S on: shorter windows tell a leak from a
        late one-off allocation no better than chance."""
        d, a = self.args.duration, self.anchor_s
        window = min(60.0, d / 5)
        first = [(kb, shm) for t, kb, shm in self.rss if a + window <= t < a + 2 * window]
        last = [(kb, shm) for t, kb, shm in self.rss if t >= a + d - window]
        if not first or not last:
            self.fail("memory: too few VmRSS readings")
            return

        def median(xs: list[int]) -> int:
            return sorted(xs)[len(xs) // 2]

        a, b = median([kb - shm for kb, shm in first]), median([kb - shm for kb, shm in last])
        self.rss_first_kb, self.rss_last_kb = a, b
        self.shm_first_kb = median([shm for _, shm in first])
        self.shm_last_kb = median([shm for _, shm in last])
        if d < MEMORY_MIN_S:
            self.notes.append(
                f"memory: not judged in a {d:g} s soak (from {MEMORY_MIN_S:g} s on): "
                f"{(b - a) / 1024:+.1f} MB between its first and last {window:g} s"
            )
            return
        if abs(b - a) > RSS_TOLERANCE_KB:
            self.fail(
                f"memory: VmRSS less RssShmem {a / 1024:.1f} MB over {window:g} s after "
                f"warm-up, {b / 1024:.1f} MB over the last {window:g} s: "
                f"{(b - a) / 1024:+.1f} MB (at most ±5 MB)"
            )

    def _pairs(self) -> list[tuple[Poll, dict[str, int]]]:
        out = []
        for p in self.polls:
            inj = (
                p.injected
                if p.injected is not None
                else self.log.snapshot_before(p.t_ns - PAIR_MARGIN_NS)
            )
            if inj is not None:
                out.append((p, inj))
        return out

    def check_counters(self) -> None:
        pairs = self._pairs()
        self.counter_pairs = len(pairs)
        if not pairs:
            self.notes.append(
                "counters: no injected counts to compare with (the world logs them every "
                "10 s; the status has no `injected` field)"
            )
            return
        failed: dict[str, str] = {}
        unchecked = ""
        for poll, inj in pairs:
            s, g = poll.status, inj.get
            checks = [
                (
                    "imu.corrupt >= checksum_read + imu_dead_bursts",
                    s.imu.corrupt,
                    g("checksum_read", 0) + g("imu_dead_bursts", 0),
                ),
                (
                    "imu.bus_errors >= imu_spi_failed_burst",
                    s.imu.bus_errors,
                    g("imu_spi_failed_burst", 0),
                ),
            ]
            if s.mag is not None:
                checks.append(
                    (
                        "mag.bus_errors >= mag_spi_failed_data",
                        s.mag.bus_errors,
                        g("mag_spi_failed_data", 0),
                    )
                )
            if s.imu.restarts == 0 and s.imu.counter_restarts == 0:
                checks += [
                    ("imu.lost_edges >= drdy_drop", s.imu.lost_edges, g("drdy_drop", 0)),
                    (
                        "imu.missed >= drdy_miss + drdy_drop + 3 counter_jump",
                        s.imu.missed,
                        g("drdy_miss", 0)
                        + g("drdy_drop", 0)
                        + COUNTER_JUMP_SAMPLES * g("counter_jump", 0),
                    ),
                ]
            else:
                unchecked = (
                    f"imu.lost_edges and imu.missed not held against the injected edges: the "
                    f"IMU was re-probed {s.imu.restarts} times ({s.imu.counter_restarts} "
                    "counter restarts), which starts its counts afresh"
                )
            for name, have, need in checks:
                if have < need and name not in failed:
                    failed[name] = f"{have} < {need} in the status at uptime {s.uptime_s:.0f} s"
        for name, what in failed.items():
            self.fail(f"counters: {name}: {what}")
        if unchecked:
            self.notes.append(unchecked)
        last, inj = pairs[-1]
        s = last.status
        if inj.get("time_jump", 0) > s.imu.out_of_order:
            self.notes.append(
                f"expected: {inj['time_jump']} time jumps injected, {s.imu.out_of_order} "
                "IMU samples dropped out of order (a late read can skip the jumped one)"
            )
        if s.mag is not None and s.mag.off:
            self.notes.append(f"expected: the magnetometer back at the end; it is off: {s.mag.off}")
        if s.imu.off:
            self.notes.append(f"expected: the IMU in service at the end; it is off: {s.imu.off}")

    # -- summary --

    def report(self, poses: PoseCheck, elapsed: float, code: int) -> None:
        args, log = self.args, self.log
        injected = log.final or (log.snapshots[-1][1] if log.snapshots else {})
        last = self.polls[-1].status if self.polls else None
        nominal = self.nominal_pose_hz()
        span_s = (
            (poses.last_t_ns - poses.first_t_ns) / NS
            if poses.first_t_ns is not None and poses.last_t_ns is not None
            else 0.0
        )
        s = self.summary
        s["duration_s"] = round(elapsed, 1)
        s["scenario"] = args.scenario
        s["inject"] = self.spec
        s["exit_status"] = code
        s["injected"] = injected
        s["poses"] = {
            "received": poses.n,
            "mean_hz": round(poses.n / span_s, 2) if span_s > 0 else None,
            "nominal_hz": nominal,
            "min_hz_outside_dead_imu": self.rate_min,
            "seconds_checked": self.rate_seconds_checked,
            "seq_gaps": self.sub_gaps,
            "dropped_by_client": self.sub_dropped,
            "worst_quaternion_norm_error": poses.worst_norm_error,
        }
        step = max(1, len(self.rss) // 60)
        s["rss_mb"] = {
            "first": round(self.rss_first_kb / 1024, 1),
            "last": round(self.rss_last_kb / 1024, 1),
            "shmem_first": round(self.shm_first_kb / 1024, 1),
            "shmem_last": round(self.shm_last_kb / 1024, 1),
            "series": [
                [round(t, 1), round(kb / 1024, 1), round(shm / 1024, 1)]
                for t, kb, shm in self.rss[::step]
            ],
        }
        if last is not None:
            s["daemon"] = {
                "state": last.state,
                "reasons": last.reasons,
                "imu": {
                    k: getattr(last.imu, k)
                    for k in (
                        "samples",
                        "missed",
                        "corrupt",
                        "bus_errors",
                        "lost_edges",
                        "unmatched_edges",
                        "skipped_edges",
                        "out_of_order",
                        "time_gaps",
                        "failures",
                        "restarts",
                        "loop_stalls",
                    )
                },
                "mag": None
                if last.mag is None
                else {
                    k: getattr(last.mag, k)
                    for k in ("samples", "bus_errors", "failures", "restarts", "off")
                },
                "navigator": last.navigator,
            }
        s["status_polls"] = len(self.polls)
        s["status_misses"] = self.status_misses
        s["counter_pairs"] = self.counter_pairs
        s["violations"] = self.violations
        s["notes"] = self.notes
        s["log"] = [f"{t:7.2f} {line}" for t, line in zip(log.arrived_s, log.lines, strict=True)]

        out = sys.stdout
        print(f"soak: {elapsed:.0f} s of `sinsd run --sim {args.scenario}`", file=out)
        print(f"  inject: {self.spec}", file=out)
        kinds = ", ".join(f"{k} {v}" for k, v in injected.items() if v) or "none"
        print(f"  faults injected: {kinds}", file=out)
        if last is not None:
            d = s["daemon"]
            print(f"  daemon at the end: {last.state} {last.reasons or ''}".rstrip(), file=out)
            print(f"  imu: {d['imu']}", file=out)
            print(f"  mag: {d['mag']}", file=out)
        p = s["poses"]
        print(
            f"  poses: {p['received']} at {p['mean_hz']} Hz (nominal {p['nominal_hz']}), "
            f"slowest checked second {p['min_hz_outside_dead_imu']} of "
            f"{p['seconds_checked']}, sequence gaps {p['seq_gaps']}, |q| error "
            f"≤ {p['worst_quaternion_norm_error']:.2g}",
            file=out,
        )
        print(
            f"  memory: VmRSS less RssShmem {s['rss_mb']['first']} MB after warm-up, "
            f"{s['rss_mb']['last']} MB at the end (RssShmem {s['rss_mb']['shmem_first']} "
            f"-> {s['rss_mb']['shmem_last']} MB)",
            file=out,
        )
        print(
            f"  status: {len(self.polls)} answered, {self.status_misses} unanswered; "
            f"{s['counter_pairs']} held against injected counts",
            file=out,
        )
        for note in self.notes:
            print(f"  note: {note}", file=out)
        print(f"  invariant violations: {len(self.violations)}", file=out)
        for v in self.violations:
            print(f"  VIOLATION {v}", file=out)
        if args.json:
            Path(args.json).write_text(json.dumps(s, indent=2) + "\n", encoding="utf-8")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description="Run the simulated daemon under injected faults and check invariants "
        "(exit 1 on any violation)."
    )
    ap.add_argument("--duration", type=float, default=600.0, metavar="S", help="(600)")
    ap.add_argument("--quick", action="store_true", help="a 20 s soak (the test suite's)")
    ap.add_argument("--inject", metavar="SPEC", help="fault spec (default: every kind)")
    ap.add_argument("--seed", type=int, help="the default spec's seed (default: random)")
    ap.add_argument("--scenario", default="chair", help="(chair)")
    ap.add_argument("--poll", type=float, default=1.0, metavar="S", help="status period (1)")
    ap.add_argument(
        "--status-period",
        type=float,
        default=0.5,
        metavar="S",
        help="the daemon's status_period_s (0.5)",
    )
    ap.add_argument(
        "--warmup",
        type=float,
        default=2.0,
        metavar="S",
        help="seconds of poses not held to the rate (2)",
    )
    ap.add_argument(
        "--recovery",
        type=float,
        default=2.0,
        metavar="S",
        help="after a dead-IMU episode, seconds until the rate must be back (2)",
    )
    ap.add_argument("--json", metavar="FILE", help="write the summary as JSON")
    args = ap.parse_args(argv)
    if args.quick:
        args.duration = 20.0
    if not args.duration >= 10:
        ap.error("--duration must be at least 10 s")
    seed = args.seed if args.seed is not None else random.randrange(1 << 31)
    spec = args.inject or default_spec(args.duration, args.quick, seed)
    from sinsd.config import InjectSpec

    try:
        InjectSpec.parse(spec)
    except ValueError as exc:
        ap.error(f"--inject: {exc}")
    with contextlib.suppress(KeyboardInterrupt):
        return Soak(args, spec).run()
    return 130


if __name__ == "__main__":
    sys.exit(main())
