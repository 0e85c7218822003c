"""Dead reckoning on a real recording: BROAD trial 14 (slow translation with breaks).

Skipped when ../shared/data/broad is absent. Only the first two motion bouts and the
first break are run, to keep it to seconds.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))

import dr_broad_eval
import dr_trace
from broad_eval import load_trial

from sinsd.nav.navigator import NavigatorParams
from sinsd.samples import NavFlags

BROAD_DIR = Path(__file__).resolve().parents[2] / "shared" / "data" / "broad"
TRIAL = BROAD_DIR / "14_undisturbed_slow_translation_with_breaks_B.mat"
needs_broad = pytest.mark.skipif(
    not TRIAL.exists(), reason=f"BROAD trial 14 not found in {BROAD_DIR}"
)


@needs_broad
def test_the_first_break_zeroes_the_velocity_and_holds_the_position():
    import scipy.io

    trial = load_trial(TRIAL)
    n = round(90.0 * trial.rate_hz)  # the initial rest, the first bout, the first break
    trace = dr_trace.run_arrays(
        NavigatorParams(filter="article"),
        trial.rate_hz,
        trial.omega_s_rad_s[:n],
        trial.f_s_m_s2[:n],
        trial.mag_s_uT[:n],
    )
    pos = dr_broad_eval.truth_positions(scipy.io.loadmat(TRIAL)["opt_pos"][:n])
    t = trace.t_s - trace.t_s[0]
    assert trace.aligned[t > 31.0].all()
    # Motion capture: still from 73 to 81 s (the IMU settles by 73 s after the bout).
    still = (t > 73.5) & (t < 81.0)
    assert np.ptp(pos[still], axis=0).max() < 0.01
    zupt = trace.has(NavFlags.ZUPT)
    assert zupt[still].mean() > 0.95
    assert np.all(trace.v_n_m_s[still & zupt] == 0.0)
    # While the velocity is held at zero the dead-reckoned position does not move...
    held = trace.p_n_m[still & zupt]
    assert np.ptp(held, axis=0).max() < 0.05
    # ...and it has moved during the bout: IMU-only, with ~25 s of hand motion, by metres.
    e = dr_trace.horizontal_errors(trace, pos)
    assert 1.0 < e.e_h_m[np.flatnonzero(still)[0]] < 200.0
    # Not a rest anywhere in the bout itself.
    bout = (t > 45.0) & (t < 70.0)
    assert trace.has(NavFlags.AT_REST)[bout].mean() < 0.05
