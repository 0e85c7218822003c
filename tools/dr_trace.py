"""Dead-reckoning traces for the evaluation and plot tools: the navigator run in-process.

A :class:`Trace` keeps, per IMU sample, the solution (nav frame) and the dead
reckoning's internals the article's figures show: the eq. 14 acceleration before
the rules, the acceleration as integrated, the velocity before the velocity rules
and the drift estimate. :func:`simulated_chair` writes (or reuses) a simulated run
through the emulated chips, :func:`tumble_calibration` fits the magnetometer
calibration the README's commands fit, and :func:`horizontal_errors` compares a
trace with truth positions.
"""

from __future__ import annotations

import io
import math
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from sinsd import config
from sinsd.nav.magcal import MagCalibration, fit_ellipsoid
from sinsd.nav.navigator import Navigator, NavigatorParams
from sinsd.pipeline import NullSink, Pipeline
from sinsd.recording import SensorRow, read_pose_csv, read_sensor_csv
from sinsd.samples import ImuSample, MagSample, NavFlags


@dataclass(frozen=True, eq=False)
class Trace:
    """One navigator run, (N, ...) arrays per IMU sample; nav frame, SI units."""

    t_s: np.ndarray
    q_nb: np.ndarray
    p_n_m: np.ndarray
    v_n_m_s: np.ndarray
    p_var_m2: np.ndarray
    flags: np.ndarray
    a_raw_n_m_s2: np.ndarray
    """C_nb f_b − a_n0 (eq. 14), before drift removal and rules."""
    a_n_m_s2: np.ndarray
    """As integrated: drift removed, rules applied."""
    v_unruled_n_m_s: np.ndarray
    """Integrated, before the velocity rules (ZUPT, turn hold, constant velocity)."""
    drift_n_m_s2: np.ndarray
    navigator: Navigator

    @property
    def aligned(self) -> np.ndarray:
        return (self.flags & int(NavFlags.ALIGNED)) > 0

    def has(self, flag: NavFlags) -> np.ndarray:
        return (self.flags & int(flag)) > 0


def _samples(rows: Iterable[SensorRow]) -> Iterator[ImuSample | MagSample]:
    for row in rows:
        if row.mag_s_uT is not None:
            yield MagSample(row.t_ns, row.mag_s_uT)
        if row.omega_s_rad_s is not None:
            yield ImuSample(row.t_ns, row.omega_s_rad_s, row.f_s_m_s2)


def run_rows(params: NavigatorParams, rows: Iterable[SensorRow]) -> Trace:
    """The navigator over sensor-CSV rows (through the pipeline), recording a :class:`Trace`."""
    nav = Navigator(params)
    dr = nav.dr
    t, q, p, v, pv, fl, ar, a, vu, d = ([] for _ in range(10))

    class Collect(NullSink):
        def solution(self, sol, s) -> None:
            record(sol)

    def record(sol) -> None:
        t.append(sol.t_ns * 1e-9)
        q.append(sol.q_nb.copy())
        p.append(sol.p_n_m.copy())
        v.append(sol.v_n_m_s.copy())
        pv.append(sol.p_var_m2.copy())
        fl.append(int(sol.flags))
        ar.append(tuple(dr.a_raw_n_m_s2))
        a.append(tuple(dr.a_n_m_s2))
        vu.append(tuple(dr.v_unruled_n_m_s))
        d.append(tuple(dr.drift.offset_n_m_s2))

    Pipeline(nav, Collect()).feed(_samples(rows))
    arrays = [np.array(x, dtype=float).reshape(-1, 3) for x in (p, v, pv, ar, a, vu, d)]
    return Trace(
        t_s=np.array(t),
        q_nb=np.array(q).reshape(-1, 4),
        p_n_m=arrays[0],
        v_n_m_s=arrays[1],
        p_var_m2=arrays[2],
        flags=np.array(fl, dtype=np.int64),
        a_raw_n_m_s2=arrays[3],
        a_n_m_s2=arrays[4],
        v_unruled_n_m_s=arrays[5],
        drift_n_m_s2=arrays[6],
        navigator=nav,
    )


def run_arrays(
    params: NavigatorParams,
    rate_hz: float,
    omega_s_rad_s: np.ndarray,
    f_s_m_s2: np.ndarray,
    mag_s_uT: np.ndarray,
) -> Trace:
    """The navigator over equally spaced IMU + magnetometer samples (t = k / rate)."""
    n = omega_s_rad_s.shape[0]
    rows = (
        SensorRow(
            round(k / rate_hz * 1e9),
            tuple(omega_s_rad_s[k]),
            tuple(f_s_m_s2[k]),
            tuple(mag_s_uT[k]),
        )
        for k in range(n)
    )
    return run_rows(params, rows)


def simulated_chair(
    workdir: Path, seed: int, duration_s: float, scenario: str = "chair"
) -> tuple[Path, Path]:
    """Sensor and truth CSVs of a simulated run in ``workdir`` (reused if present)."""
    from sinsd.daemon.simulate import simulate_to_csv

    workdir.mkdir(parents=True, exist_ok=True)
    sensors = workdir / f"{scenario}_{seed}_{duration_s:g}s.sensors.csv"
    truth = workdir / f"{scenario}_{seed}_{duration_s:g}s.truth.csv"
    if not (sensors.exists() and truth.exists()):
        # Written under temporary names first: an interrupted run leaves nothing to reuse.
        tmp_s, tmp_t = sensors.with_suffix(".tmp"), truth.with_suffix(".tmp")
        with open(tmp_s, "w", encoding="ascii") as out, open(tmp_t, "w", encoding="ascii") as tr:
            simulate_to_csv(scenario, duration_s, out, tr, seed=seed)
        tmp_s.replace(sensors)
        tmp_t.replace(truth)
    return sensors, truth


def tumble_calibration(workdir: Path) -> MagCalibration:
    """The README's calibration: ``simulate tumble --duration 90 --seed 1``, then the fit."""
    sensors, _ = simulated_chair(workdir, 1, 90.0, scenario="tumble")
    mags = [r.mag_s_uT for r in read_sensor_csv(sensors) if r.mag_s_uT is not None]
    return fit_ellipsoid(np.array(mags))


def navigator_params(
    cal: MagCalibration | None = None, config_path: Path | None = None, **dr_changes: object
) -> NavigatorParams:
    """The configuration's navigator parameters (defaults without a file), with a
    magnetometer calibration and ``DeadReckoningParams`` fields replaced."""
    params = config.load(config_path).navigation
    if cal is not None:
        params = replace(params, mag_hard_iron_uT=cal.hard_iron_uT, mag_soft_iron=cal.soft_iron)
    if dr_changes:
        params = replace(params, dead_reckoning=replace(params.dead_reckoning, **dr_changes))
    return params


@dataclass(frozen=True)
class Truth:
    """Truth positions and velocities at the trace's samples, nav frame."""

    p_n_m: np.ndarray
    v_n_m_s: np.ndarray


def chair_truth(truth_csv: Path, trace: Trace) -> Truth:
    """The simulation's truth CSV at the trace's times (they are the same IMU samples)."""
    table = read_pose_csv(truth_csv)
    if table.t_s.shape != trace.t_s.shape or not np.allclose(table.t_s, trace.t_s):
        raise ValueError(f"{truth_csv}: truth rows are not at the trace's IMU samples")
    return Truth(table.p_n_m, table.v_n_m_s)


@dataclass(frozen=True)
class Errors:
    """Horizontal position error of a trace against truth, from the end of the alignment."""

    e_h_m: np.ndarray
    """(N,) horizontal error; NaN before the alignment."""
    final_m: float
    rmse_m: float
    max_m: float
    path_m: float
    """Horizontal path length of the truth after the alignment."""
    path_before_m: float
    """Horizontal path the truth covered during the alignment (lost to dead reckoning)."""
    within_2sigma: float
    """Fraction of aligned samples whose error is inside 2σ of p_var_m2 (2-D: 86 % if
    the uncertainty is right)."""

    @property
    def final_pct(self) -> float:
        return 100.0 * self.final_m / self.path_m if self.path_m > 0 else math.nan


def horizontal_errors(trace: Trace, truth_p_n_m: np.ndarray, path_step: int = 1) -> Errors:
    """Errors of ``trace`` against truth positions at its samples; dead reckoning starts at
    zero at the end of the alignment, so truth is taken relative to its position then.
    ``path_step`` subsamples the truth for the path length (mocap noise adds length)."""
    aligned = trace.aligned
    if not aligned.any():
        raise ValueError("the trace never completed the initial alignment")
    k0 = int(np.argmax(aligned))
    rel = truth_p_n_m[:, :2] - truth_p_n_m[k0, :2]
    e = np.full(len(trace.t_s), np.nan)
    e[aligned] = np.linalg.norm(trace.p_n_m[aligned, :2] - rel[aligned], axis=1)
    sigma = np.sqrt(trace.p_var_m2[aligned, 0] + trace.p_var_m2[aligned, 1])

    def path(p: np.ndarray) -> float:
        return float(np.sum(np.linalg.norm(np.diff(p[::path_step], axis=0), axis=1)))

    ea = e[aligned]
    return Errors(
        e_h_m=e,
        final_m=float(ea[-1]),
        rmse_m=float(np.sqrt(np.mean(ea**2))),
        max_m=float(np.max(ea)),
        path_m=path(rel[k0:]),
        path_before_m=path(rel[: k0 + 1]),
        within_2sigma=float(np.mean(ea <= 2.0 * sigma / math.sqrt(2.0))),
    )


def markdown_table(header: list[str], rows: list[list[str]]) -> str:
    out = io.StringIO()
    out.write("| " + " | ".join(header) + " |\n")
    out.write("|" + "---|" * len(header) + "\n")
    for r in rows:
        out.write("| " + " | ".join(r) + " |\n")
    return out.getvalue()
