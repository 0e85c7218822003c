#!/usr/bin/env python3
"""Dead reckoning on the simulated chair: final position error as a share of the path.

Each seed is ``sinsd simulate chair --duration D --seed N`` (the ADIS16470 and RM3100
error models through the emulated chips and the drivers, 200 Hz IMU); the
magnetometer is calibrated as in the README (a 90 s ``tumble``, seed 1). Every
configuration runs the same navigator on the same files:

* the ``chair`` profile with trapezoidal integration, and with a zero-order hold;
* the ``chair`` profile with each of its rules, the drift removal, the ZUPT and the
  accelerometer hold switched off in turn, and with the article's constant-velocity
  rule (2 s) switched on;
* the ``generic`` profile (the default), trapezoid and zero-order hold.

The metric is the horizontal distance between the dead-reckoned and the true
position at the end of the run (which ends at rest), over the length of the true
horizontal path since the end of the initial alignment; also the RMSE over the run
and how often the error lies within 2σ of the reported position variance.

    python tools/dr_chair_eval.py --markdown dr_chair.md
    python tools/dr_chair_eval.py --seeds 0-3 --duration 180 --only "chair profile"
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, replace
from functools import lru_cache
from pathlib import Path

import numpy as np

from sinsd.nav.dead_reckoning import DeadReckoningParams, dead_reckoning_profile
from sinsd.recording import read_sensor_csv

try:
    import dr_trace
except ModuleNotFoundError:  # imported as tools.dr_chair_eval
    from tools import dr_trace


def _chair(**changes: object) -> DeadReckoningParams:
    return dead_reckoning_profile("chair", **changes)


def configurations() -> dict[str, DeadReckoningParams]:
    """Label → dead-reckoning parameters, in table order."""
    chair = _chair()
    generic = dead_reckoning_profile("generic")
    return {
        "chair profile (trapezoid)": chair,
        "chair, zero-order hold": replace(chair, integration="zoh"),
        "chair without planar": _chair(planar=False),
        "chair without turns after stops": _chair(turns_after_stops=False),
        "chair without constant-acceleration rule": _chair(const_acc=False),
        "chair without clipping": _chair(clip=False),
        "chair without accelerometer hold while moving": _chair(gyro_only_moving=False),
        "chair without drift removal": replace(chair, drift=replace(chair.drift, enabled=False)),
        "chair without ZUPT": replace(chair, rules=replace(chair.rules, zupt=False)),
        "chair without ZUPT, zero-order hold": replace(
            chair, integration="zoh", rules=replace(chair.rules, zupt=False)
        ),
        "chair + constant-velocity rule (2 s)": _chair(const_vel=True),
        "generic profile (default)": generic,
        "generic, zero-order hold": replace(generic, integration="zoh"),
    }


@dataclass(frozen=True)
class Result:
    label: str
    seed: int
    final_m: float
    path_m: float
    path_before_m: float
    rmse_m: float
    within_2sigma: float
    final_height_m: float

    @property
    def pct(self) -> float:
        return 100.0 * self.final_m / self.path_m


@lru_cache(maxsize=4)
def _rows(path: str) -> tuple:
    return tuple(read_sensor_csv(path))


@lru_cache(maxsize=1)
def _calibration(workdir: Path):
    return dr_trace.tumble_calibration(workdir)


def run_one(
    label: str, dr: DeadReckoningParams, seed: int, duration_s: float, workdir: Path
) -> Result:
    cal = _calibration(workdir)
    sensors, truth = dr_trace.simulated_chair(workdir, seed, duration_s)
    # The article's dead-reckoning rules are what this table compares: its filter, pinned.
    params = replace(dr_trace.navigator_params(cal), filter="article")
    trace = dr_trace.run_rows(replace(params, dead_reckoning=dr), _rows(str(sensors)))
    truth_p = dr_trace.chair_truth(truth, trace).p_n_m
    e = dr_trace.horizontal_errors(trace, truth_p)
    k0 = int(np.argmax(trace.aligned))
    height = abs(float(trace.p_n_m[-1, 2] - (truth_p[-1, 2] - truth_p[k0, 2])))
    return Result(
        label, seed, e.final_m, e.path_m, e.path_before_m, e.rmse_m, e.within_2sigma, height
    )


def _prepare(seed: int, duration_s: float, workdir: Path) -> None:
    dr_trace.simulated_chair(workdir, seed, duration_s)


def markdown_report(results: list[Result], labels: list[str], seeds: list[int]) -> str:
    by = {(r.label, r.seed): r for r in results}
    rows = []
    for label in labels:
        rs = [by[(label, s)] for s in seeds if (label, s) in by]
        pct = np.array([r.pct for r in rs])
        rows.append(
            [
                label,
                f"**{np.mean(pct):.2f}**",
                f"{np.median(pct):.2f}",
                f"{np.max(pct):.2f}",
                f"{np.mean([r.final_m for r in rs]):.2f}",
                f"{np.mean([r.rmse_m for r in rs]):.2f}",
                f"{100 * np.mean([r.within_2sigma for r in rs]):.0f}",
                f"{np.mean([r.final_height_m for r in rs]):.2f}",
            ]
        )
    first = [by[(labels[0], s)] for s in seeds if (labels[0], s) in by]
    paths = ", ".join(f"{r.path_m:.1f}" for r in first)
    lost = max((r.path_before_m for r in results), default=0.0)
    text = dr_trace.markdown_table(
        [
            "configuration",
            "final error, % of path (mean)",
            "median",
            "max",
            "final error, m (mean)",
            "RMSE, m",
            "within 2σ, %",
            "final height error, m",
        ],
        rows,
    )
    per_seed = dr_trace.markdown_table(
        ["configuration", *[f"seed {s}" for s in seeds]],
        [
            [label] + [f"{by[(label, s)].pct:.3f}" if (label, s) in by else "–" for s in seeds]
            for label in labels
        ],
    )
    return (
        f"Simulated chair, {len(seeds)} seeds ({', '.join(map(str, seeds))}); horizontal "
        f"path lengths after the alignment {paths} m; the most any alignment swallowed "
        f"was {lost:.2f} m.\n\n{text}\nPer seed, % of path:\n\n{per_seed}"
    )


def _seeds(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        lo, sep, hi = part.partition("-")
        out.extend(range(int(lo), int(hi) + 1) if sep else [int(lo)])
    return out


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", default="0-7", help="e.g. 0-7 or 0,3,5 (default: %(default)s)")
    p.add_argument("--duration", type=float, default=120.0, help="run length, s (default 120)")
    p.add_argument("--workdir", type=Path, help="keep the simulated CSVs here and reuse them")
    p.add_argument("--only", help="configuration labels to run, separated by ';'")
    p.add_argument("--markdown", type=Path, help="also write the report here")
    p.add_argument("--jobs", type=int, default=min(4, os.cpu_count() or 1))
    args = p.parse_args(argv)
    seeds = _seeds(args.seeds)
    configs = configurations()
    if args.only:
        wanted = [s.strip() for s in args.only.split(";") if s.strip()]
        unknown = [w for w in wanted if w not in configs]
        if unknown:
            p.error(f"--only: unknown {unknown}; known: {list(configs)}")
        configs = {k: configs[k] for k in wanted}
    if args.duration < 30.0:
        p.error("--duration must be at least 30 s (initial rest and some pushes)")
    start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="dr_chair_") as tmp:
        workdir = (args.workdir or Path(tmp)).resolve()
        with ProcessPoolExecutor(max_workers=args.jobs) as pool:
            # Simulations first (one writer per file), then every configuration.
            cal = pool.submit(dr_trace.tumble_calibration, workdir)
            list(pool.map(_prepare, seeds, [args.duration] * len(seeds), [workdir] * len(seeds)))
            cal.result()
            futures = [
                pool.submit(run_one, label, dr, seed, args.duration, workdir)
                for seed in seeds
                for label, dr in configs.items()
            ]
            results = []
            for f in futures:
                r = f.result()
                results.append(r)
                msg = f"seed {r.seed} {r.label}: {r.pct:.2f} % of {r.path_m:.1f} m"
                print(msg, file=sys.stderr)
    report = markdown_report(results, list(configs), seeds)
    report += f"\n({time.perf_counter() - start:.0f} s)\n"
    print(report)
    if args.markdown:
        args.markdown.write_text(report, encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
