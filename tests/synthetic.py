"""Synthetic IMU + magnetometer streams with exact truth, built on scipy rotations.

Rotation-only motion about a fixed point: body rates piecewise constant, so the
true attitude is exactly q_k = q_{k−1} ⊗ exp(ω_k T), ω_k the rate over the period
that sample k ends. As on an IMU whose outputs average their period (the ADIS16470's
decimation filter), the specific force of sample k is its mean over that period.
Nav frame ENU.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from sinsd.samples import ImuSample, MagSample

G = 9.80665
_SUB = 8
"""Points per period in the mean of the specific force."""
M_N_UT = np.array([0.0, 20.0, -45.0])  # ENU: north and down components, µT


@dataclass
class Stream:
    t_ns: np.ndarray  # (N,)
    omega_b: np.ndarray  # (N, 3) rad/s, measured
    f_b: np.ndarray  # (N, 3) m/s², measured
    m_b: np.ndarray  # (N, 3) µT, measured
    q_nb: np.ndarray  # (N, 4) truth, scalar first


def rotating(
    rate_hz: float,
    rest_s: float,
    segments: list[tuple[float, np.ndarray]],
    q0: Rotation | None = None,
    gyro_bias=(0.0, 0.0, 0.0),
    gyro_sigma=0.0,
    acc_sigma=0.0,
    mag_sigma=0.0,
    seed=0,
    f_extra_n=None,
    m_extra_n=None,
) -> Stream:
    """Rest for ``rest_s``, then each (duration_s, ω_b rad/s) segment in turn.

    ``f_extra_n(t_s) -> (3,)`` adds a nav-frame specific-force disturbance and
    ``m_extra_n(t_s) -> (3,)`` a nav-frame field disturbance.
    """
    rng = np.random.default_rng(seed)
    dt = 1.0 / rate_hz
    omegas = [np.zeros(3)] * round(rest_s * rate_hz)
    for dur, w in segments:
        omegas += [np.asarray(w, float)] * round(dur * rate_hz)
    omegas = np.array(omegas)
    n = len(omegas)
    rot = q0 if q0 is not None else Rotation.identity()
    rots = []
    for k in range(n):
        if k:
            rot = rot * Rotation.from_rotvec(omegas[k] * dt)
        rots.append(rot)
    R = Rotation.concatenate(rots)
    t_s = np.arange(n) * dt
    f_n = np.tile([0.0, 0.0, G], (n, 1))
    m_n = np.tile(M_N_UT, (n, 1))
    if f_extra_n is not None:
        f_n = f_n + np.array([f_extra_n(t) for t in t_s])
    if m_extra_n is not None:
        m_n = m_n + np.array([m_extra_n(t) for t in t_s])
    # Mean of f over each period: body axes turn back by ω (1 − u) T at fraction u.
    sub = (np.arange(_SUB) + 0.5) / _SUB
    f_b = np.zeros((n, 3))
    for u in sub:
        back = Rotation.from_rotvec(-omegas * ((1.0 - u) * dt))
        f_b += (R * back).inv().apply(f_n)
    f_b = f_b / _SUB + acc_sigma * rng.standard_normal((n, 3))
    m_b = R.inv().apply(m_n) + mag_sigma * rng.standard_normal((n, 3))
    w_b = omegas + np.asarray(gyro_bias) + gyro_sigma * rng.standard_normal((n, 3))
    q = R.as_quat(scalar_first=True)
    q[q[:, 0] < 0] *= -1
    return Stream((t_s * 1e9).round().astype(np.int64) + 1_000_000_000, w_b, f_b, m_b, q)


def imu_sample(s: Stream, k: int, missed: int = 0) -> ImuSample:
    """Sample ``k`` of the stream as the IMU driver gives it."""
    return ImuSample(
        int(s.t_ns[k]), tuple(s.omega_b[k].tolist()), tuple(s.f_b[k].tolist()), missed=missed
    )


def mag_sample(s: Stream, k: int) -> MagSample:
    """Sample ``k`` of the stream's field as the magnetometer driver gives it."""
    return MagSample(int(s.t_ns[k]), tuple(s.m_b[k].tolist()))


def samples(s: Stream, mag_every: int = 1) -> Iterator[ImuSample | MagSample]:
    """The stream in time order: each field sample before the IMU sample of its time."""
    for k in range(len(s.t_ns)):
        if k % mag_every == 0:
            yield mag_sample(s, k)
        yield imu_sample(s, k)


def run(nav, s: Stream, mag_every: int = 1):
    """Feed a navigator; return the (N, 4) estimated q_nb and flags per sample."""
    q = np.zeros((len(s.t_ns), 4))
    flags = np.zeros(len(s.t_ns), dtype=np.int64)
    for k in range(len(s.t_ns)):
        if k % mag_every == 0:
            nav.push_mag(mag_sample(s, k))
        sol = nav.step_imu(imu_sample(s, k))
        q[k] = sol.q_nb
        flags[k] = int(sol.flags)
    return q, flags


def angle_deg(q_est: np.ndarray, q_true: np.ndarray) -> np.ndarray:
    """Attitude error angle, degrees, via scipy."""
    e = (
        Rotation.from_quat(q_est, scalar_first=True)
        * Rotation.from_quat(q_true, scalar_first=True).inv()
    )
    return np.degrees(e.magnitude())
