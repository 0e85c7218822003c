"""Sample and solution types that cross layers (drivers -> navigator -> transport).

Sensor samples carry chip-axis values (frame ``s``), scaled to SI, with the
CLOCK_MONOTONIC timestamp of the measurement. The navigator applies the
mounting rotations.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True, slots=True)
class ImuSample:
    """One ADIS16470 output: angular rate (rad/s) and specific force (m/s²), chip axes."""

    t_ns: int
    omega_s_rad_s: tuple[float, float, float]
    f_s_m_s2: tuple[float, float, float]
    temp_c: float = float("nan")
    missed: int = 0
    """Samples the chip produced but we did not read before this one (DATA_CNTR gap)."""
    diag: int = 0
    """The chip's error flags (ADIS16470 DIAG_STAT) with this sample; 0 when healthy."""


@dataclass(frozen=True, slots=True)
class MagSample:
    """One RM3100 output: magnetic flux density (µT), chip axes, uncalibrated."""

    t_ns: int
    """Middle of the measurement (the RM3100 measures X, Y, Z one after the other)."""
    mag_s_uT: tuple[float, float, float]
    t_sigma_ns: int = 0
    """Half-width of the interval ``t_ns`` is known to (STATUS polling); 0 on a DRDY edge."""


class NavFlags(enum.IntFlag):
    """What the navigator did on one IMU step. Bit positions are a wire contract."""

    NONE = 0
    ALIGNED = 1 << 0
    """Initial static alignment is complete; attitude is valid."""
    ACC_USED = 1 << 1
    """Accelerometer contributed to the attitude observation."""
    MAG_USED = 1 << 2
    """Magnetometer contributed to the attitude observation."""
    TILT_ONLY = 1 << 3
    """Observation from the accelerometer alone (heading propagated by the gyro)."""
    ACC_REJECTED = 1 << 4
    """Accelerometer failed its gate: | |f| - g | too large."""
    MAG_REJECTED = 1 << 5
    """Magnetometer failed its gate (norm or dip angle)."""
    MAG_STALE = 1 << 6
    """No magnetometer sample taken within ``mag_max_age_s`` while the field is in use
    (none came, they came too old, or their stamps lead the IMU's)."""
    ACC_RECOVERED = 1 << 7
    """Accelerometer gate forced open after its recovery timeout."""
    MAG_RECOVERED = 1 << 8
    """Magnetometer gate forced open after its recovery timeout."""
    AT_REST = 1 << 9
    """Stationary detector says the body is at rest (dead reckoning)."""
    ZUPT = 1 << 10
    """A zero-velocity update was applied (dead reckoning)."""
    DR_RULE = 1 << 11
    """A kinematic rule changed acceleration or velocity (dead reckoning)."""
    DR_CLIPPED = 1 << 12
    """Acceleration was clipped to the vehicle's limit (dead reckoning)."""
    MISSED_INPUT = 1 << 13
    """IMU samples were missed before this step (counter gap or time gap)."""
    DR_TURN = 1 << 14
    """Turn in place (turns only after stops): translation held at zero (dead reckoning)."""
    DR_ACC_ZEROED = 1 << 15
    """Acceleration constant too long while moving: zeroed as offset (dead reckoning)."""
    DR_VEL_ZEROED = 1 << 16
    """Velocity constant too long: taken for a stop and zeroed (dead reckoning)."""
    ACC_WITHHELD = 1 << 17
    """Accelerometer kept out of the attitude while the vehicle moves (dead reckoning)."""
    DR_INVALID = 1 << 18
    """Velocity and position not re-established since an input gap longer than
    ``navigation.max_gap_s`` (position frozen over the gap, its variance inflated,
    velocity unknown); cleared at the next rest."""


def _zeros(n: int) -> np.ndarray:
    return np.zeros(n)


@dataclass(slots=True, eq=False)
class NavSolution:
    """The navigator's output for one IMU sample, nav frame ``n``.

    The navigator owns one instance and overwrites it in place every step, so
    the hot path allocates nothing: call ``copy()`` to keep a solution.
    """

    t_ns: int = 0
    q_nb: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))
    omega_b_rad_s: np.ndarray = field(default_factory=lambda: _zeros(3))
    """Filtered angular rate, body frame."""
    v_n_m_s: np.ndarray = field(default_factory=lambda: _zeros(3))
    p_n_m: np.ndarray = field(default_factory=lambda: _zeros(3))
    att_var_rad2: np.ndarray = field(default_factory=lambda: _zeros(3))
    """Attitude error variance about the nav axes (small-angle), rad²."""
    p_var_m2: np.ndarray = field(default_factory=lambda: _zeros(3))
    """Position variance along the nav axes, m² (dead reckoning)."""
    flags: NavFlags = NavFlags.NONE
    frame: str = "enu"

    def copy(self) -> NavSolution:
        return NavSolution(
            t_ns=self.t_ns,
            q_nb=self.q_nb.copy(),
            omega_b_rad_s=self.omega_b_rad_s.copy(),
            v_n_m_s=self.v_n_m_s.copy(),
            p_n_m=self.p_n_m.copy(),
            att_var_rad2=self.att_var_rad2.copy(),
            p_var_m2=self.p_var_m2.copy(),
            flags=self.flags,
            frame=self.frame,
        )
