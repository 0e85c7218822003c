"""Error-state (multiplicative) Kalman filter: attitude, velocity, position, IMU biases.

Nominal state: ``q_nb``, ``v_n`` (m/s), ``p_n`` (m), gyro bias ``b_g`` (rad/s) and
accelerometer bias ``b_a`` (m/s²), both body axes. Error state (15):
``δx = [δθ_n, δv_n, δp_n, δb_g, δb_a]`` with ``q_true = exp(δθ_n) ⊗ q̂`` (the
attitude error about the nav axes) and ``b_true = b̂ + δb``. With ω̂ = ω_m − b̂_g,
f̂ = f_m − b̂_a and ``u_n`` the rest specific force (gravity reversed)::

    δθ̇ = −C δb_g − C n_g
    δv̇ = −[C f̂]× δθ − C δb_a − C n_a
    δṗ = δv,   δḃ_g = n_bg,   δḃ_a = n_ba

The nominal state is integrated at every IMU sample (quaternion by the exact
exponential of the mean rate over the interval, velocity and position by the
trapezoid); the covariance by ``Φ = I + A·dt`` at each filter step
(``update_period_s``: every sample up to 200 Hz, the means of the samples between
above), where the measurements come, each followed by injection into the nominal
state and a reset of δx:

- gravity: ``f̂ ≈ Cᵀ u_n`` with a noise that grows with the dynamics the filter
  itself sees (its estimate of linear acceleration, low-passed), scaled by the
  disturbance's correlation time over the sample period so the trust put in the
  accelerometer per second does not depend on the IMU rate;
- field heading: the angle between the horizontal projection of ``C m_b`` and the
  reference direction, H = [u_nᵀ/|u_n| 0 …]; a disturbed field (norm and dip against
  a reference learned online, or a heading the filter's own contradicts: χ² tests) is
  not used, a lasting change is re-learned;
- rest (from ``nav.stationary``) confirmed by the zero-velocity innovation's χ² test,
  then zero velocity and zero angular rate as measurements, each worth its step's
  share of the rest's correlation time (the zero velocity growing to that worth over
  ``rest_onset_s``);
- vehicle pseudo-measurements: no vertical velocity (planar), no lateral and vertical
  body velocity (non-holonomic), and a zero-mean speed of known spread (handheld).

Every innovation gets a χ² test at ``gate_probability``; a failed one is not thrown
away but down-weighted (R scaled until it passes), so no sensor is shut out for
long while it still carries information. Only the field is not used when it fails
(its norm, dip or heading disturbed), and then for no longer than ``mag_relearn_s``
of a disturbance consistent with itself. Nothing is allocated per step. The
per-sample integration, the propagation and the updates run in Python floats and
numpy or, where numba is installed, compiled (``nav.kernels``: the same numbers to
rounding; ``kernel``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from statistics import NormalDist

import numpy as np
from numpy.linalg import _umath_linalg as _lapack  # gufuncs that accept out=

from sinsd.conventions import DEG
from sinsd.nav import kernels, quat
from sinsd.nav.kernels import (
    X_A_DRAG,
    X_A_LP,
    X_AN,
    X_BA,
    X_BG,
    X_CF_SUM,
    X_OM,
    X_P,
    X_Q,
    X_V,
)
from sinsd.params import ParamError, param, validate

TH, VEL, POS, BG, BA = (slice(3 * i, 3 * i + 3) for i in range(5))
"""Error-state slots: attitude (nav axes), velocity, position, gyro bias, accel bias."""
N_ERR = 15
_BA_ONLY = (BA,)
_BG_ONLY = (BG,)


def _consider_mask(consider: tuple[slice, ...]) -> np.ndarray:
    """1.0 at the error states in ``consider``, for the compiled update."""
    mask = np.zeros(N_ERR)
    for a in consider:
        mask[a] = 1.0
    return mask


_NO_CONSIDER: tuple[slice, ...] = ()
_MASKS = {id(c): _consider_mask(c) for c in (_NO_CONSIDER, _BA_ONLY, _BG_ONLY)}
"""The consider masks of the filter's own tuples, by identity (slices do not hash)."""


def chi2_quantile(p: float, k: int) -> float:
    """The p-quantile of χ² with k degrees of freedom (Wilson–Hilferty, < 3 % off for k ≥ 1)."""
    z = NormalDist().inv_cdf(p)
    c = 2.0 / (9.0 * k)
    return k * (1.0 - c + z * math.sqrt(c)) ** 3


@dataclass(frozen=True, slots=True)
class EskfParams:
    """Noise model and measurement settings of the error-state filter, SI units.

    Sensor white noise comes from the initial rest (its per-sample variance × the
    sample period: a density, so every rate gets the same filter); the figures here
    are what the rest cannot show.
    """

    gyro_bias_walk_rad_s: float = param(
        2e-5,
        unit="rad/s/√s",
        gt=0,
        doc="gyro bias random walk (drives how fast the bias estimate may move)",
    )
    acc_bias_walk_m_s3: float = param(
        2e-4, unit="m/s²/√s", gt=0, doc="accelerometer bias random walk"
    )
    gyro_bias_sigma_rad_s: float = param(
        0.02 * DEG,
        unit="rad/s",
        gt=0,
        doc="gyro bias uncertainty after the initial rest, beyond its noise-limited mean",
    )
    acc_bias_sigma_m_s2: float = param(
        0.04,
        unit="m/s²",
        gt=0,
        doc="accelerometer turn-on bias 1σ (ADIS16470: ±4 mg over temperature)",
    )
    gravity_m_s2: float | None = param(
        None,
        unit="m/s²",
        gt=0,
        doc="local gravity (9.78–9.83 over the Earth; 9.80665 standard): the initial rest's "
        "|f| minus it is the vertical accelerometer bias; unset: |f| at the initial rest "
        "(that bias then stays in the gravity estimate)",
    )
    update_period_s: float = param(
        0.005,
        unit="s",
        gt=0,
        le=0.1,
        doc="the covariance is propagated and the measurements (gravity, field, rest, "
        "vehicle) are applied at most this often, on the means of the samples between; "
        "the strapdown integrates every sample. At sample periods of this or longer every "
        "sample is a filter step (the default: up to 200 Hz); 0.0005 steps at every "
        "sample up to 2 kHz, at three times the cost there",
    )
    kernel: str = param(
        "auto",
        choices=("auto", "numba", "python"),
        doc="the per-sample strapdown, the covariance propagation and the Kalman updates: "
        "compiled by numba (pip install 'sinsd[fast]'; the same numbers to rounding), or "
        "Python floats and numpy; auto: numba where it is installed and compiles",
    )
    gyro_noise_floor_rad_s_rthz: float = param(
        1e-4,
        unit="rad/s/√Hz",
        gt=0,
        doc="lowest gyro white-noise density assumed (ADIS16470 ARW 0.34 °/√h ≈ 1e-4)",
    )
    acc_noise_floor_m_s2_rthz: float = param(
        1e-3,
        unit="m/s²/√Hz",
        gt=0,
        doc="lowest accelerometer white-noise density assumed (ADIS16470 ≈ 1e-3)",
    )
    imu_internal_rate_hz: float | None = param(
        2000.0,
        unit="Hz",
        gt=0,
        doc="rate of the IMU's internal samples, each output being their mean over its "
        "period (ADIS16470: 2000 Hz, averaged by the decimation filter): the specific "
        "force is then that of the middle of the period, turned to its end by the rate; "
        "unset: outputs are instantaneous",
    )
    gyro_rate_error: float = param(
        0.003,
        unit="1/√Hz",
        ge=0,
        doc="relative angular-rate error the model lacks (scale factor, misalignment, "
        "g-sensitivity): attitude variance grows by (this·|ω|)² per second",
    )
    acc_rate_error: float = param(
        0.1,
        unit="1/√Hz",
        ge=0,
        doc="relative specific-force error the model lacks (scale factor, misalignment): "
        "velocity variance grows by (this·|a|)² per second",
    )
    acc_dyn_floor_m_s2: float = param(
        0.1,
        unit="m/s²",
        ge=0,
        doc="linear acceleration always assumed while moving (what the filter cannot see)",
    )
    acc_dyn_weight: float = param(
        0.03,
        ge=0,
        doc="weight of the measured dynamics (| |f| − g |², per axis) in the gravity "
        "measurement's noise (3 would take the vertical part for all three axes; BROAD "
        "chose 0.03, the rest of the dynamics being in the floor and the χ² test)",
    )
    acc_excess_weight: float = param(
        0.0,
        ge=0,
        doc="weight of the unexplained horizontal acceleration (the low-passed "
        "acceleration's excess over what tilt, bias and noise make of it) in the "
        "gravity measurement's noise: 1 for a vehicle, whose brakings and turns last; 0 "
        "where a tilt error beyond its variance is likelier than a lasting acceleration "
        "(a hand-held turn: it would blind the gravity to its own error)",
    )
    acc_excess_max_s: float = param(
        5.0,
        unit="s",
        gt=0,
        doc="the longest a vehicle's horizontal acceleration lasts: an excess that goes on "
        "fades out over this, so a tilt error cannot keep the gravity away from itself",
    )
    acc_dyn_tau_s: float = param(
        1.0,
        unit="s",
        gt=0,
        doc="correlation time of linear acceleration: sets how much a gravity "
        "measurement is worth per second, and the low-pass of the estimated dynamics",
    )
    mag_heading_sigma_rad: float = param(
        4.0 * DEG,
        unit="rad",
        gt=0,
        doc="heading error of a calibrated, undisturbed field (calibration, inhomogeneity)",
    )
    mag_tau_s: float = param(
        1.0, unit="s", gt=0, doc="correlation time of the field's heading error"
    )
    mag_norm_sigma: float = param(
        0.03, gt=0, doc="relative spread of |m| about its reference when undisturbed"
    )
    mag_dip_sigma_rad: float = param(
        2.0 * DEG, unit="rad", gt=0, doc="spread of the dip angle about its reference"
    )
    mag_ref_tau_s: float = param(
        30.0, unit="s", gt=0, doc="time constant of the field reference (norm, dip) learning"
    )
    mag_relearn_s: float = param(
        20.0,
        unit="s",
        gt=0,
        doc="a disturbed field that stays consistent with itself this long becomes the "
        "new reference (norm and dip), or is believed over the gyro (its heading)",
    )
    mag_tilt: bool = param(
        True,
        doc="the field's heading residual may correct the tilt about north (by the slope "
        "of the field, tan dip); off: heading only, its tilt sensitivity taken as noise. "
        "On won on BROAD's handheld trials (1.84° against 2.20°); off keeps a magnetic "
        "disturbance small enough to pass the norm and dip test from tilting a vehicle "
        "whose velocity then runs away (simulated chairs)",
    )
    zupt_sigma_m_s: float = param(
        0.005, unit="m/s", gt=0, doc="velocity at a rest (sway, vibration), 1σ"
    )
    zaru_sigma_rad_s: float = param(
        0.1 * DEG, unit="rad/s", gt=0, doc="angular rate at a rest beyond gyro noise, 1σ"
    )
    rest_tau_s: float = param(
        0.02,
        unit="s",
        gt=0,
        doc="correlation time of the velocity and angular rate left at a rest (sway, "
        "vibration): sets what a zero velocity or zero rate is worth per second, the same "
        "at every filter rate (0.02 against 0.005 and 0.05 on the development seeds, "
        "chosen in every leave-one-out fold)",
    )
    planar: bool = param(False, doc="pseudo-measurement: no vertical velocity")
    nonholonomic: bool = param(
        False, doc="pseudo-measurement: no lateral and vertical body velocity (wheels)"
    )
    constraint_sigma_m_s: float = param(
        0.02,
        unit="m/s",
        gt=0,
        doc="spread of the velocity the planar and non-holonomic constraints say is zero",
    )
    constraint_tau_s: float = param(
        0.5, unit="s", gt=0, doc="correlation time of that velocity (bumps, body roll)"
    )
    rest_sway_max_rad: float = param(
        0.0,
        unit="rad",
        ge=0,
        doc="a zero velocity may begin while the gyro shows rotation if the body has "
        "turned no more than this over the stationary detector's window (a vehicle that "
        "sways where it stands; a turn goes beyond it); 0: it begins with a quiet gyro. "
        "Either way it goes on through rotation (a turn about the sensor)",
    )
    rest_sway_max_hz: float | None = param(
        None,
        unit="Hz",
        gt=0,
        doc="a rolling wheel or a running motor vibrates faster than this, a sway slower "
        "(an octave below keeps 0.4 % of its mean square): a rotating zero velocity begins "
        "only while the mean square of the gyro's rate through a fourth-order Butterworth "
        "high pass at this frequency (at most 0.4 × the IMU rate) is the alignment's "
        "through the same filter, within three standard errors, and not within two "
        "periods and a detector window after a gap; unset: the rate's frequency is not "
        "looked at",
    )
    speed_sigma_m_s: float | None = param(
        None,
        unit="m/s",
        gt=0,
        doc="zero-mean velocity of this spread (handheld: the device does not travel); "
        "unset: no speed constraint",
    )
    speed_tau_s: float = param(2.0, unit="s", gt=0, doc="correlation time of that velocity")
    gate_probability: float = param(
        0.999,
        gt=0.5,
        le=0.999999,
        doc="χ² innovation test: an innovation less likely than this is down-weighted",
    )
    rest_glide_max_s: float = param(
        5.0,
        unit="s",
        gt=0,
        doc="the longest a vehicle rolls with no measurable acceleration or vibration: a "
        "rest proposed this long without a break, the gyro quiet throughout, is taken even "
        "against the filter's velocity, as a reset of the velocity alone (a hand-held "
        "device stops within seconds, a pushed chair within some more; a robot under a "
        "motion controller cruises for minutes)",
    )
    rest_onset_s: float = param(
        0.01,
        unit="s",
        ge=0,
        doc="time a rest's zero velocity takes to grow to its full worth: its information "
        "per second rises as 1/(A + B·e^(−t/this)) on each axis, A the rest's own, B from "
        "the velocity's variance where it was first taken, each filter step taking its "
        "integral (the same per second at every step), so that a rest the detector drops "
        "at once (a glide it passed for an instant) moves the velocity little; 0: full at "
        "once (0.01 against 0, 0.003, 0.005 and 0.02 on the development seeds 0–199, chairs "
        "and wheeled: chosen in 130 of 132 leave-one-seed-out folds)",
    )
    rest_acc_tau_s: float = param(
        0.2,
        unit="s",
        gt=0,
        doc="averaging time of the linear acceleration a proposed rest must show to be zero "
        "(a steady braking or a slope looks like rest to the detector, not to this)",
    )
    rest_acc_max_s: float | None = param(
        None,
        unit="s",
        gt=0,
        doc="the longest the body's linear acceleration lasts with its velocity at zero and "
        "a quiet gyro: a rest the acceleration's level test alone refuses for longer is taken (the "
        "acceleration is then the tilt's error beyond its variance, which the rest's zero "
        "velocity and gravity correct); unset: never (a vehicle may brake steadily for "
        "seconds); hand-held: 0.5 (against 0.25, 1 and unset on the development seeds "
        "0–199: chosen in all 37 leave-one-seed-out folds)",
    )
    rest_probability: float = param(
        0.99,
        gt=0.5,
        le=0.999999,
        doc="χ² test of the zero-velocity hypothesis: a rest the filter's velocity "
        "contradicts at this level is not used",
    )

    def __post_init__(self) -> None:
        validate(self)
        if self.kernel == "numba":
            compiled, why = kernels.compiled()
            if compiled is None:
                raise ParamError(f"EskfParams.kernel: 'numba' cannot run here: {why}")


VEHICLE_KEYS = (
    "mag_tilt",
    "rest_glide_max_s",
    "rest_acc_max_s",
    "rest_sway_max_rad",
    "rest_sway_max_hz",
    "acc_excess_weight",
    "acc_excess_max_s",
    "planar",
    "nonholonomic",
    "constraint_sigma_m_s",
    "constraint_tau_s",
    "speed_sigma_m_s",
    "speed_tau_s",
)
"""The filter's fields that describe the vehicle (the ``[vehicle]`` section)."""

_SWAY_MAX_RAD = 3.0 * DEG
"""How far a vehicle standing on its wheels or casters sways over the detector's window."""

_SWAY_MAX_HZ = 5.0
"""What its wheels' or casters' vibration is faster than, and its sway slower."""

VEHICLE_KINDS: dict[str, dict[str, bool | float]] = {
    "generic": {},
    "handheld": {"speed_sigma_m_s": 0.5, "rest_acc_max_s": 0.5},
    "chair": {
        "planar": True,
        "mag_tilt": False,
        "rest_sway_max_rad": _SWAY_MAX_RAD,
        "rest_sway_max_hz": _SWAY_MAX_HZ,
        "acc_excess_weight": 1.0,
        "rest_glide_max_s": 10.0,
    },
    "wheeled": {
        "planar": True,
        "nonholonomic": True,
        "mag_tilt": False,
        "acc_excess_weight": 1.0,
        "rest_glide_max_s": 600.0,
        "acc_rate_error": 0.01,
        "rest_sway_max_rad": _SWAY_MAX_RAD,
        "rest_sway_max_hz": _SWAY_MAX_HZ,
    },
}
"""What ``[vehicle] kind`` presets over the defaults (keys left unset): ``generic`` no
constraint; ``handheld`` a device that stays within arm's reach (zero-mean velocity, 0.5
m/s; no steady acceleration for more than 0.5 s with the gyro quiet); ``chair`` a pushed
chair on a floor (no vertical velocity; casters turn it any way; it may sway where it
stands, so a rest may begin rotating, but only slowly: its casters' vibration above
``rest_sway_max_hz`` 5 Hz tells a smooth roll from a sway; a gentle push may keep it
rolling for some seconds, ``rest_glide_max_s`` 10 s); ``wheeled`` a robot on wheels
that do not slip sideways (planar and non-holonomic, the IMU near the wheel axle; its
motion controller may hold a speed for minutes, so a long glide is no sign of a stop;
its accelerations are smooth and leave little unmodelled: ``[eskf] acc_rate_error``
0.01, the chip's scale factor and misalignment, where a hand's or a pusher's motion
needs the default 0.1; it sways and rotates its rests as a chair does, within 3° and
slowly, its wheels' or motor's vibration above 5 Hz telling a roll from a sway). Both
vehicles' lasting horizontal accelerations weigh the gravity down; a kind may preset
``[eskf]`` keys too, and a value the file gives wins."""


def _dot(a: np.ndarray, b: np.ndarray) -> float:
    """a · b of two 3-vectors as a float (``a @ b`` allocates a scalar array)."""
    return float(a[0]) * float(b[0]) + float(a[1]) * float(b[1]) + float(a[2]) * float(b[2])


def _skew(v: np.ndarray, out: np.ndarray) -> None:
    """[v]× into a 3×3 view."""
    x, y, z = float(v[0]), float(v[1]), float(v[2])
    out[0, 0] = out[1, 1] = out[2, 2] = 0.0
    out[0, 1], out[0, 2] = -z, y
    out[1, 0], out[1, 2] = z, -x
    out[2, 0], out[2, 1] = -y, x


def _colored(sigma2: float, tau_s: float, dt_s: float) -> float:
    """Per-sample variance equivalent to a disturbance of variance ``sigma2`` correlated
    over ``tau_s``, measured every ``dt_s``: worth the same per second at every rate, and
    never more than one independent sample's worth."""
    return sigma2 * max(2.0 * tau_s / dt_s, 1.0) if dt_s > 0.0 else sigma2


class _Meas:
    """Work buffers of an m-dimensional measurement: H (m×15), y, R and the gain."""

    __slots__ = ("H", "K", "KS", "PHt", "R", "S", "Sinv", "dx", "m", "y", "ySinv")

    def __init__(self, m: int) -> None:
        self.m = m
        self.H = np.zeros((m, N_ERR))
        self.y = np.zeros(m)
        self.R = np.zeros((m, m))
        self.PHt = np.zeros((N_ERR, m))
        self.S = np.zeros((m, m))
        self.Sinv = np.zeros((m, m))
        self.K = np.zeros((N_ERR, m))
        self.KS = np.zeros((N_ERR, N_ERR))
        self.dx = np.zeros(N_ERR)
        self.ySinv = np.zeros(m)

    def diagonal_R(self, r: float) -> None:
        """R = r·I."""
        R = self.R
        R.fill(0.0)
        if self.m == 3:
            R[0, 0] = R[1, 1] = R[2, 2] = r
        else:
            for i in range(self.m):
                R[i, i] = r

    @classmethod
    def selecting(cls, slots: slice) -> _Meas:
        """A 3-dimensional measurement of the state slots ``slots`` (H fixed)."""
        u = cls(3)
        for i in range(3):
            u.H[i, slots.start + i] = 1.0
        return u


@dataclass(slots=True)
class EskfCounters:
    """What the filter's measurements did since start."""

    acc_used: int = 0
    acc_downweighted: int = 0
    mag_used: int = 0
    mag_downweighted: int = 0
    mag_disturbed: int = 0
    mag_relearned: int = 0
    mag_misdirected: int = 0
    """Field samples whose heading the filter's own contradicted (not used)."""
    mag_heading_relearned: int = 0
    """Times a misdirected field held long enough to be believed over the gyro."""
    zupt: int = 0
    rest_refused: int = 0
    """Samples of a proposed rest that the filter's velocity contradicted."""
    rest_accelerating: int = 0
    """Samples of a proposed rest that the filter's linear acceleration contradicted."""
    rest_acc_changed: int = 0
    """Samples of a proposed rest whose acceleration had changed since it began."""
    zupt_rotating: int = 0
    """Zero-velocity updates while the gyro showed rotation (sway, a turn in place)."""
    rest_forced: int = 0
    """Rests taken against the velocity after ``rest_glide_max_s`` of proposal."""
    rest_acc_taken: int = 0
    """Rests taken against the acceleration test after ``rest_acc_max_s`` of it."""


class ErrorStateFilter:
    """The filter of the module docstring; ``initialise`` after the alignment."""

    def __init__(self, params: EskfParams) -> None:
        self.params = params
        p = params
        self.counters = EskfCounters()
        # The nominal state lives in one flat buffer (views below) that the compiled
        # strapdown takes whole; its per-sample sums follow the views in it.
        self._x = np.zeros(kernels.N_X)
        self._c = np.zeros(kernels.N_C)
        self._bind_state()
        self.q_nb[:] = quat.IDENTITY
        # (EskfParams has made sure that kernel = "numba" compiles.)
        self.compiled: kernels.Compiled | None = (
            None if p.kernel == "python" else kernels.compiled()[0]
        )
        """The kernels numba compiled, if ``kernel`` took them."""
        self._kernel = None if self.compiled is None else self.compiled.strapdown
        """The compiled strapdown (the per-sample call, without the attribute hop)."""
        self._kernel_stale = True
        """Whether the attributes the kernel's buffers mirror changed (a filter step)."""
        self._coefficients_stale = True
        """Whether the kernel's coefficients other than ``_excess_P`` changed (initialise)."""
        self._due = False
        self.P = np.zeros((N_ERR, N_ERR))
        self.u_n = np.array([0.0, 0.0, 1.0])
        """Rest specific force in the nav frame (gravity reversed), m/s²."""
        self.up_n = np.array([0.0, 0.0, 1.0])
        self.north_n = np.array([0.0, 1.0, 0.0])
        """Unit horizontal direction of the reference field."""
        self.g = 1.0
        # Coefficients.
        self._gate = {m: chi2_quantile(p.gate_probability, m) for m in (1, 2, 3)}
        self._rest_gate = chi2_quantile(p.rest_probability, 3)
        self._q_gyro = p.gyro_noise_floor_rad_s_rthz**2
        self._q_acc = p.acc_noise_floor_m_s2_rthz**2
        self._q_bg = p.gyro_bias_walk_rad_s**2
        self._q_ba = p.acc_bias_walk_m_s3**2
        self._gyro_err2 = p.gyro_rate_error**2
        self._acc_err2 = p.acc_rate_error**2
        self._f_int_period_s = (
            None if p.imu_internal_rate_hz is None else 1.0 / p.imu_internal_rate_hz
        )
        self._r_acc = 0.0
        self._r_gyro = 0.0
        # A rest's hold (_hold_step): its length (< 0: none), the drag-free low-passed
        # acceleration where it began, at the last step and its integral since; the
        # rotation variance the gyro's rate errors added since it began.
        self._hold_s = -1.0
        self._hold_u0 = self._hold_u_prev = self._hold_int = (0.0, 0.0, 0.0)
        self._hold_rot_var = self._hold_d2 = 0.0
        self._hold_refused = False
        """(_hold_u*, m/s²; _hold_int, m/s; _hold_rot_var, rad²; _hold_d2, the last change
        test's |change|², m²/s⁴; _hold_refused, whether the test has refused in this hold)"""
        # Field reference.
        self.mag_norm_ref = 0.0
        self.mag_dip_ref = 0.0
        self._ref_var = 0.0
        """Variance of the field reference, in units of one sample's spread."""
        self.mag_r_white = 0.0
        self._cand_norm = 0.0
        self._cand_dip = 0.0
        self._cand_s = 0.0
        self._head_cand_y = 0.0
        self._head_cand_s = 0.0
        self._relearn_field = False
        self._t_mag_prev_ns = -1
        self._dyn2 = 0.0
        self._excess_s = 0.0
        """How long the horizontal excess has lasted, s."""
        self._refused_s = 0.0
        self._acc_refused_s = 0.0
        """How long the acceleration test alone has contradicted the proposals without a
        break, gyro quiet (the rests taken against it after rest_acc_max_s included), s."""
        self._onset_s = -1.0
        """How long the present rest has been taken, s (−1: none is)."""
        self._onset_var = (0.0, 0.0, 0.0)
        """The velocity variance (diagonal, nav axes) where it was first taken, m²/s²."""
        self._proposed = False
        """Whether a rest has been proposed since the speed last changed."""
        self._S_proposal_inv = np.zeros((3, 3))
        """(P_v + R)⁻¹ where that first proposal came, s²/m²."""
        self._speed_proposal = 0.0
        """The speed where that first proposal came, m/s."""
        self._tr_proposal = 0.0
        """tr(P_v + R) there, m²/s²."""
        self._proposal_s = 0.0
        """Time since then, s."""
        # Buffers.
        self._Phi = np.eye(N_ERR)
        self._tmp = np.zeros((N_ERR, N_ERR))
        self._C = np.eye(3)
        self._bind_C()
        self._Cf = np.zeros(3)
        self._Cf_last = (0.0, 0.0, 0.0)
        """C f̂ of the last sample integrated, nav axes, m/s²."""
        self._f_m_last = (0.0, 0.0, 0.0)
        """Its measured specific force, turned to the sample's end, body axes, m/s²."""
        self._Cf_sum = [0.0, 0.0, 0.0]
        """∫ C f̂ dt since the last propagation, m/s."""
        self._Cf_mean = np.zeros(3)
        self._dt_sum = 0.0
        """Time integrated since the last propagation, s."""
        self._n_sum = 0
        """Samples integrated since then."""
        self._w_sum = [0.0, 0.0, 0.0]
        """∫ ω_m dt since then (measured rate), rad."""
        self.omega_mean_m_b = np.zeros(3)
        """Mean measured rate over the last filter interval, body axes, rad/s."""
        self._dt_sample = 0.0
        """The last sample's period, s (what the per-sample low-passes run at)."""
        self._w_last = (0.0, 0.0, 0.0)
        self._u_f = (0.0, 0.0, 1.0)
        self._up_f = (0.0, 0.0, 1.0)
        """u_n and up_n as floats, for the per-sample integration."""
        self._excess_P = 0.0
        """What tilt and accelerometer-bias variance make of |a_lp,h|², m²/s⁴."""
        self._excess_P_stale = True
        """Whether P has changed since ``_excess_P`` was taken from it."""
        self._r_acc_step = 0.0
        self._r_gyro_step = 0.0
        self._samples_per_step = 1
        """White-noise variances of the interval means the measurements use."""
        self._p_prev = (0.0, 0.0, 0.0)
        self._f = np.zeros(3)
        """This step's bias-corrected specific force f̂, body axes."""
        self._f_m = np.zeros(3)
        self._h3 = np.zeros(3)
        self._m_n = np.zeros(3)
        self._v_b = np.zeros(3)
        self._sk = np.zeros((3, 3))
        self._m1, self._m2, self._m3 = _Meas(1), _Meas(2), _Meas(3)
        self._zero_v = _Meas.selecting(VEL)
        """Zero velocity (a rest, or the handheld speed spread): H = [0 I 0 0 0]."""
        self._acc_test = _Meas(3)
        """Zero linear acceleration at a rest (a test, never applied)."""
        self._zero_w = _Meas.selecting(BG)
        """Zero angular rate at a rest, the gyro reading its bias: H = [0 0 0 I 0]."""
        self._half = np.full((), 0.5)
        self._k = np.zeros(())
        """A scalar operand (a Python float would become a new 0-d array per call)."""

    def _bind_state(self) -> None:
        x = self._x
        self.q_nb = x[X_Q : X_Q + 4]
        self.v_n = x[X_V : X_V + 3]
        self.p_n = x[X_P : X_P + 3]
        self.b_g = x[X_BG : X_BG + 3]
        self.b_a = x[X_BA : X_BA + 3]
        self.omega_b = x[X_OM : X_OM + 3]
        """Bias-corrected angular rate of the last step, body axes, rad/s."""
        self.a_n = x[X_AN : X_AN + 3]
        """Estimated linear acceleration of the last step, nav axes, m/s²."""
        self._a_lp = x[X_A_LP : X_A_LP + 3]
        """Linear acceleration low-passed over ``rest_acc_tau_s``, nav axes, m/s²."""
        self._a_drag = x[X_A_DRAG : X_A_DRAG + 3]
        """What the corrections since it was last zeroed (a hold's start) added to
        ``_a_lp``, nav axes, m/s²."""

    def _bind_C(self) -> None:
        self._Ct = self._C.T
        self._C_flat = self._C.reshape(-1)
        """C row-major, a view: nine element writes beat quat.to_dcm's."""

    def __setstate__(self, state: dict[str, object]) -> None:
        # A copy (copy.deepcopy) copies views as arrays of their own: bind them again.
        self.__dict__.update(state)
        self._bind_state()
        self._bind_C()

    # -- set-up ------------------------------------------------------------------

    def initialise(
        self,
        q_nb: np.ndarray,
        f_rest_b: np.ndarray,
        up_n: np.ndarray,
        north_n: np.ndarray,
        gyro_bias_b: np.ndarray,
        gyro_var: np.ndarray,
        f_var: np.ndarray,
        dt_s: float,
        n_rest: int,
        mag_norm_uT: float = 0.0,
        mag_dip_rad: float = 0.0,
        mag_var: float = 0.0,
        gyro_bias_var: float = 0.0,
        sway_var_rad2: float = 0.0,
    ) -> None:
        """Start at rest with the alignment's attitude, gravity and noise.

        ``f_rest_b`` is the rest's mean specific force (body axes), ``up_n`` the nav
        frame's unit vertical, ``north_n`` the reference field's unit horizontal;
        ``gyro_var``/``f_var`` are the per-axis variances of the rest samples (period
        ``dt_s``, ``n_rest`` of them); ``mag_var`` the summed per-axis field variance;
        ``gyro_bias_var`` what motion during the rest (sway) adds to the mean rate's
        variance, ``sway_var_rad2`` to the attitude's at its end.
        """
        p = self.params
        self.q_nb[:] = q_nb
        self.up_n[:] = up_n
        f_norm = float(np.linalg.norm(f_rest_b))
        self.g = p.gravity_m_s2 if p.gravity_m_s2 is not None else f_norm
        np.multiply(self.up_n, self.g, out=self.u_n)
        self._u_f = tuple(self.u_n.tolist())
        self._up_f = tuple(self.up_n.tolist())
        self.north_n[:] = north_n
        self._relearn_field = False
        self._clear_sums()
        self._dt_sum = 0.0
        self._n_sum = 0
        self.v_n.fill(0.0)
        self.p_n.fill(0.0)
        self.b_g[:] = gyro_bias_b
        self.b_a.fill(0.0)
        self.a_n.fill(0.0)
        self._a_lp.fill(0.0)
        self._a_drag.fill(0.0)
        self._hold_s = -1.0
        self._excess_P_stale = True
        self._kernel_stale = self._coefficients_stale = True
        self._dyn2 = 0.0
        self._excess_s = 0.0
        self._refused_s = self._acc_refused_s = 0.0
        self._onset_s = -1.0
        self._proposed = False
        # White-noise densities from the rest, floored: σ² per sample × period.
        self._q_gyro = max(float(np.mean(gyro_var)) * dt_s, p.gyro_noise_floor_rad_s_rthz**2)
        self._q_acc = max(float(np.mean(f_var)) * dt_s, p.acc_noise_floor_m_s2_rthz**2)
        self._r_gyro = self._q_gyro / dt_s
        self._samples_per_step = max(1, round(p.update_period_s / dt_s))
        self._r_acc = self._q_acc / dt_s
        P = self.P
        P.fill(0.0)
        # Attitude: tilt loose until the rest's gravity below; heading from the field's
        # calibration error, or unknown without a field.
        head0 = p.mag_heading_sigma_rad if mag_norm_uT > 0 else 1.0
        tilt0 = 5.0 * DEG
        np.multiply.outer(self.up_n, self.up_n, out=P[TH, TH])
        P[TH, TH] *= head0**2 - tilt0**2
        for i in range(3):
            P[i, i] += tilt0**2
            P[6 + i, 6 + i] = 1e-6  # position: zero by definition, 1 mm for conditioning
            P[3 + i, 3 + i] = p.zupt_sigma_m_s**2
            P[9 + i, 9 + i] = (
                p.gyro_bias_sigma_rad_s**2 + self._r_gyro / max(n_rest, 1) + gyro_bias_var
            )
            P[12 + i, 12 + i] = p.acc_bias_sigma_m_s2**2
        self.mag_norm_ref = mag_norm_uT
        self.mag_dip_ref = mag_dip_rad
        self._ref_var = 0.0  # the alignment's mean of many samples
        self.mag_r_white = mag_var / 3.0
        self._cand_s = self._head_cand_s = 0.0
        self._t_mag_prev_ns = -1
        # The rest's mean specific force (noise of a mean) ties tilt to the bias: one
        # gravity update at rest puts the correlation into P that the first motion
        # resolves.
        self._rest_gravity(f_rest_b, self._r_acc / max(n_rest, 1) + self.g * self.g * sway_var_rad2)

    # -- prediction --------------------------------------------------------------

    def predict(self, dt_s: float, omega_m_b: np.ndarray, f_m_b: np.ndarray) -> None:
        """Integrate one IMU sample and propagate the covariance over it."""
        self.integrate(dt_s, omega_m_b, f_m_b)
        self.propagate()

    def integrate(self, dt_s: float, omega_m_b: Sequence[float], f_m_b: Sequence[float]) -> None:
        """Integrate one IMU sample (mean rate and specific force over ``dt_s``, body
        axes, rad/s and m/s²) into the nominal state; the covariance follows at
        :meth:`propagate`."""
        if self._kernel is not None:
            if self._kernel_stale:
                self._push()
            wx, wy, wz = omega_m_b
            fx, fy, fz = f_m_b
            self._due = self._kernel(self._x, self._c, wx, wy, wz, fx, fy, fz, dt_s)
            return
        # Scalar arithmetic: on 3-vectors a numpy call costs more than its flops.
        p = self.params
        if isinstance(omega_m_b, np.ndarray):
            omega_m_b = omega_m_b.tolist()
        if isinstance(f_m_b, np.ndarray):
            f_m_b = f_m_b.tolist()
        wx, wy, wz = omega_m_b
        bx, by, bz = self.b_g.tolist()
        ox, oy, oz = wx - bx, wy - by, wz - bz
        om = self.omega_b
        om[0], om[1], om[2] = ox, oy, oz
        fx, fy, fz = f_m_b
        fip = self._f_int_period_s
        if fip is not None and dt_s > fip:
            # A mean over the period is the specific force of its middle: turned to its
            # end, f − τ ω × f with τ the centroid's lag (at 100 Hz, 0.3° at 1 rad/s).
            tau = 0.5 * (dt_s - fip)
            fx, fy, fz = (
                fx - tau * (oy * fz - oz * fy),
                fy - tau * (oz * fx - ox * fz),
                fz - tau * (ox * fy - oy * fx),
            )
        self._f_m_last = (fx, fy, fz)
        bx, by, bz = self.b_a.tolist()
        fx, fy, fz = fx - bx, fy - by, fz - bz
        # q ← q ⊗ exp(ω dt), renormalised.
        q = self.q_nb
        qn = quat.mul_normalized_scalar(
            q.tolist(), quat.exp_scalar(ox * dt_s, oy * dt_s, oz * dt_s)
        )
        q[0], q[1], q[2], q[3] = qn
        cx, cy, cz = quat.rotate_scalar(qn, fx, fy, fz)
        self._Cf_last = (cx, cy, cz)
        ux, uy, uz = self._u_f
        ax, ay, az = cx - ux, cy - uy, cz - uz
        an = self.a_n
        px, py, pz = an.tolist()
        an[0], an[1], an[2] = ax, ay, az
        # Trapezoid: v += ½(a_prev + a)·dt, p += ½(v_prev + v)·dt.
        h = 0.5 * dt_s
        v = self.v_n
        vx0, vy0, vz0 = v.tolist()
        vx, vy, vz = vx0 + h * (px + ax), vy0 + h * (py + ay), vz0 + h * (pz + az)
        v[0], v[1], v[2] = vx, vy, vz
        pos = self.p_n
        px, py, pz = pos.tolist()
        self._p_prev = (px, py, pz)
        pos[0], pos[1], pos[2] = px + h * (vx0 + vx), py + h * (vy0 + vy), pz + h * (vz0 + vz)
        # Dynamics seen, from what tilt cannot fake: | |f| − g |, the vertical part of
        # the linear acceleration, weighted and low-passed over the disturbance's
        # correlation time.
        lp = min(dt_s / p.acc_dyn_tau_s, 1.0)
        dn = math.sqrt(fx * fx + fy * fy + fz * fz) - self.g
        self._dyn2 += lp * (p.acc_dyn_weight * dn * dn - self._dyn2)
        alpha = min(dt_s / p.rest_acc_tau_s, 1.0)
        al = self._a_lp
        lx, ly, lz = al.tolist()
        lx, ly, lz = lx + alpha * (ax - lx), ly + alpha * (ay - ly), lz + alpha * (az - lz)
        al[0], al[1], al[2] = lx, ly, lz
        # A horizontal acceleration the state cannot explain (a braking, a push, a turn's
        # centripetal part) looks like tilt to the gravity measurement: its excess over
        # what tilt, bias and noise make of the low-passed acceleration joins the
        # dynamics at once and leaves with their correlation time.
        weight = p.acc_excess_weight
        if weight > 0.0:
            if self._excess_P_stale:
                self._excess_P = self._excess_expected_P()
                self._excess_P_stale = False
            ux, uy, uz = self._up_f
            a_up = lx * ux + ly * uy + lz * uz
            excess = (
                lx * lx
                + ly * ly
                + lz * lz
                - a_up * a_up
                - self._excess_P
                - 2.0 * self._r_acc * alpha / (2.0 - alpha)
            )
            # A vehicle's acceleration ends; a tilt error beyond its variance does not:
            # an excess that lasts fades out over acc_excess_max_s, the gravity then
            # corrects what it is.
            self._excess_s = self._excess_s + dt_s if excess > 0.0 else 0.0
            fade = 1.0 - self._excess_s / p.acc_excess_max_s
            excess *= weight * fade
            if excess > self._dyn2:
                self._dyn2 = excess
        # The covariance waits for the filter step (propagate()); what it and the
        # measurements need of the samples in between is their means.
        cs, ws = self._Cf_sum, self._w_sum
        cs[0] += cx * dt_s
        cs[1] += cy * dt_s
        cs[2] += cz * dt_s
        ws[0] += wx * dt_s
        ws[1] += wy * dt_s
        ws[2] += wz * dt_s
        self._w_last = (wx, wy, wz)
        self._dt_sum += dt_s
        self._n_sum += 1
        self._dt_sample = dt_s

    def due(self) -> bool:
        """Whether the sample just integrated ends a filter interval: the samples per
        step follow from ``update_period_s`` and the nominal period, so that timestamp
        jitter never merges two samples when every sample is a step."""
        if self._kernel is not None:
            return self._due
        return self._n_sum >= self._samples_per_step

    def _push(self) -> None:
        """The attributes the kernel reads, into its buffers (after a filter step)."""
        p = self.params
        if self._excess_P_stale and p.acc_excess_weight > 0.0:
            self._excess_P = self._excess_expected_P()
            self._excess_P_stale = False
        cs, ws = self._Cf_sum, self._w_sum
        self._x[X_CF_SUM:] = (
            *cs,
            *ws,
            *self._f_m_last,
            *self._Cf_last,
            *self._p_prev,
            *self._w_last,
            self._dyn2,
            self._excess_s,
            self._dt_sum,
            float(self._n_sum),
            self._dt_sample,
        )
        if not self._coefficients_stale:
            self._c[kernels.C_EXCESS_P] = self._excess_P
            self._kernel_stale = False
            return
        fip = self._f_int_period_s
        self._c[:] = (
            self.g,
            p.acc_dyn_tau_s,
            p.acc_dyn_weight,
            p.rest_acc_tau_s,
            p.acc_excess_weight,
            p.acc_excess_max_s,
            self._r_acc,
            -1.0 if fip is None else fip,
            *self._u_f,
            *self._up_f,
            self._excess_P,
            float(self._samples_per_step),
        )
        self._coefficients_stale = False
        self._kernel_stale = False

    def pending(self) -> tuple[float, int]:
        """Time, s, and samples integrated since the last propagation."""
        self._sync()
        return self._dt_sum, self._n_sum

    def _sync(self) -> None:
        """The attributes the kernel's buffers mirror, brought up to date."""
        if self._kernel is not None and not self._kernel_stale:
            self._pull()

    def _pull(self) -> None:
        """The kernel's per-sample sums and last-sample values, into the attributes."""
        v = self._x[X_CF_SUM:].tolist()
        self._Cf_sum, self._w_sum = v[0:3], v[3:6]
        self._f_m_last, self._Cf_last = tuple(v[6:9]), tuple(v[9:12])
        self._p_prev, self._w_last = tuple(v[12:15]), tuple(v[15:18])
        self._dyn2, self._excess_s, self._dt_sum, n, self._dt_sample = v[18:23]
        self._n_sum = round(n)

    def propagate(self) -> float:
        """Propagate the covariance over the samples integrated since the last call (with
        their mean C f̂); returns that interval, s, for the measurements that follow."""
        if self._kernel is not None:
            # The buffers are ahead of the attributes until the filter step begins.
            self._sync()
            self._kernel_stale = True
            self._due = False
        T, n = self._dt_sum, self._n_sum
        if T <= 0.0:
            return 0.0
        quat.dcm_into_flat(*self.q_nb.tolist(), self._C_flat)
        self._Cf[:] = self._Cf_last
        self._f_m[:] = self._f_m_last
        self._excess_P_stale = True
        if n == 1:  # one sample: its own values, exactly
            self._propagate(T, self._Cf)
            self.omega_mean_m_b[:] = self._w_last
            self._r_acc_step, self._r_gyro_step = self._r_acc, self._r_gyro
        else:
            k = 1.0 / T
            cs, ws = self._Cf_sum, self._w_sum
            cm = self._Cf_mean
            cm[0], cm[1], cm[2] = cs[0] * k, cs[1] * k, cs[2] * k
            wm = self.omega_mean_m_b
            wm[0], wm[1], wm[2] = ws[0] * k, ws[1] * k, ws[2] * k
            self._propagate(T, cm)
            # The measurements take the interval's mean specific force, turned to its end
            # attitude, and the white noise of a mean of n samples.
            np.matmul(self._Ct, cm, out=self._h3)
            np.add(self._h3, self.b_a, out=self._f_m)
            self._r_acc_step, self._r_gyro_step = self._r_acc / n, self._r_gyro / n
        self._clear_sums()
        return T

    def _clear_sums(self) -> None:
        cs, ws = self._Cf_sum, self._w_sum
        cs[0] = cs[1] = cs[2] = ws[0] = ws[1] = ws[2] = 0.0
        self._dt_sum = 0.0
        self._n_sum = 0

    def _excess_expected_P(self) -> float:
        """What tilt and accelerometer-bias variance make of the low-passed horizontal
        acceleration's |a_lp,h|², m²/s⁴ (its white-noise part aside)."""
        up, P = self.up_n, self.P
        th_up = ba_up = 0.0
        tr_th = tr_ba = 0.0
        for i in range(3):
            tr_th += float(P[i, i])
            tr_ba += float(P[12 + i, 12 + i])
            for j in range(3):
                w = float(up[i]) * float(up[j])
                th_up += w * float(P[i, j])
                ba_up += w * float(P[12 + i, 12 + j])
        return self.g * self.g * (tr_th - th_up) + (tr_ba - ba_up)

    def _propagate(self, dt_s: float, Cf: np.ndarray) -> None:
        w2 = _dot(self.omega_b, self.omega_b)
        a2 = _dot(self.a_n, self.a_n)
        qg = (self._q_gyro + self._gyro_err2 * w2) * dt_s
        qa = (self._q_acc + self._acc_err2 * a2) * dt_s
        qbg, qba = self._q_bg * dt_s, self._q_ba * dt_s
        if self.compiled is not None:
            self.compiled.propagate(
                self.P, self._Phi, self._tmp, self._C, Cf, dt_s, qg, qa, qbg, qba
            )
            return
        Phi, C = self._Phi, self._C
        k = self._k
        k[()] = -dt_s
        np.multiply(C, k, out=Phi[TH, BG])
        np.multiply(C, k, out=Phi[VEL, BA])
        _skew(Cf, self._sk)
        np.multiply(self._sk, k, out=Phi[VEL, TH])
        for i in range(3):
            Phi[6 + i, 3 + i] = dt_s
        # Φ P Φᵀ, symmetrised (the updates since the last step leave rounding).
        np.matmul(Phi, self.P, out=self._tmp)
        np.matmul(self._tmp, Phi.T, out=self.P)
        np.add(self.P, self.P.T, out=self._tmp)
        np.multiply(self._tmp, self._half, out=self.P)
        P = self.P
        for i in range(3):
            P[i, i] += qg
            P[3 + i, 3 + i] += qa
            P[6 + i, 6 + i] += qa * dt_s * dt_s / 3.0
            P[9 + i, 9 + i] += qbg
            P[12 + i, 12 + i] += qba

    # -- measurements ------------------------------------------------------------

    def _update(
        self, u: _Meas, gate: float | None, consider: tuple[slice, ...] = _NO_CONSIDER
    ) -> bool:
        """Kalman update of δx with ``u.H, u.y, u.R``, injected into the nominal state.

        With ``gate``, an innovation beyond its χ² quantile is down-weighted (R scaled up
        until it passes); returns False then. The ``consider`` blocks are consider states
        (Schmidt): their uncertainty widens the innovation but the measurement does not
        move them, and their own covariance is kept."""
        P = self.P
        self._excess_P_stale = True
        if self.compiled is not None:
            mask = _MASKS.get(id(consider))
            if mask is None:
                mask = _consider_mask(consider)
            return self.compiled.update(
                P,
                u.H,
                u.y,
                u.R,
                -1.0 if gate is None else gate,
                mask,
                u.PHt,
                u.S,
                u.Sinv,
                u.K,
                u.dx,
                self._x,
                self._Cf,
                self._C,
            )
        np.matmul(P, u.H.T, out=u.PHt)
        np.matmul(u.H, u.PHt, out=u.S)
        HPH = u.S
        np.add(HPH, u.R, out=u.S)
        _lapack.inv(u.S, out=u.Sinv)
        full = True
        if gate is not None:
            np.matmul(u.y, u.Sinv, out=u.ySinv)
            d2 = self._quad(u)
            if d2 > gate:
                full = False
                # S = HPHᵀ + λR with λ = d²/gate: the innovation at the gate's edge.
                np.subtract(u.S, u.R, out=u.S)
                self._k[()] = d2 / gate
                np.multiply(u.R, self._k, out=u.R)
                np.add(u.S, u.R, out=u.S)
                _lapack.inv(u.S, out=u.Sinv)
        np.matmul(u.PHt, u.Sinv, out=u.K)
        np.matmul(u.K, u.y, out=u.dx)
        # P −= K (PHᵀ)ᵀ, symmetrised. For a consider block (b_a, b_g: gain rows zeroed)
        # the Joseph form reduces to the same except in that block, which stays.
        np.matmul(u.K, u.PHt.T, out=u.KS)
        for a in consider:
            u.dx[a].fill(0.0)
            for b in consider:
                u.KS[a, b].fill(0.0)
        np.subtract(P, u.KS, out=P)  # (symmetrised at the next propagation)
        self._inject(u.dx)
        return full

    @staticmethod
    def _quad(u: _Meas) -> float:
        """yᵀ S⁻¹ y, with u.ySinv = yᵀ S⁻¹ computed."""
        a, b = u.ySinv.tolist(), u.y.tolist()
        if u.m == 3:
            return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
        return sum(x * y for x, y in zip(a, b, strict=True))

    def _inject(self, dx: np.ndarray) -> None:
        (tx, ty, tz, dvx, dvy, dvz, dpx, dpy, dpz, dgx, dgy, dgz, dax, day, daz) = dx.tolist()
        # The low-passed acceleration as the corrected attitude and bias would have
        # made it: C f turns by δθ × C f, and C δb_a leaves it.
        cx, cy, cz = self._Cf.tolist()
        (c00, c01, c02), (c10, c11, c12), (c20, c21, c22) = self._C.tolist()
        dlx = (ty * cz - tz * cy) - (c00 * dax + c01 * day + c02 * daz)
        dly = (tz * cx - tx * cz) - (c10 * dax + c11 * day + c12 * daz)
        dlz = (tx * cy - ty * cx) - (c20 * dax + c21 * day + c22 * daz)
        for a in (self._a_lp, self._a_drag):
            lx, ly, lz = a.tolist()
            a[0], a[1], a[2] = lx + dlx, ly + dly, lz + dlz
        # q ← exp(δθ) ⊗ q, renormalised.
        q = self.q_nb
        q0, q1, q2, q3 = quat.mul_normalized_scalar(quat.exp_scalar(tx, ty, tz), q.tolist())
        q[0], q[1], q[2], q[3] = q0, q1, q2, q3
        quat.dcm_into_flat(q0, q1, q2, q3, self._C_flat)
        for x, d0, d1, d2 in (
            (self.v_n, dvx, dvy, dvz),
            (self.p_n, dpx, dpy, dpz),
            (self.b_g, dgx, dgy, dgz),
            (self.b_a, dax, day, daz),
        ):
            x0, x1, x2 = x.tolist()
            x[0], x[1], x[2] = x0 + d0, x1 + d1, x2 + d2

    def gravity_model(self, u: _Meas) -> None:
        """Gravity: f̂ ≈ Cᵀu_n; H = [Cᵀ[u_n]×, 0, 0, 0, I], y = f_m − b̂_a − Cᵀu_n."""
        np.subtract(self._f_m, self.b_a, out=self._f)
        H = u.H
        H.fill(0.0)
        _skew(self.u_n, self._sk)
        np.matmul(self._Ct, self._sk, out=H[:, TH])
        for i in range(3):
            H[i, 12 + i] = 1.0
        np.matmul(self._Ct, self.u_n, out=self._h3)
        np.subtract(self._f, self._h3, out=u.y)

    def _rest_gravity(self, f_b: np.ndarray, r: float) -> None:
        """The gravity measurement of a mean specific force ``f_b`` with variance ``r``."""
        quat.to_dcm(self.q_nb, out=self._C)
        self._f_m[:] = f_b
        u = self._m3
        self.gravity_model(u)
        u.diagonal_R(r)
        self._update(u, None)

    def update_gravity(self, dt_s: float, at_rest: bool) -> bool:
        """The accelerometer as a measurement of the vertical, its noise from the dynamics.

        Returns False when the innovation was down-weighted."""
        p, u = self.params, self._m3
        self.gravity_model(u)
        dyn2 = self._dyn2 if at_rest else self._dyn2 + p.acc_dyn_floor_m_s2**2
        u.diagonal_R(self._r_acc_step + _colored(dyn2, p.acc_dyn_tau_s, dt_s))
        # While moving, a body-fixed acceleration (centripetal, about a centre away from
        # the sensor) looks exactly like accelerometer bias: only rests teach the bias.
        # (Velocity and position left alone too lost on the development seeds: through
        # the tilt–velocity correlation the level corrects the velocity it tilted.)
        # At a rest the level teaches no gyro bias: a motion that begins gently turns the
        # specific force as a tilt would for the second or so before the detector sees
        # it, and this measurement, tight at a rest, would take that for a gyro bias and
        # tilt the filter at its rate all through the motion that follows (dev seed 161:
        # 0.05 °/s). The rest's zero rate measures the bias directly and its zero
        # velocity through the tilt, loosely (dev seeds 0–199: chairs 15.0 → 7.0 % mean,
        # worst 437 → 60 %; every leave-one-out fold over the vehicles chose it).
        ok = self._update(u, self._gate[3], consider=_BG_ONLY if at_rest else _BA_ONLY)
        self.counters.acc_used += ok
        self.counters.acc_downweighted += not ok
        return ok

    def update_mag(self, t_ns: int, m_b: np.ndarray) -> int:
        """A field sample (body axes, µT, at this step's time) as a heading measurement.

        Returns 1 used, 0 down-weighted, −1 not used (norm, dip or heading disturbed, or
        the first sample)."""
        p, c = self.params, self.counters
        dt_s = (t_ns - self._t_mag_prev_ns) * 1e-9 if self._t_mag_prev_ns >= 0 else 0.0
        self._t_mag_prev_ns = t_ns
        m_n, up = self._m_n, self.up_n
        np.matmul(self._C, m_b, out=m_n)
        norm = math.sqrt(_dot(m_n, m_n))
        m_up = _dot(m_n, up)
        self._k[()] = m_up
        np.multiply(up, self._k, out=self._h3)
        np.subtract(m_n, self._h3, out=self._h3)
        m_h = math.sqrt(_dot(self._h3, self._h3))
        if norm <= 0.0 or m_h <= 1e-9:
            return -1
        dip = math.atan2(-m_up, m_h)
        if self._relearn_field:
            # A new calibration: its field is the reference from here on, and the heading
            # learnt through the old one is only as good as their disagreement.
            self._relearn_field = False
            self._set_reference(norm, dip)
            self._widen_heading(m_n, m_up, m_h)
            return -1
        # Disturbance: norm and dip against the reference, their spreads widened by
        # the tilt uncertainty (it moves the dip) and by the reference's own.
        P = self.P
        np.matmul(P[TH, TH], up, out=self._v_b)
        tilt_var = 0.5 * (float(P[0, 0] + P[1, 1] + P[2, 2]) - _dot(self._v_b, up))
        s_n = p.mag_norm_sigma * self.mag_norm_ref
        s_n2 = s_n * s_n
        s_d2 = p.mag_dip_sigma_rad**2 + tilt_var
        rho = self._ref_var
        d2 = (norm - self.mag_norm_ref) ** 2 / (s_n2 * (1.0 + rho)) + (
            dip - self.mag_dip_ref
        ) ** 2 / (s_d2 + rho * p.mag_dip_sigma_rad**2)
        if d2 > self._gate[2]:
            c.mag_disturbed += 1
            self._candidate(norm, dip, dt_s, s_n2, s_d2)
            return -1
        self._cand_s = 0.0
        if dt_s > 0.0:
            # A scalar Kalman filter on the reference: samples correlated over mag_tau_s
            # are worth one per 2τ; it never learns slower than over mag_ref_tau_s.
            k = max(rho / (rho + max(2.0 * p.mag_tau_s / dt_s, 1.0)), dt_s / p.mag_ref_tau_s)
            k = min(k, 1.0)
            self._ref_var = rho * (1.0 - k)
            self.mag_norm_ref += k * (norm - self.mag_norm_ref)
            self.mag_dip_ref += k * (dip - self.mag_dip_ref)
        if dt_s <= 0.0:
            return -1  # the first sample after the alignment: its period is not known yet
        u = self._m1
        self.heading_model(m_n, m_up, m_h, u)
        tilt_part = 0.0
        if not p.mag_tilt:
            # Heading only: the field's sensitivity to tilt (tan dip per radian about
            # north) goes into its noise instead of moving the tilt.
            h_t = self._v_b
            np.subtract(u.H[0, TH], up, out=h_t)
            np.matmul(P[TH, TH], h_t, out=self._h3)
            tilt_part = _dot(h_t, self._h3)
            u.H[0, TH] = up
        white = self.mag_r_white / (m_h * m_h) + tilt_part
        if not self._heading_consistent(u, white, dt_s, m_n, m_up, m_h):
            c.mag_misdirected += 1
            return -1
        u.R[0, 0] = white + _colored(p.mag_heading_sigma_rad**2, p.mag_tau_s, dt_s)
        ok = self._update(u, self._gate[1])
        c.mag_used += ok
        c.mag_downweighted += not ok
        return 1 if ok else 0

    def _heading_consistent(
        self, u: _Meas, white: float, dt_s: float, m_n: np.ndarray, m_up: float, m_h: float
    ) -> bool:
        """Whether the field's heading innovation ``u.y`` (model in ``u``) lies within its
        spread: the filter's heading variance, the field's white noise (``white``) and
        its undisturbed heading error itself, not the per-sample share of it that the
        update takes (that share, σ²·2τ/dt, would pass a field turned by any angle).

        A field whose norm and dip pass but whose direction the gyro contradicts has a
        disturbance (a magnet, steel nearby) and is not used. One that stays offset by
        the same angle for ``mag_relearn_s`` is believed over the gyro: the heading's
        variance widens to the offset and the field corrects it (a heading learnt in a
        disturbed field, at the alignment, is not kept for ever)."""
        p = self.params
        h = u.H[0, TH]
        np.matmul(self.P[TH, TH], h, out=self._h3)
        spread = _dot(h, self._h3) + white + p.mag_heading_sigma_rad**2
        y = float(u.y[0])
        if y * y <= self._gate[1] * spread:
            self._head_cand_s = 0.0
            return True
        # A misdirected field: is it the same offset as before (within the field's own
        # heading spread), held without a gap in its samples, and for how long?
        d = math.remainder(y - self._head_cand_y, math.tau)
        if (
            self._head_cand_s <= 0.0
            or dt_s > p.mag_tau_s
            or d * d > self._gate[1] * (p.mag_heading_sigma_rad**2 + white)
        ):
            self._head_cand_y, self._head_cand_s = y, 1e-9
            return False
        self._head_cand_y = math.remainder(
            self._head_cand_y + min(dt_s / p.mag_tau_s, 1.0) * d, math.tau
        )
        self._head_cand_s += dt_s
        if self._head_cand_s < p.mag_relearn_s:
            return False
        self._head_cand_s = 0.0
        self.counters.mag_heading_relearned += 1
        self._widen_heading(m_n, m_up, m_h)  # (which models the heading into u again)
        if not p.mag_tilt:
            u.H[0, TH] = self.up_n
        return True

    def _set_reference(self, norm: float, dip: float) -> None:
        """A new field reference (norm µT, dip rad) known to one sample's spread."""
        self.mag_norm_ref, self.mag_dip_ref = norm, dip
        self._ref_var = 1.0
        self._cand_s = self._head_cand_s = 0.0

    def _widen_heading(self, m_n: np.ndarray, m_up: float, m_h: float) -> None:
        """Heading variance (about up) raised to the field's heading innovation squared
        when it is larger: the next field samples then correct the heading in a few
        updates instead of over the filter's settled time constant (15 s to halve 4°)."""
        u = self._m1
        self.heading_model(m_n, m_up, m_h, u)
        y = float(u.y[0])
        up = self.up_n
        np.matmul(self.P[TH, TH], up, out=self._v_b)
        extra = y * y - _dot(self._v_b, up)
        if extra > 0.0:
            np.multiply.outer(up, up, out=self._sk)
            self._k[()] = extra
            np.multiply(self._sk, self._k, out=self._sk)
            self.P[TH, TH] += self._sk
            self._excess_P_stale = True

    def heading_model(self, m_n: np.ndarray, m_up: float, m_h: float, u: _Meas) -> None:
        """Field heading: y the rotation about up taking the horizontal part of m̂_n = C m_b
        (vertical part ``m_up``, horizontal length ``m_h``) onto the reference direction.

        C m_b moves by δθ × m̂_n: the heading with δθ about up and, by the field's slope,
        with δθ about the horizontal field. H is taken at the predicted field (horizontal
        part along the reference): H = [u − (m_up/m_h)·north, 0 …]. Taken at the measured
        one instead, a large residual (a tilt error times the slope, tan dip ≈ 2.5 on
        BROAD) turns H towards east and pulls the tilt about east: BROAD 16 went from
        2.3° to 15°."""
        up, nh = self.up_n, self.north_n
        h = self._h3
        self._k[()] = m_up
        np.multiply(up, self._k, out=h)
        np.subtract(m_n, h, out=h)
        hx, hy, hz = float(h[0]), float(h[1]), float(h[2])
        nx, ny, nz = float(nh[0]), float(nh[1]), float(nh[2])
        cross_up = (
            (hy * nz - hz * ny) * float(up[0])
            + (hz * nx - hx * nz) * float(up[1])
            + (hx * ny - hy * nx) * float(up[2])
        )
        u.H.fill(0.0)
        self._k[()] = -m_up / m_h
        np.multiply(nh, self._k, out=u.H[0, TH])
        u.H[0, TH] += up
        u.y[0] = math.atan2(cross_up, hx * nx + hy * ny + hz * nz)

    def nonholonomic_model(self, u: _Meas) -> None:
        """No body y and z velocity: v_b = Cᵀ(I − [δθ]×)(v̂ + δv); H rows Cᵀ_i [v̂]×, Cᵀ_i."""
        H = u.H
        H.fill(0.0)
        _skew(self.v_n, self._sk)
        np.matmul(self._Ct, self.v_n, out=self._v_b)
        for row, axis in enumerate((1, 2)):
            c_row = self._Ct[axis]
            H[row, VEL] = c_row
            np.matmul(c_row, self._sk, out=H[row, TH])
            u.y[row] = -float(self._v_b[axis])

    def _candidate(self, norm: float, dip: float, dt_s: float, s_n2: float, s_d2: float) -> None:
        """Track a disturbed field; adopt it as the reference once it has held long enough."""
        p = self.params
        if self._cand_s <= 0.0 or dt_s > p.mag_tau_s:
            # (after a gap in the field's samples the disturbance is not known to have held)
            self._cand_norm, self._cand_dip, self._cand_s = norm, dip, 1e-9
            return
        d2 = (norm - self._cand_norm) ** 2 / s_n2 + (dip - self._cand_dip) ** 2 / s_d2
        if d2 > self._gate[2]:
            self._cand_norm, self._cand_dip, self._cand_s = norm, dip, 1e-9
            return
        # The candidate follows the disturbed field over the field's correlation time.
        k = min(dt_s / p.mag_tau_s, 1.0)
        self._cand_norm += k * (norm - self._cand_norm)
        self._cand_dip += k * (dip - self._cand_dip)
        self._cand_s += dt_s
        if self._cand_s >= p.mag_relearn_s:
            self._set_reference(self._cand_norm, self._cand_dip)
            self.counters.mag_relearned += 1

    def update_rest(
        self,
        omega_m_b: np.ndarray,
        dt_s: float,
        rate_quiet: bool = True,
        rate_ms_rad2_s2: float = 0.0,
    ) -> bool:
        """A proposed rest: zero velocity and zero linear acceleration, tested; if they
        hold, zero velocity and (``rate_quiet``: the gyro shows no rotation either) zero
        angular rate as measurements.

        ``rate_ms_rad2_s2``: the detector's mean |ω − b|² over its window, what the rate
        does at this rest beyond the gyro's noise. Three tests may refuse it: the
        velocity, the acceleration's level (:meth:`_accelerating`) and its change since
        the rest began (:meth:`_hold_step`). Returns whether the rest was taken."""
        p, u = self.params, self._zero_v
        np.negative(self.v_n, out=u.y)
        # Tested against one rest velocity's spread; applied at its worth over dt_s.
        sigma2 = p.zupt_sigma_m_s**2
        u.diagonal_R(sigma2)
        # A vehicle does not come to rest without changing its speed: until the filter's
        # speed has left the one of the first proposal by more than was known of the
        # velocity there (or for longer than the vehicle glides), the rest is tested
        # against that knowledge. Against the covariance grown since (tilt, while it
        # glides), a glide would pass once it had gone on long enough, at one of the
        # proposals a bump breaks it into.
        self._proposal_s += dt_s
        if not self._proposed or self._speed_changed():
            self._proposed = True
            np.add(self.P[VEL, VEL], u.R, out=u.S)
            _lapack.inv(u.S, out=self._S_proposal_inv)
            self._tr_proposal = float(u.S[0, 0]) + float(u.S[1, 1]) + float(u.S[2, 2])
            self._proposal_s = 0.0
            self._speed_proposal = math.sqrt(_dot(self.v_n, self.v_n))
        np.matmul(u.y, self._S_proposal_inv, out=u.ySinv)
        changed = self._hold_step(dt_s)  # (the hold follows every step of the rest)
        moving = self._quad(u) > self._rest_gate
        accelerating = not moving and self._accelerating()
        if accelerating and rate_quiet and p.rest_acc_max_s is not None:
            self._acc_refused_s += dt_s
            if self._acc_refused_s >= p.rest_acc_max_s:
                self.counters.rest_acc_taken += 1
                accelerating = False
        else:
            self._acc_refused_s = 0.0
        # (a change is motion, never the tilt's error that rest_acc_max_s lets through)
        changed = changed and not (moving or accelerating)
        if changed and not self._hold_refused:
            self._widen_held_velocity()
        forced = moving or accelerating or changed
        if forced:
            self.counters.rest_refused += moving
            self.counters.rest_accelerating += accelerating
            self.counters.rest_acc_changed += changed
            # Only a gyro as quiet as the accelerometer makes a long glide implausible.
            self._refused_s = self._refused_s + dt_s if rate_quiet else 0.0
            if self._refused_s < p.rest_glide_max_s:
                self._onset_s = -1.0  # (a rest taken after this one begins anew)
                return False
            # Too long to be a glide: the velocity is forgotten (variance widened, its
            # correlations dropped), so the zero resets it and nothing else. Had it been
            # a glide after all, tilt and biases keep what they knew; the rests that follow
            # pass their tests again and correct them as measurements.
            P = self.P
            P[VEL, :] = 0.0
            P[:, VEL] = 0.0
            for i in range(3):
                P[3 + i, 3 + i] = float(self.v_n[i]) ** 2 + p.zupt_sigma_m_s**2
            self.counters.rest_forced += 1
        # Taken, the rest is what is known of the velocity from here on.
        self._proposed = False
        if forced:  # (the velocity reset to one rest's spread: no onset to grow through)
            self._onset_s = -1.0
        elif p.rest_onset_s > 0.0 and dt_s > 0.0:
            self._onset_R(u, dt_s)
        else:
            u.diagonal_R(_colored(sigma2, p.rest_tau_s, dt_s))
        self._refused_s = 0.0
        self._update(u, None)
        self.counters.zupt += 1
        if not rate_quiet:
            self.counters.zupt_rotating += 1
            return True
        w = self._zero_w
        np.subtract(omega_m_b, self.b_g, out=w.y)
        # The gyro's white noise (of this step's mean) plus what the rest adds to it: the
        # detector's rate beyond that noise, and the residual rate; both correlated.
        excess = max(rate_ms_rad2_s2 / 3.0 - self._r_gyro, 0.0)
        w.diagonal_R(
            self._r_gyro_step + _colored(excess + p.zaru_sigma_rad_s**2, p.rest_tau_s, dt_s)
        )
        self._update(w, self._gate[3])
        return True

    def _accelerating(self) -> bool:
        """Whether the low-passed linear acceleration contradicts zero (χ², rest level).

        a_n = C(f − b_a) − u_n ≈ [u_n]× δθ + C δb_a at rest; its white-noise part
        is the accelerometer's, low-passed: r·α/(2 − α) with α = dt/τ."""
        u = self._acc_test
        H = u.H
        H.fill(0.0)
        _skew(self.u_n, H[:, TH])
        H[:, BA] = self._C
        u.y[:] = self._a_lp
        # The low-pass runs at every sample (integrate), not at the filter's steps.
        alpha = min(self._dt_sample / self.params.rest_acc_tau_s, 1.0)
        u.diagonal_R(self._r_acc * alpha / (2.0 - alpha))
        np.matmul(self.P, H.T, out=u.PHt)
        np.matmul(H, u.PHt, out=u.S)
        np.add(u.S, u.R, out=u.S)
        _lapack.inv(u.S, out=u.Sinv)
        np.matmul(u.y, u.Sinv, out=u.ySinv)
        return self._quad(u) > self._rest_gate

    def _hold_step(self, dt_s: float) -> bool:
        """The rest's hold over a filter step of ``dt_s``; whether its linear
        acceleration has changed since the rest began (χ², rest level): a push begun
        gently, a braking not yet over, which the rest's own corrections would
        otherwise take into tilt and bias, hiding it from :meth:`_accelerating`.

        Carried by the gyro alone, a body at rest keeps its specific force. ``u`` is the
        low-passed acceleration with the corrections made since the rest began taken out
        (``_a_drag``); its low pass restarted there (the latest ``rest_acc_tau_s``) is
        compared with the mean of the rest's samples, against their white noise (the two
        share samples) and what the gyro's bias and noise turn gravity by between their
        mean times; the first ``rest_acc_tau_s`` is not tested. A turn moves the frame
        the gyro carries by its rate errors (``gyro_rate_error``): once that is more
        than the low pass's own noise, the hold begins anew."""
        dts = self._dt_sample
        if dts <= 0.0:
            return False
        lx, ly, lz = self._a_lp.tolist()
        tau = self.params.rest_acc_tau_s
        alpha = min(dts / tau, 1.0)
        g2 = self.g * self.g
        if self._hold_s >= 0.0:
            wx, wy, wz = self.omega_b.tolist()
            self._hold_rot_var += self._gyro_err2 * (wx * wx + wy * wy + wz * wz) * dt_s
            if g2 * self._hold_rot_var > self._r_acc * alpha / (2.0 - alpha):
                self._hold_s = -1.0
        if self._hold_s < 0.0:
            self._hold_s = self._hold_rot_var = self._hold_d2 = 0.0
            self._hold_refused = False
            self._hold_u0 = self._hold_u_prev = (lx, ly, lz)
            self._hold_int = (0.0, 0.0, 0.0)
            self._a_drag.fill(0.0)
            return False
        ex, ey, ez = self._a_drag.tolist()
        ux, uy, uz = lx - ex, ly - ey, lz - ez
        px, py, pz = self._hold_u_prev
        ix, iy, iz = self._hold_int
        h = 0.5 * dt_s
        ix, iy, iz = ix + h * (px + ux), iy + h * (py + uy), iz + h * (pz + uz)
        self._hold_int = (ix, iy, iz)
        self._hold_u_prev = (ux, uy, uz)
        t = self._hold_s = self._hold_s + dt_s
        if t < tau:
            return False
        tau_f = dts / alpha  # (the low pass's Δ/α in seconds)
        n = t / dts
        beta = (1.0 - alpha) ** n
        nb = 1.0 - beta
        # Var(fast − mean) per axis for white noise, in one sample's units: the
        # restarted low pass's Σw² = α(1 − β²)/((2 − α)(1 − β)²) less the mean's 1/n.
        w2 = alpha * (1.0 + beta) / ((2.0 - alpha) * nb)
        var = self._r_acc * max(w2 - 1.0 / n, 0.0) + g2 * self._hold_rot_var
        # Mean ages: the low pass's τ − tβ/(1 − β) (continuous), the mean's t/2.
        lag = 0.5 * t - max(tau_f - t * beta / nb, 0.0)
        if lag > 0.0:
            var += g2 * (self._horizontal_bg2() * lag * lag + self._r_gyro * dts * lag)
        if var <= 0.0:
            return False
        x0, y0, z0 = self._hold_u0
        d2 = 0.0
        # The samples' mean from the low pass's: Σ₁ᴺ a = Σ₀ᴺ⁻¹ a_lp + (a_lp,N − a_lp,0)/α,
        # the trapezoid's integral being dts Σ₀ᴺ⁻¹ a_lp + dts (a_lp,N − a_lp,0)/2.
        k_mean = tau_f - 0.5 * dts
        for u, u0, i in ((ux, x0, ix), (uy, y0, iy), (uz, z0, iz)):
            d = (u - beta * u0) / nb - (i + k_mean * (u - u0)) / t
            d2 += d * d
        self._hold_d2 = d2
        return d2 > self._rest_gate * var

    def _widen_held_velocity(self) -> None:
        """At the first refusal of a hold by its change test: the rest may have been a
        motion since the hold began, so its zero velocity is known no better than the
        change seen over the hold's length; the horizontal velocity's variance grows by
        that, squared (m²/s²)."""
        self._hold_refused = True
        w = self._hold_d2 * self._hold_s * self._hold_s
        up = self._up_f
        P = self.P
        for i in range(3):
            for j in range(3):
                P[3 + i, 3 + j] += w * ((1.0 if i == j else 0.0) - up[i] * up[j])

    def _horizontal_bg2(self) -> float:
        """Variance of the gyro bias's error about one horizontal axis, (rad/s)²: tr P_bg
        less its part about up (wᵀ P_bg w, w = Cᵀ up_n), halved."""
        (c00, c01, c02), (c10, c11, c12), (c20, c21, c22) = self._C.tolist()
        ux, uy, uz = self._up_f
        w = (
            c00 * ux + c10 * uy + c20 * uz,
            c01 * ux + c11 * uy + c21 * uz,
            c02 * ux + c12 * uy + c22 * uz,
        )
        Pb = self.P[BG, BG].tolist()
        about_up = sum(w[i] * Pb[i][j] * w[j] for i in range(3) for j in range(3))
        return max(0.5 * (Pb[0][0] + Pb[1][1] + Pb[2][2] - about_up), 0.0)

    def _onset_R(self, u: _Meas, dt_s: float) -> None:
        """R of a taken rest's zero velocity over the step of ``dt_s`` that ends now.

        The rest's information per second grows over ``rest_onset_s`` (τ): on each axis
        it is 1/(A + B e^(−t/τ)), A = 2·rest_tau_s·σ_z² the rest's own, B = 2τ·P_v the
        velocity's variance where the rest was first taken, t the time since. Each step
        gets that rate's integral over itself, so the rest teaches the same per second
        at every filter step."""
        p = self.params
        sigma2 = p.zupt_sigma_m_s**2
        a = 2.0 * p.rest_tau_s * sigma2
        tau = p.rest_onset_s
        if self._onset_s < 0.0:
            P = self.P
            self._onset_s = 0.0
            # (a variance broken by rounding or divergence: none, or bounded)
            self._onset_var = tuple(
                min(v if v >= 0.0 else 0.0, 1e12)
                for v in (float(P[3, 3]), float(P[4, 4]), float(P[5, 5]))
            )
        x = dt_s / tau
        e0 = math.exp(-self._onset_s / tau)
        self._onset_s += dt_s
        R = u.R
        R.fill(0.0)
        for i in range(3):
            # ∫ dt/(A + B e^(−t/τ)) over the step, in forms without cancellation or
            # overflow (a long step: after a gap).
            b_e0 = 2.0 * tau * self._onset_var[i] * e0
            if x < 20.0:
                info = tau / a * math.log1p(a * math.expm1(x) / (a + b_e0))
            else:
                info = tau / a * (x + math.log((a + b_e0 * math.exp(-x)) / (a + b_e0)))
            # (never more than one independent sample's worth, as _colored)
            R[i, i] = max(1.0 / info, sigma2)

    def _speed_changed(self) -> bool:
        """Whether the speed has left the one of the first proposal by more than was known
        of the velocity there (χ² at the rest level, bounded from below by tr S), or that
        was longer ago than the vehicle glides (``rest_glide_max_s``). A turn changes the
        velocity, not the speed, and a stop needs the speed to change."""
        if self._proposal_s > self.params.rest_glide_max_s:
            return True
        d = math.sqrt(_dot(self.v_n, self.v_n)) - self._speed_proposal
        return d * d > self._rest_gate * self._tr_proposal

    def rest_ended(self, dt_s: float) -> None:
        """The detector sees motion: a rest proposal is over."""
        self._refused_s = self._acc_refused_s = 0.0
        self._hold_s = -1.0
        self._onset_s = -1.0
        if self._proposed:
            self._proposal_s += dt_s
            if self._speed_changed():
                self._proposed = False

    def update_constraints(self, dt_s: float) -> None:
        """The vehicle's pseudo-measurements (planar, non-holonomic, speed), if set."""
        p = self.params
        if p.nonholonomic:
            u = self._m2
            self.nonholonomic_model(u)
            u.diagonal_R(_colored(p.constraint_sigma_m_s**2, p.constraint_tau_s, dt_s))
            self._update(u, self._gate[2])
        elif p.planar:
            u = self._m1
            u.H.fill(0.0)
            u.H[0, VEL] = self.up_n
            u.y[0] = -_dot(self.v_n, self.up_n)
            u.R[0, 0] = _colored(p.constraint_sigma_m_s**2, p.constraint_tau_s, dt_s)
            self._update(u, self._gate[1])
        if p.speed_sigma_m_s is not None:
            u = self._zero_v
            np.negative(self.v_n, out=u.y)
            u.diagonal_R(_colored(p.speed_sigma_m_s**2, p.speed_tau_s, dt_s))
            self._update(u, self._gate[3])

    def bridge_gap(self, gap_s: float) -> None:
        """After integrating an input gap too long to integrate: position held where
        it was before the gap, velocity unknown."""
        self.p_n[:] = self._p_prev
        self._hold_s = -1.0  # (the low pass did not run through the gap)
        P = self.P
        self._excess_P_stale = True
        speed2 = _dot(self.v_n, self.v_n)
        for i in range(3):
            P[6 + i, 6 + i] += (speed2 + P[3 + i, 3 + i]) * gap_s * gap_s
            P[3 + i, 3 + i] += speed2
        self.v_n.fill(0.0)
        self.a_n.fill(0.0)

    # -- outputs -----------------------------------------------------------------

    def relearn_field(self) -> None:
        """Take the next field sample's norm and dip as the reference (the magnetometer's
        calibration changed); attitude, velocity and position are kept."""
        self._relearn_field = True

    def sample_noise_var(self) -> tuple[float, float]:
        """Per-sample white-noise variance of rate, (rad/s)², and specific force, (m/s²)²,
        as learnt at the rest that started the filter (0 before it)."""
        return self._r_gyro, self._r_acc

    def attitude_variance_n(self, out: np.ndarray) -> np.ndarray:
        for i in range(3):
            out[i] = self.P[i, i]
        return out

    def velocity_variance_n(self, out: np.ndarray) -> np.ndarray:
        for i in range(3):
            out[i] = self.P[3 + i, 3 + i]
        return out

    def position_variance_n(self, out: np.ndarray) -> np.ndarray:
        for i in range(3):
            out[i] = self.P[6 + i, 6 + i]
        return out
