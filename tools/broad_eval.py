#!/usr/bin/env python3
"""Evaluate sinsd's attitude filter on BROAD trials against ahrs, VQF and Fusion filters.

Data: BROAD, D. Laidig, M. Caruso, A. Cereatti, T. Seel, "BROAD — A Benchmark for
Robust Inertial Orientation Estimation", Data 6(7):72, 2021, doi:10.3390/data6070072,
CC BY 4.0. Each trial (.mat) holds gyro (rad/s), specific force (m/s²) and field
(µT) in the sensor frame at 285.714 Hz, and motion-capture truth ``opt_quat``
(sensor → ENU, north = magnetic north). Body frame = sensor frame here.

For every trial and method the tool estimates ``q_nb`` (sensor → ENU) on identical
inputs and scores it with the benchmark's metric (``broad_metric``):

* ``sinsd``: the trial as a sensor CSV (DESIGN.md §4; every row carries IMU and
  magnetometer fields), ``python -m sinsd replay CSV [--config FILE] --out poses.csv``
  in a subprocess, quaternions read back from the pose CSV (nav frame ENU, the
  default ``[navigation] frame``).
* ``ahrs-ekf``: ``ahrs.filters.EKF`` with ``frame='ENU'`` and its defaults, which
  include a magnetic reference from the WMM at Munich (dip 63.7°, declination 3.3°).
* ``ahrs-ekf-restref``: the same with ``magnetic_ref`` set to the dip angle measured
  over the trial's initial rest (sensor data only), declination 0 because the
  truth's north is magnetic north; this is what sinsd also knows.
* ``ahrs-madgwick``: ``ahrs.filters.Madgwick``, MARG, default gain (0.041).
* ``ahrs-madgwick-b0.12``: gain 0.12, the benchmark's best common gain (TAGP) for
  its own C implementation of Madgwick's filter (dlaidig/broad,
  example_code/out/results_madgwick_average_rmse.json); not tuned for ``ahrs``.
* ``vqf``: ``vqf.VQF(Ts)``, the full VQF (D. Laidig, T. Seel, "VQF: Highly accurate
  IMU orientation estimation with bias estimation and magnetic disturbance
  rejection", Information Fusion 91, 2023) with its default parameters, run causally
  sample by sample (``VQF.updateBatch``, not ``offlineVQF``) on gyro (rad/s), specific
  force (m/s²) and field; output ``quat9D``. It learns its own magnetic reference
  (norm and dip) for disturbance rejection and is given none.
* ``imufusion``: x-io Fusion AHRS (``imufusion.Ahrs``) with the library's default
  settings (gain 0.5, gyroscope range and acceleration/magnetic rejection off)
  except ``sample_rate`` = the trial's and ``convention`` = ENU; ``update(gyro °/s,
  specific force in g (/9.80665), field)`` per sample, ``get_quaternion()`` after each.

The methods that need packages beyond sinsd's own dependencies (``ahrs``, ``vqf``,
``imufusion``: the ``dev`` extra) import them when they run; a missing package fails
that method's tasks with an error naming the package and the others still run.

``ahrs`` conventions, checked against the truth on the trials' initial rests and
movement phases and then fixed here (no per-trial fitting): both filters return
scalar-first quaternions mapping sensor → earth. The EKF models the accelerometer
as reading the direction of gravity (its ENU ``a_ref`` is ``[0, 0, -1]``), the
opposite of specific force, so it gets ``-f``; its own default initial attitude
would then be computed from ``-f`` by ``ecompass``, which expects ``+f`` in ENU,
so it is initialised with ``ecompass(f[0], m[0], frame='ENU')`` instead: ahrs'
own acc/mag initialisation, given the input it expects. Madgwick's earth frame is
north-west-up (x = horizontal magnetic north, z = up) and its default initial
attitude from ``ecompass(frame='NED')`` matches that frame; its output is rotated
into ENU by +90° about z.

VQF and Fusion conventions, checked the same way on all trials (initial rest and
movement) and fixed here: VQF's ``quat9D`` maps sensor → earth with z up, x east and
y north (its heading correction turns the horizontal field onto +y: the disagreement
angle is ``atan2(m_E,x, m_E,y) − δ``), i.e. sensor → ENU with magnetic north as
the truth has it, so it is scored unrotated; rotating it by ±90° about up gives
about 90° errors at rest. Fusion's ``get_quaternion()`` is ``[w, x, y, z]`` sensor →
earth in its settings' convention; with ``CONVENTION_ENU`` it is scored unrotated
(its default NWU would need the +90° of Madgwick). imufusion 1.3.3's ``AhrsSettings``
constructor ignores a ``convention`` argument (it stays NWU), so the fields are
assigned after construction and read back before use.

Magnetometer calibration (``--magcal``): the BROAD field data turn out to be
nearly calibrated already (|m| spread about 1 µT, 2 %, on the rotation trials,
most of it field inhomogeneity in the lab). ``pooled`` (default) fits sinsd's
ellipsoid calibration once to the movement phases of all undisturbed rotation
trials in the data directory (groups from its ``trials.json``; magnetometer data
only, no ground truth) and applies it to every trial; per-trial fits are not
used because translation trials do not cover the sphere and a fit on the
magnet trials would remove the very disturbance the benchmark tests. ``none``
passes the recorded field unchanged, as the benchmark's own example code does.
Either way every method gets the same calibrated values: they are written into
the CSV, so sinsd needs no calibration file (do not put one in ``--config``).

Run from the repository root, e.g.::

    python tools/broad_eval.py --markdown broad.md
    python tools/broad_eval.py --trials '0*' --methods sinsd,ahrs-madgwick
    python tools/broad_eval.py --methods vqf,imufusion,sinsd --jobs 2
"""

from __future__ import annotations

import argparse
import csv
import fnmatch
import importlib
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sinsd.conventions import G0_M_S2
from sinsd.nav import quat
from sinsd.nav.gating import dip_angle_rad
from sinsd.recording import POSE_HEADER, SENSOR_HEADER

try:
    from broad_metric import AttitudeRmse, attitude_rmse, mean_rmse
except ModuleNotFoundError:  # imported as tools.broad_eval
    from tools.broad_metric import AttitudeRmse, attitude_rmse, mean_rmse

REPO_ROOT = Path(__file__).resolve().parents[1]
DEFAULT_DATA_DIR = REPO_ROOT.parent / "shared" / "data" / "broad"

POSE_CSV_LEADING_COLUMNS = POSE_HEADER[:5]

BROAD_TAGP_MADGWICK_GAIN = 0.12
"""Madgwick gain minimising the mean total RMSE over all 39 BROAD trials (the
benchmark's TAGP), found by the benchmark authors with their C implementation."""

CALIBRATION_GROUPS = ("undisturbed", "rotation")
"""trials.json groups whose trials' movement phases feed the pooled magnetometer fit."""

Q_ENU_NWU = np.array([math.sqrt(0.5), 0.0, 0.0, math.sqrt(0.5)])
"""+90° about up: maps north-west-up coordinates (Madgwick's earth frame) to ENU."""


@dataclass(frozen=True, eq=False)
class BroadTrial:
    """One BROAD trial, sensor frame ``s`` (= body frame), SI units."""

    name: str
    rate_hz: float
    omega_s_rad_s: np.ndarray
    """Angular rate, rad/s, (N, 3)."""
    f_s_m_s2: np.ndarray
    """Specific force, m/s², (N, 3); about +9.81 up at rest."""
    mag_s_uT: np.ndarray
    """Magnetic field as recorded, µT, (N, 3)."""
    q_ns_true: np.ndarray
    """Ground truth sensor → ENU (magnetic north), [w, x, y, z], (N, 4); NaN on dropouts."""
    movement: np.ndarray
    """Samples the metric counts, bool (N,)."""

    @property
    def samples(self) -> int:
        return self.omega_s_rad_s.shape[0]

    @property
    def rest_end(self) -> int:
        """Index of the first movement sample: samples before it are the initial rest."""
        return int(np.argmax(self.movement))


def load_trial(path: Path) -> BroadTrial:
    """Read a BROAD trial .mat file; raises ValueError naming the file and field on bad data."""
    import scipy.io

    path = Path(path)
    try:
        raw = scipy.io.loadmat(path)
    except (OSError, ValueError) as exc:
        raise ValueError(f"{path}: cannot read as a MATLAB file: {exc}") from exc

    def field(name: str, cols: int) -> np.ndarray:
        if name not in raw:
            raise ValueError(f"{path}: field {name!r} missing")
        a = np.ascontiguousarray(raw[name], dtype=float)
        if a.ndim != 2 or a.shape[1] != cols:
            raise ValueError(f"{path}: field {name!r} has shape {a.shape}, expected (N, {cols})")
        return a

    arrays = {name: field(name, 3) for name in ("imu_gyr", "imu_acc", "imu_mag")}
    arrays["opt_quat"] = field("opt_quat", 4)
    arrays["movement"] = field("movement", 1)
    n = arrays["imu_gyr"].shape[0]
    for name, a in arrays.items():
        if a.shape[0] != n:
            raise ValueError(f"{path}: field {name!r} has {a.shape[0]} rows, imu_gyr has {n}")
        if name != "opt_quat" and not np.all(np.isfinite(a)):
            raise ValueError(f"{path}: field {name!r} has non-finite values")
    rate = np.asarray(raw.get("sampling_rate", np.nan), dtype=float).reshape(-1)
    if rate.size != 1 or not rate[0] > 0.0:
        raise ValueError(f"{path}: field 'sampling_rate' must be one positive number")
    movement = arrays["movement"].reshape(-1) != 0
    if not movement.any():
        raise ValueError(f"{path}: 'movement' is false everywhere")
    return BroadTrial(
        name=path.stem,
        rate_hz=float(rate[0]),
        omega_s_rad_s=arrays["imu_gyr"],
        f_s_m_s2=arrays["imu_acc"],
        mag_s_uT=arrays["imu_mag"],
        q_ns_true=arrays["opt_quat"],
        movement=movement,
    )


def write_sensor_csv(
    path: Path, trial: BroadTrial, mag_s_uT: np.ndarray, samples: int | None = None
) -> int:
    """Write the trial's first ``samples`` (default all) as a sinsd sensor CSV; returns rows.

    ``t_s = index / rate``; every row carries gyro, specific force and the given field
    (µT, e.g. calibrated). Floats are written as Python's shortest round-trip repr, so
    reading them back gives the same float64 values.
    """
    n = trial.samples if samples is None else samples
    if not 0 < n <= trial.samples:
        raise ValueError(f"samples must be in 1..{trial.samples}, got {n}")
    if mag_s_uT.shape != trial.mag_s_uT.shape:
        raise ValueError(f"mag_s_uT has shape {mag_s_uT.shape}, expected {trial.mag_s_uT.shape}")
    t_s = np.arange(n) / trial.rate_hz
    rows = np.column_stack([t_s, trial.omega_s_rad_s[:n], trial.f_s_m_s2[:n], mag_s_uT[:n]])
    with open(path, "w", encoding="ascii", newline="") as fh:
        fh.write(",".join(SENSOR_HEADER) + "\n")
        # tolist() yields Python floats, whose repr is the shortest exact form.
        fh.writelines(",".join(map(repr, row)) + "\n" for row in rows.tolist())
    return n


def read_pose_quaternions(path: Path, trial: BroadTrial, samples: int | None = None) -> np.ndarray:
    """Quaternions q_nb from a sinsd pose CSV, aligned to the trial's sample indices, (N, 4).

    Rows are matched to samples by ``t_s · rate``; samples without a pose row are NaN
    (which makes a score NaN if they are counted). Raises ValueError on a malformed file.
    """
    n = trial.samples if samples is None else samples
    with open(path, encoding="utf-8", newline="") as fh:
        header = next(csv.reader(fh), None)
    if header is None or tuple(header[:5]) != POSE_CSV_LEADING_COLUMNS:
        raise ValueError(
            f"{path}: header must start with {','.join(POSE_CSV_LEADING_COLUMNS)}, got {header}"
        )
    data = np.loadtxt(path, delimiter=",", skiprows=1, usecols=range(5), ndmin=2)
    if data.shape[0] == 0:
        raise ValueError(f"{path}: no pose rows")
    index_f = data[:, 0] * trial.rate_hz
    index = np.rint(index_f).astype(np.int64)
    if np.max(np.abs(index_f - index)) > 1e-3:
        raise ValueError(f"{path}: pose times are not on the input sample grid")
    if index.min() < 0 or index.max() >= n:
        raise ValueError(f"{path}: pose times outside the input's 0..{(n - 1) / trial.rate_hz} s")
    if np.unique(index).size != index.size:
        raise ValueError(f"{path}: more than one pose row for some samples")
    q = np.full((n, 4), np.nan)
    q[index] = data[:, 1:5]
    return q


def initial_rest_dip_deg(trial: BroadTrial, mag_s_uT: np.ndarray) -> float:
    """Dip angle of the field below the horizontal over the initial rest, degrees."""
    if trial.rest_end == 0:
        raise ValueError(f"{trial.name}: no initial rest (movement from the first sample)")
    rest = slice(0, trial.rest_end)
    up = np.mean(trial.f_s_m_s2[rest], axis=0)
    return math.degrees(dip_angle_rad(up, np.mean(mag_s_uT[rest], axis=0)))


def ahrs_ekf_enu(
    trial: BroadTrial, mag_s_uT: np.ndarray, magnetic_ref: float | None = None
) -> np.ndarray:
    """ahrs' EKF, frame='ENU', sensor → ENU quaternions (N, 4); conventions in the module doc.

    ``magnetic_ref`` is the dip angle in degrees (declination 0); None keeps ahrs'
    default (WMM at Munich).
    """
    from ahrs.common.orientation import ecompass
    from ahrs.filters import EKF

    q0 = ecompass(trial.f_s_m_s2[0], mag_s_uT[0], frame="ENU", representation="quaternion")
    kwargs = {} if magnetic_ref is None else {"magnetic_ref": float(magnetic_ref)}
    ekf = EKF(
        gyr=trial.omega_s_rad_s,
        acc=-trial.f_s_m_s2,
        mag=mag_s_uT,
        frequency=trial.rate_hz,
        frame="ENU",
        q0=q0 / np.linalg.norm(q0),
        **kwargs,
    )
    return np.asarray(ekf.Q)


def ahrs_madgwick_enu(
    trial: BroadTrial, mag_s_uT: np.ndarray, gain: float | None = None
) -> np.ndarray:
    """ahrs' Madgwick (MARG), sensor → ENU quaternions (N, 4); ``gain`` None = ahrs default."""
    from ahrs.filters import Madgwick

    kwargs = {} if gain is None else {"gain": float(gain)}
    madgwick = Madgwick(
        gyr=trial.omega_s_rad_s,
        acc=trial.f_s_m_s2,
        mag=mag_s_uT,
        frequency=trial.rate_hz,
        **kwargs,
    )
    return quat.mul(Q_ENU_NWU, np.asarray(madgwick.Q))


def import_optional(module: str, method: str):
    """Import ``module`` for ``method``; RuntimeError naming both if it is not installed."""
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as exc:
        if exc.name != module:
            raise
        raise RuntimeError(
            f"method {method!r} needs the {module!r} package, which is not installed "
            f"(pip install {module}, or sinsd's dev extra)"
        ) from exc


def vqf_enu(trial: BroadTrial, mag_s_uT: np.ndarray) -> np.ndarray:
    """VQF (9D, default parameters, causal), sensor → ENU quaternions (N, 4).

    ``VQF.updateBatch`` runs the online filter over the samples in order (each
    output depends only on the samples up to it); its ``quat9D`` is already
    sensor → ENU (module doc).
    """
    vqf = import_optional("vqf", "vqf")
    f = vqf.VQF(1.0 / trial.rate_hz)
    out = f.updateBatch(
        np.ascontiguousarray(trial.omega_s_rad_s, dtype=float),
        np.ascontiguousarray(trial.f_s_m_s2, dtype=float),
        np.ascontiguousarray(mag_s_uT, dtype=float),
    )
    return np.asarray(out["quat9D"], dtype=float)


def imufusion_enu(trial: BroadTrial, mag_s_uT: np.ndarray) -> np.ndarray:
    """x-io Fusion AHRS, default settings, ENU convention; sensor → ENU quaternions (N, 4)."""
    imufusion = import_optional("imufusion", "imufusion")
    if not hasattr(imufusion, "AhrsSettings"):
        raise RuntimeError(
            "method 'imufusion' uses the imufusion >= 1.3.3 API (AhrsSettings); "
            f"the installed module {imufusion.__file__} lacks it"
        )
    settings = imufusion.AhrsSettings()  # the library's defaults
    settings.sample_rate = trial.rate_hz
    settings.convention = imufusion.CONVENTION_ENU
    if settings.convention != imufusion.CONVENTION_ENU or not math.isclose(
        settings.sample_rate, trial.rate_hz, rel_tol=1e-6
    ):
        raise RuntimeError(
            f"imufusion did not take the settings: convention {settings.convention}, "
            f"sample rate {settings.sample_rate} Hz"
        )
    ahrs = imufusion.Ahrs()
    ahrs.set_settings(settings)
    gyr_deg_s = np.degrees(trial.omega_s_rad_s)
    acc_g = trial.f_s_m_s2 / G0_M_S2
    mag = np.asarray(mag_s_uT, dtype=float)
    q = np.empty((trial.samples, 4))
    for i in range(trial.samples):
        ahrs.update(gyr_deg_s[i], acc_g[i], mag[i])
        q[i] = ahrs.get_quaternion()
    return q


def sinsd_replay_enu(
    trial: BroadTrial,
    mag_s_uT: np.ndarray,
    workdir: Path,
    config: Path | None = None,
    samples: int | None = None,
) -> np.ndarray:
    """Run ``python -m sinsd replay`` on the trial; sensor → ENU quaternions (N, 4).

    The sensor CSV, pose CSV and sinsd's stderr stay in ``workdir`` as
    ``<trial>.sensors.csv``, ``<trial>.poses.csv`` and ``<trial>.replay.log``; warnings
    sinsd prints are repeated on this process's stderr. Raises RuntimeError with the
    tail of sinsd's stderr if it fails.
    """
    sensors = workdir / f"{trial.name}.sensors.csv"
    poses = workdir / f"{trial.name}.poses.csv"
    n = write_sensor_csv(sensors, trial, mag_s_uT, samples)
    cmd = [sys.executable, "-m", "sinsd", "replay", str(sensors), "--out", str(poses)]
    if config is not None:
        cmd[5:5] = ["--config", str(config)]
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO_ROOT, check=False)
    (workdir / f"{trial.name}.replay.log").write_text(proc.stderr, encoding="utf-8")
    if proc.returncode != 0:
        tail = "\n".join(proc.stderr.strip().splitlines()[-20:])
        raise RuntimeError(f"sinsd replay failed on {trial.name} (exit {proc.returncode}):\n{tail}")
    for line in proc.stderr.splitlines():
        if "warning" in line.lower():
            print(f"{trial.name}: {line}", file=sys.stderr)
    return read_pose_quaternions(poses, trial, n)


@dataclass(frozen=True, slots=True)
class MagCorrection:
    """The magnetometer correction applied to every trial: m_cal = soft_iron · (m − hard_iron)."""

    hard_iron_uT: np.ndarray
    soft_iron: np.ndarray
    description: str

    def apply(self, m_uT: np.ndarray) -> np.ndarray:
        return (m_uT - self.hard_iron_uT) @ self.soft_iron.T


def no_mag_correction() -> MagCorrection:
    return MagCorrection(np.zeros(3), np.eye(3), "none: the recorded field, unchanged")


def trial_groups(data_dir: Path) -> dict[str, set[str]]:
    """Trial name → its groups, from the data's trials.json (ValueError naming the file)."""
    index = data_dir / "trials.json"
    try:
        entries = json.loads(index.read_text(encoding="utf-8"))["trials"]
        return {k: set(v["groups"]) for k, v in entries.items()}
    except (OSError, KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"{index}: cannot read the trial groups: {exc}") from exc


def pooled_mag_correction(data_dir: Path) -> MagCorrection:
    """Fit sinsd's ellipsoid calibration to the pooled movement phases of the rotation trials.

    The trials are those of ``data_dir`` whose trials.json groups include all of
    ``CALIBRATION_GROUPS``. Raises ValueError if there are none or the fit fails.
    """
    from sinsd.nav.magcal import MagCalError, fit_ellipsoid

    groups = trial_groups(data_dir)
    names = sorted(
        name
        for name, g in groups.items()
        if set(CALIBRATION_GROUPS) <= g and (data_dir / f"{name}.mat").exists()
    )
    if not names:
        raise ValueError(
            f"no {'+'.join(CALIBRATION_GROUPS)} trials in {data_dir} to calibrate from; "
            f"use --magcal none"
        )
    pooled = []
    for name in names:
        t = load_trial(data_dir / f"{name}.mat")
        pooled.append(t.mag_s_uT[t.movement])
    try:
        cal = fit_ellipsoid(np.vstack(pooled))
    except MagCalError as exc:
        raise ValueError(f"pooled magnetometer fit over {names} failed: {exc}") from exc
    hard = np.array2string(cal.hard_iron_uT, precision=2, separator=", ")
    text = (
        f"pooled ellipsoid fit (sinsd.nav.magcal) over the movement phases of {len(names)} "
        f"trials ({', '.join(names)}; {cal.samples} samples): hard iron {hard} µT, "
        f"max |soft_iron − I| {np.max(np.abs(cal.soft_iron - np.eye(3))):.4f}, "
        f"radius {cal.radius_uT:.2f} µT, rms residual {cal.rms_residual_uT:.2f} µT "
        f"({cal.rms_residual_pct:.1f} %), coverage {100 * cal.coverage:.0f} %"
    )
    return MagCorrection(np.array(cal.hard_iron_uT), np.array(cal.soft_iron), text)


METHODS: dict[str, str] = {
    "sinsd": "sinsd replay (default config unless --config)",
    "ahrs-ekf": "ahrs EKF, frame ENU, defaults (WMM Munich reference: dip 63.7°, decl. 3.3°)",
    "ahrs-ekf-restref": "ahrs EKF, frame ENU, magnetic_ref = dip over the initial rest",
    "ahrs-madgwick": "ahrs Madgwick MARG, default gain 0.041",
    "ahrs-madgwick-b0.12": "ahrs Madgwick MARG, gain 0.12 (BROAD TAGP of its C Madgwick)",
    "vqf": "VQF 9D (vqf.VQF), default parameters, causal (updateBatch)",
    "imufusion": "x-io Fusion AHRS (imufusion), default settings, ENU convention",
}


@dataclass(frozen=True, slots=True)
class TaskResult:
    trial: str
    method: str
    rmse: AttitudeRmse
    seconds: float
    samples: int


def _estimate(
    method: str, trial: BroadTrial, mag: np.ndarray, workdir: Path, config: Path | None
) -> np.ndarray:
    runners: dict[str, Callable[[], np.ndarray]] = {
        "sinsd": lambda: sinsd_replay_enu(trial, mag, workdir, config),
        "ahrs-ekf": lambda: ahrs_ekf_enu(trial, mag),
        "ahrs-ekf-restref": lambda: ahrs_ekf_enu(trial, mag, initial_rest_dip_deg(trial, mag)),
        "ahrs-madgwick": lambda: ahrs_madgwick_enu(trial, mag),
        "ahrs-madgwick-b0.12": lambda: ahrs_madgwick_enu(trial, mag, BROAD_TAGP_MADGWICK_GAIN),
        "vqf": lambda: vqf_enu(trial, mag),
        "imufusion": lambda: imufusion_enu(trial, mag),
    }
    return runners[method]()


def run_task(
    path: Path, method: str, correction: MagCorrection, workdir: Path, config: Path | None
) -> TaskResult:
    """Estimate and score one (trial, method); the unit of work for the process pool."""
    trial = load_trial(path)
    mag = correction.apply(trial.mag_s_uT)
    start = time.perf_counter()
    q = _estimate(method, trial, mag, workdir, config)
    seconds = time.perf_counter() - start
    rmse = attitude_rmse(q, trial.q_ns_true, trial.movement)
    return TaskResult(trial.name, method, rmse, seconds, trial.samples)


def _cell(r: AttitudeRmse | None) -> str:
    if r is None:
        return "failed"
    return f"{r.total_deg:.2f} / {r.heading_deg:.2f} / {r.inclination_deg:.2f}"


def markdown_report(
    results: Sequence[TaskResult],
    methods: Sequence[str],
    correction: MagCorrection,
    failures: dict[tuple[str, str], str],
    wall_seconds: float,
) -> str:
    """The evaluation as markdown: per-trial table, per-method means and runtimes, notes."""
    by_key = {(r.trial, r.method): r for r in results}
    trials = sorted({r.trial for r in results} | {t for t, _ in failures})
    lines = [
        f"# Attitude RMSE on BROAD ({len(trials)} trial{'s' * (len(trials) != 1)})",
        "",
        "Cells: total / heading / inclination RMSE, degrees, over the movement samples "
        "with ground truth (the benchmark's metric).",
        "",
        "| trial | " + " | ".join(methods) + " |",
        "|---|" + "---|" * len(methods),
    ]
    for t in trials:
        cells = [_cell(by_key[(t, m)].rmse if (t, m) in by_key else None) for m in methods]
        lines.append(f"| {t} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "| method | mean total | mean heading | mean inclination | trials | runtime s "
        "| µs/sample |",
        "|---|---|---|---|---|---|---|",
    ]
    for m in methods:
        rows = [by_key[(t, m)] for t in trials if (t, m) in by_key]
        missing = sum(1 for t in trials if (t, m) not in by_key)
        if not rows:
            lines.append(f"| {m} | failed | failed | failed | 0 | | |")
            continue
        mean = mean_rmse(r.rmse for r in rows)
        seconds = sum(r.seconds for r in rows)
        per_sample = 1e6 * seconds / sum(r.samples for r in rows)
        note = f" (of {len(trials)}: {missing} failed)" if missing else ""
        lines.append(
            f"| {m} | {mean.total_deg:.2f} | {mean.heading_deg:.2f} | "
            f"{mean.inclination_deg:.2f} | {len(rows)}{note} | {seconds:.1f} | {per_sample:.0f} |"
        )
    lines += ["", "Methods:", ""]
    lines += [f"- `{m}`: {METHODS[m]}" for m in methods]
    lines += [
        "",
        f"Magnetometer, identical for every method: {correction.description}.",
        "",
        f"Wall time {wall_seconds:.0f} s (runtime column: per-method compute time summed "
        "over trials, including CSV I/O and process start for sinsd).",
        "",
        'Data: BROAD, D. Laidig, M. Caruso, A. Cereatti, T. Seel, "BROAD — A Benchmark for '
        'Robust Inertial Orientation Estimation", Data 6(7):72, 2021, '
        "doi:10.3390/data6070072, CC BY 4.0.",
    ]
    if failures:
        lines += ["", "Failures:", ""]
        lines += [f"- {t} / {m}: {msg.splitlines()[0]}" for (t, m), msg in sorted(failures.items())]
    return "\n".join(lines) + "\n"


def _parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        description="Evaluate sinsd's attitude filter and baseline AHRS filters on BROAD trials.",
    )
    p.add_argument(
        "--data-dir",
        type=Path,
        default=DEFAULT_DATA_DIR,
        help="directory of BROAD .mat files and trials.json (default: %(default)s)",
    )
    p.add_argument(
        "--trials",
        default="*",
        help="glob over trial names (without .mat), e.g. '0*' (default: all)",
    )
    p.add_argument(
        "--methods",
        default=",".join(METHODS),
        help=f"comma-separated subset of {', '.join(METHODS)} (default: all)",
    )
    p.add_argument(
        "--magcal",
        choices=("pooled", "none"),
        default="pooled",
        help="magnetometer correction for all methods (default: %(default)s)",
    )
    p.add_argument(
        "--config",
        type=Path,
        default=None,
        help="extra sinsd config file passed to `sinsd replay --config`",
    )
    p.add_argument(
        "--workdir",
        type=Path,
        default=None,
        help="keep the sensor and pose CSVs here (default: a temporary directory)",
    )
    p.add_argument("--markdown", type=Path, default=None, help="also write the report here")
    p.add_argument(
        "--jobs",
        type=int,
        default=min(4, os.cpu_count() or 1),
        help="parallel worker processes (default: %(default)s)",
    )
    args = p.parse_args(argv)
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    unknown = [m for m in methods if m not in METHODS]
    if unknown or not methods:
        p.error(f"--methods: unknown {unknown}; choose from {', '.join(METHODS)}")
    args.methods = methods
    if args.jobs < 1:
        p.error("--jobs must be >= 1")
    if args.config is not None and not args.config.is_file():
        p.error(f"--config: {args.config} is not a file")
    return args


def main(argv: Sequence[str] | None = None) -> int:
    args = _parse_args(argv)
    data_dir: Path = args.data_dir.resolve()
    paths = sorted(p for p in data_dir.glob("*.mat") if fnmatch.fnmatchcase(p.stem, args.trials))
    if not paths:
        print(f"no trials matching {args.trials!r} in {data_dir}", file=sys.stderr)
        return 2
    correction = (
        pooled_mag_correction(data_dir) if args.magcal == "pooled" else (no_mag_correction())
    )
    print(f"magnetometer: {correction.description}", file=sys.stderr)
    config = args.config.resolve() if args.config is not None else None

    with tempfile.TemporaryDirectory(prefix="broad_eval_") as tmp:
        workdir = (args.workdir or Path(tmp)).resolve()
        workdir.mkdir(parents=True, exist_ok=True)
        tasks = [(p, m) for p in paths for m in args.methods]
        results: list[TaskResult] = []
        failures: dict[tuple[str, str], str] = {}
        start = time.perf_counter()
        with ProcessPoolExecutor(max_workers=args.jobs) as pool:
            futures = {
                pool.submit(run_task, p, m, correction, workdir, config): (p.stem, m)
                for p, m in tasks
            }
            for future, key in futures.items():
                try:
                    r = future.result()
                except Exception as exc:  # one failing method must not lose the others
                    failures[key] = f"{type(exc).__name__}: {exc}"
                    print(f"FAILED {key[0]} {key[1]}: {exc}", file=sys.stderr)
                    continue
                results.append(r)
                print(
                    f"{r.trial} {r.method}: {_cell(r.rmse)} deg ({r.seconds:.1f} s)",
                    file=sys.stderr,
                )
        wall = time.perf_counter() - start

    report = markdown_report(results, args.methods, correction, failures, wall)
    print(report)
    if args.markdown is not None:
        args.markdown.write_text(report, encoding="utf-8")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
