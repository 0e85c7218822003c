"""Benchmark `sinsd run --sim`: missed samples, edge-to-subscriber latency, CPU share.

Runs the daemon on the simulated world (static scenario, every IMU sample published as
a pose, IMU and magnetometer samples published too) in a subprocess on a free loopback
port, subscribes to its poses in this process, and after a warm-up measures for
``--duration`` seconds:

* missed samples: the ADIS16470's DATA_CNTR gaps (samples produced, never read), lost
  data-ready edges, and pose sequence gaps at the subscriber;
* latency from the data-ready edge's timestamp to the pose's arrival in the
  subscriber's Zenoh callback (both CLOCK_MONOTONIC, same machine), p50 / p99 / max;
  and the daemon's own edge-to-publication and wake-to-publication times;
* CPU: the daemon's share of one core over the window (its loop thread, the rest:
  Zenoh's threads), the sampling process's (``[daemon] sampler = "process"``), and the
  simulated world's thread (which stands in for the chips and would not exist on
  hardware; in the sampling process, or in the daemon with ``--sampler inline``);
* the resident memory of the daemon and the sampling process at the window's start and
  end (flat if nothing grows).

``--sampler-alone`` runs the sampling process by itself, no navigator, no Zenoh, and
counts what it misses: what the simulated world's own timing costs (it makes its internal
samples in blocks, each longer to make than a 2 kHz period, and then performs the outputs
it owes at once).

    python tools/bench_daemon.py --imu-rate 2000 --mag-rate 100 --duration 60
    python tools/bench_daemon.py --imu-rate 2000 1000 500 --duration 30 --sampler inline
    python tools/bench_daemon.py --imu-rate 2000 --duration 20 --sampler-alone
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import zenoh

from sinsd.client import query_status
from sinsd.transport.session import Keys, ZenohSettings, open_session

_CLK_TCK = os.sysconf("SC_CLK_TCK")
_POSE_HEAD = struct.Struct("<BBBxIQq")  # version, kind, frame, flags, seq, t_ns


def _status(prefix: str, endpoint: str) -> dict | None:
    st = query_status(prefix, endpoint, 2.0)
    return None if st is None else st.to_dict()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _cpu_s(pid: int, tid: int | None = None) -> float:
    path = f"/proc/{pid}/stat" if tid is None else f"/proc/{pid}/task/{tid}/stat"
    fields = Path(path).read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / _CLK_TCK  # utime + stime


def _rss_mib(pid: int) -> float:
    """Resident memory of a process, MiB (/proc/PID/status VmRSS)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def _machine_busy_s() -> float:
    """CPU seconds all cores spent busy since boot (/proc/stat)."""
    f = [int(x) for x in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
    return (sum(f) - f[3] - f[4]) / _CLK_TCK  # minus idle and iowait


def _pct(values: list[int], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, int(q * len(s)))] / 1e3 if s else float("nan")


class _PoseTimes:
    """Records (seq, edge t_ns, arrival ns) in Zenoh's callback: the delivery instant."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.recording = False
        self.seq: list[int] = []
        self.latency_ns: list[int] = []

    def __call__(self, sample: zenoh.Sample) -> None:
        now = time.monotonic_ns()
        if not self.recording:
            return
        _, _, _, _, seq, t_ns = _POSE_HEAD.unpack_from(sample.payload.to_bytes())
        with self.lock:
            self.seq.append(seq)
            self.latency_ns.append(now - t_ns)


def _cpu_split(pid: int, tids: dict[str, int]) -> dict[str, float]:
    """CPU seconds so far: the daemon's process and its loop thread, the sampling
    process (if any) and the simulated world's thread (in whichever process it runs)."""
    sampler = tids.get("sampler")
    world_pid = sampler if sampler else pid
    return {
        "daemon": _cpu_s(pid),
        "loop": _cpu_s(pid, tids["loop"]),
        "sampler": _cpu_s(sampler) if sampler else 0.0,
        "sim_world": _cpu_s(world_pid, tids["sim_world"]) if "sim_world" in tids else 0.0,
    }


def bench(
    imu_rate: float,
    mag_rate: float,
    duration_s: float,
    warmup_s: float,
    sampler: str = "process",
    kernel: str | None = None,
    sched_priority: int = 0,
) -> dict:
    port = _free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    prefix = f"sinsd/bench{port}"
    with tempfile.TemporaryDirectory() as tmp:
        cfg = Path(tmp) / "bench.toml"
        cfg.write_text(
            "[navigation]\nalign_max_s = 1.0\n"
            f'[zenoh]\nlisten = ["{endpoint}"]\nprefix = "{prefix}"\n'
            f'[daemon]\nstate_directory = "{tmp}/state"\npublish_rate_hz = 0.0\n'
            f'sampler = "{sampler}"\nsched_priority = {sched_priority}\n'
            f"[hardware]\nimu_rate_hz = {imu_rate}\nmag_rate_hz = {mag_rate}\n"
            + ("" if kernel is None else f'[eskf]\nkernel = "{kernel}"\n')
        )
        cmd = [sys.executable, "-m", "sinsd", "run", "--sim", "static", "--config", str(cfg)]
        proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True)
        times = _PoseTimes()
        session = open_session(ZenohSettings.for_client(endpoint))
        try:
            session.declare_subscriber(
                Keys(prefix).pose, zenoh.handlers.Callback(times, indirect=False)
            )
            st0 = None
            deadline = time.monotonic() + 30.0
            while st0 is None or not st0["aligned"]:
                if time.monotonic() > deadline or proc.poll() is not None:
                    raise RuntimeError("the daemon did not come up and align within 30 s")
                time.sleep(0.5)
                st0 = _status(prefix, endpoint)
            time.sleep(warmup_s)
            st0 = _status(prefix, endpoint)
            tids = st0["threads"]
            sampler_pid = tids.get("sampler")
            cpu0 = _cpu_split(proc.pid, tids)
            busy0, self0 = _machine_busy_s(), time.process_time()
            rss0 = _rss_mib(proc.pid)
            srss0 = _rss_mib(sampler_pid) if sampler_pid else float("nan")
            times.recording = True
            t0 = time.monotonic()
            time.sleep(duration_s)
            times.recording = False
            wall_s = time.monotonic() - t0
            busy1, self1 = _machine_busy_s(), time.process_time()
            rss1 = _rss_mib(proc.pid)
            srss1 = _rss_mib(sampler_pid) if sampler_pid else float("nan")
            cpu1 = _cpu_split(proc.pid, tids)
            st1 = _status(prefix, endpoint)
        finally:
            session.close()
            proc.send_signal(signal.SIGTERM)
            _, err = proc.communicate(timeout=10)
    if st1 is None:
        raise RuntimeError(f"the daemon stopped answering:\n{err}")
    with times.lock:
        seqs, lat = list(times.seq), list(times.latency_ns)
    gaps = sum(max(0, b - a - 1) for a, b in itertools.pairwise(seqs))
    cpu = {k: cpu1[k] - cpu0[k] for k in cpu0}
    total, loop, world, sampling = cpu["daemon"], cpu["loop"], cpu["sim_world"], cpu["sampler"]
    world_in_daemon = 0.0 if sampler_pid else world
    imu0, imu1 = st0["imu"], st1["imu"]
    return {
        "imu_rate_hz": imu_rate,
        "mag_rate_hz": st1["rates_hz"]["mag_nominal"],
        "window_s": round(wall_s, 1),
        "imu_samples": imu1["samples"] - imu0["samples"],
        "imu_rate_measured_hz": round(
            (imu1["samples"] - imu0["samples"]) / ((st1["t_ns"] - st0["t_ns"]) * 1e-9), 1
        ),
        "missed_samples": imu1["missed"] - imu0["missed"],
        "missed_pct": round(
            100.0
            * (imu1["missed"] - imu0["missed"])
            / max(1, imu1["samples"] - imu0["samples"] + imu1["missed"] - imu0["missed"]),
            2,
        ),
        "lost_edges": imu1["lost_edges"] - imu0["lost_edges"],
        "poses_received": len(seqs),
        "pose_seq_gaps": gaps,
        "subscriber_latency_us": {
            "p50": _pct(lat, 0.50),
            "p99": _pct(lat, 0.99),
            "max": _pct(lat, 1.0),
        },
        "daemon_edge_to_publish_us": st1["latency_us"],
        "daemon_wake_to_publish_us": st1["processing_us"],
        "sampler": sampler,
        "cpu_pct_of_one_core": {
            "daemon": round(100 * total / wall_s, 1),
            "loop": round(100 * loop / wall_s, 1),
            "other_threads": round(100 * (total - loop - world_in_daemon) / wall_s, 1),
            "sampler": round(100 * (sampling - (world - world_in_daemon)) / wall_s, 1),
            "sim_world": round(100 * world / wall_s, 1),
            "bench_subscriber": round(100 * (self1 - self0) / wall_s, 1),
            "other_processes": round(
                100 * ((busy1 - busy0) - total - sampling - (self1 - self0)) / wall_s, 1
            ),
        },
        "daemon_rss_mib": {"start": round(rss0, 1), "end": round(rss1, 1)},
        "sampler_rss_mib": {"start": round(srss0, 1), "end": round(srss1, 1)},
        "mag_t_sigma_us_mean": st1["mag"]["t_sigma_us_mean"],
        "mag_samples": st1["mag"]["samples"] - st0["mag"]["samples"],
        "mag_early_windows": st1["mag"]["early_windows"] - st0["mag"]["early_windows"],
    }


def sampler_alone(imu_rate: float, mag_rate: float, duration_s: float, warmup_s: float) -> dict:
    """The sampling process on the static world with nothing else: its misses."""
    import select

    from sinsd.config import DaemonConfig, HardwareConfig, SimConfig
    from sinsd.daemon.sampler import SamplerProcess

    sp = SamplerProcess(
        HardwareConfig(imu_rate_hz=imu_rate, mag_rate_hz=mag_rate),
        SimConfig(scenario="static"),
        DaemonConfig(),
    )
    sp.go()
    n = [0]

    def count(_: object) -> None:
        n[0] += 1

    try:
        marks: list[tuple[int, int]] = []
        for span in (warmup_s, duration_s):
            t_end = time.monotonic() + span
            while time.monotonic() < t_end:
                select.select([sp.fileno()], [], [], 0.1)
                if not sp.drain(count, lambda _: None):
                    raise RuntimeError(sp.ended)
            marks.append((n[0], sp.imu.stats.missed_samples))
    finally:
        sp.close()
    (n0, m0), (n1, m1) = marks
    return {
        "imu_rate_hz": imu_rate,
        "window_s": duration_s,
        "imu_samples": n1 - n0,
        "missed_samples": m1 - m0,
        "missed_pct": round(100.0 * (m1 - m0) / max(1, n1 - n0 + m1 - m0), 2),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--imu-rate", type=float, nargs="+", default=[2000.0], metavar="HZ")
    ap.add_argument("--mag-rate", type=float, default=100.0, metavar="HZ")
    ap.add_argument("--duration", type=float, default=60.0, metavar="S")
    ap.add_argument("--warmup", type=float, default=3.0, metavar="S")
    ap.add_argument(
        "--sampler",
        choices=("process", "inline"),
        default="process",
        help="[daemon] sampler: the chips read in a process of their own, or in the "
        "daemon's loop (default: %(default)s)",
    )
    ap.add_argument(
        "--sampler-alone",
        action="store_true",
        help="the sampling process by itself (no navigator, no Zenoh): its misses",
    )
    ap.add_argument(
        "--kernel",
        choices=("auto", "numba", "python"),
        help="[eskf] kernel: the filter compiled by numba or in Python (default: the "
        "configuration's)",
    )
    ap.add_argument(
        "--sched-priority",
        type=int,
        default=0,
        metavar="N",
        help="[daemon] sched_priority: SCHED_FIFO priority of the sampling loop, as the "
        "systemd unit sets it (40); 0: SCHED_OTHER (default: %(default)s)",
    )
    ap.add_argument("--json", action="store_true", help="print the results as JSON")
    args = ap.parse_args()
    if args.sampler_alone:
        for r in args.imu_rate:
            res = sampler_alone(r, args.mag_rate, args.duration, args.warmup)
            print(
                json.dumps(res)
                if args.json
                else (
                    f"sampling process alone at {r:.0f} Hz: {res['imu_samples']} samples in "
                    f"{res['window_s']:g} s, {res['missed_samples']} missed ({res['missed_pct']} %)"
                )
            )
        return 0
    results = [
        bench(
            r,
            args.mag_rate,
            args.duration,
            args.warmup,
            args.sampler,
            args.kernel,
            args.sched_priority,
        )
        for r in args.imu_rate
    ]
    if args.json:
        print(json.dumps(results, indent=2))
        return 0
    print(
        "| IMU Hz | measured Hz | missed (DATA_CNTR) | lost edges | pose gaps | "
        "edge→subscriber p50 / p99 / max µs | daemon edge→publish p50 / p99 µs | "
        "wake→publish p50 / p99 µs | CPU % of a core: daemon (loop, other) | sampler | "
        "sim world | other processes, % of a core | RSS start → end, MiB (daemon, sampler) |"
    )
    print("|" + "---|" * 13)
    for r in results:
        s, d, w, c = (
            r["subscriber_latency_us"],
            r["daemon_edge_to_publish_us"],
            r["daemon_wake_to_publish_us"],
            r["cpu_pct_of_one_core"],
        )
        print(
            f"| {r['imu_rate_hz']:.0f} | {r['imu_rate_measured_hz']:.0f} | "
            f"{r['missed_samples']} ({r['missed_pct']:.1f} %) | {r['lost_edges']} | "
            f"{r['pose_seq_gaps']} | {s['p50']:.0f} / {s['p99']:.0f} / {s['max']:.0f} | "
            f"{d['p50']:.0f} / {d['p99']:.0f} | {w['p50']:.0f} / {w['p99']:.0f} | "
            f"{c['daemon']:.0f} ({c['loop']:.0f}, {c['other_threads']:.0f}) | "
            f"{c['sampler']:.0f} | {c['sim_world']:.0f} | {c['other_processes']:.0f} | "
            f"{r['daemon_rss_mib']['start']:.1f} → {r['daemon_rss_mib']['end']:.1f}, "
            f"{r['sampler_rss_mib']['start']:.1f} → {r['sampler_rss_mib']['end']:.1f} |"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
