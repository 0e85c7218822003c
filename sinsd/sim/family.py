"""A random scenario family: what the navigator is evaluated on, drawn from a seed.

:func:`draw` turns a seed into a :class:`ScenarioSpec` — every choice of one run,
explicit and frozen: the vehicle, its motion, the IMU and magnetometer rates and
clocks, the sensor errors, the magnetic environment, the mounting. :func:`render`
turns a spec into a :class:`FamilyRun`: the truth at each IMU sample and the sensor
samples the drivers would deliver (``ImuSample``/``MagSample``, chip axes, integer-ns
CLOCK_MONOTONIC stamps). Rendering is deterministic: the same spec gives bit-identical
output.

**What is drawn** (kinds weighted 35/35/15/15 %):

- ``chair``: a pushed chair. Pushes are minimum-jerk moves, trapezoidal speed profiles
  with gentle, jerk-limited corners, or irregular human pushes (two to four overlapping
  minimum-jerk sub-movements: several accelerate/decelerate phases, a slow start); stops
  of 0.5–10 s; turns in place at stops and turns while rolling; the chair rocks with
  the along-track acceleration, leans out of turns and shakes with its speed.
- ``wheeled``: a wheeled robot under a motion controller: trapezoidal speed profiles,
  arcs while driving, turns in place at stops, and in some draws a straight run of
  30 s or more without a stop.
- ``handheld``: free 3-D hand motion (:func:`~sinsd.sim.trajectory.make_handheld`).
- ``tumble``: rotation through all orientations (:func:`~sinsd.sim.trajectory.make_tumble`),
  slowed to a standstill at the end.

Every run begins with a rest of 2–12 s (the alignment needs one) and ends at rest;
durations are 60–240 s (shorter at the high IMU rates, to keep the evaluation fast).
In some draws the vehicle sways while it stands (0.1–1° at 0.3–2 Hz, chairs and
robots) or its motors vibrate (0.05–0.5 m/s² at 20–200 Hz plus a harmonic, in the
accelerometer; robots and some chairs).

- IMU rate 100, 200, 400, 1000 or 2000 Hz (DEC_RATE 19, 9, 4, 1, 0) on the ADIS16470's
  own clock (±0.5 %); each output is the mean of its DEC_RATE + 1 internal 2 kHz
  samples, as the chip's decimation filter makes it, so vibration aliases as it would
  on the chip; 16-bit burst resolution (:func:`quantize_adis16470_burst`). Stamps are
  the data-ready instant plus an interrupt latency of 15 ± 5 µs.
- Magnetometer: an RM3100 TMRC of 0x92–0x97 (nominally 600–18 Hz) and a cycle count of
  50–400, which caps the rate (CC 200: about 146 Hz), on its own clock (±10 %); each
  sample is the field at the middle of its 3-axis measurement, stamped at its DRDY
  edge less half the nominal conversion time, as the driver does, and delivered after
  it completes; resolution of the counts at the cycle count's gain.
- Sensor errors spread across the ADIS16470 data sheet: white noise ×0.8–1.5 of ARW
  and VRW, bias instability ×0.5–2, turn-on bias σ ×0.25–1.5; in most draws scale
  factors within ±0.25 %, misalignments within ±0.1° (gyro and accelerometer) and a
  gyro g-sensitivity within ±0.015 °/s/g per entry. Magnetometer hard iron up to 40 µT
  and a symmetric soft iron with axes 0.85–1.15; the Earth's field 25–65 µT with a dip
  of −70…75° (declination 0, so magnetic north is the truth's north); the Earth's
  rotation at a latitude within ±60°.
- Magnetic disturbances in 40 % of the draws: one to three episodes of a uniform
  offset (nav or body axes) or a dipole near the path.
- Mounting: identity, an axis permutation, or any rotation, for the IMU and
  (the same or its own) for the magnetometer. The spec carries the ``C_bs`` the
  navigator must be configured with.

**Seeds.** :data:`DEV_SEEDS` (and :data:`DEV_WIDE_SEEDS`, nine times as many, for one
kind at one rate) are for development: look at them, tune on them.
:data:`REPORT_SEEDS` are for the numbers that are reported: they are never tuned on,
looked at run by run, or used to choose between variants — only run, once a variant is
chosen on the development seeds, to report it. The two sets are disjoint.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Final

import numpy as np

from sinsd.conventions import DEG, NS_PER_S
from sinsd.hw.emulated import (
    ADIS_INTERNAL_RATE_HZ,
    RM3100_TMRC_INTERVAL_NS,
    rm3100_axis_time_ns,
    rm3100_gain_lsb_per_uT,
)
from sinsd.nav import quat
from sinsd.samples import ImuSample, MagSample
from sinsd.sim.sensor_errors import (
    Adis16470ErrorParams,
    Adis16470Errors,
    FieldOffset,
    MagDisturbance,
    MagneticDipole,
    MagneticEnvironment,
    Rm3100ErrorParams,
    Rm3100Errors,
    earth_field_n_uT,
    quantize_adis16470_burst,
)
from sinsd.sim.trajectory import (
    HandheldParams,
    MinJerkMove,
    PlanarMove,
    PlanarPlan,
    Segment,
    Trajectory,
    TrapezoidMove,
    TumbleParams,
    Turn,
    bring_to_rest,
    earth_rate_b_rad_s,
    make_handheld,
    make_planar_vehicle,
    make_tumble,
)

__all__ = [
    "DEV_SEEDS",
    "DEV_WIDE_SEEDS",
    "IMU_RATES_HZ",
    "KINDS",
    "MAG_TMRCS",
    "REPORT_SEEDS",
    "FamilyRun",
    "HandheldMotion",
    "ScenarioSpec",
    "TumbleMotion",
    "Vibration",
    "draw",
    "render",
]

KINDS: Final[tuple[str, ...]] = ("chair", "wheeled", "handheld", "tumble")
"""Vehicle kinds of the family."""
_KIND_WEIGHTS: Final = (0.35, 0.35, 0.15, 0.15)

IMU_RATES_HZ: Final[tuple[float, ...]] = (100.0, 200.0, 400.0, 1000.0, 2000.0)
"""Nominal ADIS16470 output rates drawn, Hz (2000 / (DEC_RATE + 1))."""

MAG_TMRCS: Final[tuple[int, ...]] = (0x92, 0x93, 0x94, 0x95, 0x96, 0x97)
"""RM3100 TMRC values drawn: nominally 600, 300, 150, 75, 37, 18 Hz."""
_MAG_CYCLE_COUNTS: Final = (50, 100, 200, 300, 400)

_DURATION_S_BY_RATE: Final[dict[float, tuple[float, float]]] = {
    100.0: (60.0, 240.0),
    200.0: (60.0, 200.0),
    400.0: (60.0, 120.0),
    1000.0: (60.0, 75.0),
    2000.0: (60.0, 60.0),
}
"""Duration range by IMU rate, s: the navigator costs per sample, so the fast rates get
the short runs (the report set then runs in about a quarter of an hour on two cores)."""

DEV_SEEDS: Final = range(0, 200)
"""Seeds to develop on: look at them run by run, tune on them."""
DEV_WIDE_SEEDS: Final = range(200, 2000)
"""More seeds to develop on, drawn the same way: :data:`DEV_SEEDS` hold about a dozen
runs of a kind at one IMU rate, these nine times as many (119 chairs at 100 Hz). A
development set as :data:`DEV_SEEDS` is, disjoint from it and from the report set."""
REPORT_SEEDS: Final = range(10_000, 10_100)
"""Seeds to report on. Never tuned on: no threshold, switch or variant is chosen by
looking at these runs; they are run once a variant is fixed on :data:`DEV_SEEDS`, and
what they give is what is reported. (Half the size of the development set so that the
whole set runs in about a quarter of an hour on two cores.)"""

_SALT: Final = 0x5EED_FA11
_START_NS: Final = 1_000_000_000
"""CLOCK_MONOTONIC at scenario time 0 (the chips' power-on), ns."""
_BLOCK_ROWS: Final = 40_000
"""Internal IMU samples generated per block (a multiple of every DEC_RATE + 1)."""
_MAG_READ_NS: Final = 80_000
"""From a magnetometer sample's completion to its delivery: latency plus the SPI read, ns."""


# --------------------------------------------------------------------------------------
# The spec


@dataclass(frozen=True)
class HandheldMotion:
    """A :func:`make_handheld` trajectory: its seed and parameters."""

    seed: int
    params: HandheldParams


@dataclass(frozen=True)
class TumbleMotion:
    """A :func:`make_tumble` trajectory brought to rest over ``[t_stop_s − ramp_s, t_stop_s]``."""

    seed: int
    params: TumbleParams
    t_stop_s: float
    ramp_s: float


Motion = PlanarPlan | HandheldMotion | TumbleMotion


@dataclass(frozen=True)
class Vibration:
    """Motor vibration sensed by the accelerometer, body axes, present the whole run.

    ``f_vib = A d (sin(2π f t + φ1) + h sin(4π f t + φ2))``.
    """

    amplitude_m_s2: float
    hz: float
    direction_b: tuple[float, float, float]
    harmonic: float = 0.0
    phases_rad: tuple[float, float] = (0.0, 0.0)

    def f_b_m_s2(self, t_s: np.ndarray) -> np.ndarray:
        """(N, 3) vibration specific force at scenario times ``t_s``."""
        w = 2.0 * math.pi * self.hz
        s = np.sin(w * t_s + self.phases_rad[0])
        if self.harmonic:
            s = s + self.harmonic * np.sin(2.0 * w * t_s + self.phases_rad[1])
        return (self.amplitude_m_s2 * s)[:, None] * np.asarray(self.direction_b)


Matrix3 = tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]]


@dataclass(frozen=True)
class ScenarioSpec:
    """Everything one run of the family is made of (see the module docstring)."""

    seed: int
    kind: str
    """One of :data:`KINDS`."""
    duration_s: float
    motion: Motion
    initial_rest_s: float
    """Length of the initial rest (motion, sway aside, starts here)."""
    imu_rate_hz: float
    """Nominal IMU output rate, Hz (one of :data:`IMU_RATES_HZ`)."""
    imu_clock_offset: float
    """Fractional frequency error of the ADIS16470's clock."""
    imu_phase_s: float
    """First internal IMU sample after power-on (scenario time), s."""
    mag_tmrc: int
    mag_clock_offset: float
    """Fractional frequency error of the RM3100's clock."""
    mag_start_s: float
    """Start of the first magnetometer measurement (scenario time), s."""
    imu_errors: Adis16470ErrorParams
    mag_errors: Rm3100ErrorParams
    """Its ``cycle_count`` is the RM3100's."""
    environment: MagneticEnvironment
    C_bs_imu: Matrix3
    """IMU chip axes to body (``v_b = C_bs v_s``): configure the navigator with it."""
    C_bs_mag: Matrix3
    latitude_rad: float
    """Where the Earth's rotation is taken (it is in the gyro's input)."""
    vibration: Vibration | None = None
    noise_seed: int = 0
    """Seed of the sensor noise and the timing jitter."""
    edge_latency_ns: int = 15_000
    edge_jitter_ns: int = 5_000
    features: tuple[str, ...] = field(default=(), compare=False)
    """Labels of what this draw contains (``sway``, ``vibration``, ``mounting``, ...)."""

    @property
    def imu_dec_rate(self) -> int:
        """The ADIS16470 DEC_RATE that gives :attr:`imu_rate_hz`."""
        return round(ADIS_INTERNAL_RATE_HZ / self.imu_rate_hz) - 1

    @property
    def imu_internal_rate_hz(self) -> float:
        """The ADIS16470's true internal sample rate (world clock), Hz."""
        return ADIS_INTERNAL_RATE_HZ * (1.0 + self.imu_clock_offset)

    @property
    def imu_output_rate_hz(self) -> float:
        """The IMU's true output rate (world clock), Hz."""
        return self.imu_internal_rate_hz / (self.imu_dec_rate + 1)

    @property
    def mag_cycle_count(self) -> int:
        return self.mag_errors.cycle_count

    @property
    def mag_conversion_ns(self) -> int:
        """Nominal 3-axis conversion time (chip clock), ns."""
        return 3 * rm3100_axis_time_ns(self.mag_cycle_count)

    @property
    def mag_period_s(self) -> float:
        """True magnetometer sample period (world clock): the TMRC interval or, if longer,
        the conversion, on the chip's clock, s."""
        chip_ns = max(RM3100_TMRC_INTERVAL_NS[self.mag_tmrc], self.mag_conversion_ns)
        return chip_ns / NS_PER_S / (1.0 + self.mag_clock_offset)

    @property
    def mag_rate_hz(self) -> float:
        return 1.0 / self.mag_period_s

    def describe(self) -> str:
        """One line: seed, kind, rates, duration and features."""
        extra = f" ({', '.join(self.features)})" if self.features else ""
        return (
            f"seed {self.seed}: {self.kind}, IMU {self.imu_rate_hz:g} Hz, magnetometer "
            f"{self.mag_rate_hz:.0f} Hz, {self.duration_s:.0f} s{extra}"
        )


# --------------------------------------------------------------------------------------
# Drawing


def _uniform(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi))


def _sign(rng: np.random.Generator) -> float:
    return 1.0 if rng.random() < 0.5 else -1.0


def _unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.standard_normal(3)
    return v / np.linalg.norm(v)


def _as_matrix3(m: np.ndarray) -> Matrix3:
    return tuple(tuple(float(x) for x in row) for row in m)  # type: ignore[return-value]


_EYE3: Final = _as_matrix3(np.eye(3))


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    q = rng.standard_normal(4)
    return quat.to_dcm(q / np.linalg.norm(q))


def _axis_permutation(rng: np.random.Generator) -> np.ndarray:
    """One of the 24 signed axis permutations that are proper rotations."""
    while True:
        c = np.zeros((3, 3))
        perm = rng.permutation(3)
        c[np.arange(3), perm] = [_sign(rng) for _ in range(3)]
        if np.linalg.det(c) > 0.0:
            return c


def _mounting(rng: np.random.Generator) -> tuple[np.ndarray, str]:
    u = rng.random()
    if u < 0.4:
        return np.eye(3), ""
    if u < 0.7:
        c = _axis_permutation(rng)
        return c, "" if np.array_equal(c, np.eye(3)) else "mounting"
    return _random_rotation(rng), "mounting"


def _push_moves(
    rng: np.random.Generator, t0: float, style: str
) -> tuple[list[PlanarMove], tuple[float, float]]:
    """One chair push from ``t0``: its moves and the window where it rolls fastest."""
    if style == "minjerk":
        length = _uniform(rng, 1.0, 6.0)
        v_peak = _uniform(rng, 0.3, 1.2)
        T = max(1.875 * length / v_peak, math.sqrt(5.77 * length / 1.2), 1.5)
        return [MinJerkMove(t0, T, length)], (t0 + 0.25 * T, t0 + 0.75 * T)
    if style == "trapezoid":
        v = _uniform(rng, 0.3, 1.2)
        a = _uniform(rng, 0.25, 1.0)
        jerk = _uniform(rng, 0.3, 1.0) * v / a  # up to no constant-acceleration phase
        m = TrapezoidMove(t0, v, a, jerk, _uniform(rng, 0.5, 8.0))
        return [m], (t0 + 0.5 * m.ramp_s, m.t_end_s - 0.5 * m.ramp_s)
    # Irregular: overlapping minimum-jerk sub-movements, the first one slow.
    moves: list[MinJerkMove] = []
    start = t0
    T = _uniform(rng, 2.0, 4.0)
    for i in range(int(rng.integers(2, 5))):
        if i:
            start += _uniform(rng, 0.35, 0.8) * moves[-1].duration_s
            T = _uniform(rng, 1.0, 3.0)
        moves.append(MinJerkMove(start, T, _uniform(rng, 0.3, 3.0)))
    end = max(m.t_end_s for m in moves)
    t = np.linspace(t0, end, 400)
    u = sum(np.where((t > m.t_start_s) & (t < m.t_end_s), m.speed(t)[0], 0.0) for m in moves)
    a = sum(np.where((t > m.t_start_s) & (t < m.t_end_s), m.speed(t)[1], 0.0) for m in moves)
    scale = min(1.0, 1.3 / float(np.max(u)), 1.2 / float(np.max(np.abs(a))))
    moves = [MinJerkMove(m.t_start_s, m.duration_s, m.length_m * scale) for m in moves]
    span = end - t0
    return list(moves), (t0 + 0.3 * span, end - 0.3 * span)


def _peak_speed(moves: list[PlanarMove], lo: float, hi: float) -> float:
    t = np.linspace(lo, hi, 200)
    u = sum(np.where((t > m.t_start_s) & (t < m.t_end_s), m.speed(t)[0], 0.0) for m in moves)
    return float(np.max(u))


def _turn_in_place(
    rng: np.random.Generator,
    t0: float,
    mean_rate_deg_s: tuple[float, float],
    plateau: tuple[float, float],
) -> Turn:
    angle = _sign(rng) * _uniform(rng, 30.0, 180.0) * DEG
    T = abs(angle) / (_uniform(rng, *mean_rate_deg_s) * DEG)
    return Turn(t0, max(T, 0.5), angle, _uniform(rng, *plateau))


def _rolling_turn(
    rng: np.random.Generator, window: tuple[float, float], speed_m_s: float, max_deg: float
) -> Turn | None:
    lo, hi = window
    if hi - lo < 1.0 or speed_m_s <= 0.0:
        return None
    T = _uniform(rng, 1.0, hi - lo)
    t0 = _uniform(rng, lo, hi - T)
    plateau = _uniform(rng, 0.0, 0.7)
    # Lateral acceleration u·ψ' at most 0.7 m/s².
    rate_max = 0.7 / speed_m_s
    angle = _sign(rng) * min(_uniform(rng, 15.0, max_deg) * DEG, rate_max * T * (1.0 + plateau) / 2)
    return Turn(t0, T, angle, plateau)


def _draw_chair(rng: np.random.Generator, d: float, rest0: float) -> tuple[PlanarPlan, set[str]]:
    feats: set[str] = set()
    moves: list[PlanarMove] = []
    turns: list[Turn] = []
    final_rest = _uniform(rng, 2.0, 6.0)
    weights = rng.dirichlet((1.0, 1.0, 1.0))
    t = rest0
    first = True
    while True:
        if not first and rng.random() < 0.35:
            turn = _turn_in_place(rng, t, (30.0, 60.0), (0.0, 0.6))
            if turn.t_end_s + 6.0 + final_rest > d:
                break
            turns.append(turn)
            feats.add("turn-in-place")
            t = turn.t_end_s + _uniform(rng, 0.5, 2.0)
        # A push that does not fit before the final rest is drawn again (a few times), so
        # that the run does not end in a long idle stretch.
        for _ in range(6):
            style = str(rng.choice(("minjerk", "trapezoid", "irregular"), p=weights))
            push, window = _push_moves(rng, t, style)
            end = max(m.t_end_s for m in push)
            if end + final_rest <= d:
                break
        else:
            break
        moves += push
        feats.add(f"{style}-push")
        if rng.random() < 0.4:
            turn = _rolling_turn(rng, window, _peak_speed(push, *window), 90.0)
            if turn is not None:
                turns.append(turn)
                feats.add("turn-rolling")
        t = end + _uniform(rng, 0.5, 10.0)
        first = False
        if t + 4.0 + final_rest > d:
            break
    sway, sway_feats = _draw_sway(rng, 0.35, 1.0)
    feats |= sway_feats
    plan = _planar_plan(
        rng,
        moves,
        turns,
        sway,
        pitch_deg=(0.2, 1.0),
        rock_s=(0.2, 0.5),
        roll_deg=(0.1, 0.5),
        vibration_deg=0.05,
        vibration_hz=(6.0, 15.0),
    )
    return plan, feats


def _planar_plan(
    rng: np.random.Generator,
    moves: list,
    turns: list,
    sway: dict,
    *,
    pitch_deg: tuple[float, float],
    rock_s: tuple[float, float],
    roll_deg: tuple[float, float],
    vibration_deg: float,
    vibration_hz: tuple[float, float],
) -> PlanarPlan:
    """A planar vehicle's plan with its body motion drawn from these ranges (chair, robot)."""
    return PlanarPlan(
        heading_rad=_uniform(rng, -math.pi, math.pi),
        moves=tuple(moves),
        turns=tuple(turns),
        pitch_per_accel_rad_s2_m=_uniform(rng, *pitch_deg) * DEG,
        rock_window_s=_uniform(rng, *rock_s),
        roll_per_lateral_accel_rad_s2_m=_uniform(rng, *roll_deg) * DEG,
        vibration_rad_s_m=_uniform(rng, 0.0, vibration_deg) * DEG,
        vibration_hz=(_uniform(rng, *vibration_hz), _uniform(rng, *vibration_hz)),
        vibration_phase_rad=(_uniform(rng, 0, 2 * math.pi), _uniform(rng, 0, 2 * math.pi)),
        **sway,
    )


def _draw_sway(rng: np.random.Generator, p: float, max_deg: float) -> tuple[dict, set[str]]:
    if rng.random() >= p:
        return {}, set()
    return {
        "sway_rad": (_uniform(rng, 0.1, max_deg) * DEG, _uniform(rng, 0.1, max_deg) * DEG),
        "sway_hz": (_uniform(rng, 0.3, 2.0), _uniform(rng, 0.3, 2.0)),
        "sway_phase_rad": (_uniform(rng, 0, 2 * math.pi), _uniform(rng, 0, 2 * math.pi)),
    }, {"sway"}


def _draw_wheeled(rng: np.random.Generator, d: float, rest0: float) -> tuple[PlanarPlan, set[str]]:
    feats: set[str] = set()
    moves: list[PlanarMove] = []
    turns: list[Turn] = []
    final_rest = _uniform(rng, 2.0, 6.0)
    long_run = rng.random() < 0.35
    t = rest0
    first = True
    while True:
        if not first and rng.random() < 0.5:
            turn = _turn_in_place(rng, t, (20.0, 60.0), (0.3, 0.8))
            if turn.t_end_s + 4.0 + final_rest > d:
                break
            turns.append(turn)
            feats.add("turn-in-place")
            t = turn.t_end_s + _uniform(rng, 0.5, 2.0)
        v = _uniform(rng, 0.2, 1.5)
        a = _uniform(rng, 0.2, 1.0)
        jerk = min(_uniform(rng, 0.05, 0.4), v / a)
        ramp = v / a + jerk
        straight = False
        if long_run:
            avail = d - final_rest - t - 2.0 * ramp
            if avail >= 30.0:
                cruise = _uniform(rng, 30.0, min(60.0, avail))
                long_run, straight = False, True
                feats.add("long-run")
            else:
                cruise = _uniform(rng, 1.0, 12.0)
        else:
            cruise = _uniform(rng, 1.0, 12.0)
        move = TrapezoidMove(t, v, a, jerk, cruise)
        if move.t_end_s + final_rest > d:
            cruise = d - final_rest - t - 2.0 * ramp
            if cruise < 0.5:
                break
            move = TrapezoidMove(t, v, a, jerk, cruise)
        moves.append(move)
        # Arcs while driving, inside the cruise.
        if not straight and rng.random() < 0.6:
            lo = t + ramp
            for _ in range(int(rng.integers(1, 4))):
                hi = move.t_end_s - ramp
                if hi - lo < 2.0:
                    break
                turn = _rolling_turn(rng, (lo, min(hi, lo + _uniform(rng, 2.0, 8.0))), v, 120.0)
                if turn is None:
                    break
                turns.append(turn)
                feats.add("turn-rolling")
                lo = turn.t_end_s + _uniform(rng, 0.2, 2.0)
        t = move.t_end_s + _uniform(rng, 0.5, 10.0)
        first = False
        if t + 4.0 + final_rest > d:
            break
    sway, sway_feats = _draw_sway(rng, 0.2, 0.5)
    feats |= sway_feats
    plan = _planar_plan(
        rng,
        moves,
        turns,
        sway,
        pitch_deg=(0.05, 0.3),
        rock_s=(0.1, 0.3),
        roll_deg=(0.05, 0.2),
        vibration_deg=0.03,
        vibration_hz=(10.0, 30.0),
    )
    return plan, feats


def _draw_handheld(rng: np.random.Generator, rest0: float) -> HandheldMotion:
    move_lo = _uniform(rng, 1.0, 3.0)
    rest_lo = _uniform(rng, 1.0, 2.5)
    params = HandheldParams(
        initial_rest_s=(rest0, rest0),
        move_s=(move_lo, move_lo + _uniform(rng, 1.0, 4.0)),
        rest_s=(rest_lo, rest_lo + _uniform(rng, 0.5, 4.0)),
        box_half_m=(_uniform(rng, 0.2, 0.6), _uniform(rng, 0.2, 0.6), _uniform(rng, 0.1, 0.3)),
        accel_max_m_s2=_uniform(rng, 1.0, 3.0),
        tilt_max_rad=_uniform(rng, 20.0, 60.0) * DEG,
        yaw_step_max_rad=_uniform(rng, 45.0, 180.0) * DEG,
    )
    return HandheldMotion(int(rng.integers(0, 2**31)), params)


def _draw_tumble(rng: np.random.Generator, d: float, rest0: float) -> TumbleMotion:
    roll = _uniform(rng, 20.0, 90.0) * DEG
    half = _uniform(rng, 20.0, 60.0)
    yaw_period = _uniform(rng, 20.0, 60.0)
    params = TumbleParams(
        initial_rest_s=rest0,
        ramp_s=_uniform(rng, 1.5, 4.0),
        roll_rate_rad_s=(roll, roll),
        pitch_max_rad=_uniform(rng, 40.0, 85.0) * DEG,
        sweep_half_period_s=(half, half),
        yaw_amplitude_rad=_uniform(rng, 30.0, 120.0) * DEG,
        yaw_period_s=(yaw_period, yaw_period),
    )
    t_stop = d - _uniform(rng, 2.0, 8.0)
    ramp = _uniform(rng, 2.0, 4.0)
    return TumbleMotion(int(rng.integers(0, 2**31)), params, t_stop, ramp)


def _draw_imu_errors(rng: np.random.Generator) -> tuple[Adis16470ErrorParams, set[str]]:
    base = Adis16470ErrorParams()
    feats: set[str] = set()
    extra: dict[str, object] = {}
    if rng.random() < 0.7:
        extra["gyro_scale_factor_ppm"] = tuple(rng.uniform(-2500.0, 2500.0, 3))
        extra["accel_scale_factor_ppm"] = tuple(rng.uniform(-2500.0, 2500.0, 3))
        feats.add("scale-factor")
    if rng.random() < 0.7:
        for name in ("gyro_misalignment_deg", "accel_misalignment_deg"):
            m = rng.uniform(-0.1, 0.1, (3, 3))
            np.fill_diagonal(m, 0.0)
            extra[name] = _as_matrix3(m)
        feats.add("misalignment")
    if rng.random() < 0.7:
        extra["gyro_g_sensitivity_deg_s_per_g"] = _as_matrix3(rng.uniform(-0.015, 0.015, (3, 3)))
        feats.add("g-sensitivity")
    params = Adis16470ErrorParams(
        gyro_arw_deg_sqrt_h=base.gyro_arw_deg_sqrt_h * _uniform(rng, 0.8, 1.5),
        gyro_bias_instability_deg_h=base.gyro_bias_instability_deg_h * _uniform(rng, 0.5, 2.0),
        gyro_turn_on_bias_sigma_deg_s=base.gyro_turn_on_bias_sigma_deg_s * _uniform(rng, 0.25, 1.5),
        accel_vrw_m_s_sqrt_h=base.accel_vrw_m_s_sqrt_h * _uniform(rng, 0.8, 1.5),
        accel_bias_instability_ug=base.accel_bias_instability_ug * _uniform(rng, 0.5, 2.0),
        accel_turn_on_bias_sigma_mg=base.accel_turn_on_bias_sigma_mg * _uniform(rng, 0.25, 1.5),
        **extra,  # type: ignore[arg-type]
    )
    return params, feats


def _draw_mag(rng: np.random.Generator) -> tuple[int, Rm3100ErrorParams]:
    tmrc = int(rng.choice(MAG_TMRCS))
    cc = int(rng.choice(_MAG_CYCLE_COUNTS))
    hard = _unit(rng) * _uniform(rng, 0.0, 40.0)
    r = _random_rotation(rng)
    soft = r @ np.diag(rng.uniform(0.85, 1.15, 3)) @ r.T
    soft = 0.5 * (soft + soft.T)
    params = Rm3100ErrorParams(
        cycle_count=cc, hard_iron_uT=tuple(float(x) for x in hard), soft_iron=_as_matrix3(soft)
    )
    return tmrc, params


def _draw_disturbances(
    rng: np.random.Generator, d: float, rest0: float, trajectory: Trajectory
) -> tuple[MagDisturbance, ...]:
    out: list[MagDisturbance] = []
    for _ in range(int(rng.integers(1, 4))):
        t0 = _uniform(rng, rest0 + 1.0, d - 5.0)
        t1 = min(t0 + _uniform(rng, 2.0, 30.0), d - 1.0)
        ramp = _uniform(rng, 0.1, min(2.0, 0.5 * (t1 - t0)))
        u = rng.random()
        if u < 0.35:
            delta = _unit(rng) * _uniform(rng, 3.0, 30.0)
            out.append(FieldOffset(t0, t1, tuple(float(x) for x in delta), "n", ramp))
        elif u < 0.6:
            delta = _unit(rng) * _uniform(rng, 3.0, 30.0)
            out.append(FieldOffset(t0, t1, tuple(float(x) for x in delta), "b", ramp))
        else:
            p_mid = trajectory.truth(0.5 * (t0 + t1)).p_n_m[0]
            r = _uniform(rng, 0.3, 1.5)
            az = _uniform(rng, -math.pi, math.pi)
            pos = p_mid + np.array([r * math.cos(az), r * math.sin(az), _uniform(rng, -0.3, 0.5)])
            dist = float(np.linalg.norm(pos - p_mid))
            # |B| ≈ 2·1e-7·|m| / r³ on the axis: a peak of 5–50 µT at the path.
            moment = _uniform(rng, 5.0, 50.0) * 1e-6 * dist**3 / 2e-7
            m = _unit(rng) * moment
            out.append(
                MagneticDipole(
                    t0, t1, tuple(float(x) for x in pos), tuple(float(x) for x in m), ramp
                )
            )
    return tuple(out)


def draw(seed: int) -> ScenarioSpec:
    """The family's scenario for ``seed`` (deterministic; see the module docstring)."""
    seed = int(seed)
    if seed < 0:
        raise ValueError(f"seed must be >= 0, got {seed}")
    children = np.random.SeedSequence([_SALT, seed]).spawn(8)
    r_kind, r_motion, r_imu, r_mag, r_env, r_mount, r_vib, r_noise = (
        np.random.default_rng(c) for c in children
    )
    kind = str(r_kind.choice(KINDS, p=_KIND_WEIGHTS))
    rate = float(r_kind.choice(IMU_RATES_HZ))
    d = _uniform(r_kind, *_DURATION_S_BY_RATE[rate])
    d = round(d, 1)
    rest0 = round(_uniform(r_kind, 2.0, 12.0), 3)
    feats: set[str] = set()
    motion: Motion
    if kind == "chair":
        motion, f = _draw_chair(r_motion, d, rest0)
        feats |= f
    elif kind == "wheeled":
        motion, f = _draw_wheeled(r_motion, d, rest0)
        feats |= f
    elif kind == "handheld":
        motion = _draw_handheld(r_motion, rest0)
    else:
        motion = _draw_tumble(r_motion, d, rest0)
    imu_errors, f = _draw_imu_errors(r_imu)
    feats |= f
    tmrc, mag_errors = _draw_mag(r_mag)
    field_n = earth_field_n_uT(
        total_uT=_uniform(r_env, 25.0, 65.0), dip_rad=_uniform(r_env, -70.0, 75.0) * DEG
    )
    disturbances: tuple[MagDisturbance, ...] = ()
    if r_env.random() < 0.4:
        disturbances = _draw_disturbances(r_env, d, rest0, _build(kind, d, motion))
        feats.add("mag-disturbance")
    environment = MagneticEnvironment(tuple(float(x) for x in field_n), disturbances)
    latitude = _uniform(r_env, -60.0, 60.0) * DEG

    c_imu, f_m = _mounting(r_mount)
    if r_mount.random() < 0.5:
        c_mag, f_m2 = c_imu, f_m
    else:
        c_mag, f_m2 = _mounting(r_mount)
    if f_m or f_m2:
        feats.add("mounting")

    vibration = None
    p_vib = {"wheeled": 0.5, "chair": 0.15}.get(kind, 0.0)
    if r_vib.random() < p_vib:
        vibration = Vibration(
            amplitude_m_s2=_uniform(r_vib, 0.05, 0.5),
            hz=_uniform(r_vib, 20.0, 200.0),
            direction_b=tuple(float(x) for x in _unit(r_vib)),  # type: ignore[arg-type]
            harmonic=_uniform(r_vib, 0.0, 0.5),
            phases_rad=(_uniform(r_vib, 0, 2 * math.pi), _uniform(r_vib, 0, 2 * math.pi)),
        )
        feats.add("vibration")

    return ScenarioSpec(
        seed=seed,
        kind=kind,
        duration_s=d,
        motion=motion,
        initial_rest_s=rest0,
        imu_rate_hz=rate,
        imu_clock_offset=_uniform(r_imu, -0.005, 0.005),
        imu_phase_s=_uniform(r_imu, 0.0, 1.0 / ADIS_INTERNAL_RATE_HZ),
        mag_tmrc=tmrc,
        mag_clock_offset=_uniform(r_mag, -0.1, 0.1),
        mag_start_s=_uniform(r_mag, 0.05, 0.3),
        imu_errors=imu_errors,
        mag_errors=mag_errors,
        environment=environment,
        C_bs_imu=_as_matrix3(c_imu),
        C_bs_mag=_as_matrix3(c_mag),
        latitude_rad=latitude,
        vibration=vibration,
        noise_seed=int(r_noise.integers(0, 2**63)),
        features=tuple(sorted(feats)),
    )


# --------------------------------------------------------------------------------------
# Rendering


def _build(kind: str, d: float, motion: Motion) -> Trajectory:
    if isinstance(motion, PlanarPlan):
        return make_planar_vehicle(kind, d, motion)
    if isinstance(motion, HandheldMotion):
        return make_handheld(d, motion.seed, motion.params)
    base = make_tumble(d, motion.seed, motion.params)
    return bring_to_rest(base, motion.t_stop_s, motion.ramp_s, d)


def trajectory_of(spec: ScenarioSpec) -> Trajectory:
    """The spec's ground-truth trajectory (nav ENU, body FLU)."""
    return _build(spec.kind, spec.duration_s, spec.motion)


@dataclass(frozen=True, eq=False)
class FamilyRun:
    """A rendered scenario: truth at every IMU sample and the sensor samples.

    Truth rows are at the IMU samples' true output instants (scenario time ``t_s``; the
    stamps add the interrupt latency). Samples are chip axes, SI, as the drivers give
    them. ``mag_arrival_ns`` is when each field sample reaches the reader (after its
    measurement ends, so after IMU samples newer than its stamp).
    """

    spec: ScenarioSpec
    trajectory: Trajectory
    t0_ns: int
    """CLOCK_MONOTONIC of scenario time 0."""
    t_s: np.ndarray
    """(N,) scenario time of each IMU sample, s."""
    q_nb: np.ndarray
    """(N, 4) true attitude."""
    p_n_m: np.ndarray
    """(N, 3) true position, ENU, m."""
    v_n_m_s: np.ndarray
    """(N, 3) true velocity, ENU, m/s."""
    imu: list[ImuSample]
    mag: list[MagSample]
    mag_arrival_ns: np.ndarray
    gyro_bias_s_rad_s: np.ndarray
    """(N, 3) the gyro's turn-on plus in-run bias over each output, chip axes."""
    accel_bias_s_m_s2: np.ndarray

    @property
    def segments(self) -> tuple[Segment, ...]:
        return self.trajectory.segments

    @property
    def imu_t_ns(self) -> np.ndarray:
        return np.fromiter((s.t_ns for s in self.imu), dtype=np.int64, count=len(self.imu))

    def samples(self) -> Iterator[ImuSample | MagSample]:
        """IMU and field samples merged in the order they reach the reader."""
        mags = self.mag
        arrival = self.mag_arrival_ns
        j, n_mag = 0, len(mags)
        for s in self.imu:
            while j < n_mag and arrival[j] <= s.t_ns:
                yield mags[j]
                j += 1
            yield s
        yield from mags[j:]


def _stamps(
    rng: np.random.Generator, t0_ns: int, t_s: np.ndarray, latency_ns: int, jitter_ns: int
) -> np.ndarray:
    """Kernel edge stamps of true instants ``t_s``: latency plus jitter, never negative,
    strictly increasing."""
    lat = latency_ns + jitter_ns * rng.standard_normal(t_s.shape[0])
    t = (
        t0_ns
        + np.rint(t_s * NS_PER_S).astype(np.int64)
        + np.maximum(np.rint(lat), 0).astype(np.int64)
    )
    # Strictly increasing, as the world enforces (jitter beyond a period's margin).
    return np.maximum.accumulate(t - np.arange(t.shape[0])) + np.arange(t.shape[0])


def render(spec: ScenarioSpec) -> FamilyRun:
    """The spec's truth and sensor samples (deterministic)."""
    trajectory = trajectory_of(spec)
    s_imu, s_mag, s_time = np.random.SeedSequence([_SALT, spec.noise_seed]).spawn(3)
    timing = np.random.default_rng(s_time)
    d = spec.duration_s
    n_dec = spec.imu_dec_rate + 1
    f_int = spec.imu_internal_rate_hz
    dt_int = 1.0 / f_int
    n_out = math.floor(((d - spec.imu_phase_s) * f_int + 1e-9) / n_dec)
    C_imu = np.asarray(spec.C_bs_imu, dtype=np.float64)
    C_mag = np.asarray(spec.C_bs_mag, dtype=np.float64)

    # IMU: internal samples through the error model, averaged by the decimation filter.
    errors = Adis16470Errors(spec.imu_errors, rate_hz=f_int, seed=s_imu)
    n_int = n_out * n_dec
    omega_o = np.empty((n_out, 3))
    f_o = np.empty((n_out, 3))
    bg_o = np.empty((n_out, 3))
    ba_o = np.empty((n_out, 3))
    for start in range(0, n_int, _BLOCK_ROWS):
        stop = min(start + _BLOCK_ROWS, n_int)
        t = spec.imu_phase_s + np.arange(start, stop) * dt_int
        truth = trajectory.truth(t)
        omega_b = truth.omega_b_rad_s + earth_rate_b_rad_s(truth.q_nb, spec.latitude_rad)
        f_b = truth.f_b_m_s2
        if spec.vibration is not None:
            f_b = f_b + spec.vibration.f_b_m_s2(t)
        block = errors.apply_detailed(omega_b @ C_imu, f_b @ C_imu)  # v_s = C_bsᵀ v_b
        k0, k1 = start // n_dec, stop // n_dec
        for src, dst in (
            (block.omega_b_rad_s, omega_o),
            (block.f_b_m_s2, f_o),
            (block.gyro_bias_rad_s, bg_o),
            (block.accel_bias_m_s2, ba_o),
        ):
            dst[k0:k1] = src.reshape(k1 - k0, n_dec, 3).mean(axis=1)
    omega_q, f_q = quantize_adis16470_burst(omega_o, f_o)
    t_out = spec.imu_phase_s + (np.arange(n_out) * n_dec + (n_dec - 1)) * dt_int
    t0_ns = _START_NS
    imu_ns = _stamps(timing, t0_ns, t_out, spec.edge_latency_ns, spec.edge_jitter_ns)
    imu = [
        ImuSample(
            int(t),
            (float(w[0]), float(w[1]), float(w[2])),
            (float(a[0]), float(a[1]), float(a[2])),
            25.0,
        )
        for t, w, a in zip(imu_ns.tolist(), omega_q, f_q, strict=True)
    ]
    truth = trajectory.truth(t_out)

    # Magnetometer: continuous mode on its own clock, the field at mid-measurement.
    period = spec.mag_period_s
    conv = spec.mag_conversion_ns / NS_PER_S / (1.0 + spec.mag_clock_offset)
    n_mag = math.floor((d - spec.mag_start_s - conv) / period) + 1
    starts = spec.mag_start_s + np.arange(max(n_mag, 0)) * period
    t_mid = starts + 0.5 * conv
    t_done = starts + conv
    mt = trajectory.truth(t_mid)
    field_s = spec.environment.field_b_uT(t_mid, mt.q_nb, mt.p_n_m) @ C_mag
    measured = Rm3100Errors(spec.mag_errors, seed=s_mag).apply(field_s)
    gain = rm3100_gain_lsb_per_uT(spec.mag_cycle_count)
    counts = np.clip(np.rint(measured * gain), -(1 << 23), (1 << 23) - 1)
    mag_uT = counts * (1.0 / gain)
    done_ns = _stamps(timing, t0_ns, t_done, spec.edge_latency_ns, spec.edge_jitter_ns)
    mag_ns = done_ns - spec.mag_conversion_ns // 2
    mag = [
        MagSample(int(t), (float(m[0]), float(m[1]), float(m[2])))
        for t, m in zip(mag_ns.tolist(), mag_uT, strict=True)
    ]
    arrival = done_ns + (_MAG_READ_NS - spec.edge_latency_ns)
    return FamilyRun(
        spec=spec,
        trajectory=trajectory,
        t0_ns=t0_ns,
        t_s=truth.t_s,
        q_nb=truth.q_nb,
        p_n_m=truth.p_n_m,
        v_n_m_s=truth.v_n_m_s,
        imu=imu,
        mag=mag,
        mag_arrival_ns=arrival,
        gyro_bias_s_rad_s=bg_o,
        accel_bias_s_m_s2=ba_o,
    )
