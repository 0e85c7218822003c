"""The baseline drift estimator on known offsets."""

import math

import numpy as np
import pytest

from sinsd.nav.drift import DriftEstimator, DriftParams
from sinsd.params import ParamError

DT_NS = 5_000_000


def test_rest_estimate_in_use_is_at_least_the_delay_old():
    est = DriftEstimator(DriftParams(rest_delay_s=0.25))
    offset = [0.03, -0.02, 0.001]
    # A rest whose last 0.2 s already carry the motion's onset (a different value).
    for k in range(200):
        value = offset if k < 160 else [0.5, 0.5, 0.0]
        est.set_rest(k * DT_NS, value)
    assert est.offset_n_m_s2 == pytest.approx(offset)
    est.end_rest()
    # A new rest: the old estimate stays until this one is old enough.
    for k in range(49):
        est.set_rest((300 + k) * DT_NS, [0.0, 0.01, 0.0])
    assert est.offset_n_m_s2 == pytest.approx(offset)
    est.set_rest((300 + 50) * DT_NS, [0.0, 0.01, 0.0])
    assert est.offset_n_m_s2 == pytest.approx([0.0, 0.01, 0.0])


def test_subtracting_the_estimate_removes_a_known_offset():
    est = DriftEstimator(DriftParams(rest_delay_s=0.0))
    offset = [0.04, -0.03, 0.0]
    est.set_rest(0, offset)
    est.set_rest(DT_NS, offset)
    a = [0.04 + 0.2, -0.03, 0.0]  # a real 0.2 m/s² on top of the offset
    est.subtract(a)
    assert a == pytest.approx([0.2, 0.0, 0.0])


def test_learning_while_moving_converges_on_the_offset_with_its_time_constant():
    tau = 2.0
    est = DriftEstimator(DriftParams(moving_tau_s=tau))
    rng = np.random.default_rng(0)
    offset = np.array([0.05, -0.02, 0.01])
    dt = 0.005
    for k in range(1, 2001):  # 10 s = 5 τ of the zero-acceleration rule holding
        est.learn_moving(list(offset + 0.01 * rng.standard_normal(3)), dt)
        if k == 400:  # one τ: 1 − e⁻¹ of the way
            frac = np.array(est.offset_n_m_s2) / offset
            assert np.allclose(frac, 1 - math.exp(-1), atol=0.06)
    assert np.allclose(est.offset_n_m_s2, offset, atol=2e-3)


def test_the_estimate_is_limited():
    est = DriftEstimator(DriftParams(max_m_s2=0.1, rest_delay_s=0.0))
    est.set_rest(0, [0.3, 0.4, 0.0])
    est.set_rest(DT_NS, [0.3, 0.4, 0.0])
    assert est.offset_n_m_s2 == pytest.approx([0.06, 0.08, 0.0])


def test_invalid_parameters_are_refused():
    with pytest.raises(ParamError, match=r"DriftParams\.moving_tau_s: must be > 0"):
        DriftParams(moving_tau_s=0.0)
    with pytest.raises(ParamError, match=r"DriftParams\.rest_delay_s: must be ≥ 0"):
        DriftParams(rest_delay_s=-1.0)
    with pytest.raises(ParamError, match=r"DriftParams\.max_m_s2: must be finite"):
        DriftParams(max_m_s2=math.inf)
