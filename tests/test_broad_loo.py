"""Leave-one-trial-out selection (tools/broad_loo.py) on tables whose answers are known by hand.

The selection tests use synthetic scores only. The last tests replay one short prefix
of a BROAD trial and are skipped when ../shared/data/broad is absent.
"""

from __future__ import annotations

import hashlib
import math
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))

import broad_eval
import broad_loo
from broad_loo import (
    canonical,
    config_toml,
    group_means,
    joint_choice,
    joint_folds,
    leave_one_out,
    mean_over,
    run_key,
    select_value,
)

BROAD_DIR = Path(__file__).resolve().parents[2] / "shared" / "data" / "broad"
TRIAL = BROAD_DIR / "01_undisturbed_slow_rotation_A.mat"
needs_broad = pytest.mark.skipif(
    not (TRIAL.exists() and (BROAD_DIR / "trials.json").exists()),
    reason=f"BROAD recordings not found in {BROAD_DIR} (../shared/data is absent)",
)

TRIALS = ["T1", "T2", "T3", "T4"]

# Three values × four trials. Sums: 1 → 12, 2 → 8, 3 → 7.
# All-in: means 3, 2, 1.75 → value 3 (1.75).
# Hold out T1: the others sum to 11, 6, 4 → 3, which scores T1 at 3.
# Hold out T2: 11, 6, 4 → 3, scores 3.
# Hold out T3: 11, 6, 7 → 2, scores 2.
# Hold out T4: 3, 6, 6 → 1, scores 9.
# LOO mean (3 + 3 + 2 + 9) / 4 = 4.25: worse than the all-in 1.75 and the default 2.
TABLE = {
    1.0: {"T1": 1.0, "T2": 1.0, "T3": 1.0, "T4": 9.0},
    2.0: {"T1": 2.0, "T2": 2.0, "T3": 2.0, "T4": 2.0},
    3.0: {"T1": 3.0, "T2": 3.0, "T3": 0.0, "T4": 1.0},
}


def test_all_in_best_and_loo_choices_by_hand() -> None:
    r = leave_one_out(TABLE, TRIALS, default=2.0)
    assert r.all_in_value == 3.0
    assert r.all_in_mean == pytest.approx(1.75)
    assert r.default_mean == pytest.approx(2.0)
    assert r.chosen == {"T1": 3.0, "T2": 3.0, "T3": 2.0, "T4": 1.0}
    assert r.held_out == {"T1": 3.0, "T2": 3.0, "T3": 2.0, "T4": 9.0}
    assert r.loo_mean == pytest.approx(4.25)


def test_a_held_out_trial_never_votes_for_its_own_value() -> None:
    # T3 alone makes 3 look good (score 0); without it, 3 loses to 2.
    r = leave_one_out(TABLE, TRIALS, default=2.0)
    assert r.chosen["T3"] != 3.0


def test_ties_go_to_the_default_then_to_the_earlier_grid_value() -> None:
    flat = {v: dict.fromkeys(TRIALS, 1.0) for v in (1.0, 2.0, 3.0)}
    assert select_value(flat, TRIALS, default=2.0) == 2.0
    tied_off_default = {1.0: {"T1": 1.0}, 2.0: {"T1": 5.0}, 3.0: {"T1": 1.0}}
    assert select_value(tied_off_default, ["T1"], default=2.0) == 1.0
    # Grid order, not numeric order, breaks the tie.
    reordered = {3.0: {"T1": 1.0}, 2.0: {"T1": 5.0}, 1.0: {"T1": 1.0}}
    assert select_value(reordered, ["T1"], default=2.0) == 3.0


def test_a_failed_run_is_never_chosen() -> None:
    table = {1.0: {"T1": 0.1, "T2": math.nan}, 2.0: {"T1": 5.0, "T2": 5.0}}
    assert select_value(table, ["T1", "T2"], default=2.0) == 2.0
    assert select_value(table, ["T1"], default=2.0) == 1.0
    assert math.isnan(mean_over(table[1.0], ["T1", "T2"]))
    with pytest.raises(ValueError, match="every value"):
        select_value({1.0: {"T1": math.nan}}, ["T1"], default=1.0)


def test_loo_needs_the_default_in_the_grid_and_two_trials() -> None:
    with pytest.raises(ValueError, match="not in the grid"):
        leave_one_out(TABLE, TRIALS, default=5.0)
    with pytest.raises(ValueError, match="two trials"):
        leave_one_out(TABLE, ["T1"], default=2.0)


def test_joint_choice_is_coordinate_wise_from_the_defaults() -> None:
    # Parameter a: TABLE (default 2). Parameter b: value 10 wins on every trial but T4.
    b = {
        5.0: dict.fromkeys(TRIALS, 2.0),
        10.0: {"T1": 1.0, "T2": 1.0, "T3": 1.0, "T4": 8.0},
    }
    tables = {"a": TABLE, "b": b}
    defaults = {"a": 2.0, "b": 5.0}
    # All in: a → 3 (as above); b: means 2 and 2.75 → 5, the default.
    assert joint_choice(tables, defaults, TRIALS) == {"a": 3.0, "b": 5.0}
    folds = joint_folds(tables, defaults, TRIALS)
    # b without T4: 6 against 3 → 10; with T4 among the others, 10's sum is 10 or more.
    assert folds == {
        "T1": {"a": 3.0, "b": 5.0},
        "T2": {"a": 3.0, "b": 5.0},
        "T3": {"a": 2.0, "b": 5.0},
        "T4": {"a": 1.0, "b": 10.0},
    }
    assert canonical(folds["T3"], defaults) == ()
    assert canonical(folds["T4"], defaults) == (("a", 1.0), ("b", 10.0))


def test_group_means() -> None:
    groups = {"T1": "undisturbed", "T2": "undisturbed", "T3": "disturbed", "T4": "disturbed"}
    m = group_means(TABLE[3.0], groups, TRIALS)
    assert m == {"all": 1.75, "undisturbed": 3.0, "disturbed": 0.5}


def test_configurations_are_named_and_written_from_their_overrides() -> None:
    ov = (("attitude.obs_tilt_sigma_deg", 1.5), ("gating.acc_dir_tol_deg", 15.0))
    assert run_key("article", ()) == "filter=article"
    assert run_key("article", ov) == (
        "filter=article+attitude.obs_tilt_sigma_deg=1.5+gating.acc_dir_tol_deg=15"
    )
    text = config_toml("article", ov, default_filter="article")
    assert text == "[attitude]\nobs_tilt_sigma_deg = 1.5\n[gating]\nacc_dir_tol_deg = 15.0\n"
    assert config_toml("article", (), default_filter="article") == ""


def test_a_filter_other_than_the_default_is_written_into_the_toml() -> None:
    ov = (("attitude.obs_tilt_sigma_deg", 1.5), ("gating.acc_dir_tol_deg", 15.0))
    text = config_toml("article", ov, default_filter="eskf")
    # One [attitude] table: the filter and the attitude overrides together.
    assert text == (
        '[attitude]\nfilter = "article"\nobs_tilt_sigma_deg = 1.5\n'
        "[gating]\nacc_dir_tol_deg = 15.0\n"
    )
    assert config_toml("article", (), default_filter="eskf") == '[attitude]\nfilter = "article"\n'
    eskf = config_toml("eskf", (("eskf.acc_dyn_weight", 0.1),), default_filter="article")
    assert eskf == '[attitude]\nfilter = "eskf"\n[eskf]\nacc_dyn_weight = 0.1\n'
    assert tomllib.loads(text)["attitude"]["filter"] == "article"


@pytest.mark.parametrize("default", broad_loo.FILTERS)
@pytest.mark.parametrize("filt", broad_loo.FILTERS)
def test_sinsd_reads_each_run_s_filter_whatever_the_default(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, default: str, filt: str
) -> None:
    import sinsd.config

    monkeypatch.setattr(broad_loo, "default_filter", lambda: default)
    name = broad_loo.PARAM_GROUPS[filt][0]
    for overrides in ((), ((name, 0.5),)):
        text = broad_loo.Run(TRIAL, filt, overrides).config_text
        if "filter" not in tomllib.loads(text).get("attitude", {}):
            assert filt == default  # the run gets sinsd's default filter
            continue
        cfg = tmp_path / "c.toml"
        cfg.write_text(text, encoding="utf-8")
        assert sinsd.config.load(cfg).navigation.filter == filt


def test_the_run_key_and_fingerprint_tell_the_filters_apart(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # With eskf the default, "article, no override" is not the default run.
    monkeypatch.setattr(broad_loo, "default_filter", lambda: "eskf")
    article, eskf = broad_loo.Run(TRIAL, "article", ()), broad_loo.Run(TRIAL, "eskf", ())
    assert article.key != eskf.key
    assert broad_loo.cache_path(Path("w"), article) != broad_loo.cache_path(Path("w"), eskf)
    fp = [broad_loo.run_fingerprint(r, "code", "trial", "mag") for r in (article, eskf)]
    assert fp[0] != fp[1]
    assert eskf.config_text == ""
    # The name does not depend on the default; the TOML (and so the fingerprint) does.
    monkeypatch.setattr(broad_loo, "default_filter", lambda: "article")
    assert broad_loo.Run(TRIAL, "article", ()).key == article.key
    assert broad_loo.run_fingerprint(article, "code", "trial", "mag") != fp[0]


def test_a_vehicle_kind_names_the_runs_and_reaches_sinsd(tmp_path: Path) -> None:
    import sinsd.config

    ov = (("eskf.acc_dyn_weight", 0.1),)
    plain, held = (
        broad_loo.Run(TRIAL, "eskf", ov),
        broad_loo.Run(TRIAL, "eskf", ov, kind="handheld"),
    )
    assert held.key == "filter=eskf+kind=handheld+eskf.acc_dyn_weight=0.1"
    assert broad_loo.cache_path(Path("w"), plain) != broad_loo.cache_path(Path("w"), held)
    cfg = tmp_path / "c.toml"
    cfg.write_text(held.config_text, encoding="utf-8")
    nav = sinsd.config.load(cfg).navigation
    assert nav.eskf.speed_sigma_m_s == 0.5  # the handheld preset
    assert nav.eskf.acc_dyn_weight == 0.1


def test_params_belong_to_one_filter_and_the_groups_to_theirs() -> None:
    import sinsd.config

    for p in broad_loo.PARAMS.values():
        assert p.filter in broad_loo.FILTERS, p.name
        assert list(p.grid) == sorted(set(p.grid)), p.name
        assert (p.section == "eskf") == (p.filter == "eskf"), p.name
    for group, names in broad_loo.PARAM_GROUPS.items():
        assert {broad_loo.PARAMS[n].filter for n in names} == {group}
    default = sinsd.config.load(None).navigation.filter
    assert broad_loo.PARAM_GROUPS[default] == broad_loo.DEFAULT_PARAMS
    assert broad_loo.default_filter() == default


def test_params_option_takes_groups_and_keys() -> None:
    parse = broad_loo.parse_params
    assert parse("eskf") == list(broad_loo.PARAM_GROUPS["eskf"])
    assert parse("article") == list(broad_loo.PARAM_GROUPS["article"])
    assert parse("eskf, gating.recovery_s") == [
        *broad_loo.PARAM_GROUPS["eskf"],
        "gating.recovery_s",
    ]
    assert parse("eskf.acc_dyn_weight") == ["eskf.acc_dyn_weight"]
    with pytest.raises(ValueError, match="twice"):
        parse("eskf,eskf.acc_dyn_weight")
    with pytest.raises(ValueError, match="unknown"):
        parse("kalman")
    with pytest.raises(ValueError, match="unknown"):
        parse(" , ")
    args = broad_loo._parse_args([])
    assert args.params == list(broad_loo.DEFAULT_PARAMS)


def test_the_default_joins_its_grid_when_missing() -> None:
    assert broad_loo.full_grid((0.01, 0.03, 0.1, 0.3), 3.0) == (0.01, 0.03, 0.1, 0.3, 3.0)
    assert broad_loo.full_grid((0.03, 0.1, 0.3), 0.01) == (0.01, 0.03, 0.1, 0.3)
    assert broad_loo.full_grid((1.0, 2.0, 4.0), 3.0) == (1.0, 2.0, 3.0, 4.0)
    assert broad_loo.full_grid((1.0, 2.0, 4.0), 2.0) == (1.0, 2.0, 4.0)
    # A unit conversion's last bit is the default, not a second configuration.
    near = 2.0 * (1 + 1e-15)
    assert broad_loo.full_grid((1.0, 2.0, 4.0), near) == (1.0, near, 4.0)


def test_every_grid_holds_sinsd_s_default_and_every_key_is_valid(tmp_path: Path) -> None:
    import sinsd.config

    defaults = broad_loo.config_defaults(broad_loo.PARAMS)
    for name, p in broad_loo.PARAMS.items():
        grid = broad_loo.full_grid(p.grid, defaults[name])
        assert defaults[name] in grid, name
        for v in grid:
            cfg = tmp_path / "c.toml"
            other = next(f for f in broad_loo.FILTERS if f != p.filter)
            cfg.write_text(config_toml(p.filter, ((name, v),), other), encoding="utf-8")
            # raises ConfigError on an unknown key or bad value
            assert sinsd.config.load(cfg).navigation.filter == p.filter, name


class FakeRunner:
    """Scores from the run key alone: run_study and the report without replays."""

    def __init__(self) -> None:
        self.runs: list[broad_loo.Run] = []
        self.correction = broad_eval.no_mag_correction()
        self.workdir = Path("fake")
        self.executed = self.cached = 0
        self.replay_seconds = 0.0
        self.failures: dict = {}

    def log(self, s: str) -> None:
        pass

    def ensure(self, runs) -> None:
        self.runs += list(runs)

    def score(self, run: broad_loo.Run) -> float:
        h = int(hashlib.sha256(f"{run.key} {run.trial}".encode()).hexdigest()[:8], 16)
        return 1.0 + h / 2**32


def test_a_study_of_both_filters_keeps_each_run_on_its_filter(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(broad_loo, "default_filter", lambda: "eskf")
    paths = [Path(f"{t}_x.mat") for t in ("01", "02", "03")]
    names = ["gating.acc_dir_tol_deg", "eskf.acc_dyn_weight", "eskf.gyro_rate_error"]
    runner = FakeRunner()
    groups = {"01_x": "undisturbed", "02_x": "undisturbed", "03_x": "disturbed"}
    study = broad_loo.run_study(paths, names, runner, groups)
    assert study.filters == ["article", "eskf"]
    for run in runner.runs:
        assert {broad_loo.PARAMS[k].filter for k, _ in run.overrides} <= {run.filter}
        assert run.key.startswith(f"filter={run.filter}")
        doc = tomllib.loads(run.config_text)
        assert doc.get("attitude", {}).get("filter", "eskf") == run.filter
    for f in study.filters:
        assert {broad_loo.PARAMS[k].filter for k in study.joint_all_in[f]} == {f}
    report = broad_loo.markdown_report(study, runner, 0.0)
    assert "| `[gating] acc_dir_tol_deg` | article |" in report
    assert "| `[eskf] acc_dyn_weight` | eskf |" in report
    assert "| joint, coordinate-wise | article |" in report
    assert "| joint, coordinate-wise | eskf |" in report
    assert "| default | article |" in report and "| default | eskf |" in report


@needs_broad
def test_groups_of_the_eleven_trials() -> None:
    names = sorted(p.stem for p in BROAD_DIR.glob("*.mat"))
    groups = broad_loo.read_groups(BROAD_DIR, names)
    assert sorted(groups.values()).count("disturbed") == 3
    assert sorted(groups.values()).count("undisturbed") == len(names) - 3


@needs_broad
def test_a_short_replay_is_cached_under_its_fingerprint(tmp_path: Path) -> None:
    trial = broad_eval.load_trial(TRIAL)
    samples = trial.rest_end + 300  # the initial rest and 1 s of motion
    runner = broad_loo.Runner(broad_eval.no_mag_correction(), tmp_path, jobs=2, log=lambda s: None)
    runs = [
        broad_loo.Run(TRIAL, "article", (), samples),
        broad_loo.Run(TRIAL, "article", (("gating.acc_dir_tol_deg", 10.0),), samples),
        broad_loo.Run(TRIAL, "eskf", (), samples),
    ]
    runner.ensure(runs)
    assert runner.failures == {}
    assert (runner.executed, runner.cached) == (3, 0)
    scores = [runner.score(r) for r in runs]
    assert all(0.0 < s < 20.0 for s in scores)
    assert scores[2] != scores[0]  # the eskf run did not run the article filter
    assert not list(tmp_path.rglob("*.csv"))  # the big CSVs are not kept

    again = broad_loo.Runner(broad_eval.no_mag_correction(), tmp_path, jobs=2, log=lambda s: None)
    again.ensure(runs)
    assert (again.executed, again.cached) == (0, 3)
    assert [again.score(r) for r in runs] == scores

    # Another calibration is another fingerprint: the cache does not answer for it.
    other = broad_eval.MagCorrection(np.array([1.0, 0.0, 0.0]), np.eye(3), "shifted")
    fresh = broad_loo.Runner(other, tmp_path, jobs=1, log=lambda s: None)
    assert broad_loo.load_cached(tmp_path, runs[0], fresh.fingerprint(runs[0])) is None
