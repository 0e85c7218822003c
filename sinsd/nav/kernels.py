"""Kernels of the error-state filter, compiled with numba where it is installed.

``strapdown`` is :meth:`sinsd.nav.eskf.ErrorStateFilter.integrate` on flat float64
buffers: the filter's nominal state and per-sample sums ``x`` (layout ``X_*``) and
its coefficients ``c`` (``C_*``). ``propagate`` is its covariance propagation and
``update`` its Kalman update and injection (``_update`` and ``_inject``) on the same
``x``; ``detect`` is the stationary detector's update
(``nav.stationary``) on its state in arrays. Written in the subset of Python numba
compiles, they run as plain Python too (slowly: numpy scalars); the filter's own
float and numpy code is the reference both are tested against. :func:`compiled`
gives the numba versions, or None when numba is absent (``pip install sinsd[fast]``)
or will not compile here.
"""

from __future__ import annotations

import math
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
X_A_DRAG = 25  # what the corrections since it was zeroed added to it, nav, m/s²
X_CF_SUM = 28  # ∫ C f̂ dt since the last propagation, m/s
X_W_SUM = 31  # ∫ ω_m dt since then, rad
X_F_M_LAST = 34  # the last measured specific force, turned to the sample's end, body
X_CF_LAST = 37  # C f̂ of the last sample, nav
X_P_PREV = 40  # position before the last sample, m
X_W_LAST = 43  # the last measured rate, body, rad/s
X_DYN2 = 46  # dynamics seen, m²/s⁴
X_EXCESS_S = 47  # how long the horizontal excess has lasted, s
X_DT_SUM = 48  # time integrated since the last propagation, s
X_N_SUM = 49  # samples integrated since then
X_DT_SAMPLE = 50  # the last sample's period, s
N_X = 51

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
    _mul_t(Phi, P, tmp)  # Φ P (P is symmetric, to the rounding the updates leave)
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
    dlx = (ty * cz - tz * cy) - (C[0, 0] * dax + C[0, 1] * day + C[0, 2] * daz)
    dly = (tz * cx - tx * cz) - (C[1, 0] * dax + C[1, 1] * day + C[1, 2] * daz)
    dlz = (tx * cy - ty * cx) - (C[2, 0] * dax + C[2, 1] * day + C[2, 2] * daz)
    j, k = X_A_LP, X_A_DRAG
    x[j] += dlx
    x[j + 1] += dly
    x[j + 2] += dlz
    x[k] += dlx
    x[k + 1] += dly
    x[k + 2] += dlz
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


# Stationary detector (nav.stationary): float state d, integer state iv.
D_SUMS = 0  # the ring's sums (8)
D_BIAS = 8  # gyro bias the rotation statistic is taken about (3)
D_F_REF = 11  # f_ref (3)
D_REST_SUM = 14  # sum of f − f_ref over the current rest (3)
D_Q = 17  # stabilised: the gyro's rotation since the start (4)
D_G_REF = 21
D_GYRO_TOL = 22
D_GYRO_REST_TOL = 23
D_ACC_TOL = 24
D_ACC_REST_TOL = 25
D_ACC_REST_STD = 26
D_GYRO_MS = 27  # outputs from here: the statistics and the verdict
D_ACC_VAR = 28
D_NORM_DEV = 29
D_SHIFT = 30
D_SWING = 31
D_STILL = 32
D_AT_REST = 33
D_ENTER = 34  # parameters
D_EXIT = 35
D_ACC_FLOOR = 36
N_D = 37
I_HEAD = 0
I_N = 1
I_SINCE_RECOMPUTE = 2
I_REST_N = 3
I_T_LAST = 4
I_WINDOW_NS = 5
I_FULL_NS = 6
I_STABILISED = 7
N_I = 8


def detect(
    d: np.ndarray,
    iv: np.ndarray,
    ring: np.ndarray,
    means: np.ndarray,
    ts: np.ndarray,
    qs: np.ndarray,
    t_ns: int,
    wx: float,
    wy: float,
    wz: float,
    fx: float,
    fy: float,
    fz: float,
) -> bool:
    """``StationaryDetector.update`` on its state in arrays (``D_*``, ``I_*``; the ring
    of fields, window means, stamps and stabilised rotations per slot); True at rest."""
    cap = ring.shape[0]
    if iv[I_STABILISED] != 0:
        if iv[I_T_LAST] >= 0:
            dt = (t_ns - iv[I_T_LAST]) * 1e-9
            x = 0.5 * (wx - d[D_BIAS]) * dt
            y = 0.5 * (wy - d[D_BIAS + 1]) * dt
            z = 0.5 * (wz - d[D_BIAS + 2]) * dt
            q0, q1, q2, q3 = d[D_Q], d[D_Q + 1], d[D_Q + 2], d[D_Q + 3]
            n0 = q0 - q1 * x - q2 * y - q3 * z
            n1 = q1 + q0 * x + q2 * z - q3 * y
            n2 = q2 + q0 * y + q3 * x - q1 * z
            n3 = q3 + q0 * z + q1 * y - q2 * x
            k = 1.0 / math.sqrt(n0 * n0 + n1 * n1 + n2 * n2 + n3 * n3)
            d[D_Q], d[D_Q + 1], d[D_Q + 2], d[D_Q + 3] = n0 * k, n1 * k, n2 * k, n3 * k
        iv[I_T_LAST] = t_ns
        q0, q1, q2, q3 = d[D_Q], d[D_Q + 1], d[D_Q + 2], d[D_Q + 3]
        cx, cy, cz = q2 * fz - q3 * fy, q3 * fx - q1 * fz, q1 * fy - q2 * fx
        ex, ey, ez = q2 * cz - q3 * cy, q3 * cx - q1 * cz, q1 * cy - q2 * cx
        fx, fy, fz = fx + 2.0 * (q0 * cx + ex), fy + 2.0 * (q0 * cy + ey), fz + 2.0 * (q0 * cz + ez)
    n = iv[I_N]
    if n == 0:
        d[D_F_REF], d[D_F_REF + 1], d[D_F_REF + 2] = fx, fy, fz
        iv[I_REST_N] = 0
        d[D_REST_SUM] = d[D_REST_SUM + 1] = d[D_REST_SUM + 2] = 0.0
    dx, dy, dz = fx - d[D_F_REF], fy - d[D_F_REF + 1], fz - d[D_F_REF + 2]
    head = iv[I_HEAD]
    while n > 0:
        tail = (head - n) % cap
        if n < cap and t_ns - ts[tail] <= iv[I_WINDOW_NS]:
            break
        for j in range(8):
            d[D_SUMS + j] -= ring[tail, j]
        n -= 1
    w2 = wx * wx + wy * wy + wz * wz
    d2 = dx * dx + dy * dy + dz * dz
    ring[head, 0], ring[head, 1], ring[head, 2], ring[head, 3] = wx, wy, wz, w2
    ring[head, 4], ring[head, 5], ring[head, 6], ring[head, 7] = dx, dy, dz, d2
    for j in range(8):
        d[D_SUMS + j] += ring[head, j]
    ts[head] = t_ns
    slot = head
    for j in range(4):
        qs[slot, j] = d[D_Q + j]
    iv[I_HEAD] = (head + 1) % cap
    n += 1
    iv[I_N] = n
    iv[I_SINCE_RECOMPUTE] += 1
    if iv[I_SINCE_RECOMPUTE] >= cap:
        for j in range(8):
            d[D_SUMS + j] = 0.0
        for k in range(n):
            r = (iv[I_HEAD] - 1 - k) % cap
            for j in range(8):
                d[D_SUMS + j] += ring[r, j]
        iv[I_SINCE_RECOMPUTE] = 0
    # The statistics and the verdict (StationaryDetector._evaluate).
    inv = 1.0 / n
    bx, by, bz = d[D_BIAS], d[D_BIAS + 1], d[D_BIAS + 2]
    gyro_ms = (
        d[D_SUMS + 3] * inv
        - 2.0 * (bx * d[D_SUMS] + by * d[D_SUMS + 1] + bz * d[D_SUMS + 2]) * inv
        + bx * bx
        + by * by
        + bz * bz
    )
    gyro_ms = max(0.0, gyro_ms)
    d[D_GYRO_MS] = gyro_ms
    mx, my, mz = d[D_SUMS + 4] * inv, d[D_SUMS + 5] * inv, d[D_SUMS + 6] * inv
    acc_var = max(0.0, d[D_SUMS + 7] * inv - (mx * mx + my * my + mz * mz))
    d[D_ACC_VAR] = acc_var
    if d[D_G_REF] > 0.0:
        gx, gy, gz = d[D_F_REF] + mx, d[D_F_REF + 1] + my, d[D_F_REF + 2] + mz
        norm_dev = abs(math.sqrt(gx * gx + gy * gy + gz * gz) - d[D_G_REF])
    else:
        norm_dev = 0.0
    d[D_NORM_DEV] = norm_dev
    oldest = (iv[I_HEAD] - n) % cap
    full = n >= 2 and t_ns - ts[oldest] >= iv[I_FULL_NS]
    means[slot, 0], means[slot, 1], means[slot, 2] = mx, my, mz
    at_rest, still = d[D_AT_REST] != 0.0, d[D_STILL] != 0.0
    gt = d[D_GYRO_TOL] if at_rest else d[D_GYRO_REST_TOL]
    at = d[D_ACC_TOL] if still else d[D_ACC_REST_TOL]
    gyro_quiet = gyro_ms <= gt * gt
    quiet = full and acc_var <= at * at and norm_dev <= at
    if iv[I_STABILISED] == 0:
        quiet = quiet and gyro_quiet
    # StationaryDetector._evaluate_still
    swing = -1.0
    if not quiet:
        still = False
        d[D_SHIFT] = 0.0
        swing = 0.0
        iv[I_REST_N] = 0
        d[D_REST_SUM] = d[D_REST_SUM + 1] = d[D_REST_SUM + 2] = 0.0
    else:
        se = 3.0 * d[D_ACC_REST_STD] * math.sqrt(inv)
        if iv[I_REST_N] == 0:
            ex, ey, ez = mx - means[oldest, 0], my - means[oldest, 1], mz - means[oldest, 2]
            shift = math.sqrt(ex * ex + ey * ey + ez * ez)
            d[D_SHIFT] = shift
            if shift <= max(d[D_ACC_FLOOR], d[D_ENTER] * se):
                d[D_REST_SUM], d[D_REST_SUM + 1], d[D_REST_SUM + 2] = (
                    d[D_SUMS + 4],
                    d[D_SUMS + 5],
                    d[D_SUMS + 6],
                )
                iv[I_REST_N] = n
                still = True
                swing = 2.0
            # (else: still and the swing stay as they were)
        else:
            k = 1.0 / iv[I_REST_N]
            ex = mx - d[D_REST_SUM] * k
            ey = my - d[D_REST_SUM + 1] * k
            ez = mz - d[D_REST_SUM + 2] * k
            shift = math.sqrt(ex * ex + ey * ey + ez * ez)
            d[D_SHIFT] = shift
            if shift > max(d[D_ACC_FLOOR], d[D_EXIT] * se):
                still = False
                swing = 0.0
                iv[I_REST_N] = 0
                d[D_REST_SUM] = d[D_REST_SUM + 1] = d[D_REST_SUM + 2] = 0.0
            else:
                d[D_REST_SUM] += dx
                d[D_REST_SUM + 1] += dy
                d[D_REST_SUM + 2] += dz
                iv[I_REST_N] += 1
                still = True
                swing = 2.0
    if swing == 2.0:
        # The rotation over the window: 2 asin |vec(q₀⁻¹ q)|, q₀ its oldest sample's.
        a0, a1, a2, a3 = qs[oldest, 0], qs[oldest, 1], qs[oldest, 2], qs[oldest, 3]
        b0, b1, b2, b3 = d[D_Q], d[D_Q + 1], d[D_Q + 2], d[D_Q + 3]
        x = a0 * b1 - a1 * b0 - a2 * b3 + a3 * b2
        y = a0 * b2 + a1 * b3 - a2 * b0 - a3 * b1
        z = a0 * b3 - a1 * b2 + a2 * b1 - a3 * b0
        d[D_SWING] = 2.0 * math.asin(min(1.0, math.sqrt(x * x + y * y + z * z)))
    elif swing == 0.0:
        d[D_SWING] = 0.0
    d[D_STILL] = 1.0 if still else 0.0
    at_rest = still and gyro_quiet
    d[D_AT_REST] = 1.0 if at_rest else 0.0
    return at_rest


@dataclass(frozen=True)
class Compiled:
    """The kernels as numba compiled them."""

    strapdown: Callable[..., bool]
    propagate: Callable[..., None]
    update: Callable[..., bool]
    detect: Callable[..., bool]


_lock = threading.Lock()
_compiled: list[tuple[Compiled | None, str]] = []


def compiled() -> tuple[Compiled | None, str]:
    """The kernels compiled by numba (once per process, cached on disk where numba may
    write: NUMBA_CACHE_DIR, beside this file, or the user's cache) and "", or None and
    why not."""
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
    except Exception as e:  # llvmlite's library that will not load (OSError), and such
        return None, f"numba does not load here: {e}"
    try:
        return _jit(numba, cache=True), ""
    except Exception as e:
        if "no locator available" in str(e):
            # Nowhere to cache (a read-only install, no NUMBA_CACHE_DIR, no writable
            # home): compile at every start instead.
            try:
                return _jit(numba, cache=False), ""
            except Exception as e2:  # a numba that cannot compile here: the float path
                e = e2
        return None, f"numba {numba.__version__} could not compile the kernels: {e}"


def _jit(numba: types.ModuleType, cache: bool) -> Compiled:
    """The kernels compiled; the helpers first, each kernel seeing them as its globals.
    Cached where numba may write (NUMBA_CACHE_DIR, beside this file, or the user's
    cache directory)."""
    v, m = "f8[::1]", "f8[:, ::1]"
    jit = numba.njit(cache=cache)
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
        detect=numba.njit(
            f"b1({v}, i8[::1], {m}, {m}, i8[::1], {m}, i8, f8, f8, f8, f8, f8, f8)", cache=cache
        )(detect),
        update=numba.njit(
            f"b1({m}, {m}, {v}, {m}, f8, {v}, {m}, {m}, {m}, {m}, {v}, {v}, {v}, {m})",
            cache=cache,
        )(_rebound(update, helpers)),
    )
