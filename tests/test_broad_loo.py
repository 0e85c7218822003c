"""Leave-one-trial-out selection (tools/broad_loo.py) on tables whose answers are known by hand.

The selection tests use synthetic scores only. The last tests replay one short prefix
of a BROAD trial and are skipped when ../shared/data/broad is absent.
"""

from __future__ import annotations

import math
import sys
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
    assert run_key(()) == "default"
    assert run_key(ov) == "attitude.obs_tilt_sigma_deg=1.5+gating.acc_dir_tol_deg=15"
    text = config_toml(ov)
    assert text == "[attitude]\nobs_tilt_sigma_deg = 1.5\n[gating]\nacc_dir_tol_deg = 15.0\n"


def test_every_grid_holds_sinsd_s_default_and_every_key_is_valid(tmp_path: Path) -> None:
    import sinsd.config

    defaults = broad_loo.config_defaults(broad_loo.PARAMS)
    for name, p in broad_loo.PARAMS.items():
        assert defaults[name] in p.grid, name
        for v in p.grid:
            cfg = tmp_path / "c.toml"
            cfg.write_text(config_toml(((name, v),)), encoding="utf-8")
            sinsd.config.load(cfg)  # raises ConfigError on an unknown key or bad value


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
        broad_loo.Run(TRIAL, (), samples),
        broad_loo.Run(TRIAL, (("gating.acc_dir_tol_deg", 10.0),), samples),
    ]
    runner.ensure(runs)
    assert runner.failures == {}
    assert (runner.executed, runner.cached) == (2, 0)
    scores = [runner.score(r) for r in runs]
    assert all(0.0 < s < 20.0 for s in scores)
    assert not list(tmp_path.rglob("*.csv"))  # the big CSVs are not kept

    again = broad_loo.Runner(broad_eval.no_mag_correction(), tmp_path, jobs=2, log=lambda s: None)
    again.ensure(runs)
    assert (again.executed, again.cached) == (0, 2)
    assert [again.score(r) for r in runs] == scores

    # Another calibration is another fingerprint: the cache does not answer for it.
    other = broad_eval.MagCorrection(np.array([1.0, 0.0, 0.0]), np.eye(3), "shifted")
    fresh = broad_loo.Runner(other, tmp_path, jobs=1, log=lambda s: None)
    assert broad_loo.load_cached(tmp_path, runs[0], fresh.fingerprint(runs[0])) is None
