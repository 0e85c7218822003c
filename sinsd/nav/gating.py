"""Loose coupling (article Fig. 6): which sensors the attitude observation may use.

The accelerometer is trusted for attitude only while ``| |f| − g_ref |`` is small
and, beyond the article, while f points along the predicted vertical (no large
linear acceleration); the magnetometer only while ``| |m| − |m₀| |`` and its dip
angle against the predicted vertical are close to their references (no magnetic
disturbance). A sensor rejected continuously for ``recovery_s`` is taken back:
a norm or dip reference is re-learned from the rejected period, so a lasting
change (a new magnetic environment, an accelerometer scale change) cannot shut a
sensor out forever; a deviation from the prediction opens its gate until the
prediction has been pulled back.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sinsd.params import param, validate


@dataclass(frozen=True, slots=True)
class GatingParams:
    """Gate thresholds, SI units."""

    acc_norm_tol_m_s2: float = param(
        0.6, unit="m/s²", gt=0, doc="accelerometer used while | |f| − g | is below this"
    )
    acc_dir_tol_rad: float = param(
        math.radians(20.0),
        unit="rad",
        gt=0,
        doc="and while f is within this angle of the predicted vertical (catches linear "
        "acceleration that leaves |f| ≈ g: centripetal, sideways)",
    )
    mag_norm_tol_uT: float = param(
        4.0, unit="µT", gt=0, doc="magnetometer used while | |m| − |m₀| | is below this"
    )
    mag_dip_tol_rad: float = param(
        math.radians(4.0),
        unit="rad",
        gt=0,
        doc="and while its dip angle is within this of the reference (needs the accelerometer)",
    )
    recovery_s: float = param(
        10.0,
        unit="s",
        gt=0,
        doc="a sensor rejected this long without a break is taken back, its reference re-learned",
    )

    def __post_init__(self) -> None:
        validate(self)


class NormGate:
    """One scalar gate |value − reference| ≤ tol with re-learning after a timeout."""

    __slots__ = (
        "_n",
        "_sum",
        "recoveries",
        "recovery_ns",
        "reference",
        "rejected",
        "since_ns",
        "tol",
    )

    def __init__(self, reference: float, tol: float, recovery_s: float) -> None:
        self.reference = reference
        self.tol = tol
        self.recovery_ns = int(recovery_s * 1e9)
        self.since_ns = -1
        """Start of the current rejection, or −1 while accepting."""
        self.rejected = 0
        self.recoveries = 0
        self._sum = 0.0
        self._n = 0

    def check(self, t_ns: int, value: float) -> tuple[bool, bool]:
        """(accepted, recovered) for one value at time t_ns; NaN is rejected, never learnt."""
        if value != value:
            self.rejected += 1
            return False, False
        if abs(value - self.reference) <= self.tol:
            self.since_ns = -1
            return True, False
        if self.since_ns < 0:
            self.since_ns = t_ns
            self._sum = 0.0
            self._n = 0
        self._sum += value
        self._n += 1
        if t_ns - self.since_ns >= self.recovery_ns:
            self.reference = self._sum / self._n
            self.since_ns = -1
            self.recoveries += 1
            return True, True
        self.rejected += 1
        return False, False


class DeviationGate:
    """A gate on a deviation that should be zero, |value| ≤ tol, that opens after a timeout.

    Rejected without a break for ``recovery_s``, it accepts everything until a value
    passes again: the deviation is measured against a prediction, and a prediction
    that has drifted can only be pulled back by the sensor it is rejecting.
    """

    __slots__ = ("open", "recoveries", "recovery_ns", "rejected", "since_ns", "tol")

    def __init__(self, tol: float, recovery_s: float) -> None:
        self.tol = tol
        self.recovery_ns = int(recovery_s * 1e9)
        self.since_ns = -1
        self.open = False
        self.rejected = 0
        self.recoveries = 0

    def check(self, t_ns: int, value: float) -> tuple[bool, bool]:
        """(accepted, recovered) for one deviation at time t_ns; NaN is always rejected."""
        if value != value:
            self.rejected += 1
            return False, False
        if abs(value) <= self.tol:
            self.since_ns = -1
            self.open = False
            return True, False
        if self.open:
            return True, False
        if self.since_ns < 0:
            self.since_ns = t_ns
        if t_ns - self.since_ns >= self.recovery_ns:
            self.open = True
            self.since_ns = -1
            self.recoveries += 1
            return True, True
        self.rejected += 1
        return False, False


class SensorGating:
    """Accelerometer and magnetometer gates for one navigator."""

    def __init__(
        self, params: GatingParams, g_ref_m_s2: float, mag_norm_ref_uT: float, dip_ref_rad: float
    ) -> None:
        self.params = params
        self.acc = NormGate(g_ref_m_s2, params.acc_norm_tol_m_s2, params.recovery_s)
        self.acc_dir = DeviationGate(params.acc_dir_tol_rad, params.recovery_s)
        self.mag_norm = NormGate(mag_norm_ref_uT, params.mag_norm_tol_uT, params.recovery_s)
        self.mag_dip = NormGate(dip_ref_rad, params.mag_dip_tol_rad, params.recovery_s)

    def check_acc(self, t_ns: int, f_b_m_s2: object, up_b: object) -> tuple[bool, bool]:
        """(accepted, recovered) for a body specific force (3,).

        ``up_b`` is the unit vertical in body axes from the predicted attitude.
        """
        fx, fy, fz = float(f_b_m_s2[0]), float(f_b_m_s2[1]), float(f_b_m_s2[2])
        ux, uy, uz = float(up_b[0]), float(up_b[1]), float(up_b[2])
        n = math.sqrt(fx * fx + fy * fy + fz * fz)
        if n == 0.0:  # a dead accelerometer: no direction, nothing to learn
            self.acc.rejected += 1
            return False, False
        ok, recovered = self.acc.check(t_ns, n)
        c = (fx * ux + fy * uy + fz * uz) / n
        ok_dir, rec_dir = self.acc_dir.check(t_ns, math.acos(max(-1.0, min(1.0, c))))
        return ok and ok_dir, recovered or rec_dir

    def check_mag(self, t_ns: int, m_b_uT: object, up_b: object) -> tuple[bool, bool]:
        """(accepted, recovered) for a calibrated body field.

        ``up_b`` is the vertical in body axes from the *predicted* attitude: a
        measured one (the accelerometer) carries the linear acceleration of exactly
        the motions where the field is needed most.
        """
        mx, my, mz = float(m_b_uT[0]), float(m_b_uT[1]), float(m_b_uT[2])
        m_norm = math.sqrt(mx * mx + my * my + mz * mz)
        if m_norm == 0.0:  # a dead magnetometer
            self.mag_norm.rejected += 1
            return False, False
        ok, recovered = self.mag_norm.check(t_ns, m_norm)
        ok_dip, rec_dip = self.mag_dip.check(t_ns, dip_angle_rad(up_b, m_b_uT))
        return ok and ok_dip, recovered or rec_dip


def dip_angle_rad(up_b: object, m_b_uT: object) -> float:
    """Magnetic dip: the angle of the field below the plane normal to ``up_b``, rad.

    ``up_b`` is any vector pointing up (the specific force at rest, or a unit
    vertical), so dip is positive where the field points down (northern hemisphere).
    """
    fx, fy, fz = float(up_b[0]), float(up_b[1]), float(up_b[2])
    mx, my, mz = float(m_b_uT[0]), float(m_b_uT[1]), float(m_b_uT[2])
    nf = math.sqrt(fx * fx + fy * fy + fz * fz)
    nm = math.sqrt(mx * mx + my * my + mz * mz)
    if nf * nm == 0.0:  # a zero vector (dead sensor) has no dip: NaN fails every gate
        return math.nan
    s = -(fx * mx + fy * my + fz * mz) / (nf * nm)
    return math.asin(max(-1.0, min(1.0, s)))
