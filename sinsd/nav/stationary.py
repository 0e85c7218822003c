"""Stationary detector: is the body at rest? Body frame, SI units.

Deciding rest is kept apart from acting on it (``nav.zupt`` applies the
zero-velocity update). Over a sliding time window of ``window_s`` the detector
computes, from the IMU alone (no attitude):

- the gyro's mean square about its bias, ``mean |ω − b|²`` (rotation, vibration);
- the specific force's window variance, ``mean |f − f̄|²`` (shocks, vibration);
- the deviation of the window mean's norm from gravity, ``| |f̄| − g |``
  (sustained acceleration along the vertical);
- the shift of the window mean, ``|f̄ − f̄_ref|``, from the window mean one
  window earlier (to begin a rest) or from the mean since the rest began (to
  stay at rest): a smooth horizontal acceleration a turns f by a/g and leaves
  the variance and the norm alone, so this is what tells a vehicle easing into
  or out of motion from one standing still.

A rest begins when the window is full and every statistic is below
``rest_factor`` times its RMS over the initial rest (``set_noise``), and ends
when one exceeds ``motion_factor`` times it (for the shift: three standard
errors of a window mean); thresholds never go below a floor. The noise of an IMU
sets what quiet means, so the same settings serve an ADIS16470 and a noisier
part, and the gap between the two factors keeps a slow glide, whose vibration
hovers near the noise, from passing for a rest.

``stabilised`` takes the specific force in a frame the gyro holds still (its
rotation since the start, bias removed): a body that sways or turns about the sensor
keeps it constant, so ``still`` — no linear motion, the zero velocity the error-state
filter wants — holds through a sway, and ``at_rest`` (still, and the gyro quiet too)
says when the rate is the gyro's bias. Unstabilised, ``still`` is ``at_rest``. While
still, ``swing_rad`` is how far the gyro turned over the window: a sway stays within
its peak-to-peak amplitude, a turn goes on by its rate × the window.

A body moving perfectly smoothly at constant velocity looks exactly like one at
rest to any inertial sensor; vibration is what gives it away. Per sample the
cost is O(1), in plain floats (no array is allocated): sums are updated
incrementally over a ring of fixed length and recomputed from it once per lap to
bound rounding. ``use_compiled`` runs the same update as ``kernels.detect`` (numba) on
the state kept in arrays; this float code is its reference.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from sinsd.conventions import DEG
from sinsd.nav import kernels as k_
from sinsd.params import ParamError, param, validate

_FIELDS = 8
"""Ring fields per sample: ω (3), |ω|², f − f_ref (3), |f − f_ref|²."""
_ZERO_SLOT = (0.0,) * _FIELDS


@dataclass(frozen=True, slots=True)
class StationaryParams:
    """Stationary detector settings, SI units."""

    window_s: float = param(
        0.25, unit="s", gt=0, doc="length of the sliding window; also the shortest rest detected"
    )
    enter_factor: float = param(
        1.25,
        gt=0,
        doc="a rest begins with every detector statistic below this × its RMS at the initial rest",
    )
    exit_factor: float = param(
        1.5, gt=0, doc="a rest ends with one statistic above this × its rest RMS"
    )
    gyro_floor_rad_s: float = param(
        0.1 * DEG,
        unit="rad/s",
        gt=0,
        doc="lowest gyro threshold (RMS of |ω − b|): about one 16-bit ADIS16470 LSB",
    )
    acc_floor_m_s2: float = param(
        0.01, unit="m/s²", gt=0, doc="lowest specific-force threshold (std, norm deviation, shift)"
    )
    stabilised: bool = param(
        False,
        config=False,
        doc="specific force taken in a frame the gyro holds still: a sway or a turn about "
        "the sensor leaves it unchanged, so ``still`` (zero velocity) can hold while the "
        "gyro moves; ``at_rest`` needs a quiet gyro as well",
    )
    max_rate_hz: float = param(
        4000.0,
        unit="Hz",
        gt=0,
        config=False,
        doc="highest IMU rate the window is sized for; above it the window is shorter",
    )

    def __post_init__(self) -> None:
        validate(self)
        if self.enter_factor > self.exit_factor:
            raise ParamError("StationaryParams.enter_factor: must not exceed exit_factor")
        if not self.max_rate_hz * self.window_s >= 2.0:
            raise ParamError("StationaryParams: max_rate_hz · window_s must be at least 2")


class StationaryDetector:
    """Windowed rest test on gyro and specific force (see the module docstring)."""

    __slots__ = (
        "_acc_rest_std_m_s2",
        "_cap",
        "_f_ref",
        "_full_ns",
        "_g_ref",
        "_head",
        "_k",
        "_means",
        "_n",
        "_q",
        "_qs",
        "_rest_n",
        "_rest_sum",
        "_ring",
        "_since_recompute",
        "_sums",
        "_t",
        "_t_last",
        "_window_ns",
        "acc_norm_dev_m_s2",
        "acc_rest_tol_m_s2",
        "acc_shift_m_s2",
        "acc_tol_m_s2",
        "acc_var_m2_s4",
        "at_rest",
        "bias_rad_s",
        "gyro_ms_rad2_s2",
        "gyro_rest_tol_rad_s",
        "gyro_tol_rad_s",
        "params",
        "still",
        "swing_rad",
    )

    def __init__(self, params: StationaryParams) -> None:
        self.params = params
        # Coefficients: window length and ring capacity.
        self._window_ns = round(params.window_s * 1e9)
        # Sampling jitter may leave the retained samples spanning a little less.
        self._full_ns = round(0.9 * params.window_s * 1e9)
        self._cap = math.ceil(params.window_s * params.max_rate_hz) + 2
        self._ring = [_ZERO_SLOT] * self._cap
        """Per slot: ω (3), |ω|², f − f_ref (3), |f − f_ref|²."""
        self._means = [(0.0, 0.0, 0.0)] * self._cap
        """Window mean of f − f_ref after each sample, per ring slot."""
        self._t = [0] * self._cap
        self._sums = _ZERO_SLOT
        """Sums of the ring's fields over the window."""
        self.bias_rad_s = [0.0, 0.0, 0.0]
        """Gyro bias the rotation statistic is taken about, rad/s."""
        self._g_ref = -1.0
        self.gyro_tol_rad_s = self.gyro_rest_tol_rad_s = params.gyro_floor_rad_s
        """Thresholds on the RMS of |ω − b| that end / begin a rest, rad/s."""
        self.acc_tol_m_s2 = self.acc_rest_tol_m_s2 = params.acc_floor_m_s2
        """Thresholds on the window std and norm deviation of f that end / begin a rest, m/s²."""
        self._acc_rest_std_m_s2 = 0.0
        self._f_ref = [0.0, 0.0, 0.0]
        self._rest_sum = [0.0, 0.0, 0.0]
        """Sum of f − f_ref over the current rest, m/s²."""
        self._q = [1.0, 0.0, 0.0, 0.0]
        """Stabilised: the gyro's rotation since the start, as a quaternion."""
        self._qs = [(1.0, 0.0, 0.0, 0.0)] * self._cap
        """Stabilised: that rotation after each sample, per ring slot."""
        self._t_last = -1
        self._k: _Compiled | None = None
        self.reset()

    def use_compiled(self, detect: Callable[..., bool]) -> None:
        """From now on, run ``update`` as the compiled ``kernels.detect`` (the same
        verdicts and statistics to rounding), starting from the state as it is."""
        k = _Compiled(detect, self._cap, self.params)
        d, iv = k.d, k.iv
        d[k_.D_SUMS : k_.D_SUMS + 8] = self._sums
        d[k_.D_BIAS : k_.D_BIAS + 3] = self.bias_rad_s
        d[k_.D_F_REF : k_.D_F_REF + 3] = self._f_ref
        d[k_.D_REST_SUM : k_.D_REST_SUM + 3] = self._rest_sum
        d[k_.D_Q : k_.D_Q + 4] = self._q
        iv[k_.I_HEAD], iv[k_.I_N], iv[k_.I_SINCE_RECOMPUTE] = (
            self._head,
            self._n,
            self._since_recompute,
        )
        iv[k_.I_REST_N], iv[k_.I_T_LAST] = self._rest_n, self._t_last
        k.ring[:] = self._ring
        k.means[:] = self._means
        k.ts[:] = self._t
        k.qs[:] = self._qs
        self._k = k
        self._mirror()

    def _mirror(self) -> None:
        """The thresholds, the references and the verdict, into the compiled state."""
        k = self._k
        if k is None:
            return
        d = k.d
        d[k_.D_BIAS : k_.D_BIAS + 3] = self.bias_rad_s
        d[k_.D_G_REF] = self._g_ref
        d[k_.D_GYRO_TOL], d[k_.D_GYRO_REST_TOL] = self.gyro_tol_rad_s, self.gyro_rest_tol_rad_s
        d[k_.D_ACC_TOL], d[k_.D_ACC_REST_TOL] = self.acc_tol_m_s2, self.acc_rest_tol_m_s2
        d[k_.D_ACC_REST_STD] = self._acc_rest_std_m_s2
        d[k_.D_GYRO_MS], d[k_.D_ACC_VAR] = self.gyro_ms_rad2_s2, self.acc_var_m2_s4
        d[k_.D_NORM_DEV], d[k_.D_SHIFT] = self.acc_norm_dev_m_s2, self.acc_shift_m_s2
        d[k_.D_SWING] = self.swing_rad
        d[k_.D_STILL], d[k_.D_AT_REST] = float(self.still), float(self.at_rest)

    def reset(self) -> None:
        """Empty the window (the next rest needs a full window again)."""
        self._head = 0
        self._n = 0
        self._since_recompute = 0
        self._sums = _ZERO_SLOT
        self.at_rest = False
        self.still = False
        """No linear motion (a zero velocity), rotation aside; ``at_rest`` unless stabilised."""
        self._end_rest()
        self._t_last = -1
        self.gyro_ms_rad2_s2 = math.inf
        self.acc_var_m2_s4 = math.inf
        self.acc_norm_dev_m_s2 = math.inf
        self.acc_shift_m_s2 = 0.0
        self.swing_rad = 0.0
        """Stabilised: how far the body turned over the window while still, rad."""
        k = self._k
        if k is not None:
            iv = k.iv
            iv[k_.I_HEAD] = iv[k_.I_N] = iv[k_.I_SINCE_RECOMPUTE] = iv[k_.I_REST_N] = 0
            iv[k_.I_T_LAST] = -1
            k.d[k_.D_SUMS : k_.D_SUMS + 8] = 0.0
            k.d[k_.D_REST_SUM : k_.D_REST_SUM + 3] = 0.0
            self._mirror()

    def _end_rest(self) -> None:
        self._rest_n = 0
        for i in range(3):
            self._rest_sum[i] = 0.0

    def set_reference(self, gyro_bias_rad_s: object, g_m_s2: float) -> None:
        """What rest looks like: the gyro bias (rad/s) and the magnitude of gravity (m/s²)."""
        self.set_gyro_bias(gyro_bias_rad_s)
        self._g_ref = float(g_m_s2)
        self._mirror()

    def set_gyro_bias(self, gyro_bias_rad_s: object) -> None:
        """A better estimate of the gyro bias (rad/s): the rotation statistic and the
        stabilised frame take it from the next sample."""
        b = self.bias_rad_s
        b[0], b[1], b[2] = (
            float(gyro_bias_rad_s[0]),
            float(gyro_bias_rad_s[1]),
            float(gyro_bias_rad_s[2]),
        )
        if self._k is not None:
            d = self._k.d
            d[k_.D_BIAS], d[k_.D_BIAS + 1], d[k_.D_BIAS + 2] = b

    def set_noise(self, gyro_ms_rad2_s2: float, acc_var_m2_s4: float) -> None:
        """Scale the thresholds to the statistics measured at rest.

        ``gyro_ms_rad2_s2`` is mean |ω − b|² and ``acc_var_m2_s4`` the summed per-axis
        variance of f over a rest (the per-axis variances of the initial alignment).
        """
        p = self.params
        g = math.sqrt(max(gyro_ms_rad2_s2, 0.0))
        a = self._acc_rest_std_m_s2 = math.sqrt(max(acc_var_m2_s4, 0.0))
        self.gyro_tol_rad_s = max(p.gyro_floor_rad_s, p.exit_factor * g)
        self.gyro_rest_tol_rad_s = max(p.gyro_floor_rad_s, p.enter_factor * g)
        self.acc_tol_m_s2 = max(p.acc_floor_m_s2, p.exit_factor * a)
        self.acc_rest_tol_m_s2 = max(p.acc_floor_m_s2, p.enter_factor * a)
        self._mirror()

    def update(self, t_ns: int, omega_b_rad_s: object, f_b_m_s2: object) -> bool:
        """Add one IMU sample (body axes, rad/s and m/s²); True while at rest."""
        wx, wy, wz = float(omega_b_rad_s[0]), float(omega_b_rad_s[1]), float(omega_b_rad_s[2])
        fx, fy, fz = float(f_b_m_s2[0]), float(f_b_m_s2[1]), float(f_b_m_s2[2])
        k = self._k
        if k is not None:
            at = k.detect(k.d, k.iv, k.ring, k.means, k.ts, k.qs, t_ns, wx, wy, wz, fx, fy, fz)
            (
                self.gyro_ms_rad2_s2,
                self.acc_var_m2_s4,
                self.acc_norm_dev_m_s2,
                self.acc_shift_m_s2,
                self.swing_rad,
                still,
            ) = k.d[k_.D_GYRO_MS : k_.D_STILL + 1].tolist()
            self.still = still != 0.0
            self.at_rest = at
            return at
        if self.params.stabilised:
            fx, fy, fz = self._stabilise(t_ns, wx, wy, wz, fx, fy, fz)
        ring, ts, cap = self._ring, self._t, self._cap
        n = self._n
        if n == 0:
            # Sums of f − f_ref stay near the noise level: no cancellation in the variance.
            self._f_ref[0], self._f_ref[1], self._f_ref[2] = fx, fy, fz
            self._end_rest()
        fr = self._f_ref
        dx, dy, dz = fx - fr[0], fy - fr[1], fz - fr[2]
        s0, s1, s2, s3, s4, s5, s6, s7 = self._sums
        # Drop samples that left the window, and the oldest one if the ring is full.
        head = self._head
        while n > 0:
            tail = (head - n) % cap
            if n < cap and t_ns - ts[tail] <= self._window_ns:
                break
            a0, a1, a2, a3, a4, a5, a6, a7 = ring[tail]
            s0 -= a0
            s1 -= a1
            s2 -= a2
            s3 -= a3
            s4 -= a4
            s5 -= a5
            s6 -= a6
            s7 -= a7
            n -= 1
        w2 = wx * wx + wy * wy + wz * wz
        d2 = dx * dx + dy * dy + dz * dz
        ring[head] = (wx, wy, wz, w2, dx, dy, dz, d2)
        self._sums = (s0 + wx, s1 + wy, s2 + wz, s3 + w2, s4 + dx, s5 + dy, s6 + dz, s7 + d2)
        ts[head] = t_ns
        slot = head
        self._qs[slot] = tuple(self._q)
        self._head = (head + 1) % cap
        self._n = n + 1
        self._since_recompute += 1
        if self._since_recompute >= cap:
            self._recompute()
        self._evaluate(t_ns, slot, dx, dy, dz)
        return self.at_rest

    def _stabilise(
        self, t_ns: int, wx: float, wy: float, wz: float, fx: float, fy: float, fz: float
    ) -> tuple[float, float, float]:
        """f in the frame of the start: turned by the gyro's rotation (bias removed)."""
        q = self._q
        if self._t_last >= 0:
            dt = (t_ns - self._t_last) * 1e-9
            b = self.bias_rad_s
            # q ⊗ (1, ½(ω − b)dt), renormalised: first order is exact enough per sample.
            x, y, z = 0.5 * (wx - b[0]) * dt, 0.5 * (wy - b[1]) * dt, 0.5 * (wz - b[2]) * dt
            q0, q1, q2, q3 = q
            n0 = q0 - q1 * x - q2 * y - q3 * z
            n1 = q1 + q0 * x + q2 * z - q3 * y
            n2 = q2 + q0 * y + q3 * x - q1 * z
            n3 = q3 + q0 * z + q1 * y - q2 * x
            k = 1.0 / math.sqrt(n0 * n0 + n1 * n1 + n2 * n2 + n3 * n3)
            q[0], q[1], q[2], q[3] = n0 * k, n1 * k, n2 * k, n3 * k
        self._t_last = t_ns
        q0, q1, q2, q3 = q
        # v + 2 q0 (u × v) + 2 u × (u × v), u = (q1, q2, q3)
        cx, cy, cz = q2 * fz - q3 * fy, q3 * fx - q1 * fz, q1 * fy - q2 * fx
        dx, dy, dz = q2 * cz - q3 * cy, q3 * cx - q1 * cz, q1 * cy - q2 * cx
        return (
            fx + 2.0 * (q0 * cx + dx),
            fy + 2.0 * (q0 * cy + dy),
            fz + 2.0 * (q0 * cz + dz),
        )

    def rest_mean_f_b(self, out: list[float]) -> bool:
        """Mean specific force since the current rest began into ``out`` (m/s²; stabilised:
        in the start's frame); False if moving."""
        if not self.at_rest:
            return False
        if self._k is not None:
            d = self._k.d
            rs = d[k_.D_REST_SUM : k_.D_REST_SUM + 3].tolist()
            fr = d[k_.D_F_REF : k_.D_F_REF + 3].tolist()
            k = 1.0 / int(self._k.iv[k_.I_REST_N])
            out[0], out[1], out[2] = fr[0] + rs[0] * k, fr[1] + rs[1] * k, fr[2] + rs[2] * k
            return True
        k, rs, fr = 1.0 / self._rest_n, self._rest_sum, self._f_ref
        out[0], out[1], out[2] = fr[0] + rs[0] * k, fr[1] + rs[1] * k, fr[2] + rs[2] * k
        return True

    def _recompute(self) -> None:
        ring, cap = self._ring, self._cap
        sums = [0.0] * _FIELDS
        for k in range(self._n):
            slot = ring[(self._head - 1 - k) % cap]
            for i in range(_FIELDS):
                sums[i] += slot[i]
        self._sums = tuple(sums)
        self._since_recompute = 0

    def _evaluate(self, t_ns: int, slot: int, dx: float, dy: float, dz: float) -> None:
        """The statistics and the verdict after a sample (``dx, dy, dz``: its f − f_ref)."""
        s, n = self._sums, self._n
        inv = 1.0 / n
        b = self.bias_rad_s
        bx, by, bz = b[0], b[1], b[2]
        # mean |ω − b|² = mean |ω|² − 2 b·mean ω + |b|²
        self.gyro_ms_rad2_s2 = max(
            0.0,
            s[3] * inv
            - 2.0 * (bx * s[0] + by * s[1] + bz * s[2]) * inv
            + bx * bx
            + by * by
            + bz * bz,
        )
        mx, my, mz = s[4] * inv, s[5] * inv, s[6] * inv
        self.acc_var_m2_s4 = max(0.0, s[7] * inv - (mx * mx + my * my + mz * mz))
        fr = self._f_ref
        if self._g_ref > 0.0:
            fx, fy, fz = fr[0] + mx, fr[1] + my, fr[2] + mz
            self.acc_norm_dev_m_s2 = abs(math.sqrt(fx * fx + fy * fy + fz * fz) - self._g_ref)
        else:
            self.acc_norm_dev_m_s2 = 0.0
        oldest_slot = (self._head - n) % self._cap
        full = n >= 2 and t_ns - self._t[oldest_slot] >= self._full_ns
        self._means[slot] = (mx, my, mz)
        gt = self.gyro_tol_rad_s if self.at_rest else self.gyro_rest_tol_rad_s
        at = self.acc_tol_m_s2 if self.still else self.acc_rest_tol_m_s2
        gyro_quiet = self.gyro_ms_rad2_s2 <= gt * gt
        quiet = full and self.acc_var_m2_s4 <= at * at and self.acc_norm_dev_m_s2 <= at
        if not self.params.stabilised:
            quiet = quiet and gyro_quiet
        self._evaluate_still(quiet, inv, mx, my, mz, oldest_slot, dx, dy, dz)
        self.at_rest = self.still and gyro_quiet

    def _evaluate_still(
        self,
        quiet: bool,
        inv: float,
        mx: float,
        my: float,
        mz: float,
        oldest_slot: int,
        dx: float,
        dy: float,
        dz: float,
    ) -> None:
        s = self._sums
        if not quiet:
            self.still = False
            self.acc_shift_m_s2 = self.swing_rad = 0.0
            self._end_rest()
            return
        p = self.params
        rs = self._rest_sum
        # Standard error of a window mean: the shift thresholds are multiples of it.
        se = 3.0 * self._acc_rest_std_m_s2 * math.sqrt(inv)
        if self._rest_n == 0:
            # A rest begins if f has not moved over the last window either.
            ox, oy, oz = self._means[oldest_slot]
            ex, ey, ez = mx - ox, my - oy, mz - oz
            self.acc_shift_m_s2 = math.sqrt(ex * ex + ey * ey + ez * ez)
            if self.acc_shift_m_s2 > max(p.acc_floor_m_s2, p.enter_factor * se):
                return
            # Its reference is this window's mean.
            rs[0], rs[1], rs[2] = s[4], s[5], s[6]
            self._rest_n = self._n
            self.still = True
            self._swing(oldest_slot)
            return
        k = 1.0 / self._rest_n
        ex, ey, ez = mx - rs[0] * k, my - rs[1] * k, mz - rs[2] * k
        self.acc_shift_m_s2 = math.sqrt(ex * ex + ey * ey + ez * ez)
        if self.acc_shift_m_s2 > max(p.acc_floor_m_s2, p.exit_factor * se):
            self.still = False
            self.swing_rad = 0.0
            self._end_rest()
            return
        rs[0] += dx
        rs[1] += dy
        rs[2] += dz
        self._rest_n += 1
        self.still = True
        self._swing(oldest_slot)

    def _swing(self, oldest_slot: int) -> None:
        """The rotation angle over the window: 2 asin |vec(q₀⁻¹ q)|, q₀ its oldest
        sample's (a sway turns the body back and forth within its amplitude, a turn on
        by its rate × the window)."""
        a0, a1, a2, a3 = self._qs[oldest_slot]
        b0, b1, b2, b3 = self._q
        x = a0 * b1 - a1 * b0 - a2 * b3 + a3 * b2
        y = a0 * b2 + a1 * b3 - a2 * b0 - a3 * b1
        z = a0 * b3 - a1 * b2 + a2 * b1 - a3 * b0
        self.swing_rad = 2.0 * math.asin(min(1.0, math.sqrt(x * x + y * y + z * z)))


class _Compiled:
    """The detector's state as ``kernels.detect`` takes it."""

    __slots__ = ("d", "detect", "iv", "means", "qs", "ring", "ts")

    def __init__(self, detect: Callable[..., bool], cap: int, params: StationaryParams) -> None:
        self.detect = detect
        self.d = np.zeros(k_.N_D)
        self.iv = np.zeros(k_.N_I, dtype=np.int64)
        self.ring = np.zeros((cap, _FIELDS))
        self.means = np.zeros((cap, 3))
        self.ts = np.zeros(cap, dtype=np.int64)
        self.qs = np.zeros((cap, 4))
        self.d[k_.D_ENTER], self.d[k_.D_EXIT] = params.enter_factor, params.exit_factor
        self.d[k_.D_ACC_FLOOR] = params.acc_floor_m_s2
        self.iv[k_.I_WINDOW_NS] = round(params.window_s * 1e9)
        self.iv[k_.I_FULL_NS] = round(0.9 * params.window_s * 1e9)
        self.iv[k_.I_STABILISED] = int(params.stabilised)
