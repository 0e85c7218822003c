"""The article's attitude EKF (after Marins et al. 2001).

State ``x = [ω_b (3, rad/s), q_nb (4)]``. Process model: ω a random walk (or a
first-order Gauss–Markov process with time constant τ), and
``q_{k+1} = (I + T/2·Ω(ω_k)) q_k``, renormalised. Its Jacobian is

    F = [[a·I₃,          0             ],
         [T/2·Ξ(q_k),    I₄ + T/2·Ω(ω_k)]],   a = 1 or exp(−T/τ),

where ``q ⊗ [0, ω] = Ω(ω) q = Ξ(q) ω``. Observations: ``z = [ω_gyro, q_obs]``
with ``H = I₇`` when an observation quaternion exists, ``z = ω_gyro`` with
``H = [I₃ 0]`` otherwise. Gain ``K = P⁻Hᵀ(HP⁻Hᵀ + R)⁻¹``; covariance by the
Joseph form. Every matrix is preallocated: no step allocates an array.

Order within a sample: the gyro output is the mean rate over the interval that
ends at its timestamp, so ω is corrected with it (``update_gyro``, H = [I₃ 0])
*before* q is propagated over that interval, and ``q_obs`` follows
(``update_quat``, H = [0 I₄]). With R block-diagonal these two updates are the
joint H = I₇ update (``update``) split in time; propagating with the previous
sample's ω instead lags the attitude by one sample, ~2° at 10 rad/s and 285 Hz.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.linalg import _umath_linalg as _lapack  # gufuncs that accept out=

from sinsd.nav import quat
from sinsd.params import param, validate

OMEGA = slice(0, 3)
"""State slots of the angular rate ω_b, rad/s."""
QUAT = slice(3, 7)
"""State slots of the quaternion q_nb."""
N_STATE = 7


@dataclass(frozen=True, slots=True)
class ArticleEkfParams:
    """Noise settings of the article filter. ``None`` means: from the rest statistics."""

    process_model: Literal["random_walk", "gauss_markov"] = param(
        "random_walk",
        doc="model of the angular rate state",
        choices=("random_walk", "gauss_markov"),
    )
    omega_tau_s: float = param(1.0, unit="s", gt=0, doc="correlation time of ω (gauss_markov)")
    gyro_noise_rad_s: float | None = param(
        None, unit="rad/s", gt=0, doc="gyro noise 1σ per sample (R); unset: its AC RMS at rest"
    )
    omega_process: Literal["rate_walk", "article"] = param(
        "rate_walk",
        choices=("rate_walk", "article"),
        doc="Q of ω: rate_walk (from omega_rate_walk, rate-independent) or article (Q₀ = R₀, "
        "the gyro's AC RMS² at rest, per step)",
    )
    omega_rate_walk_rad_s_sqrt_s: float = param(
        math.radians(50.0),
        unit="rad/s/√s",
        gt=0,
        doc="how fast the true rate can change (the article's Q₀ = R₀ makes ω lag the gyro "
        "in fast rotations)",
    )
    obs_tilt_sigma_rad: float = param(
        math.radians(2.0),
        unit="rad",
        gt=0,
        doc="lower bound of the observation's tilt error (1σ): rest noise alone would make "
        "the filter chase every linear acceleration",
    )
    obs_heading_sigma_rad: float = param(
        math.radians(4.0),
        unit="rad",
        gt=0,
        doc="lower bound of the observation's heading error (1σ)",
    )
    unobserved_sigma_rad: float = param(
        math.pi,
        unit="rad",
        gt=0,
        config=False,
        doc="uncertainty of what an observation does not observe (a tilt-only heading)",
    )
    quat_process_var: float = param(
        1e-12, ge=0, config=False, doc="process noise on each quaternion component per step"
    )
    initial_attitude_sigma_rad: float = param(
        math.radians(5.0), unit="rad", gt=0, doc="initial attitude 1σ"
    )
    gyro_var_floor_rad2_s2: float = param(
        (0.1 * math.pi / 180.0) ** 2 / 12.0,
        unit="(rad/s)²",
        gt=0,
        config=False,
        doc="smallest gyro variance used: the 16-bit output's quantisation (0.1 °/s LSB)",
    )

    def __post_init__(self) -> None:
        validate(self)


class ArticleEkf:
    """Per-sample EKF over x = [ω_b, q_nb]; see the module docstring for the model."""

    def __init__(self, params: ArticleEkfParams) -> None:
        self.params = params
        self.x = np.zeros(N_STATE)
        self.x[3] = 1.0
        self.P = np.eye(N_STATE)
        self.F = np.eye(N_STATE)
        self.Q = np.zeros((N_STATE, N_STATE))
        self.R_omega = np.eye(3)
        self.gyro_var_rad2_s2 = np.zeros(3)
        self._gyro_var_mean = 0.0
        self._omega_q_rest: np.ndarray | None = None
        self._dt_s = -1.0
        # Views are array objects too: make every one the step needs here, once.
        self._x_omega = self.x[OMEGA]
        self._x_q = self.x[QUAT]
        self._P_qq = self.P[QUAT, QUAT]
        self._F_qw = self.F[QUAT, OMEGA]
        self._F_qq = self.F[QUAT, QUAT]
        self._Ft = self.F.T
        self._Pt = self.P.T
        self._I = np.eye(N_STATE)
        self._qtmp = np.zeros(4)
        self._tmp77 = np.zeros((N_STATE, N_STATE))
        self._xi = np.zeros((4, 3))
        self._xi_t = self._xi.T
        self._att_tmp43 = np.zeros((4, 3))
        self._att_tmp33 = np.zeros((3, 3))
        self._att_tmp33b = np.zeros((3, 3))
        self._C = np.zeros((3, 3))
        # A ufunc given a Python float makes a 0-d array of it; these are reused instead.
        self._half_dt = np.zeros(())
        self._decay = np.zeros(())
        self._half = np.full((), 0.5)
        # The measurement models select state slots: H = [I₃ 0], [0 I₄] and I₇.
        self._gyro_only = _Update(self, OMEGA, self.R_omega)
        self._quat_only = _Update(self, QUAT, np.zeros((4, 4)))
        self._full = _Update(self, slice(0, N_STATE), np.zeros((N_STATE, N_STATE)))
        self._z_omega = self._full.z[OMEGA]
        self._z_q = self._full.z[QUAT]
        self._R_omega_in_full = self._full.R[OMEGA, OMEGA]
        self._R_q_in_full = self._full.R[QUAT, QUAT]

    # -- set-up ---------------------------------------------------------------------

    def initialise(
        self, q_nb: np.ndarray, omega_b_rad_s: np.ndarray, gyro_rest_var_rad2_s2: np.ndarray
    ) -> None:
        """Start from an aligned attitude; R and Q from the gyro's AC RMS² at rest."""
        p = self.params
        var = np.maximum(np.asarray(gyro_rest_var_rad2_s2, dtype=float), p.gyro_var_floor_rad2_s2)
        if p.gyro_noise_rad_s is not None:
            var[:] = p.gyro_noise_rad_s**2
        self.gyro_var_rad2_s2[:] = var
        self._gyro_var_mean = float(np.mean(var))
        self.R_omega[:] = np.diag(var)
        self._R_omega_in_full[:] = self.R_omega
        self._omega_q_rest = var.copy() if p.omega_process == "article" else None
        self.Q[:] = 0.0
        self._dt_s = -1.0
        self._x_omega[:] = omega_b_rad_s
        self._x_q[:] = quat.normalize(np.asarray(q_nb, dtype=float))
        self.P[:] = 0.0
        self.P[OMEGA, OMEGA] = np.diag(var)
        half = 0.5 * p.initial_attitude_sigma_rad
        self._P_qq[:] = np.eye(4) * half * half

    @property
    def q_nb(self) -> np.ndarray:
        return self._x_q

    @property
    def omega_b_rad_s(self) -> np.ndarray:
        return self._x_omega

    # -- process model --------------------------------------------------------------

    def jacobian(self, dt_s: float) -> np.ndarray:
        """F = ∂f/∂x of the process model at the current state (written into self.F)."""
        F = self.F
        a = self._omega_decay(dt_s)
        F[0, 0] = F[1, 1] = F[2, 2] = a
        self._decay[()] = a
        self._half_dt[()] = 0.5 * dt_s
        quat.xi_matrix(self._x_q, out=self._xi)
        np.multiply(self._xi, self._half_dt, out=self._F_qw)
        quat.right_matrix(self._x_omega, out=self._F_qq)
        np.multiply(self._F_qq, self._half_dt, out=self._F_qq)
        F[3, 3] += 1.0
        F[4, 4] += 1.0
        F[5, 5] += 1.0
        F[6, 6] += 1.0
        return F

    def _omega_decay(self, dt_s: float) -> float:
        if self.params.process_model == "gauss_markov":
            return math.exp(-dt_s / self.params.omega_tau_s)
        return 1.0

    def predict(self, dt_s: float) -> None:
        """x⁻ = f(x), P⁻ = F P Fᵀ + Q over one step of dt_s seconds."""
        F = self.jacobian(dt_s)
        # The quaternion block of F is exactly I + T/2·Ω(ω): apply it, then renormalise.
        np.matmul(self._F_qq, self._x_q, out=self._qtmp)
        quat.normalize(self._qtmp, out=self._x_q)
        np.multiply(self._x_omega, self._decay, out=self._x_omega)
        if dt_s != self._dt_s:
            self._dt_s = dt_s
            # Quaternion process noise: a numerical floor plus gyro noise over one step.
            qv = self.params.quat_process_var + (0.5 * dt_s) ** 2 * self._gyro_var_mean
            for i in range(3, 7):
                self.Q[i, i] = qv
            rw = self.params.omega_rate_walk_rad_s_sqrt_s**2 * dt_s
            for i in range(3):
                self.Q[i, i] = rw if self._omega_q_rest is None else self._omega_q_rest[i]
        np.matmul(F, self.P, out=self._tmp77)
        np.matmul(self._tmp77, self._Ft, out=self.P)
        np.add(self.P, self.Q, out=self.P)

    # -- measurement update ---------------------------------------------------------

    def update(
        self,
        omega_gyro_b_rad_s: np.ndarray,
        q_obs: np.ndarray | None = None,
        R_q: np.ndarray | None = None,
    ) -> None:
        """Correct with the gyro and, when given, an observation quaternion (sign-matched).

        ``R_q`` is the 4×4 covariance of ``q_obs``.
        """
        if q_obs is None:
            u = self._gyro_only
            u.z[:] = omega_gyro_b_rad_s
        else:
            u = self._full
            self._z_omega[:] = omega_gyro_b_rad_s
            self._z_q[:] = q_obs
            self._R_q_in_full[:] = R_q
        self._correct(u)

    def update_gyro(self, omega_gyro_b_rad_s: np.ndarray) -> None:
        """Correct ω with a gyro sample (H = [I₃ 0])."""
        self._gyro_only.z[:] = omega_gyro_b_rad_s
        self._correct(self._gyro_only)

    def update_quat(self, q_obs: np.ndarray, R_q: np.ndarray) -> None:
        """Correct with a sign-matched observation quaternion of covariance R_q (H = [0 I₄])."""
        u = self._quat_only
        u.z[:] = q_obs
        u.R[:] = R_q
        self._correct(u)

    def _correct(self, u: _Update) -> None:
        """Kalman update for H selecting the slots ``u.slots``: H x, P Hᵀ, H P Hᵀ and K H are
        views and column blocks, not products."""
        x, P, tmp = self.x, self.P, self._tmp77
        # y = z − Hx; S = HPHᵀ + R; K = PHᵀS⁻¹
        np.subtract(u.z, u.x_slots, out=u.y)
        np.add(u.P_block, u.R, out=u.S)
        _lapack.inv(u.S, out=u.Sinv)
        np.matmul(u.P_cols, u.Sinv, out=u.K)
        np.matmul(u.K, u.y, out=u.dx)
        np.add(x, u.dx, out=x)
        # Joseph form: P = (I − KH) P (I − KH)ᵀ + K R Kᵀ, then symmetrise. I − KH is the
        # identity except in the observed columns, where it is I − K.
        np.subtract(u.I_cols, u.K, out=u.A_cols)
        np.matmul(u.A, P, out=tmp)
        np.matmul(tmp, u.At, out=P)
        np.matmul(u.K, u.R, out=u.KR)
        np.matmul(u.KR, u.Kt, out=tmp)
        np.add(P, tmp, out=P)
        np.add(P, self._Pt, out=tmp)
        np.multiply(tmp, self._half, out=P)
        quat.normalize(self._x_q, out=self._x_q)

    # -- derived outputs ------------------------------------------------------------

    def attitude_variance_n(self, out: np.ndarray) -> np.ndarray:
        """Diagonal of the small-angle attitude covariance about the nav axes, rad².

        δθ_b = 2 Ξ(q)ᵀ δq, rotated into n with C_nb.
        """
        quat.xi_matrix(self._x_q, out=self._xi)
        np.matmul(self._P_qq, self._xi, out=self._att_tmp43)
        np.matmul(self._xi_t, self._att_tmp43, out=self._att_tmp33)
        quat.to_dcm(self._x_q, out=self._C)
        M = self._att_tmp33b
        np.matmul(self._C, self._att_tmp33, out=M)
        # diag(C M Cᵀ)_i = Σ_j (C M)_ij C_ij
        np.multiply(M, self._C, out=M)
        for i in range(3):
            out[i] = 4.0 * (float(M[i, 0]) + float(M[i, 1]) + float(M[i, 2]))
        return out


class _Update:
    """A measurement of state slots (H = the rows of I₇ they pick), its R, and work buffers."""

    __slots__ = (
        "A",
        "A_cols",
        "At",
        "I_cols",
        "K",
        "KR",
        "Kt",
        "P_block",
        "P_cols",
        "R",
        "S",
        "Sinv",
        "dx",
        "x_slots",
        "y",
        "z",
    )

    def __init__(self, ekf: ArticleEkf, slots: slice, R: np.ndarray) -> None:
        m = slots.stop - slots.start
        self.R = R
        self.z = np.zeros(m)
        self.y = np.zeros(m)
        self.x_slots = ekf.x[slots]
        self.P_cols = ekf.P[:, slots]
        self.P_block = ekf.P[slots, slots]
        self.S = np.zeros((m, m))
        self.Sinv = np.zeros((m, m))
        self.K = np.zeros((N_STATE, m))
        self.Kt = self.K.T
        self.dx = np.zeros(N_STATE)
        self.A = np.eye(N_STATE)
        self.At = self.A.T
        self.A_cols = self.A[:, slots]
        self.I_cols = np.eye(N_STATE)[:, slots]
        self.KR = np.zeros((N_STATE, m))
