"""Zero-velocity update and the article's kinematic rules, nav frame, SI units.

What the rules know is the vehicle, not the sensor; each is switched on its own
(``RulesParams``). Generic, safe for any vehicle:

- **ZUPT**: while the stationary detector (``nav.stationary``) says rest, the
  acceleration and the velocity are zero.

For a pushed chair or a slow wheeled robot (the article's set, on with
``profile = "chair"``):

- **planar**: no vertical motion; the components of acceleration, velocity and
  position along the nav vertical (``set_vertical``) are removed, so the height
  stays 0 (attitude stays 3-D).
- **turns only after stops**: a rotation about the vertical faster than
  ``turn_rate_rad_s`` that starts within ``turn_onset_s`` of a stop is a turn in
  place; acceleration and velocity stay zero until ``turn_settle_s`` after it.
- **constant acceleration**: a vehicle pushed by hand cannot keep a constant
  acceleration for more than ``const_acc_s`` while moving; an acceleration that
  does (within ``const_acc_tol_m_s2``, low-passed over ``const_acc_lowpass_s``,
  and small, below ``const_acc_max_m_s2``) is a residual offset: it is zeroed,
  and the drift estimator learns from it.
- **constant velocity**: nor can its velocity stay constant (within
  ``const_vel_tol_m_s``) for more than ``const_vel_s``: the vehicle has
  stopped, and the velocity is zeroed. Constancy is judged on the velocity the
  measured acceleration gives (drift removed, before the acceleration rules):
  the constant-acceleration rule makes the integrated velocity constant by
  construction, which says nothing about the vehicle.
- **clipping**: accelerations above ``clip_acc_m_s2`` are noise for this
  vehicle; the acceleration's magnitude is clipped to it.

Per step the navigator calls :meth:`KinematicRules.acceleration` on the
drift-corrected acceleration before integrating it and
:meth:`KinematicRules.velocity` on the integrated velocity after; each returns
the ``NavFlags`` bits of what it did.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sinsd.conventions import DEG
from sinsd.nav.strapdown import Strapdown
from sinsd.params import param, validate
from sinsd.samples import NavFlags

_ZUPT = int(NavFlags.ZUPT)
_RULE = int(NavFlags.DR_RULE)
_CLIPPED = int(NavFlags.DR_CLIPPED) | _RULE
_TURN = int(NavFlags.DR_TURN) | _RULE
_ACC_ZEROED = int(NavFlags.DR_ACC_ZEROED) | _RULE
_VEL_ZEROED = int(NavFlags.DR_VEL_ZEROED) | _RULE


@dataclass(frozen=True, slots=True)
class RulesParams:
    """Switches and thresholds of the zero-velocity update and the kinematic rules."""

    zupt: bool = param(True, doc="zero acceleration and velocity while at rest")
    planar: bool = param(
        False, profile=True, doc="no vertical motion in dead reckoning (attitude stays 3-D)"
    )
    turns_after_stops: bool = param(
        False,
        profile=True,
        doc="a rotation starting at a stop is a turn in place: no translation",
    )
    turn_rate_rad_s: float = param(
        5.0 * DEG, unit="rad/s", gt=0, doc="rotation rate about the vertical that is a turn"
    )
    turn_onset_s: float = param(
        0.5, unit="s", gt=0, doc="a turn in place starts at most this long after a stop"
    )
    turn_settle_s: float = param(
        0.5, unit="s", gt=0, doc="the turn hold lasts this long after the rotation"
    )
    const_acc: bool = param(
        False,
        profile=True,
        doc="acceleration constant longer than const_acc_s while moving is offset: zero it",
    )
    const_acc_s: float = param(0.5, unit="s", gt=0, doc="longest constant acceleration")
    const_acc_tol_m_s2: float = param(
        0.01, unit="m/s²", gt=0, doc="band within which the (low-passed) acceleration is constant"
    )
    const_acc_max_m_s2: float = param(
        0.05, unit="m/s²", gt=0, doc="only an acceleration this small is taken for offset"
    )
    const_acc_lowpass_s: float = param(
        0.1, unit="s", gt=0, doc="time constant of the low-pass the constancy is judged on"
    )
    const_vel: bool = param(
        False,
        profile=True,
        doc="velocity constant longer than const_vel_s means a stop: zero it (off for "
        "vehicles that glide)",
    )
    const_vel_s: float = param(2.0, unit="s", gt=0, doc="longest constant velocity")
    const_vel_tol_m_s: float = param(
        0.01, unit="m/s", gt=0, doc="band within which the velocity is constant"
    )
    clip: bool = param(False, profile=True, doc="clip the acceleration to clip_acc_m_s2")
    clip_acc_m_s2: float = param(1.0, unit="m/s²", gt=0, doc="largest acceleration of the vehicle")

    def __post_init__(self) -> None:
        validate(self)


class KinematicRules:
    """State of the rules for one navigator (see the module docstring)."""

    __slots__ = (
        "_a_meas_prev",
        "_acc_anchor",
        "_acc_lp",
        "_const_acc_ns",
        "_const_vel_ns",
        "_dt_s",
        "_lp_alpha",
        "_onset_ns",
        "_settle_ns",
        "_t_acc_anchor_ns",
        "_t_stop_ns",
        "_t_turn_ns",
        "_t_vel_anchor_ns",
        "_u",
        "_up",
        "_vel_anchor",
        "acc_zeroed",
        "params",
        "turning",
    )

    def __init__(self, params: RulesParams) -> None:
        self.params = params
        # Coefficients: durations in ns; the low-pass gain, for the last T seen.
        self._onset_ns = round(params.turn_onset_s * 1e9)
        self._settle_ns = round(params.turn_settle_s * 1e9)
        self._const_acc_ns = round(params.const_acc_s * 1e9)
        self._const_vel_ns = round(params.const_vel_s * 1e9)
        self._dt_s = -1.0
        self._lp_alpha = 0.0
        self._acc_lp = [0.0, 0.0, 0.0]
        self._acc_anchor = [0.0, 0.0, 0.0]
        self._vel_anchor = [0.0, 0.0, 0.0]
        self._u = [0.0, 0.0, 0.0]
        """Velocity from the measured acceleration (before the acceleration rules), m/s."""
        self._a_meas_prev = [0.0, 0.0, 0.0]
        self._up = [0.0, 0.0, 1.0]
        self.reset(0)

    def set_vertical(self, up_n: object) -> None:
        """The unit vertical of the nav frame (what planar removes)."""
        u = self._up
        u[0], u[1], u[2] = float(up_n[0]), float(up_n[1]), float(up_n[2])

    def _horizontal(self, x: list[float]) -> None:
        u = self._up
        k = x[0] * u[0] + x[1] * u[1] + x[2] * u[2]
        x[0] -= k * u[0]
        x[1] -= k * u[1]
        x[2] -= k * u[2]

    def reset(self, t_ns: int) -> None:
        """Start at rest at t_ns (the end of the initial alignment)."""
        self._t_stop_ns = t_ns
        self._t_turn_ns = t_ns
        self.turning = False
        """A turn in place is being held."""
        self.acc_zeroed = False
        """The constant-acceleration rule zeroed this step's acceleration."""
        self._reset_acc(t_ns)
        self._reset_vel(t_ns)

    def _reset_acc(self, t_ns: int) -> None:
        for i in range(3):
            self._acc_lp[i] = 0.0
            self._acc_anchor[i] = 0.0
        self._t_acc_anchor_ns = t_ns

    def _reset_vel(self, t_ns: int) -> None:
        for i in range(3):
            self._vel_anchor[i] = 0.0
            self._u[i] = 0.0
            self._a_meas_prev[i] = 0.0
        self._t_vel_anchor_ns = t_ns

    def acceleration(
        self, t_ns: int, dt_s: float, at_rest: bool, turn_rate_rad_s: float, a: list[float]
    ) -> int:
        """Apply the rules to the acceleration a (nav frame, m/s², in place); NavFlags bits."""
        p = self.params
        self.acc_zeroed = False
        if p.planar:
            self._horizontal(a)
        if at_rest:
            self._t_stop_ns = t_ns
            self.turning = False
            if p.zupt:
                a[0] = a[1] = a[2] = 0.0
                self._reset_acc(t_ns)
                return 0
        if p.turns_after_stops:
            if abs(turn_rate_rad_s) >= p.turn_rate_rad_s and (
                self.turning or t_ns - self._t_stop_ns <= self._onset_ns
            ):
                self.turning = True
                self._t_turn_ns = t_ns
            if self.turning and t_ns - self._t_turn_ns > self._settle_ns:
                self.turning = False
                self._t_stop_ns = t_ns
            if self.turning:
                a[0] = a[1] = a[2] = 0.0
                self._reset_acc(t_ns)
                return _TURN
        bits = 0
        if p.const_vel:
            u, ap, h = self._u, self._a_meas_prev, 0.5 * dt_s
            for i in range(3):
                u[i] += h * (ap[i] + a[i])
                ap[i] = a[i]
        if p.const_acc and self._constant_acc(t_ns, dt_s, a):
            a[0] = a[1] = a[2] = 0.0
            self.acc_zeroed = True
            bits |= _ACC_ZEROED
        if p.clip:
            n2 = a[0] * a[0] + a[1] * a[1] + a[2] * a[2]
            lim = p.clip_acc_m_s2
            if n2 > lim * lim:
                k = lim / math.sqrt(n2)
                a[0] *= k
                a[1] *= k
                a[2] *= k
                bits |= _CLIPPED
        return bits

    def _constant_acc(self, t_ns: int, dt_s: float, a: list[float]) -> bool:
        p = self.params
        if dt_s != self._dt_s:
            self._lp_alpha = -math.expm1(-dt_s / p.const_acc_lowpass_s)
            self._dt_s = dt_s
        k, lp, anchor = self._lp_alpha, self._acc_lp, self._acc_anchor
        tol = p.const_acc_tol_m_s2
        moved = False
        for i in range(3):
            lp[i] += k * (a[i] - lp[i])
            if abs(lp[i] - anchor[i]) > tol:
                moved = True
        if moved:
            for i in range(3):
                anchor[i] = lp[i]
            self._t_acc_anchor_ns = t_ns
            return False
        if t_ns - self._t_acc_anchor_ns < self._const_acc_ns:
            return False
        m2 = lp[0] * lp[0] + lp[1] * lp[1] + lp[2] * lp[2]
        return m2 <= p.const_acc_max_m_s2 * p.const_acc_max_m_s2

    def velocity(self, t_ns: int, at_rest: bool, strapdown: Strapdown) -> int:
        """Apply the rules to the integrated velocity (in the strapdown state); NavFlags bits."""
        p = self.params
        v = strapdown.v_n_m_s
        if p.planar:
            self._horizontal(v)
            self._horizontal(strapdown.p_n_m)
        if at_rest and p.zupt:
            strapdown.set_velocity_zero()
            self._reset_vel(t_ns)
            return _ZUPT
        if self.turning:
            strapdown.set_velocity_zero()
            self._reset_vel(t_ns)
            return _TURN
        if not p.const_vel:
            return 0
        anchor, tol, u = self._vel_anchor, p.const_vel_tol_m_s, self._u
        if p.planar:
            self._horizontal(u)
        moved = False
        for i in range(3):
            if abs(u[i] - anchor[i]) > tol:
                moved = True
        if moved:
            for i in range(3):
                anchor[i] = u[i]
            self._t_vel_anchor_ns = t_ns
            return 0
        if t_ns - self._t_vel_anchor_ns < self._const_vel_ns:
            return 0
        s2 = v[0] * v[0] + v[1] * v[1] + v[2] * v[2]
        if s2 <= tol * tol:
            return 0
        strapdown.set_velocity_zero()
        self._reset_vel(t_ns)
        self._t_stop_ns = t_ns
        return _VEL_ZEROED
