"""Dead reckoning in the nav frame (DESIGN.md §1.5–1.7): one step after the attitude.

Per IMU sample, in this order:

1. :meth:`DeadReckoning.detect` decides rest from the raw IMU (``nav.stationary``),
   before the attitude, which may use the verdict;
2. :meth:`DeadReckoning.step`, after the attitude: ``a_n = C_nb f_b − a_n0``
   (article eq. 14), the baseline drift removed (``nav.drift``), the acceleration
   rules (``nav.zupt``), integration (``nav.strapdown``), the zero-velocity update
   and the velocity rules; the drift estimate is refreshed at rest; the position
   uncertainty grows.

Position comes from the IMU alone. It drifts without bound unless the vehicle
stops now and then: each rest zeroes the velocity, nothing observes position, and
``p_var_m2`` says how much it may have drifted since the last rest.

Parameters (``DeadReckoningParams``) are frozen and SI; the state lives in the
components; coefficients (windows, gains) are derived inside each component from
its parameters and the sample period. Nothing here allocates an array per step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

from sinsd.nav import strapdown
from sinsd.nav.drift import DriftEstimator, DriftParams
from sinsd.nav.stationary import StationaryDetector, StationaryParams
from sinsd.nav.strapdown import PositionUncertainty, Strapdown, UncertaintyParams
from sinsd.nav.zupt import KinematicRules, RulesParams
from sinsd.params import param, validate
from sinsd.samples import NavFlags

_ZERO3 = (0.0, 0.0, 0.0)
_AT_REST = int(NavFlags.AT_REST)
_VELOCITY_SET = int(NavFlags.ZUPT | NavFlags.DR_TURN | NavFlags.DR_VEL_ZEROED)
_INVALID = int(NavFlags.DR_INVALID)


@dataclass(frozen=True, slots=True)
class DeadReckoningParams:
    """Dead reckoning: integration, rest detection, rules, drift, uncertainty (SI units)."""

    enabled: bool = param(
        True,
        doc="velocity and position from the IMU alone: they drift without bound unless the "
        "vehicle stops now and then",
    )
    integration: str = param(
        "trapezoid",
        choices=strapdown.INTEGRATIONS,
        doc="trapezoid (first-order hold) or zoh (zero-order hold, to compare)",
    )
    rest: StationaryParams = field(default_factory=StationaryParams)
    rules: RulesParams = field(default_factory=RulesParams)
    drift: DriftParams = field(default_factory=DriftParams)
    uncertainty: UncertaintyParams = field(default_factory=UncertaintyParams)
    gyro_only_moving: bool = param(
        False,
        profile=True,
        doc="keep the accelerometer out of the attitude while the vehicle translates: it "
        "measures the vehicle's acceleration then, and each degree of tilt it pulls in is "
        "0.17 m/s² of false acceleration; the tilt is corrected at the next stop",
    )
    gyro_only_max_s: float = param(
        15.0, unit="s", gt=0, doc="longest stretch without the accelerometer"
    )
    rest_tilt: bool = param(
        True,
        profile=True,
        doc="at rest the accelerometer's tilt observation gets its rest noise instead of "
        "attitude.obs_tilt_sigma_deg (which is there for linear acceleration)",
    )

    def __post_init__(self) -> None:
        validate(self)


_RULE_SWITCHES = ("planar", "turns_after_stops", "const_acc", "const_vel", "clip")
_UNCERTAINTY = ("acc_offset_sigma_m_s2", "acc_offset_walk_m_s2_sqrt_s")
PROFILE_KEYS = (*_RULE_SWITCHES, "gyro_only_moving", "rest_tilt", *_UNCERTAINTY)
"""What a profile sets: the vehicle rules, the attitude coupling, the error growth."""

DR_PROFILES: dict[str, dict[str, bool | float]] = {
    "generic": {},
    "chair": {
        **dict.fromkeys(_RULE_SWITCHES, True),
        "const_vel": False,
        "gyro_only_moving": True,
        "rest_tilt": False,
        "acc_offset_sigma_m_s2": 0.003,
        "acc_offset_walk_m_s2_sqrt_s": 0.0015,
    },
}
"""Presets over the parameters' own defaults. ``generic`` (the defaults): rest
detection, ZUPT and drift removal, safe for any vehicle, and the tilt settled at every
rest. ``chair``: the article's rules for a pushed chair or a slow wheeled robot on a
floor (planar, turns only after stops, constant-acceleration limit, clipping), with the
accelerometer kept out of the attitude while it moves; the tilt is then frozen at each
start, and a smooth tilt at rest (``rest_tilt`` off) freezes with less noise than one
that follows each sample. The article's constant-velocity limit stays off: it stops a
vehicle that glides at a steady speed for longer than ``const_vel_s`` (the simulated
chair glides up to 6 s). The error growth is what each profile shows on the simulated
chair with the ADIS16470 (median normalised error about 1.2, as for a true 2-D
Gaussian): with the accelerometer in the attitude while moving, the tilt follows the
vehicle's acceleration and the offset is ten times larger."""


def dead_reckoning_profile(
    profile: str = "generic", *, base: DeadReckoningParams | None = None, **overrides: object
) -> DeadReckoningParams:
    """``base`` (default: the defaults) with the profile's presets, then ``overrides``
    (any of ``PROFILE_KEYS``)."""
    if profile not in DR_PROFILES:
        raise ValueError(f"dead-reckoning profile {profile!r} is not one of {tuple(DR_PROFILES)}")
    unknown = set(overrides) - set(PROFILE_KEYS)
    if unknown:
        raise ValueError(f"unknown dead-reckoning profile keys {sorted(unknown)}")
    on = {**DR_PROFILES[profile], **overrides}
    base = base or DeadReckoningParams()
    return replace(
        base,
        rules=replace(base.rules, **{k: on[k] for k in _RULE_SWITCHES if k in on}),
        uncertainty=replace(base.uncertainty, **{k: on[k] for k in _UNCERTAINTY if k in on}),
        **{k: on[k] for k in ("gyro_only_moving", "rest_tilt") if k in on},
    )


class DeadReckoning:
    """Velocity, position and their uncertainty from attitude and specific force."""

    def __init__(self, params: DeadReckoningParams) -> None:
        self.params = params
        self.rest = StationaryDetector(params.rest)
        self.strapdown = Strapdown(params.integration)
        self.rules = KinematicRules(params.rules)
        self.drift = DriftEstimator(params.drift)
        self.uncertainty = PositionUncertainty(params.uncertainty)
        self.a_raw_n_m_s2 = [0.0, 0.0, 0.0]
        """This step's C_nb f_b − a_n0 (eq. 14), before drift removal and rules, m/s²."""
        self.a_n_m_s2 = [0.0, 0.0, 0.0]
        """This step's acceleration as integrated: drift removed, rules applied, m/s²."""
        self.v_unruled_n_m_s = [0.0, 0.0, 0.0]
        """This step's velocity as integrated, before the velocity rules, m/s."""
        self.at_rest = False
        self._t_rest_ns = 0
        self._gyro_only_max_ns = round(params.gyro_only_max_s * 1e9)
        self._a_n0 = [0.0, 0.0, 0.0]
        self._up_n = [0.0, 0.0, 1.0]
        self._omega_n = [0.0, 0.0, 0.0]
        self._f_rest_b = [0.0, 0.0, 0.0]
        self._a_rest_n = [0.0, 0.0, 0.0]
        self.rests = 0
        """Rest periods begun since ``start``."""
        self.invalid = False
        """Velocity and position unknown since an input gap, until the next rest."""

    def reset(self) -> None:
        """Forget everything, the detector's window included."""
        self.rest.reset()
        self.strapdown.reset()
        self.drift.reset()
        self.uncertainty.reset()
        self.at_rest = False
        self.rests = 0
        self.invalid = False

    def bridge_gap(self, gap_s: float, p_n_m: object, v_n_m_s: object, p_var_m2: object) -> int:
        """An input gap too long to integrate: position frozen over it with its variance
        grown by what the last velocity could have carried it, velocity unknown (zero,
        with its variance) until the next rest re-establishes it. Returns the flag bits."""
        sd, unc = self.strapdown, self.uncertainty
        v = sd.v_n_m_s
        speed2 = v[0] * v[0] + v[1] * v[1] + v[2] * v[2]
        P = unc.P
        # Unknown motion during the gap: the last speed, and the uncertainty it had.
        P[0] += (speed2 + P[3]) * gap_s * gap_s
        P[3] += speed2
        P[1] = P[2] = P[4] = 0.0
        sd.set_velocity_zero()
        self.invalid = True
        pos = sd.p_n_m
        p_n_m[0], p_n_m[1], p_n_m[2] = pos[0], pos[1], pos[2]
        v_n_m_s[0] = v_n_m_s[1] = v_n_m_s[2] = 0.0
        p_var_m2[0] = p_var_m2[1] = p_var_m2[2] = P[0]
        return _INVALID

    def start(
        self,
        t_ns: int,
        a_n0_m_s2: object,
        up_n: object,
        gyro_bias_rad_s: object,
        gyro_var_rad2_s2: float,
        f_var_m2_s4: float,
        dt_s: float,
    ) -> None:
        """Begin at rest at t_ns: the end of the initial alignment, position zero.

        ``a_n0_m_s2`` is the rest specific force in the nav frame, ``up_n`` the unit
        vertical, ``gyro_bias_rad_s`` the gyro bias (body axes), ``gyro_var_rad2_s2``
        and ``f_var_m2_s4`` the summed per-axis variances at rest and ``dt_s`` the
        nominal sample period.
        """
        for i in range(3):
            self._a_n0[i] = float(a_n0_m_s2[i])
            self._up_n[i] = float(up_n[i])
        g = math.sqrt(sum(x * x for x in self._a_n0))
        self.rest.set_reference(gyro_bias_rad_s, g)
        self.rest.set_noise(gyro_var_rad2_s2, f_var_m2_s4)
        self.strapdown.reset()
        self.drift.reset()
        self.rules.set_vertical(self._up_n)
        self.rules.reset(t_ns)
        self.uncertainty.reset()
        # White acceleration noise density² from the rest: σ² per axis and sample × T.
        self.uncertainty.q_acc_m2_s3 = f_var_m2_s4 / 3.0 * dt_s
        # The alignment fed the detector; its verdict on this sample stands.
        self.at_rest = self.rest.at_rest
        self._t_rest_ns = t_ns
        self.rests = 0

    def detect(self, t_ns: int, omega_b_rad_s: object, f_b_m_s2: object) -> bool:
        """The stationary detector on one raw IMU sample (body axes); True at rest."""
        at_rest = self.rest.update(t_ns, omega_b_rad_s, f_b_m_s2)
        if at_rest:
            if not self.at_rest:
                self.rests += 1
            self._t_rest_ns = t_ns
        self.at_rest = at_rest
        return at_rest

    def acc_withheld(self, t_ns: int) -> bool:
        """Whether the attitude should go without the accelerometer at this step."""
        return (
            self.params.gyro_only_moving
            and not self.at_rest
            and not self.rules.turning
            and t_ns - self._t_rest_ns <= self._gyro_only_max_ns
        )

    def step(
        self,
        t_ns: int,
        dt_s: float,
        q_nb: object,
        f_b_m_s2: object,
        omega_b_rad_s: object,
        p_n_m: object,
        v_n_m_s: object,
        p_var_m2: object,
    ) -> int:
        """One step after the attitude; returns the NavFlags bits it set.

        ``q_nb`` is this step's attitude, ``f_b_m_s2`` and ``omega_b_rad_s`` its
        specific force and bias-corrected rate (body axes); position, velocity and the
        position variance (nav axes) are written into ``p_n_m``, ``v_n_m_s`` and
        ``p_var_m2``.
        """
        p = self.params
        at_rest = self.at_rest
        a_raw, a = self.a_raw_n_m_s2, self.a_n_m_s2
        strapdown.project(q_nb, f_b_m_s2, self._a_n0, a_raw)
        a[0], a[1], a[2] = a_raw[0], a_raw[1], a_raw[2]
        if p.drift.enabled:
            self.drift.subtract(a)
        # Rotation rate about the nav vertical: (C_nb ω_b) · u_n.
        w_n, up = self._omega_n, self._up_n
        strapdown.project(q_nb, omega_b_rad_s, _ZERO3, w_n)
        turn_rate = w_n[0] * up[0] + w_n[1] * up[1] + w_n[2] * up[2]
        rules, sd = self.rules, self.strapdown
        bits = rules.acceleration(t_ns, dt_s, at_rest, turn_rate, a)
        sd.integrate(a, dt_s)
        v = sd.v_n_m_s
        vu = self.v_unruled_n_m_s
        vu[0], vu[1], vu[2] = v[0], v[1], v[2]
        bits |= rules.velocity(t_ns, at_rest, sd)
        if p.drift.enabled:
            f_rest = self._f_rest_b
            if at_rest and self.rest.rest_mean_f_b(f_rest):
                # The offset a motion starting now would carry: the rest's gravity,
                # as the accelerometer sees it, through the attitude of this instant.
                a_rest = self._a_rest_n
                strapdown.project(q_nb, f_rest, self._a_n0, a_rest)
                self.drift.set_rest(t_ns, a_rest)
            else:
                self.drift.end_rest()
                if rules.acc_zeroed:
                    self.drift.learn_moving(a_raw, dt_s)
        unc = self.uncertainty
        unc.propagate(dt_s)
        if bits & _VELOCITY_SET:
            unc.velocity_known()
        pos = sd.p_n_m
        p_n_m[0], p_n_m[1], p_n_m[2] = pos[0], pos[1], pos[2]
        v_n_m_s[0], v_n_m_s[1], v_n_m_s[2] = v[0], v[1], v[2]
        var = unc.p_var_m2
        if p.rules.planar:
            # Isotropic in the horizontal plane, nothing along the vertical u.
            p_var_m2[0] = var * (1.0 - up[0] * up[0])
            p_var_m2[1] = var * (1.0 - up[1] * up[1])
            p_var_m2[2] = var * (1.0 - up[2] * up[2])
        else:
            p_var_m2[0] = p_var_m2[1] = p_var_m2[2] = var
        if at_rest:
            bits |= _AT_REST
            self.invalid = False
        if self.invalid:
            bits |= _INVALID
        return bits
