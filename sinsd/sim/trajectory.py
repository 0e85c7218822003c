"""Ground-truth motion of the simulated world: scenarios and their kinematics.

A :class:`Trajectory` answers, for any array of times ``t_s`` (float64 s), the
true state of the body: position ``p_n_m``, velocity ``v_n_m_s`` and kinematic
acceleration ``a_n_m_s2`` in the navigation frame (ENU), attitude ``q_nb``
(Hamilton, scalar first, body FLU to nav, published with w >= 0), the body
angular rate ``omega_b_rad_s`` of b relative to n, and the specific force
``f_b_m_s2 = C_bn (a_n - g_n)`` with ``g_n = [0, 0, -g]``. Everything comes
from closed-form profiles, so the quantities agree exactly: ``omega_b``
integrated reproduces ``q_nb`` and ``a_n`` integrated twice reproduces
``p_n``. Times outside ``[0, duration_s]`` are valid: every scenario is at
rest before 0; after ``duration_s`` chair, handheld and static stay at rest and
tumble keeps turning.

Motion is built from per-axis profiles whose rate moves between knots along
minimum-jerk blends (``s(τ) = 10τ³ - 15τ⁴ + 6τ⁵``), so the rate's first and
second derivatives are continuous: position is C³ and attitude angles C².
Attitude is yaw-pitch-roll, ``q_nb = q_z(ψ) ⊗ q_y(θ) ⊗ q_x(φ)``; its rate
formula has no singularity, only its inverse does, so any orientation works.

Beyond the named scenarios, :func:`make_planar_vehicle` builds a pushed chair or a
wheeled robot from an explicit :class:`PlanarPlan` (minimum-jerk and trapezoidal
moves along the heading, turns in place and while rolling, rocking, leaning, sway),
and :func:`bring_to_rest` slows any trajectory smoothly to a standstill; the random
scenario family (``sinsd.sim.family``) draws them.

Earth rotation is not part of ``omega_b_rad_s`` (the nav frame is treated as
inertial, as the article's navigator assumes). A gyro on the real Earth also
measures ``C_bn ω_ie``; a world that models it adds
:func:`earth_rate_b_rad_s`. The Coriolis term in ``f_b`` (``2 ω_ie × v``, about
10 µg at 1 m/s) is not modelled; the centripetal term is part of local g.
"""

from __future__ import annotations

import itertools
import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Final, Protocol

import numpy as np
from numpy.typing import ArrayLike

from sinsd.conventions import DEG, G0_M_S2
from sinsd.nav.quat import to_dcm as quat_to_dcm

G_N_M_S2: Final = np.array([0.0, 0.0, -G0_M_S2])
"""Gravity in the ENU nav frame, m/s² (points down)."""
G_N_M_S2.flags.writeable = False

EARTH_RATE_RAD_S: Final = 7.292115e-5
"""Earth's rotation rate relative to inertial space (WGS-84), rad/s."""

SCENARIOS: Final[tuple[str, ...]] = ("static", "chair", "tumble", "handheld")
"""Scenario names accepted by :func:`make_trajectory`."""

TRUTH_COLUMNS: Final[tuple[str, ...]] = (
    "t_s", "qw", "qx", "qy", "qz",
    "p_x_m", "p_y_m", "p_z_m", "v_x_m_s", "v_y_m_s", "v_z_m_s",
)  # fmt: skip
"""Column names of :meth:`TruthState.pose_table` (the leading columns of the truth CSV)."""

# Peak of the minimum-jerk blend's slope, max s'(τ) at τ = 1/2: a rate change Δr over
# h seconds has peak derivative 1.875 Δr / h.
_MINJERK_PEAK_SLOPE: Final = 1.875
# Step of the numerical path-length integral; |v| is smooth, so Simpson at this step
# is exact to far below a millimetre over an hour.
_PATH_STEP_S: Final = 0.005
_PATH_CHUNK: Final = 200_000
# Shortest interval between rate knots that a scenario builder creates.
_MIN_KNOT_GAP_S: Final = 0.1


# --------------------------------------------------------------------------------------
# Truth container


@dataclass(frozen=True, eq=False)
class TruthState:
    """True body state at N times; arrays are float64, nav frame ENU, body FLU."""

    t_s: np.ndarray
    """(N,) times, s."""
    p_n_m: np.ndarray
    """(N, 3) position, m."""
    v_n_m_s: np.ndarray
    """(N, 3) velocity, m/s."""
    a_n_m_s2: np.ndarray
    """(N, 3) kinematic acceleration (no gravity), m/s²."""
    q_nb: np.ndarray
    """(N, 4) attitude, body to nav, Hamilton scalar first, w >= 0."""
    omega_b_rad_s: np.ndarray
    """(N, 3) angular rate of b relative to n, body axes, rad/s."""
    f_b_m_s2: np.ndarray
    """(N, 3) specific force C_bn (a_n - g_n), body axes, m/s²."""

    def __len__(self) -> int:
        return int(self.t_s.shape[0])

    @property
    def C_nb(self) -> np.ndarray:
        """(N, 3, 3) direction cosine matrices mapping body to nav."""
        return quat_to_dcm(self.q_nb)

    def pose_table(self) -> np.ndarray:
        """(N, 11) rows ``t, q_nb, p_n, v_n`` in the order of :data:`TRUTH_COLUMNS`."""
        return np.column_stack((self.t_s, self.q_nb, self.p_n_m, self.v_n_m_s))


@dataclass(frozen=True)
class Segment:
    """A labelled interval of a scenario: ``rest``, ``push``, ``turn``, ``move`` or ``tumble``."""

    kind: str
    t_start_s: float
    t_end_s: float


# --------------------------------------------------------------------------------------
# Quaternion helpers (vectorised, Hamilton scalar first)


def _quat_from_ypr(yaw: np.ndarray, pitch: np.ndarray, roll: np.ndarray) -> np.ndarray:
    """q_z(yaw) ⊗ q_y(pitch) ⊗ q_x(roll), (N, 4), sign chosen so that w >= 0."""
    cy, sy = np.cos(0.5 * yaw), np.sin(0.5 * yaw)
    cp, sp = np.cos(0.5 * pitch), np.sin(0.5 * pitch)
    cr, sr = np.cos(0.5 * roll), np.sin(0.5 * roll)
    q = np.column_stack(
        (
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        )
    )
    q[q[:, 0] < 0.0] *= -1.0
    return q


def _body_rate_from_ypr(
    pitch: np.ndarray, roll: np.ndarray, yaw_d: np.ndarray, pitch_d: np.ndarray, roll_d: np.ndarray
) -> np.ndarray:
    """Body angular rate (N, 3) of the yaw-pitch-roll sequence from the angle rates."""
    sp, cp = np.sin(pitch), np.cos(pitch)
    sr, cr = np.sin(roll), np.cos(roll)
    return np.column_stack(
        (
            roll_d - yaw_d * sp,
            pitch_d * cr + yaw_d * cp * sr,
            -pitch_d * sr + yaw_d * cp * cr,
        )
    )


def _specific_force_b(q_nb: np.ndarray, a_n_m_s2: np.ndarray) -> np.ndarray:
    """C_bn (a_n - g_n) for (N, 4) attitudes and (N, 3) accelerations."""
    return np.einsum("nji,nj->ni", quat_to_dcm(q_nb), a_n_m_s2 - G_N_M_S2)


def earth_rate_b_rad_s(q_nb: np.ndarray, latitude_rad: float) -> np.ndarray:
    """Earth's rotation in body axes, C_bn ω_ie_n with ω_ie_n = Ω [0, cos L, sin L] (ENU), rad/s.

    Add it to ``omega_b_rad_s`` to get what a gyro measures on the rotating Earth.
    """
    omega_ie_n = EARTH_RATE_RAD_S * np.array([0.0, math.cos(latitude_rad), math.sin(latitude_rad)])
    c_nb = quat_to_dcm(np.atleast_2d(np.asarray(q_nb, dtype=np.float64)))
    return np.einsum("nji,j->ni", c_nb, omega_ie_n)


# --------------------------------------------------------------------------------------
# Scalar profiles


def _minjerk(tau: np.ndarray) -> tuple[np.ndarray, ...]:
    """Minimum-jerk blend on τ ∈ [0, 1]: (∫s, s, s', s'', s''')."""
    t2 = tau * tau
    one_m = 1.0 - tau
    s_int = t2 * t2 * (2.5 - 3.0 * tau + t2)
    s = t2 * tau * (10.0 - 15.0 * tau + 6.0 * t2)
    s1 = 30.0 * t2 * one_m * one_m
    s2 = 60.0 * tau * one_m * (1.0 - 2.0 * tau)
    s3 = 60.0 - 360.0 * tau + 360.0 * t2
    return s_int, s, s1, s2, s3


class _Channel(Protocol):
    def eval(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(value, first derivative, second derivative) at times t."""
        ...


class _RateProfile:
    """Scalar x(t) whose rate ẋ blends between knots (t_i, r_i) by minimum jerk.

    Before the first knot and after the last the rate is constant (r_0, r_last);
    ``x(t_0) = x0``. The integral of each blend is closed-form, so x is exact.
    """

    def __init__(self, t_knots: ArrayLike, rates: ArrayLike, x0: float = 0.0) -> None:
        t = np.asarray(t_knots, dtype=np.float64)
        r = np.asarray(rates, dtype=np.float64)
        if t.ndim != 1 or t.shape != r.shape or t.size == 0:
            raise ValueError("rate profile needs equal-length 1-D knot times and rates")
        if np.any(np.diff(t) <= 0.0):
            raise ValueError("rate profile knot times must be strictly increasing")
        self._t = t
        self._r = r
        self._h = np.diff(t)
        seg = self._h * 0.5 * (r[:-1] + r[1:])
        self._x = x0 + np.concatenate(([0.0], np.cumsum(seg)))

    def eval(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self.derivatives(t)[:3]

    def derivatives(self, t: np.ndarray) -> tuple[np.ndarray, ...]:
        """x and its first four time derivatives at times t."""
        t = np.asarray(t, dtype=np.float64)
        t_first, t_last = self._t[0], self._t[-1]
        if self._h.size == 0:
            x = self._x[0] + self._r[0] * (t - t_first)
            zero = np.zeros_like(t)
            return x, np.full_like(t, self._r[0]), zero, zero, zero
        i = np.clip(np.searchsorted(self._t, t, side="right") - 1, 0, self._h.size - 1)
        h = self._h[i]
        r0 = self._r[i]
        dr = self._r[i + 1] - r0
        tau = np.clip((t - self._t[i]) / h, 0.0, 1.0)
        s_int, s, s1, s2, s3 = _minjerk(tau)
        # Outside the knots τ is clipped to 0 or 1, where s' and s'' vanish but s''' does not.
        inside = (t >= t_first) & (t <= t_last)
        x = self._x[i] + h * (r0 * tau + dr * s_int)
        x1 = r0 + dr * s
        x2 = dr * s1 / h
        x3 = dr * s2 / (h * h)
        x4 = np.where(inside, dr * s3 / (h * h * h), 0.0)
        before = t < t_first
        after = t > t_last
        if np.any(before):
            x = np.where(before, self._x[0] + self._r[0] * (t - t_first), x)
        if np.any(after):
            x = np.where(after, self._x[-1] + self._r[-1] * (t - t_last), x)
        return x, x1, x2, x3, x4


class _Constant:
    def __init__(self, value: float) -> None:
        self._value = float(value)

    def eval(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = np.asarray(t, dtype=np.float64)
        return np.full_like(t, self._value), np.zeros_like(t), np.zeros_like(t)


class _WindowedSine:
    """x(t) = c + A w(t) sin(Ω (t - t0)); w rises 0 -> 1 over [t0, t0 + ramp] by minimum jerk."""

    def __init__(
        self, offset: float, amplitude: float, omega_rad_s: float, t0_s: float, ramp_s: float
    ) -> None:
        if ramp_s <= 0.0:
            raise ValueError("windowed sine needs ramp_s > 0")
        self._c, self._a, self._w = float(offset), float(amplitude), float(omega_rad_s)
        self._t0, self._ramp = float(t0_s), float(ramp_s)

    def eval(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = np.asarray(t, dtype=np.float64)
        tau = np.clip((t - self._t0) / self._ramp, 0.0, 1.0)
        _, w, w1, w2, _ = _minjerk(tau)
        w1 = w1 / self._ramp
        w2 = w2 / (self._ramp * self._ramp)
        ph = self._w * (t - self._t0)
        sn, cs = np.sin(ph), np.cos(ph)
        om = self._w
        x = self._c + self._a * w * sn
        x1 = self._a * (w1 * sn + w * om * cs)
        x2 = self._a * (w2 * sn + 2.0 * w1 * om * cs - w * om * om * sn)
        return x, x1, x2


class _SpiralPitch:
    """θ(t) = asin(Z w(t) T(Ω (t - t0))), T a smooth triangle wave of unit peak.

    With a steady roll, sin θ (the body-x component of the up direction) then moves at
    a nearly constant speed, so the up direction sweeps the sphere as an even spiral
    (equal time per equal area, by Archimedes). w rises 0 -> 1 by minimum jerk.
    """

    # Triangle wave to the fifth harmonic, normalised to a peak of 1.
    _H = np.array([1.0, -1.0 / 9.0, 1.0 / 25.0])
    _K = np.array([1.0, 3.0, 5.0])
    _PEAK = float(np.sum(_H * np.sin(_K * np.pi / 2.0)))

    def __init__(
        self, z_max: float, omega_rad_s: float, t0_s: float, ramp_s: float, phase_rad: float
    ) -> None:
        if not 0.0 <= z_max < 1.0 or ramp_s <= 0.0:
            raise ValueError("spiral pitch needs 0 <= z_max < 1 and ramp_s > 0")
        self._z, self._w, self._t0, self._ramp = z_max, omega_rad_s, t0_s, ramp_s
        self._ph = phase_rad

    def eval(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = np.asarray(t, dtype=np.float64)
        tau = np.clip((t - self._t0) / self._ramp, 0.0, 1.0)
        _, w, w1, w2, _ = _minjerk(tau)
        w1 = w1 / self._ramp
        w2 = w2 / (self._ramp * self._ramp)
        arg = (self._w * (t - self._t0) + self._ph)[:, None] * self._K
        k_om = self._K * self._w
        h = self._H / self._PEAK
        tri = np.sin(arg) @ h
        tri1 = np.cos(arg) @ (h * k_om)
        tri2 = -(np.sin(arg) @ (h * k_om * k_om))
        z = self._z * w * tri
        z1 = self._z * (w1 * tri + w * tri1)
        z2 = self._z * (w2 * tri + 2.0 * w1 * tri1 + w * tri2)
        c = np.sqrt(1.0 - z * z)
        return np.arcsin(z), z1 / c, (z2 + z * z1 * z1 / (c * c)) / c


class _ChairTilt:
    """Tilt angle of a pushed chair: rocking with along-track acceleration plus vibration.

    θ(t) = -k a(t) + A (u(t) / 1 m/s) sin(Ω t + φ), with u, a the along-track speed and
    acceleration, so the chair is exactly level and still whenever it stands.
    """

    def __init__(
        self,
        along: _RateProfile,
        rock_rad_per_m_s2: float,
        vib_amplitude_rad: float,
        vib_omega_rad_s: float,
        vib_phase_rad: float,
    ) -> None:
        self._along = along
        self._k = float(rock_rad_per_m_s2)
        self._a = float(vib_amplitude_rad)
        self._w = float(vib_omega_rad_s)
        self._ph = float(vib_phase_rad)

    def eval(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        _, u, a, j, snap = self._along.derivatives(t)
        om = self._w
        ph = om * t + self._ph
        sn, cs = np.sin(ph), np.cos(ph)
        x = -self._k * a + self._a * u * sn
        x1 = -self._k * j + self._a * (a * sn + u * om * cs)
        x2 = -self._k * snap + self._a * (j * sn + 2.0 * a * om * cs - u * om * om * sn)
        return x, x1, x2


# --------------------------------------------------------------------------------------
# Trajectories


def _as_times(t_s: ArrayLike) -> np.ndarray:
    t = np.atleast_1d(np.asarray(t_s, dtype=np.float64))
    if t.ndim != 1:
        raise ValueError(f"t_s must be a scalar or a 1-D array, got shape {t.shape}")
    if not np.all(np.isfinite(t)):
        raise ValueError("t_s contains non-finite times")
    return t


def _check_duration(duration_s: float) -> float:
    d = float(duration_s)
    if not (math.isfinite(d) and d > 0.0):
        raise ValueError(f"duration_s must be a positive finite number, got {duration_s!r}")
    return d


class Trajectory(ABC):
    """Ground truth of one scenario, queried at arbitrary times (vectorised)."""

    def __init__(self, name: str, duration_s: float, segments: tuple[Segment, ...]) -> None:
        self._name = name
        self._duration_s = _check_duration(duration_s)
        self._segments = segments

    @property
    def name(self) -> str:
        """Scenario name."""
        return self._name

    @property
    def duration_s(self) -> float:
        """Length of the designed motion, s; the scenario starts at t = 0."""
        return self._duration_s

    @property
    def segments(self) -> tuple[Segment, ...]:
        """Labelled intervals in time order, covering [0, duration_s]."""
        return self._segments

    @abstractmethod
    def _motion(
        self, t: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(p_n, v_n, a_n, q_nb with w >= 0, omega_b) at 1-D times t."""

    def truth(self, t_s: ArrayLike) -> TruthState:
        """True state at times ``t_s`` (scalar or 1-D array, s)."""
        t = _as_times(t_s)
        p, v, a, q, omega = self._motion(t)
        return TruthState(
            t_s=t,
            p_n_m=p,
            v_n_m_s=v,
            a_n_m_s2=a,
            q_nb=q,
            omega_b_rad_s=omega,
            f_b_m_s2=_specific_force_b(q, a),
        )

    def path_length_m(self, t_end_s: float | None = None, t_start_s: float = 0.0) -> float:
        """Distance travelled along the path between two times, m (∫|v| dt, Simpson)."""
        t1 = self._duration_s if t_end_s is None else float(t_end_s)
        t0 = float(t_start_s)
        if t1 < t0:
            raise ValueError(f"path_length_m: t_end_s {t1} is before t_start_s {t0}")
        if t1 == t0:
            return 0.0
        n_int = max(2, 2 * math.ceil((t1 - t0) / (2.0 * _PATH_STEP_S)))
        h = (t1 - t0) / n_int
        total = 0.0
        # Simpson weights 1,4,2,4,...,4,1 over n_int + 1 nodes, evaluated in chunks.
        for start in range(0, n_int + 1, _PATH_CHUNK):
            k = np.arange(start, min(start + _PATH_CHUNK, n_int + 1))
            speed = np.linalg.norm(self._motion(t0 + k * h)[1], axis=1)
            w = np.where(k % 2 == 1, 4.0, 2.0)
            w[(k == 0) | (k == n_int)] = 1.0
            total += float(np.dot(w, speed))
        return total * h / 3.0


class StaticTrajectory(Trajectory):
    """At rest at a fixed position and attitude (default: level, x east, at the origin)."""

    def __init__(
        self,
        duration_s: float,
        q_nb: ArrayLike = (1.0, 0.0, 0.0, 0.0),
        p_n_m: ArrayLike = (0.0, 0.0, 0.0),
    ) -> None:
        q = np.asarray(q_nb, dtype=np.float64).reshape(-1)
        p = np.asarray(p_n_m, dtype=np.float64).reshape(-1)
        if q.shape != (4,) or not np.all(np.isfinite(q)) or np.linalg.norm(q) < 1e-9:
            raise ValueError(f"q_nb must be a finite non-zero quaternion [w,x,y,z], got {q_nb!r}")
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError(f"p_n_m must be a finite 3-vector, got {p_n_m!r}")
        q = q / np.linalg.norm(q)
        self._q = -q if q[0] < 0.0 else q
        self._p = p
        d = _check_duration(duration_s)
        super().__init__("static", d, (Segment("rest", 0.0, d),))

    def _motion(self, t):
        n = t.shape[0]
        zeros = np.zeros((n, 3))
        return np.tile(self._p, (n, 1)), zeros, zeros.copy(), np.tile(self._q, (n, 1)), zeros.copy()


class _ProfileTrajectory(Trajectory):
    """Position from three per-axis channels, attitude from yaw, pitch and roll channels."""

    def __init__(
        self,
        name: str,
        duration_s: float,
        segments: tuple[Segment, ...],
        position: tuple[_Channel, _Channel, _Channel],
        yaw: _Channel,
        pitch: _Channel,
        roll: _Channel,
    ) -> None:
        super().__init__(name, duration_s, segments)
        self._pos = position
        self._yaw, self._pitch, self._roll = yaw, pitch, roll

    def _motion(self, t):
        pva = [ch.eval(t) for ch in self._pos]
        p = np.column_stack([c[0] for c in pva])
        v = np.column_stack([c[1] for c in pva])
        a = np.column_stack([c[2] for c in pva])
        yaw, yaw_d, _ = self._yaw.eval(t)
        pitch, pitch_d, _ = self._pitch.eval(t)
        roll, roll_d, _ = self._roll.eval(t)
        q = _quat_from_ypr(yaw, pitch, roll)
        omega = _body_rate_from_ypr(pitch, roll, yaw_d, pitch_d, roll_d)
        return p, v, a, q, omega


# --------------------------------------------------------------------------------------
# Scenario parameters and builders


def _check_range(name: str, lo_hi: tuple[float, float], lo_min: float = 0.0) -> None:
    lo, hi = lo_hi
    if not (math.isfinite(lo) and math.isfinite(hi) and lo_min <= lo <= hi):
        raise ValueError(f"{name} must be a finite range ({lo_min} <= lo <= hi), got {lo_hi!r}")


@dataclass(frozen=True)
class ChairParams:
    """The article's pushed chair on a planar floor. Ranges are (lo, hi), drawn uniformly."""

    initial_rest_s: tuple[float, float] = (10.0, 15.0)
    speed_m_s: tuple[float, float] = (0.3, 1.0)
    """Glide speed range."""
    speed_jitter_m_s: float = 0.1
    """Largest speed change between glide knots (the pusher's uneven effort); 0 = steady."""
    glide_knot_spacing_s: float = 1.5
    glide_s: tuple[float, float] = (1.0, 6.0)
    ramp_s: tuple[float, float] = (1.0, 2.5)
    """Speed-up and slow-down durations, lengthened when needed to respect accel_max."""
    accel_max_m_s2: float = 0.9
    rest_s: tuple[float, float] = (2.0, 5.0)
    """Stop after each push."""
    turn_probability: float = 0.5
    """Chance of a turn in place at each stop."""
    turn_angles_rad: tuple[float, ...] = (math.pi / 2, -math.pi / 2)
    turn_mean_rate_rad_s: tuple[float, float] = (30.0 * DEG, 45.0 * DEG)
    rest_after_turn_s: tuple[float, float] = (1.0, 3.0)
    rock_rad_per_m_s2: float = 0.5 * DEG
    """Pitch of the chair per m/s² of along-track acceleration (nose up when speeding up)."""
    vibration_rad: float = 0.02 * DEG
    """Roll and pitch vibration amplitude at 1 m/s (proportional to speed)."""
    vibration_hz: tuple[float, float] = (7.0, 12.0)

    def __post_init__(self) -> None:
        _check_range("initial_rest_s", self.initial_rest_s, lo_min=1e-3)
        _check_range("speed_m_s", self.speed_m_s, lo_min=1e-6)
        _check_range("glide_s", self.glide_s)
        _check_range("ramp_s", self.ramp_s, lo_min=1e-3)
        _check_range("rest_s", self.rest_s, lo_min=1e-3)
        _check_range("turn_mean_rate_rad_s", self.turn_mean_rate_rad_s, lo_min=1e-6)
        _check_range("rest_after_turn_s", self.rest_after_turn_s, lo_min=1e-3)
        _check_range("vibration_hz", self.vibration_hz, lo_min=0.0)
        if not self.accel_max_m_s2 > 0.0:
            raise ValueError(f"accel_max_m_s2 must be > 0, got {self.accel_max_m_s2}")
        if not 0.0 <= self.turn_probability <= 1.0:
            raise ValueError(f"turn_probability must be in [0, 1], got {self.turn_probability}")
        if self.turn_probability > 0.0 and not self.turn_angles_rad:
            raise ValueError("turn_angles_rad is empty but turn_probability > 0")
        if self.speed_jitter_m_s < 0.0 or self.glide_knot_spacing_s <= 0.0:
            raise ValueError("speed_jitter_m_s must be >= 0 and glide_knot_spacing_s > 0")


@dataclass(frozen=True)
class TumbleParams:
    """Slow rotation through all orientations at a fixed position (magnetometer calibration)."""

    initial_rest_s: float = 10.0
    ramp_s: float = 3.0
    """Time to blend from rest into the full motion."""
    roll_rate_rad_s: tuple[float, float] = (55.0 * DEG, 65.0 * DEG)
    """Continuous roll; its sign is drawn at random."""
    pitch_max_rad: float = 80.0 * DEG
    """Pitch sweeps ±pitch_max_rad so that sin(pitch) moves evenly (a spiral of the up axis)."""
    sweep_half_period_s: tuple[float, float] = (40.0, 50.0)
    """Time for one sweep from -pitch_max_rad to +pitch_max_rad."""
    yaw_amplitude_rad: float = 90.0 * DEG
    yaw_period_s: tuple[float, float] = (40.0, 54.0)

    def __post_init__(self) -> None:
        if self.initial_rest_s <= 0.0 or self.ramp_s <= 0.0:
            raise ValueError("TumbleParams: initial_rest_s and ramp_s must be > 0")
        if not 0.0 <= self.pitch_max_rad < 0.5 * math.pi:
            raise ValueError(f"pitch_max_rad must be in [0, π/2), got {self.pitch_max_rad}")
        _check_range("roll_rate_rad_s", self.roll_rate_rad_s)
        _check_range("sweep_half_period_s", self.sweep_half_period_s, lo_min=1e-3)
        _check_range("yaw_period_s", self.yaw_period_s, lo_min=1e-3)


@dataclass(frozen=True)
class HandheldParams:
    """Free 3-D hand motion: straight moves with simultaneous rotations, and rests."""

    initial_rest_s: tuple[float, float] = (10.0, 12.0)
    move_s: tuple[float, float] = (2.0, 5.0)
    rest_s: tuple[float, float] = (2.0, 4.0)
    box_half_m: tuple[float, float, float] = (0.4, 0.4, 0.25)
    """Targets are drawn uniformly in this box around the start (tens of cm)."""
    accel_max_m_s2: float = 2.0
    """Moves are lengthened so the peak acceleration stays below this."""
    tilt_max_rad: float = 40.0 * DEG
    """Roll and pitch targets are drawn in ±tilt_max_rad."""
    yaw_step_max_rad: float = 90.0 * DEG

    def __post_init__(self) -> None:
        _check_range("initial_rest_s", self.initial_rest_s, lo_min=1e-3)
        _check_range("move_s", self.move_s, lo_min=1e-3)
        _check_range("rest_s", self.rest_s, lo_min=1e-3)
        if min(self.box_half_m) < 0.0 or self.accel_max_m_s2 <= 0.0:
            raise ValueError("box_half_m must be >= 0 and accel_max_m_s2 > 0")


def _ramp_time(rng: np.random.Generator, lo_hi: tuple[float, float], dv: float, a_max: float):
    return max(float(rng.uniform(*lo_hi)), _MINJERK_PEAK_SLOPE * abs(dv) / a_max)


def make_chair(duration_s: float, seed: int, params: ChairParams | None = None) -> Trajectory:
    """The article's chair: initial rest, then pushes, stops and turns in place (yaw only).

    Pushes are straight: speed up, glide at 0.3–1 m/s with mild speed changes, slow down
    to a stop, rest. Turns happen only during a stop, with rests on both sides. The last
    stop may be longer so that the scenario ends at rest exactly at ``duration_s``.
    z stays 0; tilt comes only from rocking and speed-proportional vibration.
    """
    P = params or ChairParams()
    d = _check_duration(duration_s)
    rng = np.random.default_rng(seed)
    a_max = P.accel_max_m_s2
    v_min = P.speed_m_s[0]
    ramp_min = max(P.ramp_s[0], _MINJERK_PEAK_SLOPE * v_min / a_max)
    min_push = 2.0 * ramp_min + P.rest_s[0]
    rest0 = float(rng.uniform(*P.initial_rest_s))
    if d < P.initial_rest_s[0] + min_push:
        raise ValueError(
            f"chair needs duration_s >= {P.initial_rest_s[0] + min_push:.1f} s "
            f"(initial rest and one push), got {d}"
        )
    rest0 = min(rest0, d - min_push)
    heading = float(rng.uniform(-math.pi, math.pi))
    psi0 = heading

    # Along-track speed knots, heading of each knot's push, yaw-rate knots.
    sp_t, sp_v, sp_h = [0.0], [0.0], [heading]
    yr_t, yr_r = [0.0], [0.0]
    segments = [Segment("rest", 0.0, rest0)]
    cursor = rest0
    first = True
    while True:
        if not first and rng.random() < P.turn_probability:
            dpsi = float(rng.choice(np.asarray(P.turn_angles_rad)))
            t_turn = abs(dpsi) / float(rng.uniform(*P.turn_mean_rate_rad_s))
            rest_after = float(rng.uniform(*P.rest_after_turn_s))
            if t_turn > 0.0 and cursor + t_turn + rest_after + min_push <= d:
                yr_t += [cursor, cursor + 0.5 * t_turn, cursor + t_turn]
                yr_r += [0.0, 2.0 * dpsi / t_turn, 0.0]
                segments.append(Segment("turn", cursor, cursor + t_turn))
                segments.append(Segment("rest", cursor + t_turn, cursor + t_turn + rest_after))
                heading += dpsi
                cursor += t_turn + rest_after
        first = False

        # Plan a push: speed-up, glide knots, slow-down; shrink the glide to fit.
        v0 = float(rng.uniform(*P.speed_m_s))
        glide = float(rng.uniform(*P.glide_s))
        speeds = [v0]
        for _ in range(max(1, round(glide / P.glide_knot_spacing_s))):
            dv = float(rng.uniform(-P.speed_jitter_m_s, P.speed_jitter_m_s))
            speeds.append(float(np.clip(speeds[-1] + dv, *P.speed_m_s)))
        t_up = _ramp_time(rng, P.ramp_s, v0, a_max)
        t_down = _ramp_time(rng, P.ramp_s, speeds[-1], a_max)
        rest = float(rng.uniform(*P.rest_s))
        # Glide knots must be far enough apart for their speed change to respect a_max.
        gaps = [_MINJERK_PEAK_SLOPE * abs(b - a) / a_max for a, b in itertools.pairwise(speeds)]
        min_glide = sum(gaps) + _MIN_KNOT_GAP_S * len(gaps)
        avail = d - cursor - t_up - t_down - P.rest_s[0]
        if avail < min_glide:
            # Near the end: a steady glide with the shortest ramps, or no push at all.
            speeds, gaps = [v0], []
            t_up = t_down = max(P.ramp_s[0], _MINJERK_PEAK_SLOPE * v0 / a_max)
            avail = d - cursor - t_up - t_down - P.rest_s[0]
            if avail < 0.0:
                break
            min_glide = 0.0
        glide = float(np.clip(glide, min_glide, avail))
        t_start = cursor
        sp_t.append(cursor)
        sp_v.append(0.0)
        sp_h.append(heading)
        cursor += t_up
        sp_t.append(cursor)
        sp_v.append(speeds[0])
        sp_h.append(heading)
        if gaps:
            slack = (glide - sum(gaps)) / len(gaps)  # >= _MIN_KNOT_GAP_S
            for gap, v in zip(gaps, speeds[1:], strict=True):
                cursor += gap + slack
                sp_t.append(cursor)
                sp_v.append(v)
                sp_h.append(heading)
        elif glide >= _MIN_KNOT_GAP_S:
            cursor += glide
            sp_t.append(cursor)
            sp_v.append(speeds[0])
            sp_h.append(heading)
        cursor += t_down
        sp_t.append(cursor)
        sp_v.append(0.0)
        sp_h.append(heading)
        segments.append(Segment("push", t_start, cursor))
        rest = min(rest, d - cursor)
        segments.append(Segment("rest", cursor, cursor + rest))
        cursor += rest
        if d - cursor < min_push:
            break
    if cursor < d:
        last = segments[-1]
        segments[-1] = Segment("rest", last.t_start_s, d)

    sp_t_a = np.asarray(sp_t)
    sp_v_a = np.asarray(sp_v)
    sp_h_a = np.asarray(sp_h)
    along = _RateProfile(sp_t_a, sp_v_a)
    px = _RateProfile(sp_t_a, sp_v_a * np.cos(sp_h_a))
    py = _RateProfile(sp_t_a, sp_v_a * np.sin(sp_h_a))
    yaw = _RateProfile(yr_t, yr_r, x0=psi0)
    f_pitch = float(rng.uniform(*P.vibration_hz))
    f_roll = float(rng.uniform(*P.vibration_hz))
    pitch = _ChairTilt(
        along,
        P.rock_rad_per_m_s2,
        P.vibration_rad,
        2.0 * math.pi * f_pitch,
        float(rng.uniform(0.0, 2.0 * math.pi)),
    )
    roll = _ChairTilt(
        along, 0.0, P.vibration_rad, 2.0 * math.pi * f_roll, float(rng.uniform(0.0, 2.0 * math.pi))
    )
    return _ProfileTrajectory(
        "chair", d, tuple(segments), (px, py, _Constant(0.0)), yaw, pitch, roll
    )


def make_tumble(duration_s: float, seed: int, params: TumbleParams | None = None) -> Trajectory:
    """Initial rest, then steady roll with a spiral pitch sweep (±80°) and yaw, position fixed.

    Of 288 equal-area cells of the sphere, the body-frame gravity direction visits
    about 85–95 % within 90 s of motion, the field direction about 80–90 % in two minutes.
    The initial attitude is level with a random heading.
    """
    P = params or TumbleParams()
    d = _check_duration(duration_s)
    if d <= P.initial_rest_s + P.ramp_s:
        raise ValueError(
            f"tumble needs duration_s > {P.initial_rest_s + P.ramp_s:.1f} s "
            f"(initial rest and ramp), got {d}"
        )
    rng = np.random.default_rng(seed)
    t0 = P.initial_rest_s
    psi0 = float(rng.uniform(-math.pi, math.pi))
    roll_rate = float(rng.uniform(*P.roll_rate_rad_s)) * float(rng.choice([-1.0, 1.0]))
    w_sweep = math.pi / float(rng.uniform(*P.sweep_half_period_s))
    w_yaw = 2.0 * math.pi / float(rng.uniform(*P.yaw_period_s))
    roll = _RateProfile([t0, t0 + P.ramp_s], [0.0, roll_rate])
    pitch = _SpiralPitch(math.sin(P.pitch_max_rad), w_sweep, t0, P.ramp_s, 0.0)
    yaw = _WindowedSine(psi0, P.yaw_amplitude_rad, w_yaw, t0, P.ramp_s)
    zero = _Constant(0.0)
    segments = (Segment("rest", 0.0, t0), Segment("tumble", t0, d))
    return _ProfileTrajectory("tumble", d, segments, (zero, zero, zero), yaw, pitch, roll)


def make_handheld(duration_s: float, seed: int, params: HandheldParams | None = None) -> Trajectory:
    """Initial rest, then straight moves of tens of cm with simultaneous rotations, and rests.

    Each move goes rest to rest along a straight line (so the path length is the sum of
    the move lengths) while roll, pitch and yaw blend to new targets.
    """
    P = params or HandheldParams()
    d = _check_duration(duration_s)
    min_move = P.move_s[0] + P.rest_s[0]
    if d < P.initial_rest_s[0] + min_move:
        raise ValueError(
            f"handheld needs duration_s >= {P.initial_rest_s[0] + min_move:.1f} s "
            f"(initial rest and one move), got {d}"
        )
    rng = np.random.default_rng(seed)
    rest0 = min(float(rng.uniform(*P.initial_rest_s)), d - min_move)
    box = np.asarray(P.box_half_m)
    knots_t = [0.0]
    rates = [np.zeros(6)]  # x, y, z, yaw, pitch, roll
    pos = np.zeros(3)
    ang = np.array([float(rng.uniform(-math.pi, math.pi)), 0.0, 0.0])
    ang0 = ang.copy()
    segments = [Segment("rest", 0.0, rest0)]
    cursor = rest0
    while d - cursor >= min_move:
        target = rng.uniform(-box, box)
        dp = target - pos
        dist = float(np.linalg.norm(dp))
        # Peak acceleration of a rest-to-rest move of length L over T is 7.5 L / T².
        t_move = max(float(rng.uniform(*P.move_s)), math.sqrt(7.5 * dist / P.accel_max_m_s2))
        rest = float(rng.uniform(*P.rest_s))
        if cursor + t_move + P.rest_s[0] > d:
            t_move = d - cursor - P.rest_s[0]
            if t_move < math.sqrt(7.5 * dist / P.accel_max_m_s2):
                break
        new_ang = np.array(
            [
                ang[0] + float(rng.uniform(-P.yaw_step_max_rad, P.yaw_step_max_rad)),
                float(rng.uniform(-P.tilt_max_rad, P.tilt_max_rad)),
                float(rng.uniform(-P.tilt_max_rad, P.tilt_max_rad)),
            ]
        )
        delta = np.concatenate((dp, new_ang - ang))
        knots_t += [cursor, cursor + 0.5 * t_move, cursor + t_move]
        rates += [np.zeros(6), 2.0 * delta / t_move, np.zeros(6)]
        segments.append(Segment("move", cursor, cursor + t_move))
        cursor += t_move
        rest = min(rest, d - cursor)
        segments.append(Segment("rest", cursor, cursor + rest))
        cursor += rest
        pos, ang = target, new_ang
    if cursor < d:
        last = segments[-1]
        segments[-1] = Segment("rest", last.t_start_s, d)
    kt = np.asarray(knots_t)
    kr = np.asarray(rates)
    ch = [_RateProfile(kt, kr[:, i], x0=x0) for i, x0 in enumerate((0.0, 0.0, 0.0, *ang0))]
    return _ProfileTrajectory(
        "handheld", d, tuple(segments), (ch[0], ch[1], ch[2]), ch[3], ch[4], ch[5]
    )


# --------------------------------------------------------------------------------------
# Planar vehicles (pushed chairs, wheeled robots) and bringing any motion to rest
#
# A planar vehicle moves forward along its heading ψ at a speed u(t) >= 0 on a level
# floor: v_n = u [cos ψ, sin ψ, 0]. The speed is a sum of rest-to-rest moves (overlapping
# moves make an irregular push); the heading changes by turns, in place (u = 0) or while
# rolling. Position is the integral of v_n, exact to far below a micrometre (Gauss–Legendre
# on a fine grid, quintic Hermite between its nodes). Tilt: pitch follows the along-track
# acceleration (rocking), roll the lateral acceleration (leaning out of a turn), both plus
# a speed-proportional wheel vibration and an optional sway that goes on at rest too.

_GL_X, _GL_W = np.polynomial.legendre.leggauss(4)
_PLANAR_GRID_S: Final = 0.02
"""Cell of the position integral's grid, s."""


@dataclass(frozen=True)
class MinJerkMove:
    """A rest-to-rest minimum-jerk move along the heading: distance ``L·s((t − t0)/T)``.

    Peak speed 1.875 L/T at mid-move, peak acceleration 5.77 L/T²; the acceleration
    starts from zero (a gentle start), the jerk does not.
    """

    t_start_s: float
    duration_s: float
    length_m: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.t_start_s) and self.duration_s > 0.0 and self.length_m >= 0.0):
            raise ValueError(f"MinJerkMove needs finite t_start_s, T > 0 and L >= 0: {self}")

    @property
    def t_end_s(self) -> float:
        return self.t_start_s + self.duration_s

    def speed(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(u, u', u'') at times t inside the move."""
        T = self.duration_s
        _, _, s1, s2, s3 = _minjerk((t - self.t_start_s) / T)
        L = self.length_m
        return L * s1 / T, L * s2 / (T * T), L * s3 / (T * T * T)


@dataclass(frozen=True)
class TrapezoidMove:
    """A motion controller's rest-to-rest profile: trapezoidal speed with jerk-limited corners.

    The acceleration blends from 0 to ``accel_m_s2`` in ``jerk_s`` (minimum jerk), holds,
    and blends back, so the speed reaches ``speed_m_s`` after ``ramp_s``; it cruises for
    ``cruise_s`` and comes down the same way.
    """

    t_start_s: float
    speed_m_s: float
    accel_m_s2: float
    jerk_s: float
    cruise_s: float

    def __post_init__(self) -> None:
        ok = (
            math.isfinite(self.t_start_s)
            and self.speed_m_s > 0.0
            and self.accel_m_s2 > 0.0
            and 0.0 < self.jerk_s <= self.speed_m_s / self.accel_m_s2
            and self.cruise_s >= 0.0
        )
        if not ok:
            raise ValueError(
                f"TrapezoidMove needs speed, accel > 0, 0 < jerk_s <= speed/accel, cruise >= 0: "
                f"{self}"
            )

    @property
    def ramp_s(self) -> float:
        return self.speed_m_s / self.accel_m_s2 + self.jerk_s

    @property
    def duration_s(self) -> float:
        return 2.0 * self.ramp_s + self.cruise_s

    @property
    def t_end_s(self) -> float:
        return self.t_start_s + self.duration_s

    def _profile(self) -> _RateProfile:
        t0, r, j, a = self.t_start_s, self.ramp_s, self.jerk_s, self.accel_m_s2
        t2 = t0 + r + self.cruise_s
        knots = [t0, t0 + j, t0 + r - j, t0 + r, t2, t2 + j, t2 + r - j, t2 + r]
        accel = [0.0, a, a, 0.0, 0.0, -a, -a, 0.0]
        # Equal knots (no hold, no cruise) carry the same rate: merge them.
        kt, ka = [knots[0]], [accel[0]]
        for tk, ak in zip(knots[1:], accel[1:], strict=True):
            if tk > kt[-1]:
                kt.append(tk)
                ka.append(ak)
        return _RateProfile(kt, ka)

    def speed(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(u, u', u'') at times t inside the move."""
        u, u1, u2, _, _ = self._profile().derivatives(t)
        return u, u1, u2


PlanarMove = MinJerkMove | TrapezoidMove


@dataclass(frozen=True)
class Turn:
    """A heading change of ``angle_rad`` over ``duration_s`` from ``t_start_s``.

    The yaw rate blends up by minimum jerk, holds for the share ``plateau`` of the turn
    (0: a bell-shaped rate; towards 1: a steady arc) and blends back down.
    """

    t_start_s: float
    duration_s: float
    angle_rad: float
    plateau: float = 0.0

    def __post_init__(self) -> None:
        ok = (
            math.isfinite(self.t_start_s)
            and self.duration_s > 0.0
            and math.isfinite(self.angle_rad)
            and 0.0 <= self.plateau < 1.0
        )
        if not ok:
            raise ValueError(f"Turn needs finite times, duration > 0, 0 <= plateau < 1: {self}")

    @property
    def t_end_s(self) -> float:
        return self.t_start_s + self.duration_s

    def knots(self) -> tuple[list[float], list[float]]:
        """Yaw-rate knots (times, rates) of this turn."""
        t0, T = self.t_start_s, self.duration_s
        if self.plateau == 0.0:
            return [t0, t0 + 0.5 * T, t0 + T], [0.0, 2.0 * self.angle_rad / T, 0.0]
        b = 0.5 * (1.0 - self.plateau) * T
        r = self.angle_rad / (T - b)
        return [t0, t0 + b, t0 + T - b, t0 + T], [0.0, r, r, 0.0]


@dataclass(frozen=True)
class PlanarPlan:
    """Everything that makes a planar vehicle's motion; angles in rad, in time order."""

    heading_rad: float
    """Initial heading (ENU: 0 is east, counter-clockwise)."""
    moves: tuple[PlanarMove, ...]
    turns: tuple[Turn, ...] = ()
    """Must not overlap one another."""
    pitch_per_accel_rad_s2_m: float = 0.0
    """Pitch per m/s² of along-track acceleration (nose up while speeding up)."""
    rock_window_s: float = 0.0
    """The pitch follows the acceleration averaged over this window, ``(u(t) − u(t − w))/w``
    (a suspension's lag; it keeps the pitch rate continuous where the jerk jumps, as at
    the start of a minimum-jerk move); 0: the acceleration itself."""
    roll_per_lateral_accel_rad_s2_m: float = 0.0
    """Roll per m/s² of lateral acceleration (leaning out of the turn)."""
    vibration_rad_s_m: float = 0.0
    """Roll and pitch vibration amplitude per m/s of speed (the wheels on the floor)."""
    vibration_hz: tuple[float, float] = (10.0, 10.0)
    """Pitch, roll vibration frequencies."""
    vibration_phase_rad: tuple[float, float] = (0.0, 0.0)
    sway_rad: tuple[float, float] = (0.0, 0.0)
    """Pitch, roll amplitude of a sway that goes on at all times, at rest too."""
    sway_hz: tuple[float, float] = (1.0, 1.0)
    sway_phase_rad: tuple[float, float] = (0.0, 0.0)


class PlanarVehicleTrajectory(Trajectory):
    """A vehicle on a level floor moving along its heading (see :class:`PlanarPlan`).

    Segments: ``move`` while the speed is non-zero (turns included), ``turn`` for turns in
    place, ``rest`` otherwise (a sway does not make a rest a motion). Every move and turn
    lies in [0, duration_s], so the vehicle is at rest (sway aside) before and after.
    """

    def __init__(self, name: str, duration_s: float, plan: PlanarPlan) -> None:
        d = _check_duration(duration_s)
        for m in (*plan.moves, *plan.turns):
            if m.t_start_s < 0.0 or m.t_end_s > d:
                raise ValueError(f"{name}: {m} is not inside [0, {d}] s")
        turns = sorted(plan.turns, key=lambda x: x.t_start_s)
        for a, b in itertools.pairwise(turns):
            if b.t_start_s < a.t_end_s:
                raise ValueError(f"{name}: turns overlap: {a} and {b}")
        kt, kr = [0.0], [0.0]
        for turn in turns:
            tt, rr = turn.knots()
            for tk, rk in zip(tt, rr, strict=True):
                if tk > kt[-1]:
                    kt.append(tk)
                    kr.append(rk)
        self.plan = plan
        self._moves = tuple(plan.moves)
        self._yaw = _RateProfile(kt, kr, x0=plan.heading_rad)
        super().__init__(name, d, _planar_segments(d, self._moves, turns))
        # Position at grid nodes by Gauss–Legendre, between them by quintic Hermite
        # interpolation of the nodes' exact position, velocity and acceleration.
        n_cells = max(1, math.ceil(d / _PLANAR_GRID_S))
        self._grid_h = d / n_cells
        nodes = np.arange(n_cells + 1) * self._grid_h
        cells = self._integrate(nodes[:-1], nodes[1:])
        self._grid_p = np.vstack((np.zeros((1, 2)), np.cumsum(cells, axis=0)))
        _, v, a = self._kinematics_2d(nodes)
        self._grid_v = v
        self._grid_a = a

    def _speed(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        u, u1, u2 = np.zeros_like(t), np.zeros_like(t), np.zeros_like(t)
        for m in self._moves:
            inside = (t > m.t_start_s) & (t < m.t_end_s)
            if np.any(inside):
                a, b, c = m.speed(t[inside])
                u[inside] += a
                u1[inside] += b
                u2[inside] += c
        return u, u1, u2

    def _velocity_2d(self, t: np.ndarray) -> np.ndarray:
        u = self._speed(t)[0]
        psi = self._yaw.derivatives(t)[0]
        return np.column_stack((u * np.cos(psi), u * np.sin(psi)))

    def _kinematics_2d(self, t: np.ndarray) -> tuple[np.ndarray, ...]:
        """(speed terms, horizontal velocity, horizontal acceleration) at times t."""
        u, u1, u2 = self._speed(t)
        psi, psi1, psi2, _, _ = self._yaw.derivatives(t)
        c, s = np.cos(psi), np.sin(psi)
        v = np.column_stack((u * c, u * s))
        a = np.column_stack((u1 * c - u * psi1 * s, u1 * s + u * psi1 * c))
        return (u, u1, u2, psi, psi1, psi2), v, a

    def _integrate(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """∫_a^b v_n dt (horizontal), (N, 2), by 4-point Gauss–Legendre per interval."""
        half = 0.5 * (b - a)
        mid = 0.5 * (b + a)
        t = (mid[:, None] + half[:, None] * _GL_X).reshape(-1)
        v = self._velocity_2d(t).reshape(a.shape[0], _GL_X.size, 2)
        return half[:, None] * np.einsum("k,nkc->nc", _GL_W, v)

    def _position_2d(self, t: np.ndarray) -> np.ndarray:
        """Quintic Hermite between the grid nodes (error far below a micrometre)."""
        n_cells = self._grid_p.shape[0] - 1
        h = self._grid_h
        tc = np.clip(t, 0.0, self.duration_s)
        k = np.clip(np.floor(tc / h).astype(np.int64), 0, n_cells - 1)
        x = ((tc - k * h) / h)[:, None]
        x2 = x * x
        x3 = x2 * x
        x4 = x3 * x
        x5 = x4 * x
        h0 = 1.0 - 10.0 * x3 + 15.0 * x4 - 6.0 * x5
        h1 = x - 6.0 * x3 + 8.0 * x4 - 3.0 * x5
        h2 = 0.5 * (x2 - 3.0 * x3 + 3.0 * x4 - x5)
        h3 = 10.0 * x3 - 15.0 * x4 + 6.0 * x5
        h4 = -4.0 * x3 + 7.0 * x4 - 3.0 * x5
        h5 = 0.5 * (x3 - 2.0 * x4 + x5)
        P, V, A = self._grid_p, self._grid_v, self._grid_a
        return (
            h0 * P[k]
            + h1 * (h * V[k])
            + h2 * (h * h * A[k])
            + h3 * P[k + 1]
            + h4 * (h * V[k + 1])
            + h5 * (h * h * A[k + 1])
        )

    def _motion(self, t):
        P = self.plan
        (u, u1, u2, psi, psi1, psi2), v2, a2 = self._kinematics_2d(t)
        zero = np.zeros_like(t)
        p = np.column_stack((self._position_2d(t), zero))
        v = np.column_stack((v2, zero))
        a = np.column_stack((a2, zero))
        k_rock = P.pitch_per_accel_rad_s2_m
        if P.rock_window_s > 0.0 and k_rock:
            w = P.rock_window_s
            u_w, u1_w, _ = self._speed(t - w)
            rock, rock_d = -k_rock * (u - u_w) / w, -k_rock * (u1 - u1_w) / w
        else:
            rock, rock_d = -k_rock * u1, -k_rock * u2
        tilt = []
        for axis, (lead, lead_d) in enumerate(
            (
                (rock, rock_d),
                (
                    P.roll_per_lateral_accel_rad_s2_m * u * psi1,
                    P.roll_per_lateral_accel_rad_s2_m * (u1 * psi1 + u * psi2),
                ),
            )
        ):
            x, x1 = lead, lead_d
            if P.vibration_rad_s_m:
                om = 2.0 * math.pi * P.vibration_hz[axis]
                ph = om * t + P.vibration_phase_rad[axis]
                amp = P.vibration_rad_s_m
                x = x + amp * u * np.sin(ph)
                x1 = x1 + amp * (u1 * np.sin(ph) + u * om * np.cos(ph))
            if P.sway_rad[axis]:
                om = 2.0 * math.pi * P.sway_hz[axis]
                ph = om * t + P.sway_phase_rad[axis]
                x = x + P.sway_rad[axis] * np.sin(ph)
                x1 = x1 + P.sway_rad[axis] * om * np.cos(ph)
            tilt.append((x, x1))
        (pitch, pitch_d), (roll, roll_d) = tilt
        q = _quat_from_ypr(psi, pitch, roll)
        omega = _body_rate_from_ypr(pitch, roll, psi1, pitch_d, roll_d)
        return p, v, a, q, omega


def _planar_segments(
    d: float, moves: tuple[PlanarMove, ...], turns: list[Turn]
) -> tuple[Segment, ...]:
    edges = sorted({0.0, d, *(x for m in (*moves, *turns) for x in (m.t_start_s, m.t_end_s))})
    out: list[Segment] = []
    for a, b in itertools.pairwise(edges):
        mid = 0.5 * (a + b)
        if any(m.t_start_s < mid < m.t_end_s for m in moves):
            kind = "move"
        elif any(x.t_start_s < mid < x.t_end_s for x in turns):
            kind = "turn"
        else:
            kind = "rest"
        if out and out[-1].kind == kind:
            out[-1] = Segment(kind, out[-1].t_start_s, b)
        else:
            out.append(Segment(kind, a, b))
    return tuple(out)


def make_planar_vehicle(name: str, duration_s: float, plan: PlanarPlan) -> Trajectory:
    """A pushed chair or a wheeled robot following ``plan`` (see :class:`PlanarPlan`)."""
    return PlanarVehicleTrajectory(name, duration_s, plan)


class _BroughtToRest(Trajectory):
    """``base`` on a clock that slows to a stop: base time ``s(t)``, ``s'`` 1 → 0 by minimum jerk.

    p = P(s), v = V(s) s', a = A(s) s'² + V(s) s'', q = Q(s), ω = Ω(s) s'; from ``t_stop_s``
    on the body is exactly at rest where the base had got to.
    """

    def __init__(self, base: Trajectory, t_stop_s: float, ramp_s: float, duration_s: float):
        d = _check_duration(duration_s)
        if not (0.0 < ramp_s <= t_stop_s <= d):
            raise ValueError(f"bring_to_rest needs 0 < ramp_s <= t_stop_s <= duration_s: {ramp_s}")
        self._base = base
        t_slow = t_stop_s - ramp_s
        self._warp = _RateProfile([t_slow, t_stop_s], [1.0, 0.0], x0=t_slow)
        segs = [
            Segment(s.kind, s.t_start_s, min(s.t_end_s, t_slow))
            for s in base.segments
            if s.t_start_s < t_slow
        ]
        if segs and segs[-1].kind != "rest":
            segs[-1] = Segment(segs[-1].kind, segs[-1].t_start_s, t_stop_s)
        else:
            segs.append(Segment(base.segments[-1].kind, t_slow, t_stop_s))
        if t_stop_s < d:
            segs.append(Segment("rest", t_stop_s, d))
        super().__init__(base.name, d, tuple(segs))

    def _motion(self, t):
        s, s1, s2, _, _ = self._warp.derivatives(t)
        p, v, a, q, omega = self._base._motion(s)
        k1 = s1[:, None]
        return p, v * k1, a * (k1 * k1) + v * s2[:, None], q, omega * k1


def bring_to_rest(
    trajectory: Trajectory, t_stop_s: float, ramp_s: float, duration_s: float | None = None
) -> Trajectory:
    """``trajectory`` slowed smoothly to a standstill over ``[t_stop_s − ramp_s, t_stop_s]``.

    Its clock's rate blends from 1 to 0 by minimum jerk, so rate, velocity and attitude
    stay continuous and it then stays at rest in the pose reached (used to end a tumble
    at rest). ``duration_s`` defaults to the trajectory's.
    """
    d = trajectory.duration_s if duration_s is None else duration_s
    return _BroughtToRest(trajectory, t_stop_s, ramp_s, d)


def make_trajectory(name: str, duration_s: float, seed: int) -> Trajectory:
    """Scenario ``name`` (one of :data:`SCENARIOS`) lasting ``duration_s``, drawn from ``seed``.

    ``static`` is level, x east, at the origin, and does not use the seed.
    """
    if name == "static":
        return StaticTrajectory(duration_s)
    if name == "chair":
        return make_chair(duration_s, seed)
    if name == "tumble":
        return make_tumble(duration_s, seed)
    if name == "handheld":
        return make_handheld(duration_s, seed)
    raise ValueError(f"unknown scenario {name!r}; known scenarios: {', '.join(SCENARIOS)}")


def sample_times_s(duration_s: float, rate_hz: float, t0_s: float = 0.0) -> np.ndarray:
    """Uniform sample times ``t0 + k / rate`` for k = 0 .. floor(duration * rate), s."""
    d = _check_duration(duration_s)
    r = float(rate_hz)
    if not (math.isfinite(r) and r > 0.0):
        raise ValueError(f"rate_hz must be a positive finite number, got {rate_hz!r}")
    n = math.floor(d * r + 1e-9) + 1
    return t0_s + np.arange(n) / r


def render_truth(
    trajectory: Trajectory, rate_hz: float, t0_s: float = 0.0, duration_s: float | None = None
) -> TruthState:
    """Truth on a uniform grid at ``rate_hz`` from ``t0_s`` for ``duration_s`` (default: all)."""
    d = trajectory.duration_s - t0_s if duration_s is None else duration_s
    return trajectory.truth(sample_times_s(d, rate_hz, t0_s))
