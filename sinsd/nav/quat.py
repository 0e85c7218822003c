"""Hamilton quaternions, scalar first ``[w, x, y, z]``.

``q_ab`` maps frame-b coordinates to frame a: ``v_a = rotate(q_ab, v_b)``, and
``q_ac = mul(q_ab, q_bc)``. Functions accept a single quaternion (4,) or a
stack (..., 4) and broadcast. Those with an ``out`` argument write into it and
allocate nothing; the per-sample code uses that form.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])
IDENTITY.flags.writeable = False


def mul(p: np.ndarray, q: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Hamilton product p ⊗ q."""
    if out is None:
        out = np.empty(np.broadcast_shapes(np.shape(p), np.shape(q)))
    if out.ndim == 1:
        # Scalar arithmetic: no temporaries on the per-sample path.
        pw, px, py, pz = float(p[0]), float(p[1]), float(p[2]), float(p[3])
        qw, qx, qy, qz = float(q[0]), float(q[1]), float(q[2]), float(q[3])
        out[0] = pw * qw - px * qx - py * qy - pz * qz
        out[1] = pw * qx + px * qw + py * qz - pz * qy
        out[2] = pw * qy - px * qz + py * qw + pz * qx
        out[3] = pw * qz + px * qy - py * qx + pz * qw
        return out
    pw, px, py, pz = p[..., 0], p[..., 1], p[..., 2], p[..., 3]
    qw, qx, qy, qz = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    w = pw * qw - px * qx - py * qy - pz * qz
    x = pw * qx + px * qw + py * qz - pz * qy
    y = pw * qy - px * qz + py * qw + pz * qx
    z = pw * qz + px * qy - py * qx + pz * qw
    out[..., 0], out[..., 1], out[..., 2], out[..., 3] = w, x, y, z
    return out


def conj(q: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Conjugate (the inverse of a unit quaternion)."""
    if out is None:
        out = np.empty_like(q, dtype=float)
    out[..., 0] = q[..., 0]
    np.negative(q[..., 1:], out=out[..., 1:])
    return out


def normalize(q: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Unit-norm copy of q (into ``out`` if given)."""
    if out is None:
        return q / np.linalg.norm(q, axis=-1, keepdims=True)
    if out.ndim == 1:
        w, x, y, z = float(q[0]), float(q[1]), float(q[2]), float(q[3])
        k = 1.0 / (w * w + x * x + y * y + z * z) ** 0.5
        out[0], out[1], out[2], out[3] = w * k, x * k, y * k, z * k
        return out
    np.divide(q, np.linalg.norm(q, axis=-1, keepdims=True), out=out)
    return out


def positive(q: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """The same rotation with w >= 0 (the published sign)."""
    if out is not None and out.ndim == 1 and np.ndim(q) == 1:
        # One quaternion as Python floats: no numpy call per element (the hot path).
        w, x, y, z = q.tolist()
        if w < 0.0:
            w, x, y, z = -w, -x, -y, -z
        out[0], out[1], out[2], out[3] = w, x, y, z
        return out
    if out is None:
        out = np.array(q, dtype=float, copy=True)
    elif out is not q:
        out[...] = q
    if out.ndim == 1:
        if out[0] < 0.0:
            np.negative(out, out=out)
        return out
    neg = out[..., 0] < 0.0
    out[neg] = -out[neg]
    return out


def to_dcm(q: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Direction cosine matrix C_ab of unit quaternion q_ab (so v_a = C_ab @ v_b)."""
    if out is None:
        out = np.empty((*np.shape(q)[:-1], 3, 3))
    if out.ndim == 2:
        w, x, y, z = float(q[0]), float(q[1]), float(q[2]), float(q[3])
    else:
        w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    out[..., 0, 0] = 1.0 - 2.0 * (y * y + z * z)
    out[..., 0, 1] = 2.0 * (x * y - w * z)
    out[..., 0, 2] = 2.0 * (x * z + w * y)
    out[..., 1, 0] = 2.0 * (x * y + w * z)
    out[..., 1, 1] = 1.0 - 2.0 * (x * x + z * z)
    out[..., 1, 2] = 2.0 * (y * z - w * x)
    out[..., 2, 0] = 2.0 * (x * z - w * y)
    out[..., 2, 1] = 2.0 * (y * z + w * x)
    out[..., 2, 2] = 1.0 - 2.0 * (x * x + y * y)
    return out


def exp_scalar(x: float, y: float, z: float) -> tuple[float, float, float, float]:
    """``exp`` of one rotation vector (x, y, z), rad, in floats: the unit quaternion
    (w, x, y, z) (no array: the per-sample paths call it)."""
    a2 = x * x + y * y + z * z
    if a2 < 1e-12:  # first order, normalised
        k = 1.0 / math.sqrt(1.0 + 0.25 * a2)
        return k, 0.5 * x * k, 0.5 * y * k, 0.5 * z * k
    a = math.sqrt(a2)
    h = math.sin(0.5 * a) / a
    return math.cos(0.5 * a), h * x, h * y, h * z


def mul_normalized_scalar(
    p: Sequence[float], q: Sequence[float]
) -> tuple[float, float, float, float]:
    """``normalize(mul(p, q))`` of two quaternions given as four floats each."""
    p0, p1, p2, p3 = p
    q0, q1, q2, q3 = q
    n0 = p0 * q0 - p1 * q1 - p2 * q2 - p3 * q3
    n1 = p0 * q1 + p1 * q0 + p2 * q3 - p3 * q2
    n2 = p0 * q2 - p1 * q3 + p2 * q0 + p3 * q1
    n3 = p0 * q3 + p1 * q2 - p2 * q1 + p3 * q0
    k = 1.0 / math.sqrt(n0 * n0 + n1 * n1 + n2 * n2 + n3 * n3)
    return n0 * k, n1 * k, n2 * k, n3 * k


def rotate_scalar(q: Sequence[float], x: float, y: float, z: float) -> tuple[float, float, float]:
    """``rotate`` of (x, y, z) by the unit quaternion q (four floats): C(q) v in floats."""
    w, a, b, c = q
    return (
        (1.0 - 2.0 * (b * b + c * c)) * x + 2.0 * (a * b - w * c) * y + 2.0 * (a * c + w * b) * z,
        2.0 * (a * b + w * c) * x + (1.0 - 2.0 * (a * a + c * c)) * y + 2.0 * (b * c - w * a) * z,
        2.0 * (a * c - w * b) * x + 2.0 * (b * c + w * a) * y + (1.0 - 2.0 * (a * a + b * b)) * z,
    )


def dcm_into_flat(w: float, x: float, y: float, z: float, out: np.ndarray) -> None:
    """``to_dcm`` of the unit quaternion (w, x, y, z) into a flat 9-element ``out``,
    row-major (nine element writes, for the per-sample paths)."""
    out[0] = 1.0 - 2.0 * (y * y + z * z)
    out[1] = 2.0 * (x * y - w * z)
    out[2] = 2.0 * (x * z + w * y)
    out[3] = 2.0 * (x * y + w * z)
    out[4] = 1.0 - 2.0 * (x * x + z * z)
    out[5] = 2.0 * (y * z - w * x)
    out[6] = 2.0 * (x * z - w * y)
    out[7] = 2.0 * (y * z + w * x)
    out[8] = 1.0 - 2.0 * (x * x + y * y)


def from_dcm(C: np.ndarray) -> np.ndarray:
    """Unit quaternion (w >= 0) of a rotation matrix C_ab, by Shepperd's method."""
    C = np.asarray(C, dtype=float)
    single = C.ndim == 2
    C = C.reshape(-1, 3, 3)
    tr = np.trace(C, axis1=1, axis2=2)
    diag = np.stack([tr, C[:, 0, 0], C[:, 1, 1], C[:, 2, 2]], axis=1)
    pick = np.argmax(diag, axis=1)
    q = np.empty((C.shape[0], 4))
    for i, k in enumerate(pick):
        m = C[i]
        if k == 0:
            s = 2.0 * np.sqrt(1.0 + tr[i])
            q[i] = [
                0.25 * s,
                (m[2, 1] - m[1, 2]) / s,
                (m[0, 2] - m[2, 0]) / s,
                (m[1, 0] - m[0, 1]) / s,
            ]
        elif k == 1:
            s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
            q[i] = [
                (m[2, 1] - m[1, 2]) / s,
                0.25 * s,
                (m[0, 1] + m[1, 0]) / s,
                (m[0, 2] + m[2, 0]) / s,
            ]
        elif k == 2:
            s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
            q[i] = [
                (m[0, 2] - m[2, 0]) / s,
                (m[0, 1] + m[1, 0]) / s,
                0.25 * s,
                (m[1, 2] + m[2, 1]) / s,
            ]
        else:
            s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
            q[i] = [
                (m[1, 0] - m[0, 1]) / s,
                (m[0, 2] + m[2, 0]) / s,
                (m[1, 2] + m[2, 1]) / s,
                0.25 * s,
            ]
    q = positive(normalize(q))
    return q[0] if single else q


def rotate(q: np.ndarray, v: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """v_a = C_ab v_b for unit quaternion q_ab."""
    if out is not None and out.ndim == 1 and np.ndim(q) == 1:
        w, x, y, z = float(q[0]), float(q[1]), float(q[2]), float(q[3])
        vx, vy, vz = float(v[0]), float(v[1]), float(v[2])
        # v + 2 w (u × v) + 2 u × (u × v), u = (x, y, z)
        tx = 2.0 * (y * vz - z * vy)
        ty = 2.0 * (z * vx - x * vz)
        tz = 2.0 * (x * vy - y * vx)
        out[0] = vx + w * tx + (y * tz - z * ty)
        out[1] = vy + w * ty + (z * tx - x * tz)
        out[2] = vz + w * tz + (x * ty - y * tx)
        return out
    C = to_dcm(np.asarray(q, dtype=float))
    r = np.einsum("...ij,...j->...i", C, v)
    if out is None:
        return r
    out[...] = r
    return out


def exp(rotvec_rad: np.ndarray) -> np.ndarray:
    """Unit quaternion of a rotation vector (axis × angle, rad)."""
    rv = np.asarray(rotvec_rad, dtype=float)
    angle = np.linalg.norm(rv, axis=-1, keepdims=True)
    half = 0.5 * angle
    # sin(θ/2)/θ with its series near zero so tiny rotations stay exact.
    with np.errstate(invalid="ignore", divide="ignore"):
        k = np.where(
            angle > 1e-8, np.sin(half) / np.where(angle > 0, angle, 1.0), 0.5 - angle**2 / 48.0
        )
    return np.concatenate([np.cos(half), k * rv], axis=-1)


def log(q: np.ndarray) -> np.ndarray:
    """Rotation vector (rad, angle in [0, π]) of a unit quaternion."""
    q = positive(np.asarray(q, dtype=float))
    v = q[..., 1:]
    s = np.linalg.norm(v, axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(s, q[..., :1])
    with np.errstate(invalid="ignore", divide="ignore"):
        k = np.where(s > 1e-12, angle / np.where(s > 0, s, 1.0), 2.0 / q[..., :1])
    return k * v


def angle_between(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Rotation angle (rad) of p ⊗ q⁻¹: the attitude difference of two unit quaternions."""
    d = np.abs(np.sum(np.asarray(p) * np.asarray(q), axis=-1))
    return 2.0 * np.arccos(np.clip(d, 0.0, 1.0))


def right_matrix(omega: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Ω(ω), the 4×4 matrix with q ⊗ [0, ω] = Ω(ω) q."""
    if out is None:
        out = np.empty((4, 4))
    wx, wy, wz = float(omega[0]), float(omega[1]), float(omega[2])
    out[0, 0], out[0, 1], out[0, 2], out[0, 3] = 0.0, -wx, -wy, -wz
    out[1, 0], out[1, 1], out[1, 2], out[1, 3] = wx, 0.0, wz, -wy
    out[2, 0], out[2, 1], out[2, 2], out[2, 3] = wy, -wz, 0.0, wx
    out[3, 0], out[3, 1], out[3, 2], out[3, 3] = wz, wy, -wx, 0.0
    return out


def xi_matrix(q: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Ξ(q), the 4×3 matrix with q ⊗ [0, ω] = Ξ(q) ω."""
    if out is None:
        out = np.empty((4, 3))
    w, x, y, z = float(q[0]), float(q[1]), float(q[2]), float(q[3])
    out[0, 0], out[0, 1], out[0, 2] = -x, -y, -z
    out[1, 0], out[1, 1], out[1, 2] = w, -z, y
    out[2, 0], out[2, 1], out[2, 2] = z, w, -x
    out[3, 0], out[3, 1], out[3, 2] = -y, x, w
    return out
