"""sinsd against the open filters, side by side on the same data, in one run.

* per-step cost (median, p99 and mean, µs) of sinsd's navigator (through the pipeline, as the
  daemon runs it), ``ahrs``' EKF and Madgwick, ``imufusion`` (x-io Fusion) and ``vqf``,
  each call timed on its own over a simulated handheld run (truth and the ADIS16470
  error model, an ideal field at ``--mag-divider`` times fewer samples);
* array allocations per navigator step (numpy's allocator, counted);
* numba's start in a fresh process (its import and the kernels, compiled into an empty
  cache, then loaded from it), when numba is installed;
* replay throughput, whole process included: ``sinsd replay`` over a sensor CSV of the
  run against a script running ``ahrs``' EKF over the same CSV (read with ``csv``), and
  ``sinsd replay`` of the same samples as an MCAP recording (raw IMU and field messages,
  zstd, as ``[record]`` writes them); reading alone (in process), per row or sample;
* with ``--daemon-s S``: ``tools/bench_daemon.py`` at 2000 Hz IMU and 146 Hz field (the
  RM3100's continuous-mode step nearest 150 Hz at its default cycle count) for S
  seconds (missed samples, edge → subscriber latency, CPU, resident memory).

    python tools/bench.py [--rate-hz 2000] [--duration-s 20] [--daemon-s 600]

Needs the dev extra (ahrs, imufusion, vqf). The numbers are this machine's; a line at the
end says which.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import numpy as np

from sinsd import config, mcapfile
from sinsd.conventions import G0_M_S2
from sinsd.nav import kernels as nav_kernels
from sinsd.nav.navigator import Navigator
from sinsd.pipeline import Pipeline
from sinsd.recording import SensorCsvWriter, read_sensor_csv
from sinsd.samples import ImuSample, MagSample
from sinsd.sim.sensor_errors import Adis16470Errors, MagneticEnvironment
from sinsd.sim.trajectory import make_trajectory, render_truth

ROOT = Path(__file__).resolve().parents[1]
_KERNEL_NAMES = {"numba": "numba kernels", "python": "Python and numpy"}
sys.path.insert(0, str(ROOT / "tests"))


def _run(rate_hz: float, duration_s: float, seed: int = 0):
    traj = make_trajectory("handheld", duration_s, seed=seed)
    truth = render_truth(traj, rate_hz)
    omega, f = Adis16470Errors(rate_hz=rate_hz, seed=seed).apply(
        truth.omega_b_rad_s, truth.f_b_m_s2
    )
    mag = MagneticEnvironment().field_b_uT(truth.t_s, truth.q_nb, truth.p_n_m)
    t_ns = (1_000_000_000 + np.rint(truth.t_s * 1e9)).astype(np.int64)
    return t_ns, np.asarray(omega), np.asarray(f), np.asarray(mag)


def _stats(ns: list[int]) -> tuple[float, float, float]:
    """(median, p99, mean) in µs of per-call times in ns."""
    a = np.sort(np.asarray(ns, dtype=float)) / 1e3
    p99 = float(a[min(len(a) - 1, math.ceil(0.99 * len(a)) - 1)])
    return float(np.median(a)), p99, float(a.mean())


def bench_sinsd(t_ns, omega, f, mag, rate_hz, divider, kernel: str = "auto"):
    """(median, p99, mean µs per step after the alignment, allocations per step, steps),
    with the strapdown ``[eskf] kernel`` given."""
    from alloc_counter import count_array_allocations

    imu = [ImuSample(int(t), tuple(w), tuple(a)) for t, w, a in zip(t_ns, omega, f, strict=True)]
    field = [MagSample(int(t), tuple(m)) if k % divider == 0 else None
             for k, (t, m) in enumerate(zip(t_ns, mag, strict=True))]  # fmt: skip
    nav = Navigator(config.override(config.load(None), "eskf.kernel", kernel).navigation)
    pipe = Pipeline(nav, imu_period_s=1.0 / rate_hz)
    k = 0
    while not nav.aligned and k < len(imu):
        if field[k] is not None:
            pipe.mag(field[k])
        pipe.imu(imu[k])
        k += 1
    if not nav.aligned:
        raise RuntimeError("the navigator never aligned: give a longer --duration-s")
    n_alloc = min(2000, (len(imu) - k) // 4)
    with count_array_allocations() as c:
        for j in range(k, k + n_alloc):
            if field[j] is not None:
                pipe.mag(field[j])
            pipe.imu(imu[j])
    allocs = c.count / max(n_alloc, 1)
    times = []
    clock = time.perf_counter_ns
    for j in range(k + n_alloc, len(imu)):
        t0 = clock()
        if field[j] is not None:
            pipe.mag(field[j])
        pipe.imu(imu[j])
        times.append(clock() - t0)
    return (*_stats(times), allocs, len(times))


def _timed(update, n: int) -> tuple[float, float, float, int]:
    clock = time.perf_counter_ns
    times = []
    for j in range(n):
        t0 = clock()
        update(j)
        times.append(clock() - t0)
    return (*_stats(times), n)


def bench_others(omega, f, mag, rate_hz) -> dict[str, tuple[float, float, float, int]]:
    out = {}
    n = len(omega)
    try:
        from ahrs.filters import EKF, Madgwick

        # Built over the first two samples, so that it takes the field per sample after.
        ekf = EKF(gyr=omega[:2], acc=-f[:2], mag=mag[:2], frequency=rate_hz, frame="ENU")
        q = [np.array([1.0, 0.0, 0.0, 0.0])]

        def ekf_step(j):
            q[0] = ekf.update(q[0], omega[j], -f[j], mag[j])

        out["ahrs EKF"] = _timed(ekf_step, n)
        mad = Madgwick(frequency=rate_hz)
        q[0] = np.array([1.0, 0.0, 0.0, 0.0])

        def madgwick_step(j):
            q[0] = mad.updateMARG(q[0], omega[j], f[j], mag[j])

        out["ahrs Madgwick"] = _timed(madgwick_step, n)
    except ImportError as exc:
        print(f"bench: ahrs skipped: {exc}", file=sys.stderr)
    try:
        import imufusion

        fusion = imufusion.Ahrs()
        settings = imufusion.AhrsSettings()
        settings.sample_rate = rate_hz
        fusion.set_settings(settings)
        g_deg, a_g = np.degrees(omega), f / G0_M_S2
        out["imufusion"] = _timed(lambda j: fusion.update(g_deg[j], a_g[j], mag[j]), n)
    except ImportError as exc:
        print(f"bench: imufusion skipped: {exc}", file=sys.stderr)
    try:
        import vqf

        v = vqf.VQF(1.0 / rate_hz)
        w_c, f_c, m_c = (np.ascontiguousarray(x, dtype=float) for x in (omega, f, mag))
        out["vqf"] = _timed(lambda j: v.update(w_c[j], f_c[j], m_c[j]), n)
    except ImportError as exc:
        print(f"bench: vqf skipped: {exc}", file=sys.stderr)
    return out


_AHRS_REPLAY = textwrap.dedent(
    """
    import csv, sys
    import numpy as np
    from ahrs.filters import EKF
    one = np.array([[0.0, 0.0, 0.0]])
    m = np.array([20.0, 0.0, -40.0])
    ekf = EKF(gyr=one, acc=np.array([[0.0, 0.0, -9.8]]), mag=m[None], frequency=float(sys.argv[2]),
              frame="ENU")
    q = np.array([1.0, 0.0, 0.0, 0.0])
    with open(sys.argv[1], newline="") as fh:
        rows = csv.reader(fh)
        next(rows)
        for r in rows:
            if r[7]:
                m = np.array([float(x) for x in r[7:10]])
            if r[1]:
                g = np.array([float(x) for x in r[1:4]])
                a = np.array([float(x) for x in r[4:7]])
                q = ekf.update(q, g, -a, m)
    """
)


_KERNEL_START = (
    "import time; t = time.perf_counter(); from sinsd.nav import kernels; "
    "c, why = kernels.compiled(); print(time.perf_counter() - t if c else why)"
)


def bench_kernel_start(tmp: Path) -> dict[str, str]:
    """numba's start in a fresh process, s: importing it and compiling the kernels into an
    empty cache, then importing it and loading them from that cache."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp / "numba-cache")}
    out = {}
    for name in ("compiled into an empty cache", "loaded from the cache"):
        proc = subprocess.run([sys.executable, "-c", _KERNEL_START], capture_output=True,
                              text=True, env=env)  # fmt: skip
        out[name] = proc.stdout.strip() or proc.stderr.strip()[-300:]
    return out


def bench_replay(
    t_ns, omega, f, mag, rate_hz, divider, tmp: Path, kernels: tuple[str, ...], repeat: int = 3
) -> dict[str, float]:
    """µs per IMU sample, whole process, for `sinsd replay` (with each strapdown kernel
    given, of the CSV and of the MCAP) and an ahrs EKF script: the best of ``repeat``
    interleaved rounds."""
    csv_path = tmp / "run.csv"
    with open(csv_path, "w", encoding="utf-8", newline="") as fh:
        w = SensorCsvWriter(fh)
        for k, t in enumerate(t_ns):
            w.write(int(t), omega[k], f[k], mag[k] if k % divider == 0 else None)
    mcap_path = tmp / "run.mcap"
    w = mcapfile.McapWriter(mcap_path, nav_frame="enu", view=None, metadata={},
                            compression=config.RecordConfig().compression,
                            flush_period_s=config.RecordConfig().flush_period_s)  # fmt: skip
    for k, t in enumerate(t_ns):
        if k % divider == 0:
            w.mag_raw(k // divider, int(t), int(t), 0, mag[k])
        w.imu_raw(k, int(t), int(t), omega[k], f[k], 25.0, 0)
    w.close()
    n = len(t_ns)
    out = {}
    t0 = time.perf_counter()
    rows = sum(1 for _ in read_sensor_csv(csv_path))
    out["reading the sensor CSV (in process), per row"] = (time.perf_counter() - t0) / rows * 1e6
    t0 = time.perf_counter()
    rows = sum(1 for _ in mcapfile.read(mcap_path).samples())
    out["reading the MCAP recording (in process), per sample"] = (
        (time.perf_counter() - t0) / rows * 1e6
    )
    runs = []
    for kernel in kernels:
        cfg = tmp / f"{kernel}.toml"
        cfg.write_text(f'[eskf]\nkernel = "{kernel}"\n', encoding="utf-8")
        runs.append((f"sinsd replay ({_KERNEL_NAMES[kernel]})",
                     [sys.executable, "-m", "sinsd", "replay", str(csv_path), "--config",
                      str(cfg), "--out", os.devnull]))  # fmt: skip
        runs.append((f"sinsd replay of the MCAP ({_KERNEL_NAMES[kernel]})",
                     [sys.executable, "-m", "sinsd", "replay", str(mcap_path), "--config",
                      str(cfg), "--out", os.devnull]))  # fmt: skip
    runs.append(("ahrs EKF (script)",
                 [sys.executable, "-c", _AHRS_REPLAY, str(csv_path), str(rate_hz)]))  # fmt: skip
    # Rounds of every run in turn, each run's best round kept: this machine's speed drifts
    # over minutes, and the least disturbed round is the one that compares.
    failed: set[str] = set()
    for _ in range(repeat):
        for name, cmd in runs:
            if name in failed:
                continue
            t0 = time.perf_counter()
            proc = subprocess.run(cmd, capture_output=True, text=True)
            if proc.returncode != 0:
                print(f"bench: {name} failed: {proc.stderr.strip()[-500:]}", file=sys.stderr)
                failed.add(name)
                continue
            us = (time.perf_counter() - t0) / n * 1e6
            out[name] = min(us, out.get(name, math.inf))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rate-hz", type=float, default=2000.0)
    ap.add_argument("--duration-s", type=float, default=20.0)
    ap.add_argument("--mag-divider", type=int, default=13, help="IMU samples per field sample")
    ap.add_argument("--repeat", type=int, default=3,
                    help="rounds of the replays, each one's best kept")  # fmt: skip
    ap.add_argument("--daemon-s", type=float, default=0.0,
                    help="also run the daemon benchmark this long (0: not)")  # fmt: skip
    args = ap.parse_args(argv)
    if args.repeat < 1:
        ap.error(f"--repeat must be at least 1, got {args.repeat}")
    t_ns, omega, f, mag = _run(args.rate_hz, args.duration_s)
    kernels = ("numba", "python") if nav_kernels.compiled()[0] is not None else ("python",)
    if len(kernels) == 1:
        why = nav_kernels.compiled()[1]
        print(f"bench: the compiled kernels skipped: {why}", file=sys.stderr)
    rows = []
    allocs = {}
    for kernel in kernels:
        med, p99, mean, allocs[kernel], n = bench_sinsd(
            t_ns, omega, f, mag, args.rate_hz, args.mag_divider, kernel
        )
        rows.append((f"sinsd navigator (eskf, {_KERNEL_NAMES[kernel]})", med, p99, mean, n))
    for name, (m, p, a, k) in bench_others(omega, f, mag, args.rate_hz).items():
        rows.append((name, m, p, a, k))
    print(f"## per-step cost at {args.rate_hz:g} Hz ({args.duration_s:g} s handheld run)\n")
    print("| filter | median µs | p99 µs | mean µs | steps |")
    print("|---|---|---|---|---|")
    for name, m, p, a, k in rows:
        print(f"| {name} | {m:.1f} | {p:.1f} | {a:.1f} | {k} |")
    for kernel, a in allocs.items():
        print(f"\nsinsd navigator ({_KERNEL_NAMES[kernel]}): {a:.3f} array allocations per step")
    print()
    with tempfile.TemporaryDirectory() as tmp:
        rep = bench_replay(
            t_ns, omega, f, mag, args.rate_hz, args.mag_divider, Path(tmp), kernels, args.repeat
        )
    print(f"## replay, whole process, µs per IMU sample (best of {args.repeat} rounds)\n")
    print("| | µs/sample |")
    print("|---|---|")
    for name, us in rep.items():
        print(f"| {name} | {us:.1f} |")
    if "numba" in kernels:
        with tempfile.TemporaryDirectory() as tmp:
            start = bench_kernel_start(Path(tmp))
        print("\n## numba's start, fresh process (import and kernels), s\n")
        for name, v in start.items():
            print(f"- {name}: {v}")
    for kernel in kernels:
        name = f"sinsd replay ({_KERNEL_NAMES[kernel]})"
        if "ahrs EKF (script)" in rep and name in rep:
            a, b = rep["ahrs EKF (script)"], rep[name]
            print(f"\n{name} is {a / b:.2f}× the ahrs EKF's speed")
    if args.daemon_s > 0:
        print(f"\n## daemon at 2000 Hz IMU, 146 Hz field, {args.daemon_s:g} s\n", flush=True)
        subprocess.run([sys.executable, str(ROOT / "tools" / "bench_daemon.py"), "--imu-rate",
                        "2000", "--mag-rate", "146", "--duration", str(args.daemon_s)],
                       check=False)  # fmt: skip
    print(f"\nmachine: {platform.machine()}, {os.cpu_count()} CPUs, Python "
          f"{platform.python_version()}, numpy {np.__version__}")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
