#!/usr/bin/env python3
"""The navigator on the random scenario family: position, attitude and consistency.

Each seed is drawn by ``sinsd.sim.family.draw`` (pushed chairs, wheeled robots,
handheld motion and tumbles; IMU rates 100–2000 Hz, magnetometer rates 18–550 Hz,
sensor errors across the ADIS16470 data sheet, magnetic disturbances, mounting
rotations), rendered by ``render`` and fed, in the order the samples reach the
reader, through ``Pipeline(Navigator(params), sink)``. The parameters are the
configuration file's (``--config``; the defaults without one) with the run's
mountings and the magnetometer's ideal calibration put in, so that calibration is not
what is measured, and ``[vehicle] kind`` set to the scenario's (chair, wheeled,
handheld; generic for tumbles) unless the file sets it.

Per run, from the end of the initial alignment (dead reckoning starts at zero there,
so the truth is taken relative to its position then):

* final horizontal position error as % of the horizontal path length (runs with less
  than 1 m of path have none), and in metres; horizontal RMSE;
* tilt RMS and heading RMS, degrees; and the levelling limit: the tilt a perfect
  levelling at the alignment's end makes of the accelerometer's own errors (turn-on
  bias, scale factor, misalignment), which no filter can remove before a turn;
* the share of samples whose horizontal error lies within 2σ of the reported
  ``p_var_m2`` (Mahalanobis distance² ≤ 4 with the per-axis variances, floored at
  1 mm²; 86.5 % for a consistent 2-D Gaussian) and the mean NEES of horizontal position
  (2 if consistent); the same share for the horizontal velocity against the filter's
  velocity variance (floored at 1 (mm/s)²; error-state filter only) and its median NEES
  (1.39 if consistent: a lower one is a pessimistic σ, which lets a false rest pass);
* false rests: zero velocities the filter began while the truth moved faster than
  ``FALSE_REST_SPEED_M_S`` (a glide or a slow turn taken for a stop); missed rests:
  stretches of at least ``MISSED_REST_MIN_S`` where the truth stood (horizontal speed at
  most ``MISSED_REST_SPEED_M_S``, rotating or not) and the filter applied no zero velocity
  (a velocity wrong and sure of itself that refuses the stop, a sway the detector never
  calls still);
* whether and when the run aligned, and how much path the alignment swallowed.

Summaries by vehicle kind (and over all runs) and by IMU rate give the median, the mean
and the worst run, and the share of runs that end within 1 % and 3 % of their path. Seeds are
fixed: a rerun gives the same numbers. Use ``--set dev`` while developing (``--set wide``
for one kind at one rate: nine times the seeds); the report set is for reporting, never
for tuning (see ``sinsd.sim.family``).

    python tools/eval_family.py --set dev --seeds 0-19
    python tools/eval_family.py --set wide --kind chair --rate 100
    python tools/eval_family.py --set report --markdown family.md --json family.json
    python tools/eval_family.py --config chair.toml --kind chair,wheeled --seeds 0-39
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from functools import lru_cache
from pathlib import Path

import numpy as np

from sinsd import config
from sinsd.conventions import G0_M_S2
from sinsd.nav import quat
from sinsd.nav.attitude_error import attitude_errors_rad
from sinsd.nav.eskf import EskfParams
from sinsd.nav.navigator import Navigator, NavigatorParams
from sinsd.pipeline import Pipeline
from sinsd.samples import ImuSample, MagSample, NavFlags, NavSolution
from sinsd.sim.family import (
    DEV_SEEDS,
    DEV_WIDE_SEEDS,
    KINDS,
    REPORT_SEEDS,
    FamilyRun,
    ScenarioSpec,
    draw,
    render,
)

SETS = {"dev": DEV_SEEDS, "wide": DEV_WIDE_SEEDS, "report": REPORT_SEEDS}
MIN_PATH_M = 1.0
"""Runs with less horizontal path than this have no % of path."""
VAR_FLOOR_M2 = 1e-6
"""Position variance floor for the 2σ share and the NEES (the start, where both are 0)."""
VAR_FLOOR_M2_S2 = 1e-6
"""Velocity variance floor, likewise."""
FALSE_REST_SPEED_M_S = 0.03
"""A zero velocity begun while the true horizontal speed is above this is a false rest
(six times the 5 mm/s the filter takes a rest's velocity to spread by)."""
MISSED_REST_SPEED_M_S = EskfParams().zupt_sigma_m_s
"""The truth stands where its horizontal speed is at most this (what the filter takes a
rest's velocity to spread by)."""
MISSED_REST_MIN_S = 1.0
"""A stand this long without a zero velocity is a missed rest (the detector needs a
quarter of a second, the filter's tests a few steps more)."""

METRICS: tuple[tuple[str, str, str | float], ...] = (
    # key, column title, which end is worse: "max", "min", or the consistent value (the
    # worst run is the farthest from it by ratio: too pessimistic or too confident)
    ("final_pct", "final error, % of path", "max"),
    ("rmse_m", "horizontal RMSE, m", "max"),
    ("tilt_rms_deg", "tilt RMS, °", "max"),
    ("tilt_level_deg", "levelling limit, °", "max"),
    ("heading_rms_deg", "heading RMS, °", "max"),
    ("within_2sigma_pct", "within 2σ, %", "min"),
    ("nees_mean", "NEES (mean, 2 if consistent)", 2.0),
    ("v_within_2sigma_pct", "velocity within 2σ, %", "min"),
    ("v_nees_median", "velocity NEES (median, 1.39 if consistent)", 2.0 * math.log(2.0)),
    ("false_rests", "false rests", "max"),
    ("missed_rests", "missed rests", "max"),
)


# --- one run ------------------------------------------------------------------------------


class _Collect:
    """Keeps the solution of every IMU sample in preallocated arrays."""

    def __init__(self, n: int, nav: Navigator | None = None) -> None:
        self.k = 0
        self.nav = nav
        """Where the velocity variance is read (the error-state filter's P), if given."""
        self.t_ns = np.zeros(n, dtype=np.int64)
        self.q = np.zeros((n, 4))
        self.v = np.zeros((n, 3))
        self.v_var = np.full((n, 3), np.nan)
        self.p = np.zeros((n, 3))
        self.p_var = np.zeros((n, 3))
        self.flags = np.zeros(n, dtype=np.int64)

    def imu(self, s: ImuSample) -> None:
        pass

    def mag(self, s: MagSample) -> None:
        pass

    def solution(self, sol: NavSolution, s: ImuSample) -> None:
        k = self.k
        self.t_ns[k] = sol.t_ns
        self.q[k] = sol.q_nb
        self.v[k] = sol.v_n_m_s
        nav = self.nav
        if nav is not None and nav.params.filter == "eskf":
            nav.ins.velocity_variance_n(self.v_var[k])
        self.p[k] = sol.p_n_m
        self.p_var[k] = sol.p_var_m2
        self.flags[k] = int(sol.flags)
        self.k = k + 1


VEHICLE_OF: dict[str, str] = {
    "chair": "chair",
    "wheeled": "wheeled",
    "handheld": "handheld",
    "tumble": "generic",
}
"""``[vehicle] kind`` for each scenario kind, unless the configuration sets it."""


@lru_cache(maxsize=16)
def _base_params(config_path: str | None, scenario_kind: str = "generic") -> NavigatorParams:
    cfg = config.load(config_path)
    if "kind" not in cfg.document.get("vehicle", {}):
        cfg = config.override(cfg, "vehicle.kind", VEHICLE_OF.get(scenario_kind, "generic"))
    params = cfg.navigation
    if params.frame != "enu":
        raise SystemExit(
            f"{config_path}: [navigation] frame = {params.frame!r}; the family's truth is ENU "
            "(north = magnetic north), so evaluate with frame = 'enu'"
        )
    return params


def run_params(base: NavigatorParams, spec: ScenarioSpec) -> NavigatorParams:
    """``base`` with the run's mountings and the magnetometer's ideal calibration."""
    soft, hard = spec.mag_errors.ideal_calibration()
    return replace(
        base,
        C_bs_imu=np.array(spec.C_bs_imu, dtype=float),
        C_bs_mag=np.array(spec.C_bs_mag, dtype=float),
        mag_hard_iron_uT=hard,
        mag_soft_iron=soft,
    )


def navigate(run: FamilyRun, params: NavigatorParams) -> _Collect:
    nav = Navigator(params)
    sink = _Collect(len(run.imu), nav)
    pipeline = Pipeline(nav, sink, imu_period_s=1.0 / run.spec.imu_rate_hz)
    pipeline.feed(run.samples())
    if sink.k != len(run.imu):
        raise RuntimeError(f"seed {run.spec.seed}: {len(run.imu) - sink.k} IMU samples dropped")
    return sink


def levelling_limit_deg(run: FamilyRun, k: int) -> float:
    """The tilt error, °, of a perfect levelling at sample ``k`` from the simulated
    accelerometer's own errors (turn-on and in-run bias, scale factor, misalignment;
    noise aside): where the tilt stays until a turn lets the filter tell bias from tilt.
    Truth: the body at rest in its attitude of sample ``k``."""
    spec = run.spec
    C_bs = np.asarray(spec.C_bs_imu, dtype=float)
    f_b = quat.to_dcm(run.q_nb[k]).T @ np.array([0.0, 0.0, G0_M_S2])
    f_s = C_bs.T @ f_b
    S = spec.imu_errors.accel_sensitivity_matrix()
    measured = (f_s if S is None else S @ f_s) + run.accel_bias_s_m_s2[k]
    c = float(np.dot(measured, f_s) / (np.linalg.norm(measured) * np.linalg.norm(f_s)))
    return math.degrees(math.acos(min(1.0, c)))


def _rms_deg(x: np.ndarray) -> float:
    return math.degrees(float(np.sqrt(np.mean(x * x))))


def metrics(run: FamilyRun, out: _Collect) -> dict[str, object]:
    """The per-run numbers (see the module docstring); NaN where undefined."""
    spec = run.spec
    rec: dict[str, object] = {
        "seed": spec.seed,
        "kind": spec.kind,
        "imu_rate_hz": spec.imu_rate_hz,
        "mag_rate_hz": round(spec.mag_rate_hz, 1),
        "duration_s": spec.duration_s,
        "initial_rest_s": spec.initial_rest_s,
        "features": list(spec.features),
    }
    aligned = (out.flags & int(NavFlags.ALIGNED)) > 0
    rec["aligned"] = bool(aligned.any())
    nan = math.nan
    if not aligned.any():
        rec |= {k: nan for k, _, _ in METRICS}
        rec |= {"final_m": nan, "path_m": nan, "path_in_alignment_m": nan, "align_end_s": nan}
        return rec
    k0 = int(np.argmax(aligned))
    rel = run.p_n_m[:, :2] - run.p_n_m[k0, :2]
    e = out.p[k0:, :2] - rel[k0:]
    e2 = np.sum(e * e, axis=1)
    path = float(np.sum(np.linalg.norm(np.diff(rel[k0:], axis=0), axis=1)))
    before = float(np.sum(np.linalg.norm(np.diff(rel[: k0 + 1], axis=0), axis=1)))
    final = float(np.sqrt(e2[-1]))
    var = np.maximum(out.p_var[k0:, :2], VAR_FLOOR_M2)
    d2 = np.sum(e * e / var, axis=1)
    att = attitude_errors_rad(out.q[k0:], run.q_nb[k0:])
    # A filter without a velocity variance has no figure; a diverged one (NaN) counts as
    # outside every bound, not as missing.
    has_v = not np.isnan(out.v_var[k0:]).all()
    ev = out.v[k0:, :2] - run.v_n_m_s[k0:, :2]
    d2v = np.sum(ev * ev / np.maximum(out.v_var[k0:, :2], VAR_FLOOR_M2_S2), axis=1)
    d2v[~np.isfinite(d2v)] = np.inf
    rec |= {
        "final_pct": 100.0 * final / path if path >= MIN_PATH_M else nan,
        "final_m": final,
        "path_m": path,
        "rmse_m": float(np.sqrt(np.mean(e2))),
        "tilt_rms_deg": _rms_deg(att.inclination_rad),
        "tilt_level_deg": levelling_limit_deg(run, k0),
        "heading_rms_deg": _rms_deg(att.heading_rad),
        "within_2sigma_pct": 100.0 * float(np.mean(d2 <= 4.0)),
        "nees_mean": float(np.mean(d2)),
        "v_within_2sigma_pct": 100.0 * float(np.mean(d2v <= 4.0)) if has_v else nan,
        "v_nees_median": float(np.median(d2v)) if has_v else nan,
        "false_rests": false_rests(run, out, k0),
        "missed_rests": missed_rests(run, out, k0),
        "align_end_s": float(run.t_s[k0]),
        "path_in_alignment_m": before,
    }
    return rec


def false_rests(run: FamilyRun, out: _Collect, k0: int) -> int:
    """Zero velocities begun after sample ``k0`` while the truth moved faster than
    ``FALSE_REST_SPEED_M_S``."""
    z = (out.flags[k0:] & int(NavFlags.ZUPT)) > 0
    begins = np.flatnonzero(z[1:] & ~z[:-1]) + 1
    speed = np.linalg.norm(run.v_n_m_s[k0:, :2][begins], axis=1)
    return int(np.sum(speed > FALSE_REST_SPEED_M_S))


def missed_rests(run: FamilyRun, out: _Collect, k0: int) -> int:
    """Stands of the truth after sample ``k0`` (horizontal speed at most
    ``MISSED_REST_SPEED_M_S`` for ``MISSED_REST_MIN_S`` or longer) without one zero
    velocity of the filter."""
    stand = np.linalg.norm(run.v_n_m_s[k0:, :2], axis=1) <= MISSED_REST_SPEED_M_S
    zupt = (out.flags[k0:] & int(NavFlags.ZUPT)) > 0
    edges = np.flatnonzero(np.diff(np.concatenate(([0], stand.view(np.int8), [0]))))
    t = run.t_s[k0:]
    missed = 0
    for a, b in zip(edges[::2], edges[1::2], strict=True):
        if t[b - 1] - t[a] >= MISSED_REST_MIN_S and not zupt[a:b].any():
            missed += 1
    return missed


def evaluate_seed(seed: int, config_path: str | None) -> dict[str, object]:
    """Draw, render and navigate one seed; its metrics and the time it took."""
    t0, c0 = time.perf_counter(), time.process_time()
    spec = draw(seed)
    run = render(spec)
    t1 = time.perf_counter()
    out = navigate(run, run_params(_base_params(config_path, spec.kind), spec))
    rec = metrics(run, out)
    rec["render_s"] = t1 - t0
    rec["navigate_s"] = time.perf_counter() - t1
    rec["cpu_s"] = time.process_time() - c0
    return rec


def _json_safe(x: object) -> object:
    """NaN and infinities as null (strict JSON)."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: _json_safe(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_json_safe(v) for v in x]
    return x


# --- summaries and tables -----------------------------------------------------------------


def _defined(values: list[object]) -> np.ndarray:
    """The numbers, NaN (undefined) left out; an infinity (a diverged run) kept."""
    a = np.array([v for v in values if isinstance(v, float | int)], dtype=float)
    return a[~np.isnan(a)]


GOAL_PCTS = (1.0, 3.0)
"""The issue's goals for the final error, % of path: the share of runs within each."""


def summarise(records: list[dict[str, object]], key: str | None) -> dict[str, dict[str, object]]:
    """Median, mean and worst of each metric per value of ``key`` (kind or IMU rate; None:
    one group, "all"), and the share of runs whose final error is within each goal."""
    out: dict[str, dict[str, object]] = {}
    nan = math.nan
    groups = ["all"] if key is None else sorted({r[key] for r in records}, key=_group_order)
    for g in groups:
        rs = records if key is None else [r for r in records if r[key] == g]
        s: dict[str, object] = {"runs": len(rs), "aligned": sum(bool(r["aligned"]) for r in rs)}
        final = _defined([r["final_pct"] for r in rs])
        for goal in GOAL_PCTS:
            share = 100.0 * float(np.mean(final <= goal)) if final.size else math.nan
            s[f"within_{goal:g}pct_runs"] = share
        for m, _, worse in METRICS:
            a = _defined([r[m] for r in rs])
            if a.size == 0:
                s[m] = {"median": nan, "mean": nan, "worst": nan, "worst_seed": None}
                continue
            if worse == "max":
                i = int(np.argmax(a))
            elif worse == "min":
                i = int(np.argmin(a))
            else:
                i = int(np.argmax(np.abs(np.log(np.maximum(a, 1e-300) / float(worse)))))
            seeds = [r["seed"] for r in rs if not math.isnan(float(r[m]))]  # type: ignore[arg-type]
            s[m] = {
                "median": float(np.median(a)),
                "mean": float(np.mean(a)),
                "worst": float(a[i]),
                "worst_seed": seeds[i],
            }
        out[str(int(g) if isinstance(g, float) else g)] = s
    return out


def _group_order(g: object) -> tuple[str, object]:
    return (str(type(g)), g)


def _fmt(x: object, digits: int = 2) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "–"
    return f"{x:.{digits}f}" if isinstance(x, float) else str(x)


def _table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def _summary_table(title: str, summary: dict[str, dict[str, object]]) -> str:
    header = [title, "runs", "aligned"]
    header += [f"runs within {g:g} % of path" for g in GOAL_PCTS]
    header += [
        f"{t} (median / mean / worst)" if m == "final_pct" else f"{t} (median / worst)"
        for m, t, _ in METRICS
    ]
    rows = []
    for g, s in summary.items():
        row = [g, str(s["runs"]), str(s["aligned"])]
        row += [f"{_fmt(s[f'within_{goal:g}pct_runs'], 0)} %" for goal in GOAL_PCTS]
        for m, _, _ in METRICS:
            v = s[m]
            assert isinstance(v, dict)
            d = 1 if m in ("within_2sigma_pct", "v_within_2sigma_pct") else 2
            mean = f" / {_fmt(v['mean'], d)}" if m == "final_pct" else ""
            row.append(f"{_fmt(v['median'], d)}{mean} / {_fmt(v['worst'], d)}")
        rows.append(row)
    return _table(header, rows)


def markdown_report(report: dict[str, object]) -> str:
    records = report["runs"]
    assert isinstance(records, list)
    head = (
        f"Scenario family, {report['set']} set: {len(records)} runs (seeds "
        f"{report['seeds_text']}), configuration {report['config']}. Metrics from the end of "
        "the alignment; the worst of 'within 2σ' is the lowest.\n\n"
    )
    by_kind = report["by_kind"]
    by_rate = report["by_rate"]
    assert isinstance(by_kind, dict) and isinstance(by_rate, dict)
    per_run = _table(
        [
            "seed",
            "kind",
            "IMU Hz",
            "mag Hz",
            "s",
            "aligned at s (rest s)",
            "path m",
            "final %",
            "final m",
            "RMSE m",
            "tilt °",
            "level °",
            "heading °",
            "2σ %",
            "NEES",
            "v 2σ %",
            "v NEES (median)",
            "features",
        ],
        [
            [
                str(r["seed"]),
                str(r["kind"]),
                f"{r['imu_rate_hz']:g}",
                f"{r['mag_rate_hz']:.0f}",
                f"{r['duration_s']:.0f}",
                f"{_fmt(r['align_end_s'], 1)} ({r['initial_rest_s']:.1f})",
                _fmt(r["path_m"], 1),
                _fmt(r["final_pct"]),
                _fmt(r["final_m"]),
                _fmt(r["rmse_m"]),
                _fmt(r["tilt_rms_deg"], 3),
                _fmt(r["tilt_level_deg"], 3),
                _fmt(r["heading_rms_deg"], 3),
                _fmt(r["within_2sigma_pct"], 0),
                _fmt(r["nees_mean"], 1),
                _fmt(r["v_within_2sigma_pct"], 0),
                _fmt(r["v_nees_median"], 2),
                ", ".join(r["features"]),  # type: ignore[arg-type]
            ]
            for r in records
        ],
    )
    return (
        head
        + "By vehicle kind:\n\n"
        + _summary_table("kind", by_kind)
        + "\nBy IMU rate (Hz):\n\n"
        + _summary_table("IMU rate", by_rate)
        + "\nPer run:\n\n"
        + per_run
        + f"\n({report['wall_s']:.0f} s wall time, {report['cpu_s']:.0f} s CPU time, "
        f"{report['jobs']} workers)\n"
    )


# --- command line -------------------------------------------------------------------------


def parse_seeds(text: str, seeds: range, relative: bool = True) -> list[int]:
    """``0-19``, ``3,5,8-9``: seeds of the set; with ``relative``, numbers below its first
    seed count from it (``0-19`` of the report set is 10000–10019); without, every
    number is a seed (the wide set's 200–1999, whose numbers overlap their offsets)."""
    out: list[int] = []
    for part in text.split(","):
        part = part.strip()
        if not part:
            continue
        lo, sep, hi = part.partition("-")
        a, b = int(lo), int(hi) if sep else int(lo)
        for n in range(a, b + 1):
            s = n + seeds.start if relative and n < seeds.start else n
            if s not in seeds:
                raise ValueError(f"seed {n} is not in the set ({seeds.start}–{seeds.stop - 1})")
            out.append(s)
    return sorted(set(out))


def select(specs: list[ScenarioSpec], kind: str | None, rate: str | None) -> list[ScenarioSpec]:
    """The runs of the vehicle kinds and IMU rates (Hz) in the comma-separated lists, if
    given; ValueError naming an unknown kind or a rate that is no number."""
    if kind:
        kinds = {k.strip() for k in kind.split(",") if k.strip()}
        unknown = kinds - set(KINDS)
        if unknown:
            raise ValueError(f"--kind: unknown {sorted(unknown)}; known: {', '.join(KINDS)}")
        specs = [s for s in specs if s.kind in kinds]
    if rate:
        try:
            rates = {float(r) for r in rate.split(",") if r.strip()}
        except ValueError:
            raise ValueError(f"--rate: not a list of numbers: {rate!r}") from None
        specs = [s for s in specs if s.imu_rate_hz in rates]
    return specs


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--config", type=Path, help="sinsd.toml (default: the built-in defaults)")
    p.add_argument("--set", choices=tuple(SETS), default="dev", help="seed set (default dev)")
    p.add_argument("--seeds", help="subset of the set, e.g. 0-19 or 3,5,8 (default: all)")
    p.add_argument("--kind", help=f"vehicle kinds to keep, comma-separated ({', '.join(KINDS)})")
    p.add_argument("--rate", help="IMU rates to keep, Hz, comma-separated (e.g. 100,200)")
    p.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    p.add_argument("--markdown", type=Path, help="write the tables here")
    p.add_argument("--json", type=Path, help="write every number here")
    args = p.parse_args(argv)
    seeds_range = SETS[args.set]
    try:
        seeds = (
            parse_seeds(args.seeds, seeds_range, relative=args.set == "report")
            if args.seeds
            else list(seeds_range)
        )
    except ValueError as exc:
        p.error(f"--seeds: {exc}")
    config_path = str(args.config) if args.config else None
    _base_params(config_path)  # a bad file fails here, not in every worker
    try:
        specs = select([draw(s) for s in seeds], args.kind, args.rate)
    except ValueError as exc:
        p.error(str(exc))
    if not specs:
        p.error("no runs left to evaluate")
    # Longest first, so that the workers finish together.
    order = sorted(specs, key=lambda s: -s.duration_s * s.imu_rate_hz)
    start = time.perf_counter()
    records: list[dict[str, object]] = []
    with ProcessPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        futures = [pool.submit(evaluate_seed, s.seed, config_path) for s in order]
        for f in futures:
            r = f.result()
            records.append(r)
            print(
                f"seed {r['seed']} {r['kind']} {r['imu_rate_hz']:g} Hz: final "
                f"{_fmt(r['final_pct'])} % of {_fmt(r['path_m'], 1)} m, tilt "
                f"{_fmt(r['tilt_rms_deg'], 3)}°, heading {_fmt(r['heading_rms_deg'], 3)}° "
                f"({r['render_s']:.1f} + {r['navigate_s']:.1f} s, CPU {r['cpu_s']:.1f} s)",
                file=sys.stderr,
            )
    wall = time.perf_counter() - start
    records.sort(key=lambda r: int(r["seed"]))  # type: ignore[arg-type]
    cpu = sum(float(r["cpu_s"]) for r in records)  # type: ignore[arg-type]
    for r in records:
        del r["render_s"], r["navigate_s"], r["cpu_s"]  # timings vary; the numbers do not
    report: dict[str, object] = {
        "set": args.set,
        "seeds_text": args.seeds or f"{seeds_range.start}–{seeds_range.stop - 1}",
        "config": config_path or "defaults",
        "runs": records,
        "by_kind": summarise(records, "kind") | summarise(records, None),
        "by_rate": summarise(records, "imu_rate_hz"),
        "wall_s": wall,
        "cpu_s": cpu,
        "jobs": args.jobs,
    }
    text = markdown_report(report)
    print(text)
    print(
        f"wall time {wall:.1f} s for {len(records)} runs on {args.jobs} workers "
        f"(CPU time {cpu:.0f} s: {cpu / max(1, args.jobs):.0f} s of wall time on "
        f"{args.jobs} idle cores)"
    )
    if args.markdown:
        args.markdown.write_text(text, encoding="utf-8")
    if args.json:
        safe = _json_safe(report)
        args.json.write_text(json.dumps(safe, indent=1, allow_nan=False) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
