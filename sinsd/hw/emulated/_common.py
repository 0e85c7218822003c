"""Helpers shared by the emulated chips: the injected clock type and numeric conversions."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

ClockNs = Callable[[], int]


def _round_half_up(x: float) -> int:
    return math.floor(x + 0.5)


def _vector3(value: Sequence[float] | np.ndarray, what: str) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (3,):
        raise ValueError(f"{what} must have shape (3,), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{what} must be finite, got {arr.tolist()}")
    return arr
