"""Strapdown velocity and position in the nav frame (article eq. 14), and their uncertainty.

The nav-frame acceleration is ``a_n = C_nb f_b − a_n0``: the specific force
rotated into the nav frame minus the specific force of the initial rest, which
removes gravity and, as long as the attitude tracks the apparent vertical, most
of the accelerometer bias with it.

Integration (``integration``):

- ``trapezoid`` (first-order hold, the article's choice): the acceleration is
  taken as linear between samples and integrated exactly,
  ``v_k = v_{k−1} + T/2 (a_{k−1} + a_k)``,
  ``p_k = p_{k−1} + T v_{k−1} + T²/6 (2 a_{k−1} + a_k)``;
  velocity is the trapezoid rule, position the trapezoid rule on v plus its
  curvature term. Exact whenever a is piecewise linear between samples.
- ``zoh`` (zero-order hold, kept only to show the difference, article Fig. 7):
  a_{k−1} is held over the interval, ``v_k = v_{k−1} + T a_{k−1}``,
  ``p_k = p_{k−1} + T v_{k−1} + T²/2 a_{k−1}``; it lags by half a sample.

Position uncertainty (:class:`PositionUncertainty`): per nav axis a 3-state
error model, position, velocity and an acceleration offset, driven by white
acceleration noise and an offset random walk. A rest (or a rule that sets the
velocity) makes the velocity error zero and resets the offset to what is left
after learning it at rest; the position variance only grows, since nothing in
an IMU observes position. With no rests it grows like t⁴ without bound.
"""

from __future__ import annotations

from dataclasses import dataclass

from sinsd.params import param, validate

INTEGRATIONS = ("trapezoid", "zoh")


def project(q_nb: object, f_b_m_s2: object, a_n0_m_s2: object, out: list[float]) -> None:
    """a_n = C_nb(q_nb) f_b − a_n0 into ``out`` (3 floats), m/s²; nothing allocated."""
    w, x, y, z = float(q_nb[0]), float(q_nb[1]), float(q_nb[2]), float(q_nb[3])
    fx, fy, fz = float(f_b_m_s2[0]), float(f_b_m_s2[1]), float(f_b_m_s2[2])
    out[0] = (
        (1.0 - 2.0 * (y * y + z * z)) * fx
        + 2.0 * (x * y - w * z) * fy
        + 2.0 * (x * z + w * y) * fz
        - float(a_n0_m_s2[0])
    )
    out[1] = (
        2.0 * (x * y + w * z) * fx
        + (1.0 - 2.0 * (x * x + z * z)) * fy
        + 2.0 * (y * z - w * x) * fz
        - float(a_n0_m_s2[1])
    )
    out[2] = (
        2.0 * (x * z - w * y) * fx
        + 2.0 * (y * z + w * x) * fy
        + (1.0 - 2.0 * (x * x + y * y)) * fz
        - float(a_n0_m_s2[2])
    )


class Strapdown:
    """Velocity and position by integrating a_n; state in plain floats, nav frame."""

    __slots__ = ("a_prev_n_m_s2", "p_n_m", "trapezoid", "v_n_m_s")

    def __init__(self, integration: str = "trapezoid") -> None:
        if integration not in INTEGRATIONS:
            raise ValueError(f"integration {integration!r} is not one of {INTEGRATIONS}")
        self.trapezoid = integration == "trapezoid"
        self.v_n_m_s = [0.0, 0.0, 0.0]
        self.p_n_m = [0.0, 0.0, 0.0]
        self.a_prev_n_m_s2 = [0.0, 0.0, 0.0]
        """The acceleration the previous step ended with (after the rules), m/s²."""

    def reset(self) -> None:
        """Zero velocity, position and the held acceleration."""
        for i in range(3):
            self.v_n_m_s[i] = 0.0
            self.p_n_m[i] = 0.0
            self.a_prev_n_m_s2[i] = 0.0

    def integrate(self, a_n_m_s2: list[float], dt_s: float) -> None:
        """Advance velocity and position over dt_s ending with acceleration a_n (m/s²)."""
        v, p, a0 = self.v_n_m_s, self.p_n_m, self.a_prev_n_m_s2
        if self.trapezoid:
            h, c0, c1 = 0.5 * dt_s, dt_s * dt_s / 3.0, dt_s * dt_s / 6.0
            for i in range(3):
                ai, api = a_n_m_s2[i], a0[i]
                p[i] += dt_s * v[i] + c0 * api + c1 * ai
                v[i] += h * (api + ai)
                a0[i] = ai
        else:
            c = 0.5 * dt_s * dt_s
            for i in range(3):
                api = a0[i]
                p[i] += dt_s * v[i] + c * api
                v[i] += dt_s * api
                a0[i] = a_n_m_s2[i]

    def set_velocity_zero(self) -> None:
        """v = 0, and the held acceleration with it (a stop starts from a = 0)."""
        for i in range(3):
            self.v_n_m_s[i] = 0.0
            self.a_prev_n_m_s2[i] = 0.0


@dataclass(frozen=True, slots=True)
class UncertaintyParams:
    """Error growth of dead reckoning per nav axis, SI units."""

    acc_offset_sigma_m_s2: float = param(
        0.04,
        unit="m/s²",
        ge=0,
        profile=True,
        doc="position uncertainty: acceleration offset left after a rest (1σ)",
    )
    acc_offset_walk_m_s2_sqrt_s: float = param(
        0.06,
        unit="m/s²/√s",
        ge=0,
        profile=True,
        doc="position uncertainty: how fast that offset wanders while moving (tilt errors, turns)",
    )

    def __post_init__(self) -> None:
        validate(self)


class PositionUncertainty:
    """Covariance of [p, v, offset] errors for one nav axis (the same model for each axis).

    State propagation: p' = p + T v + T²/2 b, v' = v + T b, b' = b; white
    acceleration noise of density q_a (m²/s³) and an offset random walk q_b
    (m²/s⁵) enter v and b.
    """

    __slots__ = ("P", "params", "q_acc_m2_s3")

    def __init__(self, params: UncertaintyParams) -> None:
        self.params = params
        self.q_acc_m2_s3 = 0.0
        """White acceleration noise density², m²/s³ (set from the rest noise)."""
        self.P = [0.0] * 6
        """pp, pv, pb, vv, vb, bb."""
        self.reset()

    def reset(self) -> None:
        """Position known exactly, at rest, offset as after a rest."""
        P = self.P
        for i in range(6):
            P[i] = 0.0
        P[5] = self.params.acc_offset_sigma_m_s2**2

    @property
    def p_var_m2(self) -> float:
        return self.P[0]

    def propagate(self, dt_s: float) -> None:
        pp, pv, pb, vv, vb, bb = self.P
        t, t2 = dt_s, 0.5 * dt_s * dt_s
        # F P Fᵀ with F = [[1, T, T²/2], [0, 1, T], [0, 0, 1]].
        npb = pb + t * vb + t2 * bb
        nvb = vb + t * bb
        nvv = vv + 2.0 * t * vb + t * t * bb
        npv = pv + t * vv + t2 * vb + t * (pb + t * vb + t2 * bb)
        npp = pp + 2.0 * t * pv + 2.0 * t2 * pb + t * t * vv + 2.0 * t * t2 * vb + t2 * t2 * bb
        qa = self.q_acc_m2_s3
        qb = self.params.acc_offset_walk_m_s2_sqrt_s**2
        P = self.P
        P[0] = npp + qa * dt_s**3 / 3.0
        P[1] = npv + qa * dt_s * dt_s / 2.0
        P[2] = npb
        P[3] = nvv + qa * dt_s
        P[4] = nvb
        P[5] = bb + qb * dt_s

    def velocity_known(self) -> None:
        """A zero-velocity update: velocity error and its correlations gone, offset relearned."""
        P = self.P
        P[1] = 0.0
        P[2] = 0.0
        P[3] = 0.0
        P[4] = 0.0
        P[5] = self.params.acc_offset_sigma_m_s2**2
