"""Observation quaternion q_nb from specific force and magnetic field (Wahba's problem).

The article's cost (eq. 8–9) is ``f(q) = ‖[a_n0; m_n0] − C_nb(q)[f_b; m_b]‖²``.
Here each vector pair is normalised and weighted, ``f(q) = Σ wᵢ ‖r̂ᵢ − C_nb b̂ᵢ‖²``,
which is the article's cost when ``wᵢ = |rᵢ|²`` and lets the accelerometer
dominate tilt (the usual choice, ``w_mag ≪ w_acc``) without changing the
heading the field gives. Two solvers of the same problem:

* ``GaussNewtonWahba`` — the article's Gauss–Newton, on the rotation manifold
  (multiplicative update ``q ← q ⊗ exp(δθ)``), warm-started from the predicted
  quaternion; allocation-free, used per sample.
* ``solve_svd`` — the closed-form optimum (Markley's SVD method), used for
  alignment and as the fallback and oracle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sinsd.nav import quat
from sinsd.params import param, validate


@dataclass(frozen=True, slots=True)
class WahbaParams:
    """Weights and stopping rule of the observation fit."""

    acc_weight: float = param(1.0, gt=0, doc="weight of the gravity direction in the fit")
    mag_weight: float = param(
        0.1, gt=0, doc="weight of the field direction in the fit (small: the field sets heading)"
    )
    max_iterations: int = param(
        10, ge=1, config=False, doc="Gauss–Newton iterations before the closed-form fallback"
    )
    tol_rad: float = param(
        1e-9, unit="rad", gt=0, config=False, doc="stop when the Gauss–Newton step is this small"
    )
    accept_rad: float = param(
        1e-6,
        unit="rad",
        gt=0,
        config=False,
        doc="after max_iterations, accept if the last step is below this, else fall back "
        "(inconsistent vector pairs make Gauss–Newton converge linearly)",
    )

    def __post_init__(self) -> None:
        validate(self)


def solve_svd(r_n: np.ndarray, b_b: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Optimal q_nb minimising Σ wᵢ ‖r̂ᵢ − C_nb b̂ᵢ‖² (closed form, w ≥ 0).

    ``r_n`` and ``b_b`` are (k, 3) reference (nav) and measured (body) vectors;
    they are normalised here. Needs two non-parallel pairs for a unique answer.
    """
    r = np.asarray(r_n, dtype=float)
    b = np.asarray(b_b, dtype=float)
    r = r / np.linalg.norm(r, axis=1, keepdims=True)
    b = b / np.linalg.norm(b, axis=1, keepdims=True)
    B = np.einsum("k,ki,kj->ij", np.asarray(weights, dtype=float), r, b)
    U, _, Vt = np.linalg.svd(B)
    d = np.linalg.det(U) * np.linalg.det(Vt)
    C = U @ np.diag([1.0, 1.0, d]) @ Vt
    return quat.from_dcm(C)


def _unit(v: np.ndarray) -> tuple[float, float, float]:
    x, y, z = float(v[0]), float(v[1]), float(v[2])
    n = math.sqrt(x * x + y * y + z * z)
    if not n > 0.0:  # the gates keep zero and NaN vectors out of the per-sample path
        raise ValueError(f"cannot normalise {(x, y, z)}: zero or non-finite vector")
    return x / n, y / n, z / n


class GaussNewtonWahba:
    """Allocation-free Gauss–Newton solver for fixed nav-frame references.

    ``a_n0`` and ``m_n0`` are the reference specific force and field in the
    nav frame (any magnitude; only directions matter).
    """

    def __init__(self, a_n0: np.ndarray, m_n0: np.ndarray, params: WahbaParams) -> None:
        self.params = params
        self.set_references(a_n0, m_n0)
        self.iterations = 0
        """Iterations used by the last ``solve``."""
        self.fallbacks = 0
        """How often Gauss–Newton did not converge and the closed form answered."""

    def set_references(self, a_n0: np.ndarray, m_n0: np.ndarray) -> None:
        self._a = _unit(a_n0)
        self._m = _unit(m_n0)
        self._a_n0 = np.array(a_n0, dtype=float)
        self._m_n0 = np.array(m_n0, dtype=float)

    def solve(
        self, q_init: np.ndarray, f_b: np.ndarray, m_b: np.ndarray, out: np.ndarray
    ) -> np.ndarray:
        """q_obs (into ``out``) from body specific force and field, sign nearest ``q_init``."""
        p = self.params
        wa, wm = p.acc_weight, p.mag_weight
        fx, fy, fz = _unit(f_b)
        mx, my, mz = _unit(m_b)
        ax, ay, az = self._a
        nx, ny, nz = self._m
        # Normal matrix Σ w (I − b bᵀ) does not depend on q: invert it once.
        h00 = wa * (1 - fx * fx) + wm * (1 - mx * mx)
        h11 = wa * (1 - fy * fy) + wm * (1 - my * my)
        h22 = wa * (1 - fz * fz) + wm * (1 - mz * mz)
        h01 = -(wa * fx * fy + wm * mx * my)
        h02 = -(wa * fx * fz + wm * mx * mz)
        h12 = -(wa * fy * fz + wm * my * mz)
        c00 = h11 * h22 - h12 * h12
        c01 = h02 * h12 - h01 * h22
        c02 = h01 * h12 - h02 * h11
        c11 = h00 * h22 - h02 * h02
        c12 = h01 * h02 - h00 * h12
        c22 = h00 * h11 - h01 * h01
        det = h00 * c00 + h01 * c01 + h02 * c02
        if not abs(det) > 1e-12 * (wa + wm) ** 3:
            return self._fallback(q_init, f_b, m_b, out)
        inv_det = 1.0 / det
        # The iteration runs on Python floats: numpy element access costs more than the math.
        w, x, y, z = float(q_init[0]), float(q_init[1]), float(q_init[2]), float(q_init[3])
        step2 = math.inf
        for it in range(1, p.max_iterations + 1):
            # u = C_bn a, v = C_bn n: references seen in the body at the current estimate
            # (rotation by the conjugate quaternion, written out).
            ux, uy, uz = _rotate_conj(w, x, y, z, ax, ay, az)
            vx, vy, vz = _rotate_conj(w, x, y, z, nx, ny, nz)
            # g = Σ w b × u; step δ = H⁻¹ g.
            gx = wa * (fy * uz - fz * uy) + wm * (my * vz - mz * vy)
            gy = wa * (fz * ux - fx * uz) + wm * (mz * vx - mx * vz)
            gz = wa * (fx * uy - fy * ux) + wm * (mx * vy - my * vx)
            dx = (c00 * gx + c01 * gy + c02 * gz) * inv_det
            dy = (c01 * gx + c11 * gy + c12 * gz) * inv_det
            dz = (c02 * gx + c12 * gy + c22 * gz) * inv_det
            w, x, y, z = _compose_small(w, x, y, z, dx, dy, dz)
            step2 = dx * dx + dy * dy + dz * dz
            self.iterations = it
            if step2 < p.tol_rad * p.tol_rad:
                break
        if step2 > p.accept_rad * p.accept_rad:
            return self._fallback(q_init, f_b, m_b, out)
        # q and −q are the same rotation: take the one nearest the prediction.
        if w * q_init[0] + x * q_init[1] + y * q_init[2] + z * q_init[3] < 0.0:
            w, x, y, z = -w, -x, -y, -z
        out[0], out[1], out[2], out[3] = w, x, y, z
        return out

    def _fallback(
        self, q_init: np.ndarray, f_b: np.ndarray, m_b: np.ndarray, out: np.ndarray
    ) -> np.ndarray:
        self.fallbacks += 1
        self.iterations = self.params.max_iterations
        q = solve_svd(
            np.stack([self._a_n0, self._m_n0]),
            np.stack([f_b, m_b]),
            np.array([self.params.acc_weight, self.params.mag_weight]),
        )
        if float(np.dot(q, q_init)) < 0.0:
            q = -q
        out[:] = q
        return out

    def solve_tilt(self, q_pred: np.ndarray, f_b: np.ndarray, out: np.ndarray) -> np.ndarray:
        """Tilt-only q_obs: q_pred turned by the smallest rotation taking C_nb f̂_b onto â_n0.

        Heading is the prediction's; used when the magnetometer is rejected.
        """
        fx, fy, fz = _unit(f_b)
        w, x, y, z = float(q_pred[0]), float(q_pred[1]), float(q_pred[2]), float(q_pred[3])
        # u = C_nb f̂ (quaternion rotation written out).
        tx = 2.0 * (y * fz - z * fy)
        ty = 2.0 * (z * fx - x * fz)
        tz = 2.0 * (x * fy - y * fx)
        ux = fx + w * tx + (y * tz - z * ty)
        uy = fy + w * ty + (z * tx - x * tz)
        uz = fz + w * tz + (x * ty - y * tx)
        ax, ay, az = self._a
        c = ux * ax + uy * ay + uz * az
        # Rotation u → a: q_r ∝ [1 + u·a, u × a]; u ≈ −a has no unique smallest rotation
        # and cannot happen for a gated accelerometer, so fall back to the prediction.
        rw = 1.0 + c
        if rw < 1e-9:
            out[:] = q_pred
            return out
        rx, ry, rz = uy * az - uz * ay, uz * ax - ux * az, ux * ay - uy * ax
        n = math.sqrt(rw * rw + rx * rx + ry * ry + rz * rz)
        rw, rx, ry, rz = rw / n, rx / n, ry / n, rz / n
        out[0] = rw * w - rx * x - ry * y - rz * z
        out[1] = rw * x + rx * w + ry * z - rz * y
        out[2] = rw * y - rx * z + ry * w + rz * x
        out[3] = rw * z + rx * y - ry * x + rz * w
        return out


def _rotate_conj(
    w: float, x: float, y: float, z: float, vx: float, vy: float, vz: float
) -> tuple[float, float, float]:
    """C(q)ᵀ v for unit q = [w, x, y, z]: v rotated by the conjugate."""
    tx = 2.0 * (z * vy - y * vz)
    ty = 2.0 * (x * vz - z * vx)
    tz = 2.0 * (y * vx - x * vy)
    return (
        vx + w * tx - (y * tz - z * ty),
        vy + w * ty - (z * tx - x * tz),
        vz + w * tz - (x * ty - y * tx),
    )


def _compose_small(
    w: float, x: float, y: float, z: float, dx: float, dy: float, dz: float
) -> tuple[float, float, float, float]:
    """normalise(q ⊗ exp([dx, dy, dz]))."""
    th = math.sqrt(dx * dx + dy * dy + dz * dz)
    half = 0.5 * th
    k = math.sin(half) / th if th > 1e-12 else 0.5
    ew, ex, ey, ez = math.cos(half), k * dx, k * dy, k * dz
    nw = w * ew - x * ex - y * ey - z * ez
    nx = w * ex + x * ew + y * ez - z * ey
    ny = w * ey - x * ez + y * ew + z * ex
    nz = w * ez + x * ey - y * ex + z * ew
    n = math.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
    return nw / n, nx / n, ny / n, nz / n
