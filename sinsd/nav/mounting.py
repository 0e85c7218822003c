"""Sensor mounting: the rotation C_bs from a chip's axes (s) to the body frame (b, FLU).

A mounting is given either as an axis alignment string such as ``"+X-Y-Z"`` —
body x, y, z are, in order, the named signed chip axes (here: body x = chip
+X, body y = chip −Y, body z = chip −Z) — or as a 3×3 matrix C_bs given row by
row. Either way it must be a proper rotation (orthonormal, determinant +1).
"""

from __future__ import annotations

import re

import numpy as np

_AXIS = {"X": 0, "Y": 1, "Z": 2}
_ALIGNMENT = re.compile(r"^([+-][XYZ])([+-][XYZ])([+-][XYZ])$")

ORTHONORMAL_TOL = 1e-6
"""Largest |C Cᵀ − I| entry accepted for a matrix mounting (unitless)."""


class MountingError(ValueError):
    """A mounting that is not a proper rotation, or an unreadable alignment string."""


def from_alignment(text: str) -> np.ndarray:
    """C_bs from an axis alignment string like ``"+X-Y-Z"``."""
    m = _ALIGNMENT.match(text.strip().upper())
    if m is None:
        raise MountingError(
            f"mounting {text!r} is not an axis alignment: write three signed chip axes "
            'for body x, y, z, e.g. "+X+Y+Z" or "+Y+X-Z"'
        )
    C = np.zeros((3, 3))
    used = set()
    for row, token in enumerate(m.groups()):
        axis = _AXIS[token[1]]
        if axis in used:
            raise MountingError(f"mounting {text!r} names chip axis {token[1]} twice")
        used.add(axis)
        C[row, axis] = 1.0 if token[0] == "+" else -1.0
    if np.linalg.det(C) < 0:
        raise MountingError(
            f"mounting {text!r} is a reflection, not a rotation (determinant −1): "
            "flip the sign of one axis"
        )
    return C


def from_matrix(rows: object) -> np.ndarray:
    """C_bs from a 3×3 matrix (row-major nested sequence), checked to be a rotation."""
    try:
        C = np.array(rows, dtype=float)
    except (TypeError, ValueError) as exc:
        raise MountingError(f"mounting matrix is not numeric: {exc}") from None
    if C.shape != (3, 3):
        raise MountingError(f"mounting matrix must be 3×3, got shape {C.shape}")
    if not np.all(np.isfinite(C)):
        raise MountingError("mounting matrix has non-finite entries")
    err = np.max(np.abs(C @ C.T - np.eye(3)))
    if err > ORTHONORMAL_TOL:
        raise MountingError(
            f"mounting matrix is not orthonormal (max |C·Cᵀ − I| = {err:.2e} > {ORTHONORMAL_TOL:g})"
        )
    if np.linalg.det(C) < 0:
        raise MountingError("mounting matrix is a reflection (determinant −1), not a rotation")
    return C


def show(C: np.ndarray) -> str | list[list[float]]:
    """C_bs as an alignment string where it is an axis permutation, else as rows."""
    tokens = []
    for row in np.asarray(C, dtype=float):
        nz = np.flatnonzero(row)
        if len(nz) != 1 or abs(row[nz[0]]) != 1.0:
            return [[float(x) for x in r] for r in C]
        tokens.append(("+" if row[nz[0]] > 0 else "-") + "XYZ"[nz[0]])
    return "".join(tokens)


def parse(value: object) -> np.ndarray:
    """C_bs from either form."""
    if isinstance(value, str):
        return from_alignment(value)
    return from_matrix(value)
