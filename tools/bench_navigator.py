"""Per-sample cost of the navigator: µs per IMU step and array allocations per step.

Feeds a simulated handheld run (truth plus the ADIS16470 error model, an ideal
magnetometer at a tenth of the IMU rate) straight into ``Navigator``, so the
number is the navigation core alone, without drivers or transport.

    python tools/bench_navigator.py [--rate-hz 2000] [--duration-s 60] [--update-period-s 0.005]
                                    [--kernel auto|numba|python]

The daemon needs the step well under 1/rate; on a Raspberry-class board expect
a few times the cost measured on a desktop core.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

from sinsd import config
from sinsd.nav.navigator import Navigator
from sinsd.pipeline import Pipeline
from sinsd.samples import ImuSample, MagSample
from sinsd.sim.sensor_errors import Adis16470Errors, MagneticEnvironment
from sinsd.sim.trajectory import make_trajectory, render_truth

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rate-hz", type=float, default=2000.0)
    ap.add_argument("--duration-s", type=float, default=60.0)
    ap.add_argument("--mag-divider", type=int, default=10, help="IMU samples per field sample")
    ap.add_argument(
        "--update-period-s",
        type=float,
        help="[eskf] update_period_s (default: the configuration's)",
    )
    ap.add_argument(
        "--kernel",
        choices=("auto", "numba", "python"),
        help="[eskf] kernel (default: the configuration's)",
    )
    args = ap.parse_args(argv)

    traj = make_trajectory("handheld", args.duration_s, seed=0)
    truth = render_truth(traj, args.rate_hz)
    omega, f = Adis16470Errors(rate_hz=args.rate_hz, seed=0).apply(
        truth.omega_b_rad_s, truth.f_b_m_s2
    )
    mag = MagneticEnvironment().field_b_uT(truth.t_s, truth.q_nb, truth.p_n_m)
    t_ns = (1_000_000_000 + np.rint(truth.t_s * 1e9)).astype(np.int64)
    rows = [
        (
            ImuSample(int(t), tuple(w), tuple(a)),
            MagSample(int(t), tuple(m)) if k % args.mag_divider == 0 else None,
        )
        for k, (t, w, a, m) in enumerate(zip(t_ns, omega, f, mag, strict=True))
    ]
    params = config.load(None).navigation
    if args.update_period_s is not None:
        eskf = dataclasses.replace(params.eskf, update_period_s=args.update_period_s)
        params = dataclasses.replace(params, eskf=eskf)
    if args.kernel is not None:
        params = dataclasses.replace(
            params, eskf=dataclasses.replace(params.eskf, kernel=args.kernel)
        )
    nav = Navigator(params)
    pipeline = Pipeline(nav, imu_period_s=1.0 / args.rate_hz)
    k = 0
    while not nav.aligned and k < len(rows):
        _feed(pipeline, rows[k])
        k += 1
    if not nav.aligned:
        print("navigator never aligned: run longer", file=sys.stderr)
        return 1
    n_alloc = min(2000, (len(rows) - k) // 2)
    alloc_rows, timed = rows[k : k + n_alloc], rows[k + n_alloc :]
    try:
        from alloc_counter import count_array_allocations
    except ImportError:  # tests/ not next to this tool
        count_array_allocations = None
    allocs = "n/a"
    if count_array_allocations is not None:
        with count_array_allocations() as c:
            for r in alloc_rows:
                _feed(pipeline, r)
        allocs = f"{c.count / len(alloc_rows):.3f}"
    else:
        for r in alloc_rows:
            _feed(pipeline, r)
    t0, c0 = time.perf_counter(), time.process_time()
    for r in timed:
        _feed(pipeline, r)
    elapsed, cpu = time.perf_counter() - t0, time.process_time() - c0
    per_step_us = elapsed / len(timed) * 1e6
    load = per_step_us * 1e-6 * args.rate_hz
    # CPU time as well: on a loaded machine it is the steadier of the two.
    print(
        f"navigator: {len(timed)} steps at {args.rate_hz:g} Hz, {per_step_us:.1f} µs/step "
        f"({cpu / len(timed) * 1e6:.1f} µs CPU; {100 * load:.0f} % of one core at that rate), "
        f"array allocations/step {allocs}"
    )
    return 0


def _feed(pipeline: Pipeline, row) -> None:
    # Through the pipeline, as the daemon and replay run it (its checks are part of a step).
    s, m = row
    if m is not None:
        pipeline.mag(m)
    pipeline.imu(s)


if __name__ == "__main__":
    sys.exit(main())
