"""Per-sample kernels of the error-state filter, compiled with numba where it is installed.

``strapdown`` is :meth:`sinsd.nav.eskf.ErrorStateFilter.integrate` on flat float64
buffers: the filter's nominal state and per-sample sums ``x`` (layout ``X_*``) and
its coefficients ``c`` (``C_*``). Written in the subset of Python numba compiles, it
runs as plain Python too (slowly: numpy scalars); the filter's own float code is the
reference both are tested against. :func:`compiled` gives the numba version, or None
when numba is absent (``pip install sinsd[fast]``) or will not compile here.
"""

from __future__ import annotations

import math
import os
import threading
from collections.abc import Callable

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
    # q ← q ⊗ exp(ω dt), renormalised (quat.exp_scalar, quat.mul_normalized_scalar).
    rx, ry, rz = ox * dt_s, oy * dt_s, oz * dt_s
    a2 = rx * rx + ry * ry + rz * rz
    if a2 < 1e-12:
        k = 1.0 / math.sqrt(1.0 + 0.25 * a2)
        e0, e1, e2, e3 = k, 0.5 * rx * k, 0.5 * ry * k, 0.5 * rz * k
    else:
        a = math.sqrt(a2)
        h = math.sin(0.5 * a) / a
        e0, e1, e2, e3 = math.cos(0.5 * a), h * rx, h * ry, h * rz
    p0, p1, p2, p3 = x[X_Q], x[X_Q + 1], x[X_Q + 2], x[X_Q + 3]
    n0 = p0 * e0 - p1 * e1 - p2 * e2 - p3 * e3
    n1 = p0 * e1 + p1 * e0 + p2 * e3 - p3 * e2
    n2 = p0 * e2 - p1 * e3 + p2 * e0 + p3 * e1
    n3 = p0 * e3 + p1 * e2 - p2 * e1 + p3 * e0
    k = 1.0 / math.sqrt(n0 * n0 + n1 * n1 + n2 * n2 + n3 * n3)
    w, qa, qb, qc = n0 * k, n1 * k, n2 * k, n3 * k
    x[X_Q], x[X_Q + 1], x[X_Q + 2], x[X_Q + 3] = w, qa, qb, qc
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


_lock = threading.Lock()
_compiled: dict[str, tuple[Callable[..., bool] | None, str]] = {}


def compiled() -> tuple[Callable[..., bool] | None, str]:
    """``strapdown`` compiled by numba (once per process, cached on disk where numba
    may write: NUMBA_CACHE_DIR or beside this file) and "", or None and why not."""
    with _lock:
        if "strapdown" not in _compiled:
            _compiled["strapdown"] = _compile()
        return _compiled["strapdown"]


def _compile() -> tuple[Callable[..., bool] | None, str]:
    try:
        import numba  # (optional: pip install sinsd[fast])
    except ImportError:
        return None, "numba is not installed (pip install 'sinsd[fast]')"
    sig = "b1(f8[::1], f8[::1], f8, f8, f8, f8, f8, f8, f8)"
    # Caching needs a writable place; a read-only install without NUMBA_CACHE_DIR
    # compiles at every start instead (about a second).
    cache = bool(os.environ.get("NUMBA_CACHE_DIR")) or os.access(
        os.path.dirname(os.path.abspath(__file__)), os.W_OK
    )
    try:
        return numba.njit(sig, cache=cache, nogil=True)(strapdown), ""
    except Exception as e:  # a numba that cannot compile here: the float path
        return None, f"numba {numba.__version__} could not compile the kernel: {e}"
