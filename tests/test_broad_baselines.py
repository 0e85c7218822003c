"""The VQF and Fusion baselines of tools/broad_eval.py: frame conventions and optional imports."""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))

import broad_eval
from broad_metric import attitude_rmse

BROAD_DIR = Path(__file__).resolve().parents[2] / "shared" / "data" / "broad"
TRIAL = BROAD_DIR / "06_undisturbed_fast_rotation_A.mat"
needs_broad = pytest.mark.skipif(
    not TRIAL.exists(), reason=f"BROAD recording {TRIAL.name} not found in {BROAD_DIR}"
)


def _initial_rest(trial: broad_eval.BroadTrial) -> broad_eval.BroadTrial:
    """The trial's initial rest only, every sample counted by the metric after the first half."""
    stop = trial.rest_end
    scored = np.zeros(stop, dtype=bool)
    scored[stop // 2 :] = True  # give the heading time to converge first
    return dataclasses.replace(
        trial,
        omega_s_rad_s=trial.omega_s_rad_s[:stop],
        f_s_m_s2=trial.f_s_m_s2[:stop],
        mag_s_uT=trial.mag_s_uT[:stop],
        q_ns_true=trial.q_ns_true[:stop],
        movement=scored,
    )


@needs_broad
@pytest.mark.parametrize(
    ("package", "estimate"),
    [("vqf", broad_eval.vqf_enu), ("imufusion", broad_eval.imufusion_enu)],
)
def test_convention_matches_truth_on_initial_rest(package: str, estimate) -> None:
    """Scored unrotated, the baseline's sensor → ENU attitude agrees with the truth at rest.

    On this rest VQF is within 1.6° and Fusion within 0.4°; a frame a quarter turn
    off about up (north instead of east as x) gives about 90°, a conjugated
    quaternion (earth → sensor) about 5°.
    """
    pytest.importorskip(package, reason=f"the {package!r} package is not installed")
    rest = _initial_rest(broad_eval.load_trial(TRIAL))
    q = estimate(rest, rest.mag_s_uT)
    assert q.shape == (rest.samples, 4)
    rmse = attitude_rmse(q, rest.q_ns_true, rest.movement)
    assert rmse.total_deg < 3.0, rmse


@pytest.mark.parametrize("method", ["vqf", "imufusion"])
def test_missing_package_fails_that_method_with_a_clear_error(
    monkeypatch: pytest.MonkeyPatch, method: str
) -> None:
    monkeypatch.setitem(sys.modules, method, None)  # makes `import <method>` fail
    n = 10
    trial = broad_eval.BroadTrial(
        name="synthetic",
        rate_hz=100.0,
        omega_s_rad_s=np.zeros((n, 3)),
        f_s_m_s2=np.tile([0.0, 0.0, 9.81], (n, 1)),
        mag_s_uT=np.tile([20.0, 0.0, -40.0], (n, 1)),
        q_ns_true=np.tile([1.0, 0.0, 0.0, 0.0], (n, 1)),
        movement=np.ones(n, dtype=bool),
    )
    with pytest.raises(RuntimeError, match=f"method '{method}' needs the '{method}' package"):
        broad_eval._estimate(method, trial, trial.mag_s_uT, Path("."), None)
