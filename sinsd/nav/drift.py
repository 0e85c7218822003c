"""Baseline drift of the projected acceleration (article Fig. 11), nav frame, m/s².

After eq. 14 the nav-frame acceleration still carries a slowly varying offset:
the accelerometer bias seen through a tilt estimate that has not caught up with
it (every turn rotates the body-frame bias in the nav frame), bias drift, and
the tilt error the attitude filter holds when the vehicle sets off. The
estimator follows that offset and it is subtracted before integration.

At rest the body is still, so the mean specific force of the rest (body axes)
is gravity as the accelerometer sees it, bias included; projected with the
attitude of the same instant, ``C_nb f̄_rest − a_n0`` is the offset a motion
starting then would carry, including whatever tilt error the attitude filter
has at that instant (its tilt follows the accelerometer's noise, and its value
when it freezes is what matters), with the accelerometer's own noise averaged
over the whole rest. The estimate in use is one at least ``rest_delay_s`` old:
the detector declares the end of a rest late, and in its last moments the body
has already begun to turn with the motion (a vehicle pitches as it speeds up),
which is not offset. While moving the estimate learns slowly, with
``moving_tau_s``, from the zero-acceleration rule (an acceleration that stays
constant while moving is taken for offset). Its magnitude is limited to
``max_m_s2``: larger is not drift.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sinsd.params import param, validate


@dataclass(frozen=True, slots=True)
class DriftParams:
    """Baseline drift estimator settings, SI units."""

    enabled: bool = param(True, doc="remove the baseline drift of the projected acceleration")
    rest_delay_s: float = param(
        0.5,
        unit="s",
        ge=0,
        doc="age of the rest's drift estimate in use: at least the stationary detector's lag",
    )
    moving_tau_s: float = param(
        10.0, unit="s", gt=0, doc="time constant of learning from the const_acc rule while moving"
    )
    max_m_s2: float = param(0.3, unit="m/s²", gt=0, doc="largest drift estimate")

    def __post_init__(self) -> None:
        validate(self)


class DriftEstimator:
    """Running estimate of the offset of a_n = C_nb f_b − a_n0 (3 floats, m/s²)."""

    __slots__ = (
        "_alpha",
        "_candidate",
        "_delay_ns",
        "_dt_s",
        "_has_candidate",
        "_t_candidate_ns",
        "offset_n_m_s2",
        "params",
    )

    def __init__(self, params: DriftParams) -> None:
        self.params = params
        self.offset_n_m_s2 = [0.0, 0.0, 0.0]
        # Coefficients: the delay in ns; 1 − exp(−T/τ) of learning while moving, for the
        # last T seen.
        self._delay_ns = round(params.rest_delay_s * 1e9)
        self._dt_s = -1.0
        self._alpha = 0.0
        self._candidate = [0.0, 0.0, 0.0]
        self.reset()

    def reset(self) -> None:
        for i in range(3):
            self.offset_n_m_s2[i] = 0.0
        self.end_rest()

    def end_rest(self) -> None:
        """The body moves: the next rest starts its own estimate."""
        self._has_candidate = False
        self._t_candidate_ns = 0

    def set_rest(self, t_ns: int, a_rest_n_m_s2: list[float]) -> None:
        """At rest at t_ns: C_nb f̄_rest − a_n0 with this instant's attitude (m/s²).

        Every ``rest_delay_s`` the value held back that long becomes the offset and
        this one is held back in its place.
        """
        c = self._candidate
        if self._has_candidate:
            if t_ns - self._t_candidate_ns < self._delay_ns:
                return
            self._set(c[0], c[1], c[2])
        c[0], c[1], c[2] = a_rest_n_m_s2[0], a_rest_n_m_s2[1], a_rest_n_m_s2[2]
        self._t_candidate_ns = t_ns
        self._has_candidate = True

    def learn_moving(self, a_raw_n_m_s2: list[float], dt_s: float) -> None:
        """Moving, while the zero-acceleration rule holds: a_n is taken for offset, slowly."""
        if dt_s != self._dt_s:
            self._alpha = -math.expm1(-dt_s / self.params.moving_tau_s)
            self._dt_s = dt_s
        k, d, a = self._alpha, self.offset_n_m_s2, a_raw_n_m_s2
        self._set(d[0] + k * (a[0] - d[0]), d[1] + k * (a[1] - d[1]), d[2] + k * (a[2] - d[2]))

    def _set(self, x: float, y: float, z: float) -> None:
        n = math.sqrt(x * x + y * y + z * z)
        lim = self.params.max_m_s2
        k = lim / n if n > lim else 1.0
        d = self.offset_n_m_s2
        d[0], d[1], d[2] = x * k, y * k, z * k

    def subtract(self, a_n_m_s2: list[float]) -> None:
        """a_n −= offset, in place."""
        d = self.offset_n_m_s2
        a_n_m_s2[0] -= d[0]
        a_n_m_s2[1] -= d[1]
        a_n_m_s2[2] -= d[2]
