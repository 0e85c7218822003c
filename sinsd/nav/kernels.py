"""Kernels of the error-state filter, compiled with numba where it is installed.

``strapdown`` is :meth:`sinsd.nav.eskf.ErrorStateFilter.integrate` on flat float64
buffers: the filter's nominal state and per-sample sums ``x`` (layout ``X_*``) and
its coefficients ``c`` (``C_*``). ``propagate`` is its covariance propagation and
``update`` its Kalman update and injection (``_update`` and ``_inject``) on the same
``x``. Written in the subset of Python numba
compiles, they run as plain Python too (slowly: numpy scalars); the filter's own
float and numpy code is the reference both are tested against. :func:`compiled`
gives the numba versions, or None when numba is absent (``pip install sinsd[fast]``)
or will not compile here.
"""

from __future__ import annotations

import math
import os
import threading
import types
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

# Nominal state and per-sample sums, x.
X_Q = 0  # q_nb (4)
X_V = 4  # v_n, m/s
X_P = 7  # p_n, m
X_BG = 10  # gyro bias, body, rad/s
X_BA = 13  # accelerometer bias, body, m/s²
X_OM = 16  # bias-corrected rate of the last sample, body, rad/s
X_AN = 19  # linear acceleration of the last sample, nav, m/s²
X_A_LP = 22  # that low-passed over rest_acc_tau_s, nav, m/s²
X_CF_SUM = 25  # ∫ C f̂ dt since the last propagation, m/s
X_W_SUM = 28  # ∫ ω_m dt since then, rad
X_F_M_LAST = 31  # the last measured specific force, turned to the sample's end, body
X_CF_LAST = 34  # C f̂ of the last sample, nav
X_P_PREV = 37  # position before the last sample, m
X_W_LAST = 40  # the last measured rate, body, rad/s
X_DYN2 = 43  # dynamics seen, m²/s⁴
X_EXCESS_S = 44  # how long the horizontal excess has lasted, s
X_DT_SUM = 45  # time integrated since the last propagation, s
X_N_SUM = 46  # samples integrated since then
X_DT_SAMPLE = 47  # the last sample's period, s
N_X = 48

# Coefficients, c.
C_G = 0  # |gravity|, m/s²
C_DYN_TAU = 1  # acc_dyn_tau_s
C_DYN_WEIGHT = 2  # acc_dyn_weight
C_REST_TAU = 3  # rest_acc_tau_s
C_EXCESS_WEIGHT = 4  # acc_excess_weight
C_EXCESS_MAX = 5  # acc_excess_max_s
C_R_ACC = 6  # one accelerometer sample's white-noise variance, m²/s⁴
C_F_INT_PERIOD = 7  # the chip's internal sample period, s (≤ 0: none)
C_U = 8  # u_n (3), m/s²
C_UP = 11  # up_n (3)
C_EXCESS_P = 14  # what tilt and bias variance make of |a_lp,h|², m²/s⁴
C_SAMPLES_PER_STEP = 15
N_C = 16


def _turn(x: np.ndarray, rx: float, ry: float, rz: float, body: bool) -> None:
    """The attitude q in ``x`` turned by the rotation vector r (rad), renormalised:
    q ⊗ exp(r) with ``body`` (r in body axes), exp(r) ⊗ q without (nav axes)
    (quat.exp_scalar and quat.mul_normalized_scalar)."""
    a2 = rx * rx + ry * ry + rz * rz
    if a2 < 1e-12:
        k = 1.0 / math.sqrt(1.0 + 0.25 * a2)
        e0, e1, e2, e3 = k, 0.5 * rx * k, 0.5 * ry * k, 0.5 * rz * k
    else:
        a = math.sqrt(a2)
        h = math.sin(0.5 * a) / a
        e0, e1, e2, e3 = math.cos(0.5 * a), h * rx, h * ry, h * rz
    q0, q1, q2, q3 = x[X_Q], x[X_Q + 1], x[X_Q + 2], x[X_Q + 3]
    if body:
        a0, a1, a2_, a3, b0, b1, b2, b3 = q0, q1, q2, q3, e0, e1, e2, e3
    else:
        a0, a1, a2_, a3, b0, b1, b2, b3 = e0, e1, e2, e3, q0, q1, q2, q3
    n0 = a0 * b0 - a1 * b1 - a2_ * b2 - a3 * b3
    n1 = a0 * b1 + a1 * b0 + a2_ * b3 - a3 * b2
    n2 = a0 * b2 - a1 * b3 + a2_ * b0 + a3 * b1
    n3 = a0 * b3 + a1 * b2 - a2_ * b1 + a3 * b0
    k = 1.0 / math.sqrt(n0 * n0 + n1 * n1 + n2 * n2 + n3 * n3)
    x[X_Q], x[X_Q + 1], x[X_Q + 2], x[X_Q + 3] = n0 * k, n1 * k, n2 * k, n3 * k


def strapdown(
    x: np.ndarray,
    c: np.ndarray,
    wx: float,
    wy: float,
    wz: float,
    fx: float,
    fy: float,
    fz: float,
    dt_s: float,
) -> bool:
    """Integrate one IMU sample (mean rate, rad/s, and specific force, m/s², over
    ``dt_s``, body axes) into ``x``; True when it ends a filter interval."""
    ox, oy, oz = wx - x[X_BG], wy - x[X_BG + 1], wz - x[X_BG + 2]
    x[X_OM], x[X_OM + 1], x[X_OM + 2] = ox, oy, oz
    fip = c[C_F_INT_PERIOD]
    if fip > 0.0 and dt_s > fip:
        tau = 0.5 * (dt_s - fip)
        fx, fy, fz = (
            fx - tau * (oy * fz - oz * fy),
            fy - tau * (oz * fx - ox * fz),
            fz - tau * (ox * fy - oy * fx),
        )
    x[X_F_M_LAST], x[X_F_M_LAST + 1], x[X_F_M_LAST + 2] = fx, fy, fz
    fx, fy, fz = fx - x[X_BA], fy - x[X_BA + 1], fz - x[X_BA + 2]
    # q ← q ⊗ exp(ω dt), renormalised.
    _turn(x, ox * dt_s, oy * dt_s, oz * dt_s, True)
    w, qa, qb, qc = x[X_Q], x[X_Q + 1], x[X_Q + 2], x[X_Q + 3]
    # C(q) f̂ (quat.rotate_scalar).
    cx = (
        (1.0 - 2.0 * (qb * qb + qc * qc)) * fx
        + 2.0 * (qa * qb - w * qc) * fy
        + 2.0 * (qa * qc + w * qb) * fz
    )
    cy = (
        2.0 * (qa * qb + w * qc) * fx
        + (1.0 - 2.0 * (qa * qa + qc * qc)) * fy
        + 2.0 * (qb * qc - w * qa) * fz
    )
    cz = (
        2.0 * (qa * qc - w * qb) * fx
        + 2.0 * (qb * qc + w * qa) * fy
        + (1.0 - 2.0 * (qa * qa + qb * qb)) * fz
    )
    x[X_CF_LAST], x[X_CF_LAST + 1], x[X_CF_LAST + 2] = cx, cy, cz
    ax, ay, az = cx - c[C_U], cy - c[C_U + 1], cz - c[C_U + 2]
    px, py, pz = x[X_AN], x[X_AN + 1], x[X_AN + 2]
    x[X_AN], x[X_AN + 1], x[X_AN + 2] = ax, ay, az
    h = 0.5 * dt_s
    vx0, vy0, vz0 = x[X_V], x[X_V + 1], x[X_V + 2]
    vx, vy, vz = vx0 + h * (px + ax), vy0 + h * (py + ay), vz0 + h * (pz + az)
    x[X_V], x[X_V + 1], x[X_V + 2] = vx, vy, vz
    px, py, pz = x[X_P], x[X_P + 1], x[X_P + 2]
    x[X_P_PREV], x[X_P_PREV + 1], x[X_P_PREV + 2] = px, py, pz
    x[X_P] = px + h * (vx0 + vx)
    x[X_P + 1] = py + h * (vy0 + vy)
    x[X_P + 2] = pz + h * (vz0 + vz)
    lp = min(dt_s / c[C_DYN_TAU], 1.0)
    dn = math.sqrt(fx * fx + fy * fy + fz * fz) - c[C_G]
    dyn2 = x[X_DYN2] + lp * (c[C_DYN_WEIGHT] * dn * dn - x[X_DYN2])
    alpha = min(dt_s / c[C_REST_TAU], 1.0)
    lx, ly, lz = x[X_A_LP], x[X_A_LP + 1], x[X_A_LP + 2]
    lx, ly, lz = lx + alpha * (ax - lx), ly + alpha * (ay - ly), lz + alpha * (az - lz)
    x[X_A_LP], x[X_A_LP + 1], x[X_A_LP + 2] = lx, ly, lz
    weight = c[C_EXCESS_WEIGHT]
    if weight > 0.0:
        a_up = lx * c[C_UP] + ly * c[C_UP + 1] + lz * c[C_UP + 2]
        excess = (
            lx * lx
            + ly * ly
            + lz * lz
            - a_up * a_up
            - c[C_EXCESS_P]
            - 2.0 * c[C_R_ACC] * alpha / (2.0 - alpha)
        )
        x[X_EXCESS_S] = x[X_EXCESS_S] + dt_s if excess > 0.0 else 0.0
        fade = 1.0 - x[X_EXCESS_S] / c[C_EXCESS_MAX]
        excess *= weight * fade
        if excess > dyn2:
            dyn2 = excess
    x[X_DYN2] = dyn2
    x[X_CF_SUM] += cx * dt_s
    x[X_CF_SUM + 1] += cy * dt_s
    x[X_CF_SUM + 2] += cz * dt_s
    x[X_W_SUM] += wx * dt_s
    x[X_W_SUM + 1] += wy * dt_s
    x[X_W_SUM + 2] += wz * dt_s
    x[X_W_LAST], x[X_W_LAST + 1], x[X_W_LAST + 2] = wx, wy, wz
    x[X_DT_SUM] += dt_s
    x[X_N_SUM] += 1.0
    x[X_DT_SAMPLE] = dt_s
    return x[X_N_SUM] >= c[C_SAMPLES_PER_STEP]


def propagate(
    P: np.ndarray,
    Phi: np.ndarray,
    tmp: np.ndarray,
    C: np.ndarray,
    Cf: np.ndarray,
    dt_s: float,
    q_gyro: float,
    q_acc: float,
    q_bg: float,
    q_ba: float,
) -> None:
    """``ErrorStateFilter._propagate``: Φ = I + A dt into ``Phi`` (its constant entries
    kept), P ← Φ P Φᵀ symmetrised, plus the diagonal process noise over ``dt_s`` (the
    variances per axis: attitude, velocity, gyro and accelerometer bias)."""
    n = P.shape[0]
    cx, cy, cz = Cf[0], Cf[1], Cf[2]
    for i in range(3):
        for j in range(3):
            Phi[i, 9 + j] = -dt_s * C[i, j]
            Phi[3 + i, 12 + j] = -dt_s * C[i, j]
        Phi[6 + i, 3 + i] = dt_s
    # −[C f̂]× dt
    Phi[3, 0], Phi[3, 1], Phi[3, 2] = 0.0, cz * dt_s, -cy * dt_s
    Phi[4, 0], Phi[4, 1], Phi[4, 2] = -cz * dt_s, 0.0, cx * dt_s
    Phi[5, 0], Phi[5, 1], Phi[5, 2] = cy * dt_s, -cx * dt_s, 0.0
    _mul_t(Phi, P, tmp)  # Φ P (P symmetric)
    for i in range(n):
        for j in range(i, n):
            a = 0.0
            b = 0.0
            for k in range(n):
                a += tmp[i, k] * Phi[j, k]
                b += tmp[j, k] * Phi[i, k]
            P[i, j] = P[j, i] = 0.5 * (a + b)
    for i in range(3):
        P[i, i] += q_gyro
        P[3 + i, 3 + i] += q_acc
        P[6 + i, 6 + i] += q_acc * dt_s * dt_s / 3.0
        P[9 + i, 9 + i] += q_bg
        P[12 + i, 12 + i] += q_ba


def _mul_t(A: np.ndarray, B: np.ndarray, out: np.ndarray) -> None:
    """out = A Bᵀ."""
    for i in range(A.shape[0]):
        for j in range(B.shape[0]):
            acc = 0.0
            for k in range(A.shape[1]):
                acc += A[i, k] * B[j, k]
            out[i, j] = acc


def _inverse(S: np.ndarray, out: np.ndarray, m: int) -> None:
    """The inverse of a symmetric positive-definite m×m ``S`` (m ≤ 3), by cofactors."""
    if m == 1:
        out[0, 0] = 1.0 / S[0, 0]
        return
    if m == 2:
        k = 1.0 / (S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0])
        out[0, 0], out[1, 1] = S[1, 1] * k, S[0, 0] * k
        out[0, 1], out[1, 0] = -S[0, 1] * k, -S[1, 0] * k
        return
    a, b, c = S[0, 0], S[0, 1], S[0, 2]
    d, e, f = S[1, 0], S[1, 1], S[1, 2]
    g, h, i = S[2, 0], S[2, 1], S[2, 2]
    A, B, C = e * i - f * h, f * g - d * i, d * h - e * g
    k = 1.0 / (a * A + b * B + c * C)
    out[0, 0], out[1, 0], out[2, 0] = A * k, B * k, C * k
    out[0, 1], out[1, 1], out[2, 1] = (c * h - b * i) * k, (a * i - c * g) * k, (b * g - a * h) * k
    out[0, 2], out[1, 2], out[2, 2] = (b * f - c * e) * k, (c * d - a * f) * k, (a * e - b * d) * k


def update(
    P: np.ndarray,
    H: np.ndarray,
    y: np.ndarray,
    R: np.ndarray,
    gate: float,
    consider: np.ndarray,
    PHt: np.ndarray,
    S: np.ndarray,
    Sinv: np.ndarray,
    K: np.ndarray,
    dx: np.ndarray,
    x: np.ndarray,
    Cf: np.ndarray,
    C: np.ndarray,
) -> bool:
    """Kalman update of the 15-state error with an m-dimensional (m ≤ 3) measurement
    ``H``, ``y``, ``R``, injected into the nominal state ``x`` (``C`` its attitude's DCM,
    ``Cf`` the interval's C f̂ the low-passed acceleration turns with). ``gate`` > 0: an
    innovation beyond it (χ²) is down-weighted, R scaled until it passes, and False is
    returned. ``consider`` (15, 1.0 or 0.0): consider states, not moved, their block of
    P kept."""
    n, m = P.shape[0], H.shape[0]
    _mul_t(P, H, PHt)
    for i in range(m):
        for j in range(m):
            acc = R[i, j]
            for k in range(n):
                acc += H[i, k] * PHt[k, j]
            S[i, j] = acc
    _inverse(S, Sinv, m)
    full = True
    if gate > 0.0:
        d2 = 0.0
        for i in range(m):
            for j in range(m):
                d2 += y[i] * Sinv[i, j] * y[j]
        if d2 > gate:
            full = False
            lam = d2 / gate
            for i in range(m):
                for j in range(m):
                    S[i, j] += (lam - 1.0) * R[i, j]
                    R[i, j] *= lam
            _inverse(S, Sinv, m)
    for i in range(n):
        d = 0.0
        for j in range(m):
            acc = 0.0
            for k in range(m):
                acc += PHt[i, k] * Sinv[k, j]
            K[i, j] = acc
            d += acc * y[j]
        dx[i] = 0.0 if consider[i] != 0.0 else d
    # P −= K (PHᵀ)ᵀ but in the consider block; symmetrised at the next propagation.
    for i in range(n):
        for j in range(n):
            if consider[i] != 0.0 and consider[j] != 0.0:
                continue
            acc = 0.0
            for k in range(m):
                acc += K[i, k] * PHt[j, k]
            P[i, j] -= acc
    _inject(x, dx, Cf, C)
    return full


def _inject(x: np.ndarray, dx: np.ndarray, Cf: np.ndarray, C: np.ndarray) -> None:
    """``ErrorStateFilter._inject``: δx into the nominal state, C from the new q."""
    tx, ty, tz = dx[0], dx[1], dx[2]
    dax, day, daz = dx[12], dx[13], dx[14]
    cx, cy, cz = Cf[0], Cf[1], Cf[2]
    j = X_A_LP
    x[j] += (ty * cz - tz * cy) - (C[0, 0] * dax + C[0, 1] * day + C[0, 2] * daz)
    x[j + 1] += (tz * cx - tx * cz) - (C[1, 0] * dax + C[1, 1] * day + C[1, 2] * daz)
    x[j + 2] += (tx * cy - ty * cx) - (C[2, 0] * dax + C[2, 1] * day + C[2, 2] * daz)
    # q ← exp(δθ) ⊗ q, renormalised.
    _turn(x, tx, ty, tz, False)
    w, qx, qy, qz = x[X_Q], x[X_Q + 1], x[X_Q + 2], x[X_Q + 3]
    C[0, 0] = 1.0 - 2.0 * (qy * qy + qz * qz)
    C[0, 1] = 2.0 * (qx * qy - w * qz)
    C[0, 2] = 2.0 * (qx * qz + w * qy)
    C[1, 0] = 2.0 * (qx * qy + w * qz)
    C[1, 1] = 1.0 - 2.0 * (qx * qx + qz * qz)
    C[1, 2] = 2.0 * (qy * qz - w * qx)
    C[2, 0] = 2.0 * (qx * qz - w * qy)
    C[2, 1] = 2.0 * (qy * qz + w * qx)
    C[2, 2] = 1.0 - 2.0 * (qx * qx + qy * qy)
    for i in range(3):
        x[X_V + i] += dx[3 + i]
        x[X_P + i] += dx[6 + i]
        x[X_BG + i] += dx[9 + i]
        x[X_BA + i] += dx[12 + i]


@dataclass(frozen=True)
class Compiled:
    """The kernels as numba compiled them."""

    strapdown: Callable[..., bool]
    propagate: Callable[..., None]
    update: Callable[..., bool]


_lock = threading.Lock()
_compiled: list[tuple[Compiled | None, str]] = []


def compiled() -> tuple[Compiled | None, str]:
    """The kernels compiled by numba (once per process, cached on disk where numba may
    write: NUMBA_CACHE_DIR or beside this file) and "", or None and why not."""
    with _lock:
        if not _compiled:
            _compiled.append(_compile())
        return _compiled[0]


def _rebound(func: Callable[..., object], names: dict[str, object]) -> Callable[..., object]:
    """``func`` seeing ``names`` as its globals (the compiled helpers it calls)."""
    return types.FunctionType(func.__code__, {**func.__globals__, **names}, func.__name__)


def _compile() -> tuple[Compiled | None, str]:
    try:
        import numba  # (optional: pip install sinsd[fast])
    except ImportError:
        return None, "numba is not installed (pip install 'sinsd[fast]')"
    # Caching needs a writable place; a read-only install without NUMBA_CACHE_DIR
    # compiles at every start instead (a few seconds).
    cache = bool(os.environ.get("NUMBA_CACHE_DIR")) or os.access(
        os.path.dirname(os.path.abspath(__file__)), os.W_OK
    )
    v, m = "f8[::1]", "f8[:, ::1]"
    try:
        # Helpers first; each kernel sees the compiled ones as its globals.
        jit = numba.njit(cache=cache, nogil=True)
        turn, mul_t = jit(_turn), jit(_mul_t)
        inverse, inject = jit(_inverse), jit(_rebound(_inject, {"_turn": turn}))
        helpers = {"_inverse": inverse, "_inject": inject, "_turn": turn, "_mul_t": mul_t}
        return Compiled(
            strapdown=numba.njit(f"b1({v}, {v}, f8, f8, f8, f8, f8, f8, f8)", cache=cache)(
                _rebound(strapdown, helpers)
            ),
            propagate=numba.njit(f"void({m}, {m}, {m}, {m}, {v}, f8, f8, f8, f8, f8)", cache=cache)(
                _rebound(propagate, helpers)
            ),
            update=numba.njit(
                f"b1({m}, {m}, {v}, {m}, f8, {v}, {m}, {m}, {m}, {m}, {v}, {v}, {v}, {m})",
                cache=cache,
            )(_rebound(update, helpers)),
        ), ""
    except Exception as e:  # a numba that cannot compile here: the float path
        return None, f"numba {numba.__version__} could not compile the kernels: {e}"
