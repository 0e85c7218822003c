"""Sensor error models of the simulated world: ADIS16470 IMU and RM3100 magnetometer.

Figures come from ``../shared/hardware/ADIS16470_RM3100_facts.md``: ADIS16470
data sheet Rev. A Table 1 (§1.8) and the RM3100 manual r03 Table 3-1 (§2.5).

**ADIS16470** (:class:`Adis16470Errors`), per axis, for gyro and accelerometer alike::

    measured = true + b_turn_on + b_in_run(t) + white(t)

- ``white``: white noise of density N (ARW for the gyro, VRW for the accelerometer),
  so one sample at rate f has standard deviation N·√f and σ_Allan(1 s) = N.
  The data sheet's 0.17 °/s rms "output noise" is lower than N·√2000 because the
  sensor bandwidth is 550 Hz; at decimated rates the two agree.
- ``b_in_run``: a bank of first-order Gauss–Markov processes with log-spaced time
  constants, equal in strength, approximating flicker noise: its Allan deviation is
  a floor, scaled so the floor's geometric mean equals the data sheet's "in-run bias
  stability" (ADI quotes the Allan minimum). Beyond the longest time constant it
  falls off like white noise, as any stationary model must.
- ``b_turn_on``: constant for one power-up, drawn per axis from N(0, σ²).

Opt-in (zero by default, and then the output is exactly the model above): scale
factor, axis misalignment and the gyro's g-sensitivity, applied to the true input::

    ω_meas = (I + diag(s_g) + M_g) ω_true + G f_true + b + white
    f_meas = (I + diag(s_a) + M_a) f_true + b + white

with ``s`` the per-axis scale-factor errors (ppm), ``M`` the cross-axis sensitivities
(off-diagonal: ``sin`` of the angle by which sensing axis i leans toward axis j) and
``G`` the linear-g effect (°/s per g of specific force). DS-A gives ±0.25 % and ±0.1°
for the gyro and 0.015 °/s/g; it gives no sensitivity or misalignment figure for the
accelerometer, so the same parameters exist for it without a default figure. These
terms are not part of the biases :class:`ImuErrorBlock` reports.

**RM3100** (:class:`Rm3100Errors`), in the magnetometer's own axes::

    m_meas = A_soft · m_true + h_hard + noise

with ``A_soft`` the soft-iron matrix, ``h_hard`` the hard-iron offset (µT) and white
noise whose per-sample rms depends on the cycle count. A calibration of the form
``m_cal = S (m_meas − h)`` recovers ``m_true`` exactly with ``h = h_hard`` and
``S = A_soft⁻¹`` (:meth:`Rm3100ErrorParams.ideal_calibration`). An ellipsoid fit sees
only ``Sᵀ S``, so it finds ``S`` up to a rotation; with a symmetric ``A_soft`` (the
default) the symmetric solution is exactly ``A_soft⁻¹``.

**Field** (:class:`MagneticEnvironment`): a uniform reference field in the nav frame
plus disturbance episodes (:class:`FieldOffset` in nav or body axes, or a
:class:`MagneticDipole` at a fixed nav-frame position), each blended in and out by a
raised cosine so no step is unphysically sharp.

Every stateful model draws from its own ``numpy.random.Generator`` seeded
explicitly. All random numbers of one sample are drawn together, so the output does
not depend on how a run is split into blocks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final, Literal

import numpy as np
from numpy.typing import ArrayLike

from sinsd.conventions import DEG, G0_M_S2
from sinsd.nav.quat import to_dcm as quat_to_dcm
from sinsd.sim.allan import gauss_markov_adev

_SQRT_HOUR: Final = 60.0  # √(3600 s)

# ADIS16470 16-bit burst output (facts §1.4): 0.1 °/s and 1.25 mg per LSB, with the
# dynamic ranges ±2000 °/s = ±20000 LSB and ±40 g = ±32000 LSB.
ADIS16470_GYRO_RAD_S_PER_LSB: Final = 0.1 * DEG
ADIS16470_ACCEL_M_S2_PER_LSB: Final = 1.25e-3 * G0_M_S2
ADIS16470_GYRO_LIMIT_LSB: Final = 20000
ADIS16470_ACCEL_LIMIT_LSB: Final = 32000

RM3100_NOISE_NT_BY_CYCLE_COUNT: Final[dict[int, float]] = {50: 30.0, 100: 20.0, 200: 15.0}
"""RM3100 noise (nT rms per sample) at the cycle counts the manual tabulates (r03 Table 3-1)."""

_ZERO33: Final = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))

_MU0_OVER_4PI: Final = 1e-7  # T·m/A
_DIPOLE_MIN_DISTANCE_M: Final = 0.01


def _vec3(name: str, value: ArrayLike) -> np.ndarray:
    v = np.asarray(value, dtype=np.float64)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ValueError(f"{name} must be a finite 3-vector, got {value!r}")
    return v


def _sensitivity_matrix(scale_ppm: ArrayLike, misalignment_deg: ArrayLike) -> np.ndarray | None:
    """I + diag(scale·1e-6) + sin(misalignment), or None when both are zero."""
    s = np.asarray(scale_ppm, dtype=np.float64)
    m = np.asarray(misalignment_deg, dtype=np.float64)
    if not (np.any(s) or np.any(m)):
        return None
    return np.eye(3) + np.diag(s * 1e-6) + np.sin(m * DEG)


def _block(name: str, value: ArrayLike) -> np.ndarray:
    b = np.asarray(value, dtype=np.float64)
    if b.ndim != 2 or b.shape[1] != 3:
        raise ValueError(f"{name} must be an (N, 3) array, got shape {b.shape}")
    return b


# --------------------------------------------------------------------------------------
# ADIS16470


@dataclass(frozen=True)
class Adis16470ErrorParams:
    """ADIS16470 error figures (DS-A Table 1, 25 °C). Units are in the names."""

    gyro_arw_deg_sqrt_h: float = 0.34
    """Angular random walk."""
    gyro_bias_instability_deg_h: float = 8.0
    """In-run bias stability (Allan floor)."""
    gyro_turn_on_bias_sigma_deg_s: float = 0.2
    """1σ per axis; DS-A's "bias error over −10…+75 °C", 0.2 °/s."""
    accel_vrw_m_s_sqrt_h: float = 0.037
    """Velocity random walk."""
    accel_bias_instability_ug: float = 13.0
    """In-run bias stability (Allan floor), µg."""
    accel_turn_on_bias_sigma_mg: float = 4.0
    """1σ per axis; DS-A's "bias error over temperature", ±4 mg, taken as 1σ."""
    bias_time_constants_s: tuple[float, ...] = (10.0, 100.0, 1000.0, 10000.0)
    """Gauss–Markov bank approximating the flicker floor (one decade apart)."""
    gyro_scale_factor_ppm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Per-axis sensitivity error, ppm: axis i reads (1 + s_i·1e-6) × its true rate
    (DS-A: ±0.25 % over temperature). Opt-in, 0 by default."""
    gyro_misalignment_deg: tuple[tuple[float, float, float], ...] = _ZERO33
    """Entry (i, j), i ≠ j: the angle, deg, by which gyro axis i leans toward axis j, so
    it also senses sin(angle) of the rate about j (DS-A: ±0.1°); diagonal 0. Opt-in."""
    gyro_g_sensitivity_deg_s_per_g: tuple[tuple[float, float, float], ...] = _ZERO33
    """Linear-g effect G, °/s per g: gyro axis i reads Σ_j G_ij f_j / g0 more (DS-A:
    0.015 °/s/g). Opt-in."""
    accel_scale_factor_ppm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Per-axis accelerometer sensitivity error, ppm. Opt-in."""
    accel_misalignment_deg: tuple[tuple[float, float, float], ...] = _ZERO33
    """Accelerometer cross-axis angles, deg, as ``gyro_misalignment_deg``. Opt-in."""

    def __post_init__(self) -> None:
        for name in (
            "gyro_arw_deg_sqrt_h",
            "gyro_bias_instability_deg_h",
            "gyro_turn_on_bias_sigma_deg_s",
            "accel_vrw_m_s_sqrt_h",
            "accel_bias_instability_ug",
            "accel_turn_on_bias_sigma_mg",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"Adis16470ErrorParams.{name} must be finite and >= 0: {value}")
        tcs = self.bias_time_constants_s
        if not tcs or any(not (math.isfinite(t) and t > 0.0) for t in tcs):
            raise ValueError(
                f"Adis16470ErrorParams.bias_time_constants_s must be positive: {tcs!r}"
            )
        if list(tcs) != sorted(set(tcs)):
            raise ValueError(
                f"Adis16470ErrorParams.bias_time_constants_s must increase strictly: {tcs!r}"
            )
        for name in ("gyro_scale_factor_ppm", "accel_scale_factor_ppm"):
            _vec3(f"Adis16470ErrorParams.{name}", getattr(self, name))
        for name in (
            "gyro_misalignment_deg",
            "accel_misalignment_deg",
            "gyro_g_sensitivity_deg_s_per_g",
        ):
            m = np.asarray(getattr(self, name), dtype=np.float64)
            if m.shape != (3, 3) or not np.all(np.isfinite(m)):
                raise ValueError(f"Adis16470ErrorParams.{name} must be a finite 3×3 matrix: {m}")
            if name.endswith("misalignment_deg") and (
                np.any(np.diag(m) != 0.0) or np.any(np.abs(m) >= 90.0)
            ):
                raise ValueError(
                    f"Adis16470ErrorParams.{name} needs a zero diagonal and angles below 90°: {m}"
                )

    @classmethod
    def ideal(cls) -> Adis16470ErrorParams:
        """No errors at all (the output equals the input)."""
        return cls(
            gyro_arw_deg_sqrt_h=0.0,
            gyro_bias_instability_deg_h=0.0,
            gyro_turn_on_bias_sigma_deg_s=0.0,
            accel_vrw_m_s_sqrt_h=0.0,
            accel_bias_instability_ug=0.0,
            accel_turn_on_bias_sigma_mg=0.0,
        )

    @property
    def gyro_noise_density_rad_s_sqrt_hz(self) -> float:
        """White-noise density N of the gyro, rad/s/√Hz (= σ_Allan(1 s) in rad/s)."""
        return self.gyro_arw_deg_sqrt_h * DEG / _SQRT_HOUR

    @property
    def accel_noise_density_m_s2_sqrt_hz(self) -> float:
        """White-noise density N of the accelerometer, m/s²/√Hz (= σ_Allan(1 s))."""
        return self.accel_vrw_m_s_sqrt_h / _SQRT_HOUR

    @property
    def gyro_bias_instability_rad_s(self) -> float:
        return self.gyro_bias_instability_deg_h * DEG / 3600.0

    @property
    def accel_bias_instability_m_s2(self) -> float:
        return self.accel_bias_instability_ug * 1e-6 * G0_M_S2

    @property
    def gyro_turn_on_bias_sigma_rad_s(self) -> float:
        return self.gyro_turn_on_bias_sigma_deg_s * DEG

    @property
    def accel_turn_on_bias_sigma_m_s2(self) -> float:
        return self.accel_turn_on_bias_sigma_mg * 1e-3 * G0_M_S2

    def gyro_sensitivity_matrix(self) -> np.ndarray | None:
        """I + diag(s) + M of the gyro, (3, 3); None when scale factor and misalignment are 0."""
        return _sensitivity_matrix(self.gyro_scale_factor_ppm, self.gyro_misalignment_deg)

    def accel_sensitivity_matrix(self) -> np.ndarray | None:
        """I + diag(s) + M of the accelerometer; None when both are 0."""
        return _sensitivity_matrix(self.accel_scale_factor_ppm, self.accel_misalignment_deg)

    def gyro_g_sensitivity_matrix(self) -> np.ndarray | None:
        """G in rad/s per m/s², (3, 3); None when it is 0."""
        g = np.asarray(self.gyro_g_sensitivity_deg_s_per_g, dtype=np.float64)
        return None if not np.any(g) else g * (DEG / G0_M_S2)

    def bias_component_sigma(self, floor: float) -> float:
        """Standard deviation of each Gauss–Markov process giving an Allan floor ``floor``.

        The floor is the geometric mean of the bank's Allan deviation between the first
        and the last process's peak (τ = 1.89 T_first .. 1.89 T_last).
        """
        tcs = self.bias_time_constants_s
        tau = np.geomspace(1.89 * tcs[0], 1.89 * tcs[-1], 64)
        bank = np.sqrt(sum(gauss_markov_adev(1.0, tc, tau) ** 2 for tc in tcs))
        return floor / float(np.exp(np.mean(np.log(bank))))


@dataclass(frozen=True, eq=False)
class ImuErrorBlock:
    """Corrupted IMU outputs and the biases that went into them, (N, 3) each, SI units."""

    omega_b_rad_s: np.ndarray
    f_b_m_s2: np.ndarray
    gyro_bias_rad_s: np.ndarray
    """Turn-on plus in-run bias (no white noise)."""
    accel_bias_m_s2: np.ndarray


def _ar1(innov: np.ndarray, phi: np.ndarray, x_prev: np.ndarray) -> np.ndarray:
    """x[i] = φ x[i−1] + e[i] per column, starting from x_prev; vectorised in chunks.

    Closed form x[i] = φ^i (φ x_prev + Σ_{j≤i} φ^{−j} e[j]); the chunk length keeps
    φ^{−j} below e^40 so the running sum neither overflows nor loses precision.
    """
    n = innov.shape[0]
    out = np.empty_like(innov)
    log_phi = np.log(phi)  # < 0
    chunk = int(max(1, min(n, math.floor(40.0 / float(np.max(-log_phi))))))
    x = x_prev.astype(np.float64, copy=True)
    for start in range(0, n, chunk):
        e = innov[start : start + chunk]
        j = np.arange(e.shape[0], dtype=np.float64)[:, None]
        grow = np.exp(-j * log_phi)  # φ^{-j}
        acc = np.cumsum(e * grow, axis=0) + phi * x
        seg = acc / grow
        out[start : start + e.shape[0]] = seg
        x = seg[-1]
    return out


class Adis16470Errors:
    """Stateful ADIS16470 error generator at a fixed output rate (see module docstring).

    Body and chip axes are treated alike: pass whatever axes the samples are in.
    """

    def __init__(
        self, params: Adis16470ErrorParams | None = None, rate_hz: float = 2000.0, seed: int = 0
    ) -> None:
        if not (math.isfinite(rate_hz) and rate_hz > 0.0):
            raise ValueError(f"rate_hz must be a positive finite number, got {rate_hz!r}")
        self._params = p = params or Adis16470ErrorParams()
        self._rate_hz = float(rate_hz)
        self._rng = np.random.default_rng(seed)
        dt = 1.0 / self._rate_hz
        tcs = np.asarray(p.bias_time_constants_s, dtype=np.float64)
        n_gm = tcs.size
        sig_g = p.bias_component_sigma(p.gyro_bias_instability_rad_s)
        sig_a = p.bias_component_sigma(p.accel_bias_instability_m_s2)
        # State layout: gyro GM processes (n_gm × xyz) then accelerometer ones.
        self._gm_sigma = np.concatenate((np.full(3 * n_gm, sig_g), np.full(3 * n_gm, sig_a)))
        phi = np.exp(-dt / np.repeat(tcs, 3))
        self._gm_phi = np.concatenate((phi, phi))
        # Innovation std σ √(1 − φ²) keeps each process stationary at σ.
        self._gm_innov = self._gm_sigma * np.sqrt(
            -np.expm1(-2.0 * dt / np.tile(np.repeat(tcs, 3), 2))
        )
        self._white = np.array(
            [p.gyro_noise_density_rad_s_sqrt_hz] * 3 + [p.accel_noise_density_m_s2_sqrt_hz] * 3
        ) * math.sqrt(self._rate_hz)
        self._n_gm = n_gm
        # Opt-in deterministic errors; None skips them, so the default output is unchanged.
        self._gyro_sens = p.gyro_sensitivity_matrix()
        self._accel_sens = p.accel_sensitivity_matrix()
        self._g_sens = p.gyro_g_sensitivity_matrix()
        draws = self._rng.standard_normal(6)
        self._turn_on_g = draws[:3] * p.gyro_turn_on_bias_sigma_rad_s
        self._turn_on_a = draws[3:] * p.accel_turn_on_bias_sigma_m_s2
        self._gm_state = self._rng.standard_normal(6 * n_gm) * self._gm_sigma
        self._bias_g = self._turn_on_g + self._gm_state[: 3 * n_gm].reshape(n_gm, 3).sum(axis=0)
        self._bias_a = self._turn_on_a + self._gm_state[3 * n_gm :].reshape(n_gm, 3).sum(axis=0)

    @property
    def params(self) -> Adis16470ErrorParams:
        return self._params

    @property
    def rate_hz(self) -> float:
        return self._rate_hz

    @property
    def turn_on_bias_gyro_rad_s(self) -> np.ndarray:
        """This power-up's constant gyro bias, rad/s (copy)."""
        return self._turn_on_g.copy()

    @property
    def turn_on_bias_accel_m_s2(self) -> np.ndarray:
        """This power-up's constant accelerometer bias, m/s² (copy)."""
        return self._turn_on_a.copy()

    @property
    def gyro_bias_rad_s(self) -> np.ndarray:
        """Total gyro bias at the last sample produced (before any: the power-up state), rad/s."""
        return self._bias_g.copy()

    @property
    def accel_bias_m_s2(self) -> np.ndarray:
        """Total accelerometer bias at the last sample produced, m/s²."""
        return self._bias_a.copy()

    def apply(self, omega_b_rad_s: ArrayLike, f_b_m_s2: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Corrupt the next N consecutive samples: (N, 3) true rates and forces in, measured out."""
        out = self.apply_detailed(omega_b_rad_s, f_b_m_s2)
        return out.omega_b_rad_s, out.f_b_m_s2

    def apply_detailed(self, omega_b_rad_s: ArrayLike, f_b_m_s2: ArrayLike) -> ImuErrorBlock:
        """Like :meth:`apply`, also returning the per-sample biases (truth for estimators)."""
        omega = _block("omega_b_rad_s", omega_b_rad_s)
        f = _block("f_b_m_s2", f_b_m_s2)
        if omega.shape != f.shape:
            raise ValueError(f"omega_b_rad_s {omega.shape} and f_b_m_s2 {f.shape} differ in shape")
        n = omega.shape[0]
        k = 3 * self._n_gm
        if n == 0:
            empty = np.empty((0, 3))
            return ImuErrorBlock(empty, empty.copy(), empty.copy(), empty.copy())
        # One draw per sample row: white (6) then Gauss–Markov innovations (6 n_gm).
        z = self._rng.standard_normal((n, 6 + 2 * k))
        white = z[:, :6] * self._white
        gm = _ar1(z[:, 6:] * self._gm_innov, self._gm_phi, self._gm_state)
        self._gm_state = gm[-1].copy()
        bias_g = self._turn_on_g + gm[:, :k].reshape(n, self._n_gm, 3).sum(axis=1)
        bias_a = self._turn_on_a + gm[:, k:].reshape(n, self._n_gm, 3).sum(axis=1)
        self._bias_g = bias_g[-1].copy()
        self._bias_a = bias_a[-1].copy()
        omega_in, f_in = omega, f
        if self._gyro_sens is not None:
            omega_in = omega @ self._gyro_sens.T
        if self._g_sens is not None:
            omega_in = omega_in + f @ self._g_sens.T
        if self._accel_sens is not None:
            f_in = f @ self._accel_sens.T
        return ImuErrorBlock(
            omega_b_rad_s=omega_in + bias_g + white[:, :3],
            f_b_m_s2=f_in + bias_a + white[:, 3:],
            gyro_bias_rad_s=bias_g,
            accel_bias_m_s2=bias_a,
        )


def quantize_adis16470_burst(
    omega_rad_s: ArrayLike, f_m_s2: ArrayLike
) -> tuple[np.ndarray, np.ndarray]:
    """Round to the 16-bit burst resolution (0.1 °/s, 1.25 mg) and clip to ±2000 °/s, ±40 g.

    Rounds to nearest; the chip's own rounding of its internal value is not documented.
    For tests and offline use; the emulated chip does its own encoding.
    """
    omega = np.asarray(omega_rad_s, dtype=np.float64)
    f = np.asarray(f_m_s2, dtype=np.float64)
    g_lsb = np.clip(
        np.rint(omega / ADIS16470_GYRO_RAD_S_PER_LSB),
        -ADIS16470_GYRO_LIMIT_LSB,
        ADIS16470_GYRO_LIMIT_LSB,
    )
    a_lsb = np.clip(
        np.rint(f / ADIS16470_ACCEL_M_S2_PER_LSB),
        -ADIS16470_ACCEL_LIMIT_LSB,
        ADIS16470_ACCEL_LIMIT_LSB,
    )
    return g_lsb * ADIS16470_GYRO_RAD_S_PER_LSB, a_lsb * ADIS16470_ACCEL_M_S2_PER_LSB


# --------------------------------------------------------------------------------------
# RM3100


def rm3100_noise_nT(cycle_count: int) -> float:
    """RM3100 noise, nT rms per sample: the manual's table, else 15 nT·√(200/CC).

    The square-root law (averaging over the count) fits the table within 6 %.
    """
    cc = int(cycle_count)
    if not 1 <= cc <= 65535:
        raise ValueError(f"RM3100 cycle count must be 1..65535, got {cycle_count}")
    tab = RM3100_NOISE_NT_BY_CYCLE_COUNT.get(cc)
    return tab if tab is not None else 15.0 * math.sqrt(200.0 / cc)


_DEFAULT_HARD_IRON_UT: Final = (8.0, -5.0, 12.0)
_DEFAULT_SOFT_IRON: Final = ((1.05, 0.02, -0.01), (0.02, 0.97, 0.015), (-0.01, 0.015, 1.02))


@dataclass(frozen=True)
class Rm3100ErrorParams:
    """RM3100 errors: noise by cycle count, hard iron (µT) and symmetric soft iron.

    The defaults are a representative installed sensor (a few µT of hard iron, a few
    per cent of soft iron); use :meth:`ideal` for noise only.
    """

    cycle_count: int = 200
    noise_nT: float | None = None
    """Per-sample rms; None takes it from the cycle count (:func:`rm3100_noise_nT`)."""
    hard_iron_uT: tuple[float, float, float] = _DEFAULT_HARD_IRON_UT
    soft_iron: tuple[tuple[float, float, float], ...] = _DEFAULT_SOFT_IRON
    """A_soft, 3×3, row-major; must be invertible."""

    def __post_init__(self) -> None:
        rm3100_noise_nT(self.cycle_count)  # validates the count
        if self.noise_nT is not None and not (
            math.isfinite(self.noise_nT) and self.noise_nT >= 0.0
        ):
            raise ValueError(f"Rm3100ErrorParams.noise_nT must be finite and >= 0: {self.noise_nT}")
        _vec3("Rm3100ErrorParams.hard_iron_uT", self.hard_iron_uT)
        a = np.asarray(self.soft_iron, dtype=np.float64)
        if a.shape != (3, 3) or not np.all(np.isfinite(a)):
            raise ValueError(f"Rm3100ErrorParams.soft_iron must be a finite 3×3 matrix: {a}")
        if np.linalg.cond(a) > 1e6:
            raise ValueError(f"Rm3100ErrorParams.soft_iron is singular or nearly so: {a}")

    @classmethod
    def ideal(cls, cycle_count: int = 200) -> Rm3100ErrorParams:
        """Noise only: no hard or soft iron."""
        eye = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
        return cls(cycle_count=cycle_count, hard_iron_uT=(0.0, 0.0, 0.0), soft_iron=eye)

    @property
    def noise_rms_uT(self) -> float:
        """Per-sample, per-axis noise standard deviation, µT."""
        n = self.noise_nT if self.noise_nT is not None else rm3100_noise_nT(self.cycle_count)
        return n * 1e-3

    def soft_iron_matrix(self) -> np.ndarray:
        """A_soft as a (3, 3) array."""
        return np.asarray(self.soft_iron, dtype=np.float64)

    def ideal_calibration(self) -> tuple[np.ndarray, np.ndarray]:
        """(S, h) with ``S (m_meas − h) = m_true`` (noise aside): S = A_soft⁻¹, h = h_hard."""
        return np.linalg.inv(self.soft_iron_matrix()), np.asarray(self.hard_iron_uT, dtype=float)


class Rm3100Errors:
    """Stateful RM3100 error generator: ``m_meas = A_soft · m_true + h_hard + noise``."""

    def __init__(self, params: Rm3100ErrorParams | None = None, seed: int = 0) -> None:
        self._params = params or Rm3100ErrorParams()
        self._a = self._params.soft_iron_matrix()
        self._h = np.asarray(self._params.hard_iron_uT, dtype=np.float64)
        self._sigma = self._params.noise_rms_uT
        self._rng = np.random.default_rng(seed)

    @property
    def params(self) -> Rm3100ErrorParams:
        return self._params

    def apply(self, mag_uT: ArrayLike) -> np.ndarray:
        """Measured field (N, 3), µT, for the next N samples of the true field (N, 3), µT."""
        m = _block("mag_uT", mag_uT)
        noise = self._rng.standard_normal(m.shape) * self._sigma
        return m @ self._a.T + self._h + noise


# --------------------------------------------------------------------------------------
# Magnetic field of the world


def earth_field_n_uT(
    total_uT: float = 49.0, dip_rad: float = 64.0 * DEG, declination_rad: float = 0.0
) -> np.ndarray:
    """Reference geomagnetic field in ENU, µT: horizontal part toward magnetic north.

    With zero declination ``[0, B cos(dip), −B sin(dip)]`` (north is +y, down is −z).
    """
    h = total_uT * math.cos(dip_rad)
    return np.array(
        [
            h * math.sin(declination_rad),
            h * math.cos(declination_rad),
            -total_uT * math.sin(dip_rad),
        ]
    )


EARTH_FIELD_N_UT: Final[tuple[float, float, float]] = (
    0.0,
    49.0 * math.cos(64.0 * DEG),
    -49.0 * math.sin(64.0 * DEG),
)
"""Default reference field, ENU µT: 49 µT total, 64° dip, no declination."""


def _episode_weight(t: np.ndarray, t_start: float, t_end: float, ramp: float) -> np.ndarray:
    """0 outside [t_start, t_end], 1 inside, raised-cosine ramps of ``ramp`` at both ends."""
    if ramp <= 0.0:
        return ((t >= t_start) & (t <= t_end)).astype(np.float64)
    up = np.clip((t - t_start) / ramp, 0.0, 1.0)
    down = np.clip((t_end - t) / ramp, 0.0, 1.0)
    return 0.5 * (1.0 - np.cos(np.pi * np.minimum(up, down)))


def _check_episode(kind: str, t_start_s: float, t_end_s: float, ramp_s: float) -> None:
    if not (math.isfinite(t_start_s) and math.isfinite(t_end_s) and t_end_s > t_start_s):
        raise ValueError(f"{kind}: need finite t_start_s < t_end_s, got {t_start_s}, {t_end_s}")
    if not (0.0 <= ramp_s <= 0.5 * (t_end_s - t_start_s)):
        raise ValueError(f"{kind}: ramp_s must be in [0, (t_end_s − t_start_s)/2], got {ramp_s}")


@dataclass(frozen=True)
class FieldOffset:
    """A uniform extra field during [t_start_s, t_end_s], in nav (``"n"``) or body (``"b"``) axes.

    Nav frame: a fixed environmental anomaly (steel structure nearby). Body frame: a
    source carried by the robot (a motor switching on).
    """

    t_start_s: float
    t_end_s: float
    delta_uT: tuple[float, float, float]
    frame: Literal["n", "b"] = "n"
    ramp_s: float = 0.5

    def __post_init__(self) -> None:
        _check_episode("FieldOffset", self.t_start_s, self.t_end_s, self.ramp_s)
        _vec3("FieldOffset.delta_uT", self.delta_uT)
        if self.frame not in ("n", "b"):
            raise ValueError(f"FieldOffset.frame must be 'n' or 'b', got {self.frame!r}")


@dataclass(frozen=True)
class MagneticDipole:
    """A magnetised object (point dipole) at a fixed nav position during an episode.

    B = μ0/4π · (3 r̂ (r̂·m) − m) / |r|³ with r from the dipole to the sensor; distances
    below 1 cm are treated as 1 cm.
    """

    t_start_s: float
    t_end_s: float
    position_n_m: tuple[float, float, float]
    moment_n_A_m2: tuple[float, float, float]
    ramp_s: float = 0.5

    def __post_init__(self) -> None:
        _check_episode("MagneticDipole", self.t_start_s, self.t_end_s, self.ramp_s)
        _vec3("MagneticDipole.position_n_m", self.position_n_m)
        _vec3("MagneticDipole.moment_n_A_m2", self.moment_n_A_m2)

    def field_n_uT(self, p_n_m: np.ndarray) -> np.ndarray:
        """Dipole field (N, 3) at sensor positions (N, 3), nav axes, µT (no time weight)."""
        r = p_n_m - np.asarray(self.position_n_m)
        dist = np.maximum(np.linalg.norm(r, axis=1), _DIPOLE_MIN_DISTANCE_M)
        r_hat = r / dist[:, None]
        r_hat[np.linalg.norm(r, axis=1) == 0.0] = (0.0, 0.0, 1.0)
        m = np.asarray(self.moment_n_A_m2)
        b_t = _MU0_OVER_4PI * (3.0 * r_hat * (r_hat @ m)[:, None] - m) / dist[:, None] ** 3
        return b_t * 1e6


MagDisturbance = FieldOffset | MagneticDipole


@dataclass(frozen=True)
class MagneticEnvironment:
    """True magnetic field at the sensor: reference field plus disturbance episodes."""

    field_n_uT: tuple[float, float, float] = EARTH_FIELD_N_UT
    disturbances: tuple[MagDisturbance, ...] = ()

    def __post_init__(self) -> None:
        _vec3("MagneticEnvironment.field_n_uT", self.field_n_uT)
        for d in self.disturbances:
            if not isinstance(d, FieldOffset | MagneticDipole):
                raise ValueError(f"MagneticEnvironment.disturbances: not a disturbance: {d!r}")

    def field_b_uT(self, t_s: ArrayLike, q_nb: ArrayLike, p_n_m: ArrayLike) -> np.ndarray:
        """True field (N, 3) in body axes, µT, at times (N,), attitudes (N, 4), positions (N, 3)."""
        t = np.atleast_1d(np.asarray(t_s, dtype=np.float64))
        q = np.atleast_2d(np.asarray(q_nb, dtype=np.float64))
        p = np.atleast_2d(np.asarray(p_n_m, dtype=np.float64))
        n = t.shape[0]
        if t.ndim != 1 or q.shape != (n, 4) or p.shape != (n, 3):
            raise ValueError(
                f"field_b_uT: need t_s (N,), q_nb (N, 4), p_n_m (N, 3); "
                f"got {t.shape}, {q.shape}, {p.shape}"
            )
        b_n = np.tile(np.asarray(self.field_n_uT), (n, 1))
        b_body = np.zeros((n, 3))
        for d in self.disturbances:
            w = _episode_weight(t, d.t_start_s, d.t_end_s, d.ramp_s)
            if not np.any(w):
                continue
            if isinstance(d, MagneticDipole):
                b_n += w[:, None] * d.field_n_uT(p)
            elif d.frame == "n":
                b_n += w[:, None] * np.asarray(d.delta_uT)
            else:
                b_body += w[:, None] * np.asarray(d.delta_uT)
        return np.einsum("nji,nj->ni", quat_to_dcm(q), b_n) + b_body

    def disturbed(self, t_s: ArrayLike) -> np.ndarray:
        """(N,) bool: some disturbance episode is (partly) active at each time."""
        t = np.atleast_1d(np.asarray(t_s, dtype=np.float64))
        out = np.zeros(t.shape, dtype=bool)
        for d in self.disturbances:
            out |= _episode_weight(t, d.t_start_s, d.t_end_s, d.ramp_s) > 0.0
        return out
