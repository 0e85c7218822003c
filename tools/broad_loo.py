#!/usr/bin/env python3
"""Leave-one-trial-out for sinsd's tuned attitude parameters on the BROAD trials.

sinsd's default configuration carries numbers that were chosen by running
``tools/broad_eval.py`` on the same 11 BROAD trials that report its score: for the
article filter the accelerometer direction gate, the observation floors and ω's rate
walk; for the error-state filter (``[attitude] filter = "eskf"``) the weight and floor of
the linear acceleration in the gravity noise, the rate errors and the heading σ. A mean
over trials that were also used to pick the numbers is optimistic. This tool measures by
how much: for every tuned parameter it runs sinsd over every trial once per value of
a small grid around the default (the other parameters at their defaults), and then

* **all-in**: the grid value with the lowest mean total RMSE over all trials, and
  that mean (what tuning on every trial gives, in-sample);
* **leave-one-out (LOO)**: for each trial in turn, the value with the lowest mean
  over the *other* trials is chosen and the held-out trial is scored with it; the
  LOO mean is the mean of these held-out scores (an estimate of the score on a
  trial the tuning did not see);
* **joint LOO**: within each fold every parameter is chosen coordinate-wise from the
  defaults on its cached 1-D grid (each with the others at their defaults, one sweep,
  no re-sweep around the moved point), and the held-out trial is then replayed with
  the combination, so its score is a real run, not a sum of 1-D effects. The all-in
  joint combination is replayed on every trial too.

Filters: every parameter belongs to one filter and all its runs use that filter (the
TOML sets ``[attitude] filter`` when it is not sinsd's default), so the article's numbers
are measured on the article filter and the eskf's on the eskf whatever the default is.
A joint combination holds one filter's keys; each table row names its filter. The grids
are fixed, the defaults are read from sinsd: a default missing from its grid is added
to it (and the report says so), since the defaults move while they are tuned.

Score: the benchmark's metric (``broad_metric``), total attitude RMSE over the
movement phases, degrees; a mean is the plain mean over trials. Ties (equal means,
e.g. a value with no effect) go to the default, then to the earlier grid value.
Undisturbed and disturbed group means use the groups of the data's ``trials.json``.

Runs are those of ``broad_eval``: the trial written as a sensor CSV with the pooled
magnetometer calibration (``broad_eval.pooled_mag_correction``, the default of
``broad_eval``, no ground truth), ``python -m sinsd replay --config FILE`` with a TOML
that sets only the filter and the overridden keys (no file for the default filter at
its defaults). Each trial × configuration result is cached as JSON in ``--workdir``
(default ``build/broad_loo``; one directory per filter and overrides, such as
``filter=eskf+eskf.acc_dyn_weight=0.1``) under a fingerprint of the sinsd modules a
replay imports (with either filter), the two BROAD tools, the trial file, the
calibration and the TOML, so a rerun replays only what changed (edits to the daemon or
the drivers keep the cache); a file among them that changes during the run is named in
the report. The replay is deterministic, so the table is too (except the wall time).

Run from the repository root (``--params`` defaults to the group of sinsd's default
filter)::

    python tools/broad_loo.py --markdown broad_loo.md
    python tools/broad_loo.py --params article
    python tools/broad_loo.py --params eskf,gating.acc_dir_tol_deg
    python tools/broad_loo.py --params gating.acc_dir_tol_deg,gating.recovery_s

Data: BROAD, D. Laidig, M. Caruso, A. Cereatti, T. Seel, "BROAD — A Benchmark for
Robust Inertial Orientation Estimation", Data 6(7):72, 2021, doi:10.3390/data6070072,
CC BY 4.0.
"""

from __future__ import annotations

import argparse
import functools
import hashlib
import json
import math
import os
import subprocess
import sys
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path

import numpy as np

try:
    import broad_eval
    from broad_metric import attitude_rmse
except ModuleNotFoundError:  # imported as tools.broad_loo
    from tools import broad_eval
    from tools.broad_metric import attitude_rmse

REPO_ROOT = Path(__file__).resolve().parents[1]
DEFAULT_WORKDIR = REPO_ROOT / "build" / "broad_loo"
GROUPS = ("undisturbed", "disturbed")
"""trials.json groups whose means are reported."""


FILTERS = ("article", "eskf")
"""Values of ``[attitude] filter``; every parameter belongs to one of them."""


@functools.cache
def default_filter() -> str:
    """sinsd's default ``[attitude] filter`` (what a run without a config file uses)."""
    import sinsd.config

    return sinsd.config.load(None).navigation.filter


@dataclass(frozen=True)
class Param:
    """One configuration key and the grid of values tried (in the key's TOML unit)."""

    filter: str
    """The filter the key belongs to: its runs set ``[attitude] filter`` to it."""
    section: str
    key: str
    grid: tuple[float, ...]
    """Ascending; sinsd's default is added if it is not among them (:func:`full_grid`)."""
    short: str
    """Label in the tables."""
    why: str
    """Where the default came from."""

    @property
    def name(self) -> str:
        return f"{self.section}.{self.key}"


_NOT_BROAD = "from the navigation core, not named as chosen on BROAD"
_ESKF_MODEL = "the error-state filter's noise model, not named as chosen on BROAD"
PARAMS: dict[str, Param] = {
    p.name: p
    for p in (
        Param(
            "article",
            "gating",
            "acc_dir_tol_deg",
            (10.0, 15.0, 20.0, 25.0, 30.0),
            "gate",
            "chosen on these trials; the README gives 3.26 at 15°, 4.25 at 30°",
        ),
        Param(
            "article",
            "attitude",
            "obs_tilt_sigma_deg",
            (1.0, 1.5, 2.0, 3.0, 4.0),
            "tilt",
            "a floor from the navigation core, kept through the BROAD tuning",
        ),
        Param(
            "article",
            "attitude",
            "obs_heading_sigma_deg",
            (2.0, 4.0, 8.0),
            "heading",
            "a floor from the navigation core, kept through the BROAD tuning",
        ),
        Param(
            "article",
            "attitude",
            "omega_rate_walk_deg_s_sqrt_s",
            (25.0, 50.0, 100.0),
            "ω walk",
            "introduced with the BROAD tuning (d142074)",
        ),
        Param("article", "gating", "recovery_s", (5.0, 10.0, 20.0), "recovery", _NOT_BROAD),
        Param("article", "gating", "mag_dip_tol_deg", (2.0, 4.0, 8.0), "dip", _NOT_BROAD),
        Param(
            "eskf",
            "eskf",
            "acc_dyn_weight",
            (0.01, 0.03, 0.1, 0.3),
            "dyn weight",
            "chosen on these trials (weight of | |f| − g |² in the gravity noise)",
        ),
        Param("eskf", "eskf", "acc_dyn_floor_m_s2", (0.05, 0.1, 0.2), "dyn floor", _ESKF_MODEL),
        Param("eskf", "eskf", "gyro_rate_error", (0.001, 0.003, 0.01), "rate error", _ESKF_MODEL),
        Param("eskf", "eskf", "acc_rate_error", (0.03, 0.1, 0.3), "acc error", _ESKF_MODEL),
        Param("eskf", "eskf", "mag_heading_sigma_deg", (1.0, 2.0, 4.0), "heading σ", _ESKF_MODEL),
    )
}
PARAM_GROUPS: dict[str, tuple[str, ...]] = {
    "article": (
        "gating.acc_dir_tol_deg",
        "attitude.obs_tilt_sigma_deg",
        "attitude.obs_heading_sigma_deg",
        "attitude.omega_rate_walk_deg_s_sqrt_s",
    ),
    "eskf": (
        "eskf.acc_dyn_weight",
        "eskf.acc_dyn_floor_m_s2",
        "eskf.gyro_rate_error",
        "eskf.acc_rate_error",
        "eskf.mag_heading_sigma_deg",
    ),
}
"""``--params`` names for these lists. article: the numbers the README and the history tie
to BROAD (16 grid values, 13 distinct configurations with the default: 143 replays, plus
the joint combinations that are not among them; about 12 minutes on 2 idle cores);
recovery_s and mag_dip_tol_deg predate the BROAD evaluation, name them to add them.
eskf: the error-state filter's numbers tuned on BROAD or set by its noise model."""
DEFAULT_PARAMS = PARAM_GROUPS[default_filter()]
"""Run by default (``--params`` without a value): the group of sinsd's default filter."""

Table = Mapping[float, Mapping[str, float]]
"""Scores of one parameter: grid value → trial → total RMSE (NaN: failed run)."""

Overrides = tuple[tuple[str, float], ...]
"""Non-default settings, sorted by key name: what identifies one configuration."""


# -- selection (pure; tested on synthetic tables) ------------------------------------------


def mean_over(scores: Mapping[str, float], trials: Iterable[str]) -> float:
    """Plain mean of ``scores`` over ``trials`` (NaN if any is NaN or missing)."""
    values = [scores.get(t, math.nan) for t in trials]
    if not values:
        raise ValueError("no trials to average")
    if any(math.isnan(v) for v in values):
        return math.nan
    return math.fsum(values) / len(values)


def select_value(table: Table, trials: Sequence[str], default: float) -> float:
    """The value with the lowest mean over ``trials``; ties → default, then grid order.

    A value with a failed (NaN) or missing score on any of the trials is never chosen
    over one without; raises ValueError if every value has one.
    """
    order = list(table)

    def rank(v: float) -> tuple[float, bool, int]:
        m = mean_over(table[v], trials)
        return (math.inf if math.isnan(m) else m, v != default, order.index(v))

    best = min(order, key=rank)
    if math.isinf(rank(best)[0]):
        raise ValueError(f"every value has a failed run on {', '.join(trials)}")
    return best


@dataclass(frozen=True)
class LooResult:
    """Leave-one-trial-out of one parameter."""

    default: float
    default_mean: float
    all_in_value: float
    all_in_mean: float
    chosen: dict[str, float]
    """Held-out trial → value chosen on the other trials."""
    held_out: dict[str, float]
    """Held-out trial → its score with that value."""

    @property
    def loo_mean(self) -> float:
        return mean_over(self.held_out, self.held_out)


def leave_one_out(table: Table, trials: Sequence[str], default: float) -> LooResult:
    """All-in best and leave-one-trial-out choices and scores of one parameter's grid."""
    if default not in table:
        raise ValueError(f"default {default} not in the grid {list(table)}")
    if len(trials) < 2:
        raise ValueError("leave-one-out needs at least two trials")
    best = select_value(table, trials, default)
    chosen: dict[str, float] = {}
    held_out: dict[str, float] = {}
    for t in trials:
        v = select_value(table, [u for u in trials if u != t], default)
        chosen[t] = v
        held_out[t] = table[v].get(t, math.nan)
    return LooResult(
        default=default,
        default_mean=mean_over(table[default], trials),
        all_in_value=best,
        all_in_mean=mean_over(table[best], trials),
        chosen=chosen,
        held_out=held_out,
    )


def joint_choice(
    tables: Mapping[str, Table], defaults: Mapping[str, float], trials: Sequence[str]
) -> dict[str, float]:
    """Coordinate-wise choice from the defaults: each parameter on its own 1-D grid."""
    return {name: select_value(tables[name], trials, defaults[name]) for name in tables}


def joint_folds(
    tables: Mapping[str, Table], defaults: Mapping[str, float], trials: Sequence[str]
) -> dict[str, dict[str, float]]:
    """Held-out trial → the joint choice made on the other trials."""
    return {t: joint_choice(tables, defaults, [u for u in trials if u != t]) for t in trials}


def canonical(settings: Mapping[str, float], defaults: Mapping[str, float]) -> Overrides:
    """The settings that differ from the defaults, sorted: one key per configuration."""
    return tuple(sorted((k, float(v)) for k, v in settings.items() if v != defaults[k]))


def group_means(
    scores: Mapping[str, float], groups: Mapping[str, str], trials: Sequence[str]
) -> dict[str, float]:
    """Mean of ``scores`` over all trials and over each group's trials (NaN if empty)."""
    out = {"all": mean_over(scores, trials)}
    for g in GROUPS:
        members = [t for t in trials if groups.get(t) == g]
        out[g] = mean_over(scores, members) if members else math.nan
    return out


# -- runs --------------------------------------------------------------------------------


def run_key(filter: str, overrides: Overrides, kind: str | None = None) -> str:
    """Directory name of a configuration: ``filter=F``, ``+kind=K`` if a vehicle kind is
    set, then ``+section.key=value`` per override.

    The filter is always named, so a run's directory does not depend on sinsd's default.
    """
    head = [f"filter={filter}"] + ([] if kind is None else [f"kind={kind}"])
    return "+".join([*head, *(f"{k}={v:g}" for k, v in overrides)])


def config_toml(
    filter: str, overrides: Overrides, default_filter: str, kind: str | None = None
) -> str:
    """A sinsd TOML setting exactly these keys, ``[attitude] filter`` if it is not
    ``default_filter`` and ``[vehicle] kind`` if given (empty for the default filter
    without overrides: no file)."""
    sections: dict[str, list[str]] = {}
    if filter != default_filter:
        sections["attitude"] = [f"filter = {json.dumps(filter)}"]
    if kind is not None:
        sections["vehicle"] = [f"kind = {json.dumps(kind)}"]
    for name, value in overrides:
        section, _, key = name.partition(".")
        sections.setdefault(section, []).append(f"{key} = {float(value)!r}")
    return "".join(f"[{s}]\n" + "\n".join(lines) + "\n" for s, lines in sections.items())


def config_defaults(names: Iterable[str]) -> dict[str, float]:
    """The default value of each key as sinsd declares it (TOML units)."""
    import sinsd.config

    doc = sinsd.config.to_document(sinsd.config.load(None))
    return {n: float(doc[PARAMS[n].section][PARAMS[n].key]) for n in names}


def full_grid(grid: Sequence[float], default: float) -> tuple[float, ...]:
    """``grid`` with ``default`` in it: a value within 1e-9 (relative) of the default is
    taken as the default (unit conversions), else the default is inserted before the first
    larger value. sinsd's defaults move as it is tuned; the declared grids do not."""
    out = [default if math.isclose(v, default, rel_tol=1e-9) else v for v in grid]
    if default not in out:
        out.insert(next((i for i, v in enumerate(out) if v > default), len(out)), default)
    return tuple(out)


def _sha256(chunks: Iterable[bytes]) -> str:
    h = hashlib.sha256()
    for c in chunks:
        h.update(len(c).to_bytes(8, "little"))
        h.update(c)
    return h.hexdigest()


_REPLAY_MODULES_PROBE = """
import json, sys
import sinsd.cli
rc = sinsd.cli.main(["replay", sys.argv[1], "--out", sys.argv[2], *sys.argv[3:]])
files = sorted(
    m.__file__ for n, m in list(sys.modules.items())
    if (n == "sinsd" or n.startswith("sinsd.")) and getattr(m, "__file__", None)
)
print(json.dumps({"rc": rc, "files": files}))
"""


def replay_source_files(scratch: Path, filters: Iterable[str] = FILTERS) -> list[Path]:
    """The sinsd source files a ``sinsd replay`` imports, found by replaying 20 samples
    with each filter.

    Only these (and the two BROAD tools) enter the cache fingerprint, so edits elsewhere
    in sinsd (the daemon, the drivers) do not throw the cache away.
    """
    from sinsd.recording import SENSOR_HEADER

    scratch.mkdir(parents=True, exist_ok=True)
    sensors, poses = scratch / "probe.sensors.csv", scratch / "probe.poses.csv"
    config = scratch / "probe.toml"
    row = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 9.81, 20.0, 0.0, -40.0]
    files: set[Path] = set()
    with open(sensors, "w", encoding="ascii") as fh:
        fh.write(",".join(SENSOR_HEADER) + "\n")
        fh.writelines(",".join(map(repr, [i / 100.0, *row[1:]])) + "\n" for i in range(20))
    try:
        for filt in filters:
            text = config_toml(filt, (), default_filter())
            config.write_text(text, encoding="utf-8")
            proc = subprocess.run(
                [sys.executable, "-c", _REPLAY_MODULES_PROBE, str(sensors), str(poses)]
                + (["--config", str(config)] if text else []),
                capture_output=True,
                text=True,
                cwd=REPO_ROOT,
                check=False,
            )
            try:
                out = json.loads(proc.stdout.strip().splitlines()[-1])
                if out["rc"] != 0:
                    raise ValueError(f"replay exit {out['rc']}")
                found = [Path(f).resolve() for f in out["files"]]
            except (IndexError, KeyError, TypeError, ValueError) as exc:
                tail = "\n".join(proc.stderr.strip().splitlines()[-10:])
                raise RuntimeError(
                    f"cannot list the modules sinsd replay uses ({filt}): {exc}\n{tail}"
                ) from exc
            if not found:
                raise RuntimeError(f"sinsd replay ({filt}) imported no sinsd module")
            files.update(found)
    finally:
        for tmp in (sensors, poses, config):
            tmp.unlink(missing_ok=True)
    return sorted(files)


def source_hashes(files: Sequence[Path]) -> dict[str, str]:
    """Name (relative to the repository) → SHA-256 of these sources and the two BROAD tools."""
    tools = [REPO_ROOT / "tools" / "broad_eval.py", REPO_ROOT / "tools" / "broad_metric.py"]
    out: dict[str, str] = {}
    for f in sorted({Path(f).resolve() for f in [*files, *tools]}):
        try:
            name = str(f.relative_to(REPO_ROOT))
        except ValueError:
            name = str(f)
        out[name] = hashlib.sha256(f.read_bytes()).hexdigest()
    return out


def code_fingerprint(hashes: Mapping[str, str]) -> str:
    """One hash of :func:`source_hashes`: a cached result is valid for it."""
    return _sha256([f"{n} {h}".encode() for n, h in sorted(hashes.items())])


def file_fingerprint(path: Path) -> str:
    return _sha256([Path(path).read_bytes()])


def correction_fingerprint(correction: broad_eval.MagCorrection) -> str:
    return _sha256(
        [
            np.ascontiguousarray(correction.hard_iron_uT, dtype="<f8").tobytes(),
            np.ascontiguousarray(correction.soft_iron, dtype="<f8").tobytes(),
        ]
    )


@dataclass(frozen=True)
class Run:
    """One trial × configuration."""

    path: Path
    filter: str
    overrides: Overrides
    samples: int | None = None
    """Replay only the first samples (tests); None: the whole trial."""
    kind: str | None = None
    """``[vehicle] kind`` (None: sinsd's default)."""

    @property
    def trial(self) -> str:
        return self.path.stem

    @property
    def key(self) -> str:
        return run_key(self.filter, self.overrides, self.kind)

    @property
    def config_text(self) -> str:
        """The run's TOML (empty: sinsd's defaults, no file)."""
        return config_toml(self.filter, self.overrides, default_filter(), self.kind)


def run_fingerprint(run: Run, code_fp: str, trial_fp: str, mag_fp: str) -> str:
    parts = [code_fp, trial_fp, mag_fp, run.filter, run.config_text, repr(run.samples)]
    return _sha256([p.encode() for p in parts])


def cache_path(workdir: Path, run: Run) -> Path:
    return workdir / "runs" / run.key / f"{run.trial}.json"


def load_cached(workdir: Path, run: Run, fingerprint: str) -> dict | None:
    """The cached result of ``run`` if it was made with this fingerprint, else None."""
    path = cache_path(workdir, run)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(data, dict) or data.get("fingerprint") != fingerprint:
        return None
    return data


def execute(
    run: Run, correction: broad_eval.MagCorrection, workdir: Path, fingerprint: str
) -> dict:
    """Replay ``run`` with sinsd, score it, cache the result as JSON and return it.

    The sensor and pose CSVs are deleted after scoring (tens of MB per run); sinsd's
    stderr stays beside the JSON as ``<trial>.replay.log``.
    """
    run_dir = cache_path(workdir, run).parent
    run_dir.mkdir(parents=True, exist_ok=True)
    config = None
    text = run.config_text
    if text:
        config = run_dir / "config.toml"
        if not config.is_file() or config.read_text(encoding="utf-8") != text:
            tmp = run_dir / f"config.toml.{os.getpid()}.{run.trial}.tmp"
            tmp.write_text(text, encoding="utf-8")
            tmp.replace(config)
    trial = broad_eval.load_trial(run.path)
    mag = correction.apply(trial.mag_s_uT)
    start = time.perf_counter()
    try:
        q = broad_eval.sinsd_replay_enu(trial, mag, run_dir, config, run.samples)
    finally:
        for suffix in ("sensors.csv", "poses.csv"):
            (run_dir / f"{trial.name}.{suffix}").unlink(missing_ok=True)
    seconds = time.perf_counter() - start
    n = trial.samples if run.samples is None else run.samples
    r = attitude_rmse(q, trial.q_ns_true[:n], trial.movement[:n])
    data = {
        "trial": run.trial,
        "filter": run.filter,
        "overrides": [list(o) for o in run.overrides],
        "config_toml": text,
        "samples": n,
        "total_deg": r.total_deg,
        "heading_deg": r.heading_deg,
        "inclination_deg": r.inclination_deg,
        "scored_samples": r.samples,
        "seconds": round(seconds, 2),
        "fingerprint": fingerprint,
    }
    out = cache_path(workdir, run)
    tmp = out.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(data, indent=1) + "\n", encoding="utf-8")
    tmp.replace(out)
    return data


class Runner:
    """Replays runs (cache first, then a thread pool of sinsd subprocesses)."""

    def __init__(
        self,
        correction: broad_eval.MagCorrection,
        workdir: Path,
        jobs: int,
        log: Callable[[str], None] = lambda s: print(s, file=sys.stderr, flush=True),
    ) -> None:
        self.correction = correction
        self.workdir = workdir
        self.jobs = jobs
        self.log = log
        self.code_files = replay_source_files(workdir / "probe")
        self.code_hashes = source_hashes(self.code_files)
        self.code_fp = code_fingerprint(self.code_hashes)
        self.mag_fp = correction_fingerprint(correction)
        self._trial_fp: dict[Path, str] = {}
        self.results: dict[tuple[str, str], dict] = {}
        """(run key, trial) → cached or fresh result."""
        self.failures: dict[tuple[str, str], str] = {}
        self.executed = 0
        self.cached = 0
        self.replay_seconds = 0.0

    def fingerprint(self, run: Run) -> str:
        if run.path not in self._trial_fp:
            self._trial_fp[run.path] = file_fingerprint(run.path)
        return run_fingerprint(run, self.code_fp, self._trial_fp[run.path], self.mag_fp)

    def score(self, run: Run) -> float:
        """Total RMSE of a run already done (NaN if it failed)."""
        r = self.results.get((run.key, run.trial))
        return math.nan if r is None else float(r["total_deg"])

    def ensure(self, runs: Iterable[Run]) -> None:
        """Make sure every run has a result: load it from the cache or replay it."""
        todo: list[tuple[Run, str]] = []
        seen: set[tuple[str, str]] = set()
        for run in runs:
            k = (run.key, run.trial)
            if k in seen or k in self.results or k in self.failures:
                continue
            seen.add(k)
            fp = self.fingerprint(run)
            data = load_cached(self.workdir, run, fp)
            if data is not None:
                self.results[k] = data
                self.cached += 1
            else:
                todo.append((run, fp))
        if not todo:
            return
        self.log(f"{len(todo)} replays to run ({self.jobs} at a time)")
        with ThreadPoolExecutor(max_workers=self.jobs) as pool:
            futures = {
                pool.submit(execute, run, self.correction, self.workdir, fp): run
                for run, fp in todo
            }
            for done, future in enumerate(as_completed(futures), 1):
                run = futures[future]
                k = (run.key, run.trial)
                try:
                    data = future.result()
                except Exception as exc:  # one failing run must not lose the others
                    self.failures[k] = f"{type(exc).__name__}: {exc}"
                    self.log(f"[{done}/{len(todo)}] FAILED {run.key} {run.trial}: {exc}")
                    continue
                self.results[k] = data
                self.executed += 1
                self.replay_seconds += data["seconds"]
                self.log(
                    f"[{done}/{len(todo)}] {run.key} {run.trial}: "
                    f"{data['total_deg']:.2f}° ({data['seconds']:.1f} s)"
                )


# -- the study -----------------------------------------------------------------------------


def read_groups(data_dir: Path, trials: Sequence[str]) -> dict[str, str]:
    """Trial → ``undisturbed`` or ``disturbed`` from the data's trials.json."""
    groups = broad_eval.trial_groups(data_dir)
    out: dict[str, str] = {}
    for t in trials:
        hits = [g for g in GROUPS if g in groups.get(t, ())]
        if len(hits) != 1:
            raise ValueError(
                f"{data_dir / 'trials.json'}: {t} is in {hits or 'none'} of {list(GROUPS)}"
            )
        out[t] = hits[0]
    return out


@dataclass
class Study:
    trials: list[str]
    groups: dict[str, str]
    names: list[str]
    filters: list[str]
    """The filters of ``names`` in their order; each has its own joint combination."""
    defaults: dict[str, float]
    grids: dict[str, tuple[float, ...]]
    """Name → the values run: its declared grid with sinsd's default in it."""
    default_scores: dict[str, dict[str, float]]
    """Filter → trial → score with that filter and every key at its default."""
    tables: dict[str, dict[float, dict[str, float]]]
    loo: dict[str, LooResult]
    joint_all_in: dict[str, dict[str, float]]
    """Filter → the combination chosen on all trials."""
    joint_all_in_scores: dict[str, dict[str, float]]
    joint_chosen: dict[str, dict[str, dict[str, float]]]
    """Filter → held-out trial → the combination chosen on the other trials."""
    joint_held_out: dict[str, dict[str, float]]
    kind: str | None = None
    """``[vehicle] kind`` of every run (None: sinsd's default)."""

    def names_of(self, filter: str) -> list[str]:
        return [n for n in self.names if PARAMS[n].filter == filter]


def run_study(
    paths: Sequence[Path],
    names: Sequence[str],
    runner: Runner,
    groups: Mapping[str, str],
    samples: int | None = None,
    kind: str | None = None,
) -> Study:
    """The 1-D grids, their leave-one-out, and the joint choice per filter (replays as
    needed). Each parameter runs on its own filter, whatever sinsd's default is, with
    ``[vehicle] kind`` set to ``kind`` if given."""
    trials = [p.stem for p in paths]
    defaults = config_defaults(names)
    grids = {n: full_grid(PARAMS[n].grid, defaults[n]) for n in names}
    for n in names:
        if grids[n] != PARAMS[n].grid:
            runner.log(f"{n}: sinsd's default {defaults[n]:g} added to the grid {grids[n]}")
    filters = list(dict.fromkeys(PARAMS[n].filter for n in names))

    def run_for(path: Path, filter: str, settings: Mapping[str, float]) -> Run:
        foreign = [k for k in settings if PARAMS[k].filter != filter]
        if foreign:
            raise ValueError(f"{', '.join(foreign)}: not a key of the {filter} filter")
        return Run(path, filter, canonical(settings, defaults), samples, kind)

    def grid_run(path: Path, name: str, value: float) -> Run:
        return run_for(path, PARAMS[name].filter, {name: value})

    runner.ensure([grid_run(p, n, v) for n in names for v in grids[n] for p in paths])
    tables = {
        n: {v: {p.stem: runner.score(grid_run(p, n, v)) for p in paths} for v in grids[n]}
        for n in names
    }
    loo = {n: leave_one_out(tables[n], trials, defaults[n]) for n in names}

    all_in: dict[str, dict[str, float]] = {}
    folds: dict[str, dict[str, dict[str, float]]] = {}
    for f in filters:  # a combination never mixes the filters' keys
        own = {n: tables[n] for n in names if PARAMS[n].filter == f}
        all_in[f] = joint_choice(own, defaults, trials)
        folds[f] = joint_folds(own, defaults, trials)
    by_name = {p.stem: p for p in paths}
    runner.ensure(
        [run_for(p, f, all_in[f]) for f in filters for p in paths]
        + [run_for(by_name[t], f, c) for f in filters for t, c in folds[f].items()]
    )
    return Study(
        kind=kind,
        trials=trials,
        groups=dict(groups),
        names=list(names),
        filters=filters,
        defaults=defaults,
        grids=grids,
        default_scores={
            f: {p.stem: runner.score(run_for(p, f, {})) for p in paths} for f in filters
        },
        tables=tables,
        loo=loo,
        joint_all_in=all_in,
        joint_all_in_scores={
            f: {p.stem: runner.score(run_for(p, f, all_in[f])) for p in paths} for f in filters
        },
        joint_chosen=folds,
        joint_held_out={
            f: {t: runner.score(run_for(by_name[t], f, c)) for t, c in folds[f].items()}
            for f in filters
        },
    )


# -- report --------------------------------------------------------------------------------


def _f(x: float) -> str:
    return "failed" if math.isnan(x) else f"{x:.2f}"


def _label(name: str) -> str:
    p = PARAMS[name]
    return f"`[{p.section}] {p.key}`"


def _combo(settings: Mapping[str, float], defaults: Mapping[str, float]) -> str:
    moved = [f"{PARAMS[k].short} {v:g}" for k, v in settings.items() if v != defaults[k]]
    return ", ".join(moved) if moved else "defaults"


def _trial_id(t: str) -> str:
    return t.split("_", 1)[0]


def _fold_summary(chosen: Mapping[str, str], usual: str) -> str:
    """'20 ×9; 15 ×2 (08, 16)': how often each choice was made (the all-in one first, then
    by count), and in which folds (held-out trials) it differed from ``usual``."""
    counts: dict[str, list[str]] = {}
    for t, c in chosen.items():
        counts.setdefault(c, []).append(t)
    parts = []
    for c in sorted(counts, key=lambda c: (c != usual, -len(counts[c]), c)):
        ts = counts[c]
        where = "" if c == usual else f" ({', '.join(_trial_id(t) for t in ts)})"
        parts.append(f"{c} ×{len(ts)}{where}")
    return "; ".join(parts)


def markdown_report(
    study: Study,
    runner: Runner,
    wall_seconds: float,
    provenance: Sequence[str] = (),
) -> str:
    s = study
    n = len(s.trials)
    counts = {g: sum(1 for t in s.trials if s.groups.get(t) == g) for g in GROUPS}
    lines = [
        f"# Leave-one-trial-out on BROAD ({n} trials)",
        "",
        "Mean total attitude RMSE over the trials, degrees (the benchmark's metric). "
        "*All-in*: the grid value best on all trials, and its mean. *LOO*: each trial "
        "scored with the value best on the other trials, the mean of those held-out "
        "scores. One parameter at a time, the others at their defaults. *Filter*: the "
        f"`[attitude] filter` every run of the row used (sinsd's default: {default_filter()}).",
        "",
        *([] if s.kind is None else [f'Every run with `[vehicle] kind = "{s.kind}"`.', ""]),
        "| parameter | filter | default | grid | default mean | all-in best | all-in mean "
        "| LOO mean | values chosen in the folds |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for f in s.filters:
        for name in s.names_of(f):
            r = s.loo[name]
            grid = ", ".join(f"{v:g}" for v in s.grids[name])
            chosen = {t: f"{v:g}" for t, v in r.chosen.items()}
            folds = _fold_summary(chosen, f"{r.all_in_value:g}")
            lines.append(
                f"| {_label(name)} | {f} | {r.default:g} | {grid} | {_f(r.default_mean)} | "
                f"{r.all_in_value:g} | {_f(r.all_in_mean)} | **{_f(r.loo_mean)}** | {folds} |"
            )
        all_in_combo = _combo(s.joint_all_in[f], s.defaults)
        joint_folds_text = _fold_summary(
            {t: _combo(c, s.defaults) for t, c in s.joint_chosen[f].items()}, all_in_combo
        )
        lines.append(
            f"| joint, coordinate-wise | {f} | defaults | | "
            f"{_f(mean_over(s.default_scores[f], s.trials))} | {all_in_combo} | "
            f"{_f(mean_over(s.joint_all_in_scores[f], s.trials))} | "
            f"**{_f(mean_over(s.joint_held_out[f], s.trials))}** | {joint_folds_text} |"
        )
    lines += [
        "",
        "Joint: within each fold every parameter of the filter is chosen on its own 1-D "
        "grid (the others at their defaults), and the held-out trial is replayed with the "
        "combination; the all-in combination is replayed on every trial. A combination "
        "holds one filter's keys only.",
        "",
        f"| by group | filter | all ({n}) | undisturbed ({counts['undisturbed']}) "
        f"| disturbed ({counts['disturbed']}) |",
        "|---|---|---|---|---|",
    ]

    def row(label: str, f: str, scores: Mapping[str, float]) -> str:
        m = group_means(scores, s.groups, s.trials)
        return f"| {label} | {f} | {_f(m['all'])} | {_f(m['undisturbed'])} | {_f(m['disturbed'])} |"

    for f in s.filters:
        lines.append(row("default", f, s.default_scores[f]))
        for name in s.names_of(f):
            lines.append(row(f"LOO {PARAMS[name].short}", f, s.loo[name].held_out))
        lines.append(row("LOO joint", f, s.joint_held_out[f]))
        combo = _combo(s.joint_all_in[f], s.defaults)
        lines.append(row(f"all-in joint ({combo})", f, s.joint_all_in_scores[f]))

    for f in s.filters:
        own = s.names_of(f)
        lines += [
            "",
            f"Per fold, {f} filter (held-out trial): its default score, then per parameter "
            "the value chosen on the other trials → the held-out score.",
            "",
            "| held out | filter | default | "
            + " | ".join(PARAMS[name].short for name in own)
            + " | joint |",
            "|---|---|---|" + "---|" * (len(own) + 1),
        ]
        for t in s.trials:
            cells = [f"{s.loo[name].chosen[t]:g} → {_f(s.loo[name].held_out[t])}" for name in own]
            joint = f"{_combo(s.joint_chosen[f][t], s.defaults)} → {_f(s.joint_held_out[f][t])}"
            lines.append(
                f"| {t} | {f} | {_f(s.default_scores[f][t])} | "
                + " | ".join(cells)
                + f" | {joint} |"
            )

    lines += ["", "Grid means (all / undisturbed / disturbed) and per-trial scores:", ""]
    for name in s.names:
        p = PARAMS[name]
        added = (
            ""
            if s.grids[name] == p.grid
            else f"; added to the declared grid {', '.join(f'{v:g}' for v in p.grid)}"
        )
        lines += [
            f"{_label(name)}, {p.filter} filter (default {s.defaults[name]:g}: {p.why}{added})",
            "",
            "| value | mean | undisturbed | disturbed | "
            + " | ".join(_trial_id(t) for t in s.trials)
            + " |",
            "|---|---|---|---|" + "---|" * n,
        ]
        for v in s.grids[name]:
            m = group_means(s.tables[name][v], s.groups, s.trials)
            per = " | ".join(_f(s.tables[name][v][t]) for t in s.trials)
            mark = " (default)" if v == s.defaults[name] else ""
            lines.append(
                f"| {v:g}{mark} | {_f(m['all'])} | {_f(m['undisturbed'])} | "
                f"{_f(m['disturbed'])} | {per} |"
            )
        lines.append("")

    lines += [
        f"Magnetometer, every run: {runner.correction.description}.",
        "",
        f"Replays: {runner.executed} run now ({runner.replay_seconds:.0f} s of replay "
        f"time summed), {runner.cached} from the cache in {runner.workdir}. "
        f"Wall time {wall_seconds:.0f} s.",
    ]
    lines += [f"{p}" for p in provenance]
    lines += [
        "",
        'Data: BROAD, D. Laidig, M. Caruso, A. Cereatti, T. Seel, "BROAD — A Benchmark for '
        'Robust Inertial Orientation Estimation", Data 6(7):72, 2021, '
        "doi:10.3390/data6070072, CC BY 4.0.",
    ]
    if runner.failures:
        lines += ["", "Failures:", ""]
        lines += [
            f"- {t} / {k}: {msg.splitlines()[0]}" for (k, t), msg in sorted(runner.failures.items())
        ]
    return "\n".join(lines) + "\n"


def _git_head() -> str:
    proc = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"],
        cwd=REPO_ROOT,
        capture_output=True,
        text=True,
        check=False,
    )
    return proc.stdout.strip() if proc.returncode == 0 else "unknown"


def provenance(runner: Runner, head_at_start: str) -> tuple[list[str], list[str]]:
    """Report lines on the code the replays ran, and the files that changed during the run."""
    proc = subprocess.run(
        ["git", "status", "--porcelain", "--", *runner.code_hashes],
        cwd=REPO_ROOT,
        capture_output=True,
        text=True,
        check=False,
    )
    dirty = proc.returncode != 0 or bool(proc.stdout.strip())
    changed = [
        n for n, h in source_hashes(runner.code_files).items() if runner.code_hashes.get(n) != h
    ]
    head = _git_head()
    heads = (
        head_at_start
        if head == head_at_start
        else f"{head_at_start} at the start, {head} at the end"
    )
    lines = [
        "",
        f"Code: git {heads}; the {len(runner.code_hashes)} files a replay uses (the sinsd "
        "modules it imports, broad_eval, broad_metric) "
        + ("differ from git" if dirty else "as in git")
        + f" (cache fingerprint {runner.code_fp[:12]}).",
    ]
    if changed:
        lines.append(
            f"Warning: {', '.join(changed)} changed during the run: results may mix versions."
        )
    return lines, changed


def parse_params(text: str) -> list[str]:
    """``--params``: comma-separated group names and keys → keys (a group in its order)."""
    names: list[str] = []
    for item in (i.strip() for i in text.split(",")):
        if item:
            names += PARAM_GROUPS.get(item, (item,))
    unknown = [n for n in names if n not in PARAMS]
    if unknown or not names:
        raise ValueError(
            f"unknown {unknown}; choose from {', '.join(PARAM_GROUPS)}, {', '.join(PARAMS)}"
        )
    if len(set(names)) != len(names):
        raise ValueError("a key is given twice")
    return names


def _parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    from sinsd.nav.eskf import VEHICLE_KINDS

    p = argparse.ArgumentParser(
        description="Leave-one-trial-out for sinsd's tuned attitude parameters on BROAD.",
    )
    p.add_argument(
        "--data-dir",
        type=Path,
        default=broad_eval.DEFAULT_DATA_DIR,
        help="directory of BROAD .mat files and trials.json (default: %(default)s)",
    )
    p.add_argument(
        "--params",
        default=default_filter(),
        help=f"a group ({', '.join(PARAM_GROUPS)}) or comma-separated keys from "
        f"{', '.join(PARAMS)}; groups and keys may be mixed (default: %(default)s, "
        "sinsd's default filter)",
    )
    p.add_argument(
        "--workdir",
        type=Path,
        default=DEFAULT_WORKDIR,
        help="cache of per-run results and replay logs (default: %(default)s)",
    )
    p.add_argument("--markdown", type=Path, default=None, help="also write the report here")
    p.add_argument(
        "--kind",
        choices=tuple(VEHICLE_KINDS),
        default=None,
        help="[vehicle] kind of every run (default: sinsd's, generic); BROAD is hand-held",
    )
    p.add_argument(
        "--jobs", type=int, default=2, help="parallel sinsd replays (default: %(default)s)"
    )
    args = p.parse_args(argv)
    try:
        names = parse_params(args.params)
    except ValueError as exc:
        p.error(f"--params: {exc}")
    args.params = names
    if args.jobs < 1:
        p.error("--jobs must be >= 1")
    return args


def main(argv: Sequence[str] | None = None) -> int:
    args = _parse_args(argv)
    start = time.perf_counter()
    head_at_start = _git_head()
    data_dir: Path = args.data_dir.resolve()
    paths = sorted(data_dir.glob("*.mat"))
    if len(paths) < 2:
        print(
            f"leave-one-out needs at least two trials; {data_dir} has {len(paths)}", file=sys.stderr
        )
        return 2
    groups = read_groups(data_dir, [p.stem for p in paths])
    correction = broad_eval.pooled_mag_correction(data_dir)
    print(f"magnetometer: {correction.description}", file=sys.stderr)
    workdir = args.workdir.resolve()
    workdir.mkdir(parents=True, exist_ok=True)
    runner = Runner(correction, workdir, args.jobs)
    study = run_study(paths, args.params, runner, groups, kind=args.kind)
    lines, changed = provenance(runner, head_at_start)
    if changed:
        print(f"warning: changed during the run: {', '.join(changed)}", file=sys.stderr)
    wall = time.perf_counter() - start
    report = markdown_report(study, runner, wall, lines)
    print(report)
    if args.markdown is not None:
        args.markdown.write_text(report, encoding="utf-8")
    print(f"wall time {wall:.0f} s", file=sys.stderr)
    return 1 if runner.failures else 0


if __name__ == "__main__":
    sys.exit(main())
