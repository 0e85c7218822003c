"""Per-sample composition: alignment, attitude filter, gating, multi-rate input.

Feed it magnetometer samples with ``push_mag`` and IMU samples with
``step_imu`` (``MagSample``, ``ImuSample``, each with its own ``t_ns``), in time
order per stream: ``sinsd.pipeline`` checks order and gaps. One ``NavSolution``
comes out per IMU sample, overwritten in place.

1. Initial static alignment averages the first rest (at least ``align_min_s``,
   at most ``align_max_s``, ended by the first motion): the mean specific force
   and field fix the nav-frame references ``a_n0, m_n0`` and the initial
   attitude; the mean gyro is the gyro bias; their AC RMS² set the noises.
2. Then, per IMU sample: mounting and bias correction, EKF prediction, gates,
   an observation quaternion from whatever passed (full, tilt-only, or none),
   the EKF update.
3. A magnetometer sample is applied once, at the IMU step its time belongs to
   (the first with ``t_imu ≥ t_mag``), rotated forward by the gyro over its
   age, and dropped when older than ``mag_max_age_s``.

4. Dead reckoning (DESIGN.md §1.5–1.7) comes after the attitude in the same
   step: the stationary detector decides rest from the raw IMU (before the
   attitude, which may use its verdict), then ``a_n = C_nb f_b − a_n0``, the
   baseline drift removed, the kinematic rules, integration, the zero-velocity
   update and the velocity rules; the drift estimator learns at rest. With dead
   reckoning on, the detector also ends the initial alignment at the first
   motion, once it has learned from ``align_min_s`` of rest what quiet means.

Position comes from the IMU alone: it drifts without bound unless the vehicle
stops now and then (each rest zeroes the velocity; nothing observes position),
and ``p_var_m2`` says how much it has drifted since the last rest. With dead
reckoning off, ``v_n_m_s`` and ``p_n_m`` stay zero.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Final

import numpy as np

from sinsd.conventions import NAV_FRAMES
from sinsd.nav import mounting, quat
from sinsd.nav.attitude_ekf import ArticleEkf, ArticleEkfParams
from sinsd.nav.dead_reckoning import DeadReckoning, DeadReckoningParams
from sinsd.nav.eskf import ErrorStateFilter, EskfParams
from sinsd.nav.gating import GatingParams, SensorGating, dip_angle_rad
from sinsd.nav.wahba import GaussNewtonWahba, WahbaParams, solve_svd
from sinsd.params import ParamError, param, validate
from sinsd.samples import ImuSample, MagSample, NavFlags, NavSolution

_EYE3 = np.eye(3)
_EYE3.flags.writeable = False


FILTERS = ("article", "eskf")
"""Estimators by ``[attitude] filter`` name: ``article`` (``nav.attitude_ekf`` for the
attitude, ``nav.dead_reckoning`` for velocity and position) or ``eskf``
(``nav.eskf``: attitude, velocity, position and both IMU biases in one filter)."""


@dataclass(frozen=True, slots=True, eq=False)
class NavigatorParams:
    """Everything the navigator needs, SI units; built by ``sinsd.config``."""

    frame: str = param(
        "enu",
        choices=NAV_FRAMES,
        doc="nav frame: enu (REP-103, north = magnetic north), ned, or initial (the body "
        "frame at the end of the initial rest)",
    )
    filter: str = param(
        "eskf",
        choices=FILTERS,
        doc="estimator: article (the article's attitude EKF, gates and dead-reckoning "
        "rules) or eskf (one error-state filter over attitude, velocity, position and biases)",
    )
    C_bs_imu: np.ndarray = param(
        factory=lambda: _EYE3,
        parse=mounting.parse,
        show=mounting.show,
        doc='IMU chip axes for body x, y, z (FLU): an axis string such as "+X-Y-Z" or a '
        "3×3 matrix C_bs",
    )
    C_bs_mag: np.ndarray = param(
        factory=lambda: _EYE3,
        parse=mounting.parse,
        show=mounting.show,
        doc="magnetometer chip axes for body x, y, z: an axis string or a 3×3 matrix C_bs",
    )
    mag_hard_iron_uT: np.ndarray = param(
        factory=lambda: np.zeros(3),
        unit="µT",
        config=False,
        doc="calibration m_cal = soft_iron · (m_raw − hard_iron), chip axes",
    )
    mag_soft_iron: np.ndarray = param(
        factory=lambda: _EYE3, config=False, doc="calibration soft iron, chip axes"
    )
    align_min_s: float = param(
        1.0, unit="s", gt=0, doc="shortest initial rest accepted for the alignment"
    )
    align_max_s: float = param(
        30.0, unit="s", gt=0, doc="alignment ends after this long at rest; READY=1 follows"
    )
    align_angle_tol_rad: float = param(
        math.radians(1.5),
        unit="rad",
        gt=0,
        doc="the body turned this far about an axis (the integrated gyro off the straight "
        "line a bias would draw) is motion during the alignment; sway at rest (≤ 1° in "
        "the scenario family) stays below it, where its rate (up to 13 °/s) would not",
    )
    align_acc_tol_m_s2: float = param(
        0.5,
        unit="m/s²",
        gt=0,
        doc="specific force, low-passed over align_acc_tau_s, this far from its running "
        "mean is motion during the alignment",
    )
    align_acc_tau_s: float = param(
        0.05,
        unit="s",
        gt=0,
        doc="low-pass of that test: a motor's vibration (20 Hz and up) averages out, a "
        "push or a shock does not",
    )
    mag_max_age_s: float = param(
        0.05, unit="s", gt=0, doc="a field sample older than this at its IMU step is dropped"
    )
    max_gap_s: float = param(
        0.5,
        unit="s",
        gt=0,
        doc="longest IMU input gap integrated as a step (attitude carried by the gyro); "
        "beyond it velocity is unknown and position frozen over the gap until the next rest",
    )
    realign_gap_s: float = param(
        10.0, unit="s", gt=0, doc="an IMU input gap this long restarts the initial alignment"
    )
    ekf: ArticleEkfParams = field(default_factory=ArticleEkfParams)
    eskf: EskfParams = field(default_factory=EskfParams)
    gating: GatingParams = field(default_factory=GatingParams)
    wahba: WahbaParams = field(default_factory=WahbaParams)
    dead_reckoning: DeadReckoningParams = field(default_factory=DeadReckoningParams)

    def __post_init__(self) -> None:
        validate(self)
        if self.align_min_s > self.align_max_s:
            raise ParamError("NavigatorParams.align_min_s: must not exceed align_max_s")


@dataclass(slots=True)
class NavCounters:
    """What the navigator counted since start; part of the daemon's status."""

    imu_steps: int = 0
    mag_applied: int = 0
    mag_stale: int = 0
    """Magnetometer samples dropped for being older than the age limit."""
    mag_superseded: int = 0
    """Magnetometer samples replaced by a newer one before any IMU step used them."""
    mag_ahead: int = 0
    """Of those, the ones stamped after the newest IMU sample while none has been taken
    for longer than ``mag_max_age_s``: the two chips' stamps disagree by more than a
    field period (the field goes unused, flagged MAG_STALE)."""
    acc_rejected: int = 0
    mag_rejected: int = 0
    alignment_restarts: int = 0
    wahba_fallbacks: int = 0
    rests: int = 0
    """Rest periods the stationary detector found after the alignment."""
    gaps_bridged: int = 0
    """Input gaps longer than ``max_gap_s``: velocity and position invalid until a rest."""
    realignments: int = 0
    """Input gaps longer than ``realign_gap_s``: the alignment started over."""
    acc_withheld: int = 0
    """Steps whose attitude went without the accelerometer because the vehicle moved."""
    field_started: int = 0
    """Field samples that came first after an alignment without one (a magnetometer that
    started late or came back): from each, the field is used."""


class _Accumulator:
    """Running sums of a 3-vector for a mean and per-axis variance."""

    __slots__ = ("n", "s", "ss")

    def __init__(self) -> None:
        self.n = 0
        self.s = [0.0, 0.0, 0.0]
        self.ss = [0.0, 0.0, 0.0]

    def add(self, v: np.ndarray) -> None:
        self.n += 1
        for i in range(3):
            x = float(v[i])
            self.s[i] += x
            self.ss[i] += x * x

    def mean(self) -> np.ndarray:
        return np.array(self.s) / self.n

    def var(self) -> np.ndarray:
        m = self.mean()
        return np.maximum(np.array(self.ss) / self.n - m * m, 0.0)


_VIBRATION_Q: Final = (
    1.0 / (2.0 * math.cos(math.pi / 8.0)),
    1.0 / (2.0 * math.cos(3.0 * math.pi / 8.0)),
)
"""Quality factors of the vibration test's two biquads: a fourth-order Butterworth."""

_VIBRATION_Z: Final = 3.0
"""Standard errors of the rest noise's mean square above which the test sees vibration."""

_VIBRATION_PERIOD_SAMPLES: Final = 9
"""Intervals at the start of a rest whose median is the vibration test's sample period."""

_VIBRATION_SETTLE_CYCLES: Final = 2.0
"""Periods of the corner frequency the high pass is given to settle after a start (its
slowest pole decays by e in 0.4 of one)."""


class _Vibration:
    """The gyro's rate above ``hz`` (rad/s): a fourth-order Butterworth high pass (two
    biquads, bilinear with the corner at ``hz`` at the sample period ``dt_s``, at most
    0.4 × the rate), its mean square averaged over ``window_s`` (first order, the same
    in seconds at every rate). A constant (the bias) does not pass. After a start, a gap
    or a missed sample it starts again: it settles for two periods of ``hz``, then
    averages, and says nothing until a window of samples is in. Its noise is what it
    averaged at a rest (``add_rest``, ``set_noise``), and how much that average spread:
    a slow sway there hardly passes, a motor's vibration does."""

    __slots__ = (
        "_a_w",
        "_age_s",
        "_b0",
        "_b1",
        "_colour",
        "_dt_s",
        "_ms",
        "_noise_ms",
        "_noise_rel_var",
        "_p0",
        "_p1",
        "_rest_kept",
        "_rest_mark",
        "_rest_n",
        "_rest_sum",
        "_rest_sum2",
        "_s",
        "_settle_s",
        "_sum",
        "_weight",
        "_weight2",
        "_window_s",
        "gain",
    )

    def __init__(self, hz: float, window_s: float, dt_s: float) -> None:
        # (A corner near the Nyquist frequency would pass nothing.)
        w = math.tan(math.pi * min(hz * dt_s, 0.4))
        coeffs = []
        for q in _VIBRATION_Q:
            n = 1.0 / (1.0 + w / q + w * w)
            coeffs.append((n, (2.0 * (w * w - 1.0) * n, (1.0 - w / q + w * w) * n)))
        # Per biquad b0 (b1 = −2 b0, b2 = b0) and its poles' a1, a2.
        (self._b0, self._p0), (self._b1, self._p1) = coeffs
        self._s = [0.0] * 24
        """Per axis and biquad: its last two inputs and outputs."""
        self._a_w = 1.0 - math.exp(-dt_s / window_s)
        self._dt_s, self._window_s = dt_s, window_s
        self._settle_s = _VIBRATION_SETTLE_CYCLES / hz
        self.gain = self._noise_gain()
        """What of a white rate noise's variance the high pass keeps."""
        self._noise_ms = -1.0
        """The rest noise's mean square through the high pass, rad²/s² (−1: not set)."""
        self._noise_rel_var = 0.0
        self._colour = 1.0
        """How much more the average spreads at the rest than over white noise (≥ 1)."""
        self._rest_sum = self._rest_sum2 = 0.0
        self._rest_n = 0
        self._rest_mark: tuple[float, float, int] = (0.0, 0.0, 0)
        """The rest's sums (Σms, Σms², n) at the last window's end; ``_rest_kept`` at the
        one before: what ``set_noise`` takes, so that the start of the motion that ends
        a rest is not counted as its noise."""
        self._rest_kept: tuple[float, float, int] = (0.0, 0.0, 0)
        self._sum = self._weight = self._weight2 = 0.0
        """The average's sum, its weight and the sum of its weights' squares (of a sum
        that started at 0)."""
        self._ms = -1.0
        """The mean square, rad²/s² (−1: none yet)."""
        self._age_s = -1.0
        """Seconds since the high pass started (−1: not yet)."""

    def _noise_gain(self) -> float:
        """Σh², from the impulse response."""
        total, x = 0.0, 1.0
        s = [0.0] * 8
        for n in range(1 << 16):
            y = self._axis(x, s, 0)
            x = 0.0
            total += y * y
            if n > 64 and abs(s[6]) + abs(s[7]) < 1e-9 * math.sqrt(total):
                break
        return total

    def _axis(self, x: float, s: list[float], o: int) -> float:
        """One input through both biquads, their state ``s[o : o + 8]``."""
        x1, x2, y1, y2 = s[o], s[o + 1], s[o + 2], s[o + 3]
        a1, a2 = self._p0
        y = self._b0 * (x - 2.0 * x1 + x2) - a1 * y1 - a2 * y2
        s[o], s[o + 1], s[o + 2], s[o + 3] = x, x1, y, y1
        x1, x2, z1, z2 = s[o + 4], s[o + 5], s[o + 6], s[o + 7]
        a1, a2 = self._p1
        z = self._b1 * (y - 2.0 * x1 + x2) - a1 * z1 - a2 * z2
        s[o + 4], s[o + 5], s[o + 6], s[o + 7] = y, x1, z, z1
        return z

    def update(self, omega: tuple[float, float, float], restart: bool) -> None:
        """One gyro sample (rad/s); ``restart``: a gap or a missed sample before it."""
        s = self._s
        if restart or self._age_s < 0.0:
            # As if the rate had been this forever: nothing passes yet.
            for i in range(3):
                o = 8 * i
                s[o : o + 8] = (omega[i], omega[i], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
            self._sum = self._weight = self._weight2 = 0.0
            self._ms, self._age_s = -1.0, 0.0
            return
        x, y, z = (
            self._axis(omega[0], s, 0),
            self._axis(omega[1], s, 8),
            self._axis(omega[2], s, 16),
        )
        self._age_s += self._dt_s
        if self._age_s < self._settle_s:
            return
        a = self._a_w
        self._sum += a * (x * x + y * y + z * z - self._sum)
        self._weight += a * (1.0 - self._weight)
        k = 1.0 - a
        self._weight2 = k * k * self._weight2 + a * a
        self._ms = self._sum / self._weight

    def _averaged(self) -> bool:
        """A window of samples is in the average."""
        return self._age_s >= self._settle_s + self._window_s

    def add_rest(self) -> None:
        """Count the mean square as the rest's (once a window of samples is in)."""
        if self._averaged():
            ms = self._ms
            self._rest_sum += ms
            self._rest_sum2 += ms * ms
            self._rest_n += 1
            if (self._rest_n - self._rest_mark[2]) * self._dt_s >= self._window_s:
                self._rest_kept = self._rest_mark
                self._rest_mark = (self._rest_sum, self._rest_sum2, self._rest_n)

    def set_noise(self, fallback_ms_rad2_s2: float, floor_ms_rad2_s2: float) -> None:
        """The rest noise: the mean of what ``add_rest`` counted up to one to two windows
        before now (if that is nothing, up to the last window's end, else all of it; a
        rest too short to average: what the high pass keeps of white noise of
        ``fallback_ms_rad2_s2``), at least what it keeps of white noise of
        ``floor_ms_rad2_s2`` (rad²/s²)."""
        total, total2, n = self._rest_kept
        if not n:
            total, total2, n = self._rest_mark
        if not n:
            total, total2, n = self._rest_sum, self._rest_sum2, self._rest_n
        mean = total / n if n else self.gain * fallback_ms_rad2_s2
        self._noise_ms = max(mean, self.gain * floor_ms_rad2_s2)
        # Over white noise a sum of 3 squares spreads by √(2/3) of its mean, the average
        # by √(a/(2 − a)) of that. A coloured noise (the chip's own low pass, a
        # resonance) spreads more: by what the average spread at the rest.
        self._colour = 1.0
        if n > 1 and mean > 0.0:
            a = self._a_w
            var = max(total2 / n - mean * mean, 0.0)
            self._colour = max(1.0, var / (mean * mean) / (2.0 / 3.0 * a / (2.0 - a)))
        # The rest's mean of n samples spreads by √(2/3n), as coloured as they are.
        self._noise_rel_var = self._colour * 2.0 / 3.0 / max(n, 1)

    def quiet(self) -> bool:
        """Whether, with a window of samples in the average, the mean square is within
        the rest noise's, ``_VIBRATION_Z`` standard errors above it: of the rest's mean,
        and of this average (by its weights, √(2/3 Σw²)/Σw of its mean over white noise:
        wider just after a start, √(2/3 · a/(2 − a)) once long averaged; both widened by
        the colour the rest showed)."""
        if not self._averaged() or self._noise_ms < 0.0:
            return False
        w = self._weight
        spread = math.sqrt(self._colour * 2.0 / 3.0 * self._weight2 / (w * w) + self._noise_rel_var)
        return self._ms <= self._noise_ms * (1.0 + _VIBRATION_Z * spread)


class Navigator:
    """Strapdown navigator for one IMU and one magnetometer."""

    def __init__(self, params: NavigatorParams) -> None:
        self.params = params
        self.counters = NavCounters()
        self.solution = NavSolution(frame=params.frame)
        self.filter = ArticleEkf(params.ekf)
        self._eskf = params.filter == "eskf"
        # (The article's filter has no use for compiled kernels: numba stays unloaded.)
        self.ins = ErrorStateFilter(
            params.eskf if self._eskf else dataclasses.replace(params.eskf, kernel="python")
        )
        """The error-state filter (``filter = "eskf"``)."""
        self._ins_invalid = False
        self._C_bs_imu = tuple(float(c) for row in params.C_bs_imu for c in row)
        """C_bs of the IMU, row-major (nine floats: scalar products beat a 3×3 matmul)."""
        self._C_bs_mag = np.array(params.C_bs_mag, dtype=float)
        self._hard_iron = np.array(params.mag_hard_iron_uT, dtype=float)
        self._soft_iron = np.array(params.mag_soft_iron, dtype=float)
        # Per-sample buffers.
        self._omega_b = np.zeros(3)
        self._f_b = np.zeros(3)
        self._omega_raw_b = (0.0, 0.0, 0.0)
        self._f_raw_b = (0.0, 0.0, 0.0)
        """This sample's rate and specific force in body axes, as floats."""
        self._m_tmp = np.zeros(3)
        self._m_cal = np.zeros(3)
        self._m_b = np.zeros(3)
        self._q_obs = np.zeros(4)
        self._R_q = np.zeros((4, 4))
        self._v = np.zeros(4)
        self._u_quat = np.zeros(4)
        self._scale = np.zeros(())
        self._q_conj = np.zeros(4)
        self._up_b = np.zeros(3)
        self._gyro_bias = np.zeros(3)
        self._mag_t_ns = 0
        self._mag_taken_t_ns = 0
        """Time of the last field sample an IMU step took (MAG_STALE from it)."""
        self._mag_pending = False
        self._missed = False
        self._age_limit_ns = int(params.mag_max_age_s * 1e9)
        self._realign_gap_ns = round(params.realign_gap_s * 1e9)
        self._t_prev_ns = -1
        self._nominal_dt_s = 0.0
        self._zupt_prev = False
        self._vibration: _Vibration | None = None
        """The gyro's rate above ``rest_sway_max_hz`` against the alignment's rate noise
        (set at its end)."""
        self._vib_t_ns = -1
        """The last sample the vibration test took (the one that ends an alignment is
        navigated after the detector has seen it)."""
        self._relearn_mag_gates = False
        self._filter_flags = NavFlags.ALIGNED
        """What the error-state filter did at its last step (samples between its steps)."""
        """The last step took a zero velocity (a rest may go on while the body rotates)."""
        # The eskf needs the rest detector whether or not the article's dead reckoning is on.
        self._dr = params.dead_reckoning.enabled or self._eskf
        dr_params = params.dead_reckoning
        if self._eskf:
            # Zero velocity is what the filter wants to know: a sway or a turn about the
            # sensor is none of its concern (the gyro test then only withholds the ZARU).
            dr_params = dataclasses.replace(
                dr_params, rest=dataclasses.replace(dr_params.rest, stabilised=True)
            )
        self.dr = DeadReckoning(dr_params)
        """Dead reckoning: velocity, position, rest detection, rules, drift."""
        if self._eskf and self.ins.compiled is not None:
            # The error-state filter's kernels are compiled: its rest detector too.
            self.dr.rest.use_compiled(self.ins.compiled.detect)
        self.gating: SensorGating | None = None
        self.wahba: GaussNewtonWahba | None = None
        self.a_n0: np.ndarray | None = None
        self.m_n0: np.ndarray | None = None
        self.reset()

    # -- public interface -------------------------------------------------------------

    @property
    def aligned(self) -> bool:
        return self._aligned

    @property
    def gyro_bias_b_rad_s(self) -> np.ndarray:
        """The gyro bias in use, body axes, rad/s."""
        return self.ins.b_g if self._eskf else self._gyro_bias

    def set_calibration(self, hard_iron_uT: np.ndarray, soft_iron: np.ndarray) -> None:
        """A new magnetometer calibration (``m_cal = soft_iron · (m − hard_iron_uT)``, chip
        axes, µT) while navigating: attitude, velocity and position are kept and the field
        reference (norm, dip) is learnt again from the next sample. During the initial
        alignment, which averages the calibrated field, the alignment starts over."""
        hard = np.asarray(hard_iron_uT, dtype=float)
        soft = np.asarray(soft_iron, dtype=float)
        if (
            hard.shape != (3,)
            or soft.shape != (3, 3)
            or not (np.all(np.isfinite(hard)) and np.all(np.isfinite(soft)))
        ):
            raise ValueError("a calibration is a finite hard iron (3,) and soft iron (3, 3)")
        self._hard_iron[:] = hard
        self._soft_iron[:] = soft
        self._mag_pending = False  # calibrated with the old values
        if not self._aligned:
            self.reset()
            return
        if self._eskf:
            self.ins.relearn_field()
        else:
            self._relearn_mag_gates = True

    def sample_noise_var(self) -> tuple[float, float]:
        """Per-sample white-noise variance the filter assumes for the body rate, (rad/s)²,
        and the specific force, (m/s²)²: learnt at the initial rest; (0, 0), unknown,
        before it or with the article's filter."""
        if not (self._eskf and self._aligned):
            return 0.0, 0.0
        return self.ins.sample_noise_var()

    def counter_values(self) -> dict[str, int]:
        """Every counter by name: ``NavCounters``, and the error-state filter's (``eskf_``
        prefix) when it is the estimator."""
        out = dataclasses.asdict(self.counters)
        if self._eskf:
            out.update({f"eskf_{k}": v for k, v in dataclasses.asdict(self.ins.counters).items()})
        return out

    def reset(self) -> None:
        """Start over: redo the initial alignment (position will restart at zero)."""
        self._aligned = False
        self._filter_flags = NavFlags.ALIGNED
        self._acc_f = _Accumulator()
        self._acc_w = _Accumulator()
        self._acc_m = _Accumulator()
        self._start_align_sums()
        self._align_t0_ns = -1
        self._align_noise_set = False
        self._align_rest_seen = False
        self._mag_pending = False
        self._det_t_ns = -1
        self._det_bias_stale = True
        self._vibration = None
        self.dr.reset()
        self.solution.q_nb[:] = quat.IDENTITY
        self.solution.omega_b_rad_s[:] = 0.0
        self.solution.v_n_m_s[:] = 0.0
        self.solution.p_n_m[:] = 0.0
        self.solution.p_var_m2[:] = 0.0
        self.solution.flags = NavFlags.NONE

    def push_mag(self, s: MagSample) -> None:
        """Queue one raw magnetometer sample (chip axes, µT) for the IMU step it belongs to.

        Samples come in time order (``sinsd.pipeline`` sees to it)."""
        if self._mag_pending:
            self.counters.mag_superseded += 1
            t_imu = self._t_prev_ns
            if self._mag_t_ns > t_imu >= 0 and t_imu - self._mag_taken_t_ns > self._age_limit_ns:
                self.counters.mag_ahead += 1
        m = self._m_tmp
        v = s.mag_s_uT
        m[0], m[1], m[2] = v[0], v[1], v[2]
        np.subtract(m, self._hard_iron, out=m)
        np.matmul(self._soft_iron, m, out=self._m_cal)
        np.matmul(self._C_bs_mag, self._m_cal, out=self._m_b)
        self._mag_t_ns = s.t_ns
        self._mag_pending = True

    def step_imu(self, s: ImuSample) -> NavSolution:
        """One IMU sample (chip axes, rad/s and m/s²) → the solution at its ``t_ns``.

        Samples come with increasing ``t_ns`` (``sinsd.pipeline`` sees to it); ``s.missed``
        > 0 says samples were lost before this one (flagged MISSED_INPUT).
        """
        t_ns = s.t_ns
        self._omega_raw_b = _to_body(self._C_bs_imu, s.omega_s_rad_s)
        self._f_raw_b = _to_body(self._C_bs_imu, s.f_s_m_s2)
        dt_ns = t_ns - self._t_prev_ns if self._t_prev_ns >= 0 else 0
        self._t_prev_ns = t_ns
        self._missed = s.missed > 0
        self.counters.imu_steps += 1
        sol = self.solution
        sol.t_ns = t_ns
        if self._aligned and dt_ns > self._realign_gap_ns:
            # Too long without input for anything to be carried over: start again.
            self.counters.realignments += 1
            self.reset()
            self._t_prev_ns = t_ns
            dt_ns = 0
            sol.t_ns = t_ns
        if self._aligned and self._eskf:
            return self._ins_step(t_ns, dt_ns * 1e-9)
        # The alignment and the article's filter take the sample as arrays.
        w, f = self._omega_b, self._f_b
        w[0], w[1], w[2] = self._omega_raw_b
        f[0], f[1], f[2] = self._f_raw_b
        if not self._aligned:
            self._align_step(t_ns, dt_ns)
            return sol
        return self._nav_step(t_ns, dt_ns * 1e-9)

    # -- alignment --------------------------------------------------------------------

    def _align_step(self, t_ns: int, dt_ns: int) -> None:
        p = self.params
        if self._align_t0_ns < 0:
            self._align_t0_ns = t_ns
        if self._mag_pending and t_ns - self._mag_t_ns <= self._age_limit_ns:
            self._acc_m.add(self._m_b)
            self._mag_taken_t_ns = self._mag_t_ns
        self._mag_pending = False
        aw, af = self._acc_w, self._acc_f
        moving = False
        if aw.n > 0:
            dt_s = dt_ns * 1e-9
            self._align_t_s += dt_s
            w, integ = self._omega_b, self._align_angle
            for i in range(3):
                integ[i] += float(w[i]) * dt_s
        f_lp = self._align_f_lp
        if aw.n == 0:
            f_lp[:] = self._f_b
        else:
            f_lp += min(dt_ns * 1e-9 / p.align_acc_tau_s, 1.0) * (self._f_b - f_lp)
        if aw.n >= 10:
            mf = af.mean()
            moving = (
                self._align_turned() > p.align_angle_tol_rad
                or float(np.linalg.norm(f_lp - mf)) > p.align_acc_tol_m_s2
            )
        duration_s = (t_ns - self._align_t0_ns) * 1e-9
        if self._dr:
            moving = self._align_detect(duration_s) or moving
        if moving:
            if duration_s >= p.align_min_s:
                self._finish_alignment(duration_s)
                # The sample that showed motion is navigated, not averaged.
                (self._ins_step if self._eskf else self._nav_step)(t_ns, dt_ns * 1e-9)
                return
            self.counters.alignment_restarts += 1
            self._acc_f, self._acc_w, self._acc_m = _Accumulator(), _Accumulator(), _Accumulator()
            self._start_align_sums()
            self._align_t0_ns = t_ns
            self._align_noise_set = self._align_rest_seen = False
        if aw.n > 0:
            self._acc_dw.add(self._omega_b - self._align_prev[0])
            self._acc_df.add(self._f_b - self._align_prev[1])
        self._align_prev[0][:] = self._omega_b
        self._align_prev[1][:] = self._f_b
        integ, sums, t = self._align_angle, self._align_sums, self._align_t_s
        for i in range(3):
            a = integ[i]
            sums[i] += a
            sums[3 + i] += a * a
            sums[6 + i] += t * a
        sums[9] += t
        sums[10] += t * t
        self._acc_w.add(self._omega_b)
        self._acc_f.add(self._f_b)
        self._align_vibration(dt_ns, t_ns)
        if duration_s >= p.align_max_s:
            self._finish_alignment(duration_s)

    def _align_vibration(self, dt_ns: int, t_ns: int) -> None:
        """The vibration test over the rest, from its tenth sample on (its sample period
        the median of the first intervals, which a lost sample does not move)."""
        e = self.params.eskf
        if not self._eskf or e.rest_sway_max_rad <= 0.0 or e.rest_sway_max_hz is None:
            return
        v = self._align_vib
        if v is None:
            dts = self._align_dts
            if len(dts) < _VIBRATION_PERIOD_SAMPLES:
                if dt_ns > 0:
                    dts.append(dt_ns)
                return
            dts.sort()
            v = self._align_vib = _Vibration(
                e.rest_sway_max_hz,
                self.params.dead_reckoning.rest.window_s,
                dts[len(dts) // 2] * 1e-9,
            )
        self._vib_t_ns = t_ns
        v.update(self._omega_raw_b, dt_ns * 1e-9 > self.params.max_gap_s or self._missed)
        v.add_rest()

    def _start_align_sums(self) -> None:
        self._align_angle = [0.0, 0.0, 0.0]
        """The gyro integrated over the alignment, rad."""
        self._align_t_s = 0.0
        self._align_sums = [0.0] * 11
        """Per axis Σφ, Σφ², Σtφ of that angle φ, then Σt, Σt² over the samples."""
        self._acc_dw, self._acc_df = _Accumulator(), _Accumulator()
        """Successive differences of the rate and the specific force (white noise)."""
        self._align_prev = (np.zeros(3), np.zeros(3))
        self._align_f_lp = np.zeros(3)
        """The specific force low-passed over ``align_acc_tau_s``, m/s²."""
        self._align_vib: _Vibration | None = None
        """The vibration test over the rest (``rest_sway_max_hz`` set): its noise."""
        self._align_dts: list[int] = []
        """The rest's first sample intervals, ns (the vibration test's period)."""

    def _align_detrended(self, mw: np.ndarray) -> tuple[list[float], list[float]]:
        """The integrated angle less the mean rate's line (bias drift), per axis: its
        mean and its RMS about that mean over the alignment, rad."""
        s, n = self._align_sums, max(self._acc_w.n, 1)
        means, rms = [0.0] * 3, [0.0] * 3
        for i in range(3):
            m = float(mw[i])
            e = (s[i] - m * s[9]) / n
            e2 = (s[3 + i] - 2.0 * m * s[6 + i] + m * m * s[10]) / n
            means[i], rms[i] = e, math.sqrt(max(e2 - e * e, 0.0))
        return means, rms

    def _align_turned(self) -> float:
        """How far the integrated angle now is off the straight line (bias drift) fitted
        to it over the alignment, rad (largest axis): a turn bends away from it at once,
        a sway stays within its amplitude."""
        s, n = self._align_sums, self._acc_w.n
        if n < 2:
            return 0.0
        t_mean = s[9] / n
        stt = s[10] - n * t_mean * t_mean
        if stt <= 0.0:
            return 0.0
        dt = self._align_t_s - t_mean
        out = 0.0
        for i in range(3):
            phi_mean = s[i] / n
            slope = (s[6 + i] - n * t_mean * phi_mean) / stt
            out = max(out, abs(self._align_angle[i] - phi_mean - slope * dt))
        return out

    def _align_sway(self, q_mean: np.ndarray, f_mean: np.ndarray) -> tuple[np.ndarray, ...]:
        """The alignment's end under sway: attitude, mean specific force in its axes.

        The averages describe the mean attitude of the rest; a body that sways ends
        it turned by the bias-free angle at the end less its mean (what a sway did
        over the rest cannot be told from a bias: up to half of it is left)."""
        mw = self._acc_w.mean()
        means, _ = self._align_detrended(mw)
        t_end = self._align_t_s
        turn = np.array([self._align_angle[i] - mw[i] * t_end - means[i] for i in range(3)])
        dq = quat.exp(turn)
        q_end = quat.mul(q_mean, dq)
        return q_end, quat.to_dcm(dq).T @ f_mean

    def _rest_noise(self) -> tuple[float, float]:
        """Summed per-axis variances of rate and specific force at the rest so far, for
        the detector: the samples' (article); the error-state filter's rest noise
        (``_align_noise``)."""
        if self._eskf:
            w_var, f_var, _ = self._align_noise()
        else:
            w_var, f_var = self._acc_w.var(), self._acc_f.var()
        return float(np.sum(w_var)), float(np.sum(f_var))

    def _align_noise(self) -> tuple[np.ndarray, np.ndarray, float]:
        """Per-axis variances of rate and specific force at the alignment's rest, sway
        taken out, and the sway amplitude (rad).

        A sway is motion: it rotates the rate's samples and gravity in the specific
        force's. The rate's part is bounded by half the variance of successive
        differences, where slow motion has nearly cancelled. The specific force keeps
        its variance less what the sway's rotation of gravity put in (g² × the
        bias-free angle's variance across the vertical): a motor's vibration stays in,
        which a fast rate resolves and successive differences would cancel. The sway's
        amplitude is √2 × the RMS of the bias-free angle."""
        _, rms = self._align_detrended(self._acc_w.mean())
        sway = math.sqrt(2.0) * max(rms)
        w_var, f_var = self._acc_w.var(), self._acc_f.var()
        if self._acc_dw.n < 2:
            return w_var, f_var, sway
        w_var = np.minimum(w_var, 0.5 * self._acc_dw.var())
        f_white = np.minimum(f_var, 0.5 * self._acc_df.var())
        f_mean = self._acc_f.mean()
        g2 = float(f_mean @ f_mean)
        up = f_mean / math.sqrt(g2)
        for i in range(3):
            # (δθ × up)_i = δθ_j up_k − δθ_k up_j, (i, j, k) cyclic.
            j, k = (i + 1) % 3, (i + 2) % 3
            rotated = g2 * (rms[j] ** 2 * float(up[k]) ** 2 + rms[k] ** 2 * float(up[j]) ** 2)
            f_var[i] = max(float(f_white[i]), float(f_var[i]) - rotated)
        return w_var, f_var, sway

    def _align_detect(self, duration_s: float) -> bool:
        """The stationary detector's verdict on the alignment: True at the first motion.

        Its thresholds come from the first ``align_min_s`` of the rest; before that it
        has no say (the coarse tolerances restart the alignment instead).
        """
        det = self.dr.rest
        self._det_t_ns = self._t_prev_ns
        if not self._align_noise_set:
            det.update(self._t_prev_ns, self._omega_b, self._f_b)
            if duration_s < self.params.align_min_s or self._acc_w.n < 10:
                return False
            f_mean = self._acc_f.mean()
            det.set_reference(self._acc_w.mean(), float(np.linalg.norm(f_mean)))
            # The samples' variances, sway and all: what the rest looks like, so that only
            # more than that (a turn, a push) ends it.
            det.set_noise(float(np.sum(self._acc_w.var())), float(np.sum(self._acc_f.var())))
            self._align_noise_set = True
            return False
        at_rest = det.update(self._t_prev_ns, self._omega_b, self._f_b)
        self._align_rest_seen = self._align_rest_seen or at_rest
        return self._align_rest_seen and not at_rest

    def _finish_alignment(self, duration_s: float) -> None:
        p = self.params
        f_mean = self._acc_f.mean()
        f_var = self._acc_f.var()
        g = float(np.linalg.norm(f_mean))
        up_b = f_mean / g
        self._gyro_bias[:] = self._acc_w.mean()
        gyro_var = self._acc_w.var()
        self._nominal_dt_s = duration_s / max(self._acc_w.n - 1, 1)
        has_mag = self._acc_m.n > 0
        if has_mag:
            m_mean = self._acc_m.mean()
            m_var = self._acc_m.var()
            m_up = float(m_mean @ up_b)
            m_h = float(np.linalg.norm(m_mean - m_up * up_b))
        else:
            # No field: heading is unobservable and starts at zero; tilt still works.
            m_mean, m_var = np.cross(up_b, [0.0, 1.0, 0.0]), np.zeros(3)
            if np.linalg.norm(m_mean) < 0.1:
                m_mean = np.cross(up_b, [1.0, 0.0, 0.0])
            m_mean = np.cross(m_mean, up_b)
            m_up, m_h = 0.0, float(np.linalg.norm(m_mean))
        if p.frame == "enu":
            a_n0, m_n0, up_n = np.array([0, 0, g]), np.array([0, m_h, m_up]), [0.0, 0, 1]
        elif p.frame == "ned":
            a_n0, m_n0, up_n = np.array([0, 0, -g]), np.array([m_h, 0, -m_up]), [0.0, 0, -1]
        else:
            a_n0, m_n0, up_n = f_mean.copy(), m_mean.copy(), up_b
        self.a_n0, self.m_n0 = a_n0.astype(float), m_n0.astype(float)
        self._up_n = np.array(up_n, dtype=float)
        self._u_quat[1:] = self._up_n
        self._horiz_n = np.zeros(3)
        # (A vertical field, at a magnetic pole, has no direction: any horizontal one.)
        self._point_horizontal(np.eye(3)[int(np.argmin(np.abs(self._up_n)))])
        self._point_horizontal(self.m_n0)
        q0 = (
            quat.IDENTITY.copy()
            if p.frame == "initial"
            else solve_svd(
                np.stack([self.a_n0, self.m_n0]),
                np.stack([f_mean, m_mean]),
                np.array([p.wahba.acc_weight, p.wahba.mag_weight]),
            )
        )
        self.wahba = GaussNewtonWahba(self.a_n0, self.m_n0, p.wahba)
        self._mag_enabled = has_mag
        dip0 = dip_angle_rad(f_mean, m_mean) if has_mag else 0.0
        self.gating = SensorGating(p.gating, g, float(np.linalg.norm(m_mean)), dip0)
        self.filter.initialise(q0, np.zeros(3), gyro_var)
        if self._eskf:
            q_end, f_end = self._align_sway(q0, f_mean)
            w_var, a_var, sway_rad = self._align_noise()
            self.ins.initialise(
                q_end,
                f_end,
                self._up_n,
                self._horiz_n,
                self._gyro_bias,
                w_var,
                a_var,
                self._nominal_dt_s,
                self._acc_f.n,
                float(np.linalg.norm(m_mean)) if has_mag else 0.0,
                dip0,
                float(np.sum(m_var)),
                # A sway of amplitude A leaves up to 2A/T in the mean rate.
                gyro_bias_var=(2.0 * sway_rad / max(self._align_t_s, 1e-9)) ** 2,
                sway_var_rad2=sway_rad**2,
            )
            self._ins_invalid = False
            self._zupt_prev = True
            v = self._align_vib
            if v is not None:
                v.set_noise(float(np.sum(w_var)), p.dead_reckoning.rest.gyro_floor_rad_s**2)
            self._vibration = v
        # Observation noise: rest AC RMS² mapped to angles, floored (see ArticleEkfParams).
        e = p.ekf
        tilt_var = max(e.obs_tilt_sigma_rad**2, float(np.sum(f_var)) * (2.0 / 3.0) / (g * g))
        head_var = max(
            e.obs_heading_sigma_rad**2,
            float(np.sum(m_var)) * (2.0 / 3.0) / max(m_h * m_h, 1e-12),
        )
        self._tilt_var = tilt_var
        # At rest: the accelerometer's own noise, floored at 0.01° (quantisation, rounding).
        self._rest_tilt_var = max(
            math.radians(0.01) ** 2, float(np.sum(f_var)) * (2.0 / 3.0) / (g * g)
        )
        self._head_var = head_var
        self._free_var = e.unobserved_sigma_rad**2
        self._tan2_dip = math.tan(dip0) ** 2 if has_mag else 0.0
        self._aligned = True
        if self._dr:
            # Velocity and position start at zero at the end of the alignment (a rest).
            w_var, a_var = self._rest_noise()
            self.dr.start(
                self._t_prev_ns,
                self.a_n0,
                self._up_n,
                self._gyro_bias,
                w_var,
                a_var,
                self._nominal_dt_s,
            )

    # -- navigation -------------------------------------------------------------------

    def _nav_step(self, t_ns: int, dt_s: float) -> NavSolution:
        """One step of the article's attitude filter and dead reckoning."""
        p, c, sol = self.params, self.counters, self.solution
        gating, wahba, filt = self.gating, self.wahba, self.filter
        flags = NavFlags.ALIGNED
        if dt_s <= 0.0:
            dt_s = self._nominal_dt_s
        if self._missed:
            flags |= NavFlags.MISSED_INPUT
        at_rest = withhold_acc = False
        if self._dr:
            # Rest from the raw IMU, before the attitude (which may depend on it); the
            # sample that ended the alignment has been seen by the detector already.
            dr = self.dr
            if self._det_t_ns != t_ns:
                self._det_t_ns = t_ns
                rests = dr.rests
                dr.detect(t_ns, self._omega_b, self._f_b)
                c.rests += dr.rests - rests
            at_rest = dr.at_rest
            withhold_acc = dr.acc_withheld(t_ns)
        np.subtract(self._omega_b, self._gyro_bias, out=self._omega_b)
        filt.update_gyro(self._omega_b)
        filt.predict(dt_s)
        q_pred = filt.q_nb
        # Predicted vertical in body axes, C_bn u_n: what both gates compare against.
        quat.conj(q_pred, out=self._q_conj)
        quat.rotate(self._q_conj, self._up_n, out=self._up_b)

        if withhold_acc:
            acc_ok = False
            c.acc_withheld += 1
            flags |= NavFlags.ACC_WITHHELD
        else:
            acc_ok, acc_rec = gating.check_acc(t_ns, self._f_b, self._up_b)
            if acc_rec:
                flags |= NavFlags.ACC_RECOVERED
            if not acc_ok:
                c.acc_rejected += 1
                flags |= NavFlags.ACC_REJECTED

        mag_ok = False
        if self._take_mag(t_ns):
            if self._relearn_mag_gates:
                # A new calibration, or a field's first sample: its norm and dip are the
                # references.
                self._relearn_mag_gates = False
                gating.mag_norm.reference = math.sqrt(float(self._m_b @ self._m_b))
                gating.mag_dip.reference = dip_angle_rad(self._up_b, self._m_b)
                self._relearn_field_reference()
            mag_ok, mag_rec = gating.check_mag(t_ns, self._m_b, self._up_b)
            if mag_rec:
                flags |= NavFlags.MAG_RECOVERED
                self._relearn_field_reference()
            if not mag_ok:
                c.mag_rejected += 1
                flags |= NavFlags.MAG_REJECTED
        if t_ns - self._mag_taken_t_ns > self._age_limit_ns and self._mag_enabled:
            flags |= NavFlags.MAG_STALE

        tilt_var = self._rest_tilt_var if at_rest and p.dead_reckoning.rest_tilt else self._tilt_var
        if acc_ok and mag_ok:
            c.mag_applied += 1
            before = wahba.fallbacks
            wahba.solve(q_pred, self._f_b, self._m_b, out=self._q_obs)
            c.wahba_fallbacks += wahba.fallbacks - before
            # A tilt error e of the measured vertical turns the field's horizontal
            # projection by tan(dip)·e: the fitted heading inherits it.
            self._build_R_q(tilt_var, self._head_var + self._tan2_dip * tilt_var)
            filt.update_quat(self._q_obs, self._R_q)
            flags |= NavFlags.ACC_USED | NavFlags.MAG_USED
        elif acc_ok:
            wahba.solve_tilt(q_pred, self._f_b, out=self._q_obs)
            self._build_R_q(tilt_var, self._free_var)
            filt.update_quat(self._q_obs, self._R_q)
            flags |= NavFlags.ACC_USED | NavFlags.TILT_ONLY
        # Otherwise gyro only (the field alone cannot fix attitude): update_gyro above was
        # the whole correction. A heading-only update from the field in the predicted
        # horizontal plane was tried and lost on BROAD (3.9° vs 3.1° mean): the predicted
        # tilt during long accelerometer rejections is worse than its variance says.

        quat.positive(filt.q_nb, out=sol.q_nb)
        sol.omega_b_rad_s[:] = filt.omega_b_rad_s
        filt.attitude_variance_n(sol.att_var_rad2)
        if self._dr and dt_s > p.max_gap_s:
            c.gaps_bridged += 1
            flags |= self.dr.bridge_gap(dt_s, sol.p_n_m, sol.v_n_m_s, sol.p_var_m2)
        elif self._dr:
            flags |= self.dr.step(
                t_ns,
                dt_s,
                sol.q_nb,
                self._f_b,
                self._omega_b,
                sol.p_n_m,
                sol.v_n_m_s,
                sol.p_var_m2,
            )
        sol.flags = flags
        return sol

    def _ins_step(self, t_ns: int, dt_s: float) -> NavSolution:
        """One step of the error-state filter: predict, rest, gravity, field, vehicle."""
        p, c, sol, ins, dr = self.params, self.counters, self.solution, self.ins, self.dr
        flags = _F_ALIGNED
        if dt_s <= 0.0:
            dt_s = self._nominal_dt_s
        if self._missed:
            flags |= _F_MISSED_INPUT
        if self._det_t_ns != t_ns:
            self._det_t_ns = t_ns
            if self._det_bias_stale:
                # The detector turns f back with the filter's bias (sway at the start
                # leaves the alignment's mean rate off by up to 2 × its amplitude /
                # duration); the bias moves at filter steps only.
                dr.rest.set_gyro_bias(ins.b_g)
                self._det_bias_stale = False
            dr.detect(t_ns, self._omega_raw_b, self._f_raw_b)
        if self._vibration is not None and self._vib_t_ns != t_ns:
            self._vib_t_ns = t_ns
            self._vibration.update(self._omega_raw_b, dt_s > p.max_gap_s or self._missed)
        ins.integrate(dt_s, self._omega_raw_b, self._f_raw_b)
        gap = dt_s > p.max_gap_s
        if not (gap or self._missed or ins.due()):
            # Between filter steps: the strapdown's state, the last filter step's flags.
            quat.positive(ins.q_nb, out=sol.q_nb)
            _copy3(ins.omega_b, sol.omega_b_rad_s)
            _copy3(ins.v_n, sol.v_n_m_s)
            _copy3(ins.p_n, sol.p_n_m)
            sol.flags = self._filter_flags
            return sol
        self._det_bias_stale = True
        gap_s, dt_s = dt_s, ins.propagate()
        if gap:
            c.gaps_bridged += 1
            ins.bridge_gap(gap_s)
            self._ins_invalid = True
        at_rest = False
        # A zero velocity begins where nothing moves (a quiet gyro too: a smooth cruise
        # is still to the accelerometer, never to a rolling wheel's gyro) and goes on
        # through a sway or a turn about the sensor; the alignment ends at rest. A vehicle
        # that sways where it stands may begin one rotating, within its sway.
        begins = dr.at_rest or self._zupt_prev or self._sway_begins()
        if not dr.rest.still or not begins:
            ins.rest_ended(dt_s)
        else:
            at_rest = ins.update_rest(ins.omega_mean_m_b, dt_s, dr.at_rest, dr.rest.gyro_ms_rad2_s2)
        self._zupt_prev = at_rest
        if at_rest:
            flags |= _F_AT_REST | _F_ZUPT
            self._ins_invalid = False
        # The field sample is carried forward with the bias-corrected rate.
        self._omega_b[:] = ins.omega_b
        # A rest that rotates (a sway, a turn about the sensor) holds the velocity, not the
        # level: its gravity is as uncertain as in motion (timing, scale factor).
        if ins.update_gravity(dt_s, at_rest and dr.at_rest):
            flags |= _F_ACC_USED
        else:
            c.acc_rejected += 1
            flags |= _F_ACC_REJECTED | _F_ACC_USED
        if self._take_mag(t_ns):
            used = ins.update_mag(t_ns, self._m_b)
            if used >= 0:
                c.mag_applied += 1
                flags |= _F_MAG_USED
            if used <= 0:
                c.mag_rejected += 1
                flags |= _F_MAG_REJECTED
        if t_ns - self._mag_taken_t_ns > self._age_limit_ns and self._mag_enabled:
            flags |= _F_MAG_STALE
        if not at_rest:
            ins.update_constraints(dt_s)
        if self._ins_invalid:
            flags |= _F_DR_INVALID
        quat.positive(ins.q_nb, out=sol.q_nb)
        sol.omega_b_rad_s[:] = ins.omega_b
        ins.attitude_variance_n(sol.att_var_rad2)
        sol.v_n_m_s[:] = ins.v_n
        sol.p_n_m[:] = ins.p_n
        ins.position_variance_n(sol.p_var_m2)
        sol.flags = NavFlags(flags)
        self._filter_flags = NavFlags(flags & ~_F_MISSED_INPUT)
        return sol

    def _sway_begins(self) -> bool:
        """Whether a zero velocity may begin while the gyro shows rotation: a sway, which
        rocks the body within ``rest_sway_max_rad`` over the detector's window and
        (``rest_sway_max_hz`` set) slowly: the gyro's rate above that frequency no more
        than its rest noise (a rolling wheel or a running motor vibrates faster)."""
        e, rest = self.params.eskf, self.dr.rest
        if e.rest_sway_max_rad <= 0.0 or rest.swing_rad > e.rest_sway_max_rad:
            return False
        v = self._vibration
        return v is None or v.quiet()

    def _take_mag(self, t_ns: int) -> bool:
        """Whether a field sample is due at this step: not older than the age limit (else
        counted stale) and carried forward to ``t_ns`` in ``_m_b``."""
        if not self._mag_pending:
            return False
        age_ns = t_ns - self._mag_t_ns
        if age_ns < 0:
            return False
        self._mag_pending = False
        if age_ns > self._age_limit_ns:
            self.counters.mag_stale += 1
            return False
        self._mag_taken_t_ns = self._mag_t_ns
        self._mag_forward(age_ns * 1e-9)
        if not self._mag_enabled:
            self._start_field()
        return True

    def _start_field(self) -> None:
        """A field after an alignment that had none: its norm and dip are learnt from this
        sample, and the heading, which started at zero, turns to it. The ``initial``
        frame has no north: there the field's present direction becomes the reference."""
        self._mag_enabled = True
        self.counters.field_started += 1
        if self.params.frame == "initial":
            self._point_horizontal(
                quat.rotate(self.ins.q_nb if self._eskf else self.filter.q_nb, self._m_b)
            )
        if self._eskf:
            self.ins.north_n[:] = self._horiz_n
            self.ins.relearn_field()
        else:
            self._relearn_mag_gates = True

    def _point_horizontal(self, v_n: np.ndarray) -> None:
        """``_horiz_n``, the field reference's horizontal direction: the unit horizontal
        part of ``v_n`` (nav axes), kept as it was when ``v_n`` is vertical."""
        h = v_n - float(v_n @ self._up_n) * self._up_n
        norm = float(np.linalg.norm(h))
        if norm > 1e-9:
            self._horiz_n[:] = h / norm

    def _mag_forward(self, age_s: float) -> None:
        """Carry the field sample to the IMU step time: dm_b/dt = −ω × m_b."""
        if age_s <= 0.0:
            return
        w, m = self._omega_b, self._m_b
        wx, wy, wz = float(w[0]), float(w[1]), float(w[2])
        mx, my, mz = float(m[0]), float(m[1]), float(m[2])
        m[0] = mx - age_s * (wy * mz - wz * my)
        m[1] = my - age_s * (wz * mx - wx * mz)
        m[2] = mz - age_s * (wx * my - wy * mx)

    def _build_R_q(self, tilt_var: float, heading_var: float) -> None:
        """R of q_obs from its tilt and heading error variances (rad²).

        A heading error δψ moves q by v·δψ with v = ½ [0, u_n] ⊗ q (|v| = ½), a tilt
        error by the orthogonal directions of the same size, so
        R = σ_t²/4·I + (σ_h² − σ_t²)·v vᵀ.
        """
        v = self._v
        quat.mul(self._u_quat, self._q_obs, out=v)
        np.multiply.outer(v, v, out=self._R_q)
        self._scale[()] = 0.25 * (heading_var - tilt_var)  # v vᵀ of the unhalved v
        np.multiply(self._R_q, self._scale, out=self._R_q)
        t = 0.25 * tilt_var
        R = self._R_q
        R[0, 0] += t
        R[1, 1] += t
        R[2, 2] += t
        R[3, 3] += t

    def _relearn_field_reference(self) -> None:
        """After a magnetometer recovery, a new calibration or a field's start, point m_n0
        at the re-learned dip angle."""
        dip = self.gating.mag_dip.reference
        self.m_n0 = math.cos(dip) * self._horiz_n - math.sin(dip) * self._up_n
        self.wahba.set_references(self.a_n0, self.m_n0)
        self._tan2_dip = math.tan(dip) ** 2


# The flags as plain ints: IntFlag arithmetic costs a microsecond an operation.
_F_ACC_REJECTED = int(NavFlags.ACC_REJECTED)
_F_ACC_USED = int(NavFlags.ACC_USED)
_F_ALIGNED = int(NavFlags.ALIGNED)
_F_AT_REST = int(NavFlags.AT_REST)
_F_DR_INVALID = int(NavFlags.DR_INVALID)
_F_MAG_REJECTED = int(NavFlags.MAG_REJECTED)
_F_MAG_STALE = int(NavFlags.MAG_STALE)
_F_MAG_USED = int(NavFlags.MAG_USED)
_F_MISSED_INPUT = int(NavFlags.MISSED_INPUT)
_F_ZUPT = int(NavFlags.ZUPT)


def _to_body(C: tuple[float, ...], v: Sequence[float]) -> tuple[float, float, float]:
    """C v for a row-major 3×3 ``C`` of nine floats, as Python floats (numpy scalars in
    a sample would make every operation after it several times slower)."""
    c00, c01, c02, c10, c11, c12, c20, c21, c22 = C
    x, y, z = float(v[0]), float(v[1]), float(v[2])
    return (
        c00 * x + c01 * y + c02 * z,
        c10 * x + c11 * y + c12 * z,
        c20 * x + c21 * y + c22 * z,
    )


def _copy3(src: np.ndarray, dst: np.ndarray) -> None:
    """dst[:] = src for 3-vectors, without numpy's per-call cost."""
    x, y, z = src.tolist()
    dst[0], dst[1], dst[2] = x, y, z
