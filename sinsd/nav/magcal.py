"""Magnetometer hard- and soft-iron calibration by a constrained ellipsoid fit.

The article's method (DESIGN.md §1.1). Rotated through all orientations in a
constant field, an ideal magnetometer traces a sphere centred at zero; hard
iron (fields fixed to the sensor) moves the centre and soft iron (and the
chip's axis gains and cross-coupling) stretches the sphere into an ellipsoid.
We fit the 10-coefficient quadric

    aX² + bY² + cZ² + 2fXY + 2gXZ + 2hYZ + 2pX + 2qY + 2rZ + d = 0

by least squares, minimising ``σᵀβᵀβσ`` (``β`` the design matrix, one row per
sample, ``σ`` the coefficients) under Li & Griffiths' (2004) constraint
``4J − I² = 1`` with ``I = a + b + c`` and ``J = ab + bc + ca − f² − g² − h²``.
Unlike a unit-norm constraint, ``4J − I² > 0`` admits only ellipsoids, so the
fit cannot return a hyperboloid. It reaches every ellipsoid whose shortest
semi-axis is at least half its longest (far more anisotropy than a real mount
shows) but not all flatter ones, so a general fit with the rotation-invariant
normalisation ``‖A‖_F = 1`` of the quadric's 3×3 part ``A`` runs on the same
design matrix too, and the ellipsoid that fits the samples better wins; on
well-spread data the two agree. The symmetric eigendecomposition of ``A`` then
gives the hard-iron offset ``h`` and a symmetric positive definite soft-iron
matrix ``S`` with

    m_cal = S (m_raw − h),   |m_cal| ≈ radius_uT.

``S`` is symmetric, so the calibration introduces no rotation of the axes.
The radius is the geometric mean of the fitted semi-axes, which makes
``det S = 1``: the calibration keeps the sensor's own volume scale and the
radius is the local field magnitude as this sensor measures it (an absolute
scale needs an external reference, which the fit cannot provide).

Everything here works in the chip's own axes (frame ``s``): calibrate before
the mounting rotation. Pure numpy; no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "MagCalError",
    "MagCalParams",
    "MagCalibration",
    "MagnitudeSpread",
    "direction_coverage",
    "fit_ellipsoid",
    "magnitude_spread",
]

# Li & Griffiths' constraint 4J − I² = σ₆ᵀ C σ₆ on the quadratic coefficients
# σ₆ = [a, b, c, f, g, h] of the design row [X², Y², Z², 2XY, 2XZ, 2YZ].
_K = 4.0
_CONSTRAINT = np.zeros((6, 6))
_CONSTRAINT[:3, :3] = _K / 2.0 - 1.0
np.fill_diagonal(_CONSTRAINT[:3, :3], -1.0)
_CONSTRAINT[3:, 3:] = -_K * np.eye(3)
# ‖A‖_F² = a² + b² + c² + 2f² + 2g² + 2h²: the rotation-invariant norm of the 3×3 part.
_FROBENIUS = np.diag([1.0, 1.0, 1.0, 2.0, 2.0, 2.0])

_GOLDEN_ANGLE_RAD = math.pi * (3.0 - math.sqrt(5.0))
_EIG_FLOOR = 1e-12  # relative floor of the reduced scatter's eigenvalues (above round-off)
_COVERAGE_CHUNK = 8192  # rows per block when assigning directions to cells (bounds memory)


class MagCalError(ValueError):
    """The samples cannot give a trustworthy calibration; the message says why and what to do.

    ``calibration`` is the rejected fit when one was computed (it failed a quality
    gate: coverage or residual), so a report can still show its numbers; else None.
    """

    def __init__(self, message: str, calibration: MagCalibration | None = None) -> None:
        super().__init__(message)
        self.calibration = calibration


@dataclass(frozen=True, slots=True)
class MagCalParams:
    """Acceptance thresholds for :func:`fit_ellipsoid`."""

    min_samples: int = 100
    """Samples (count). The fit has 9 degrees of freedom; well-spread data need far more."""
    min_coverage: float = 0.5
    """Fraction (0..1) of the direction grid's cells hit by the calibrated field directions."""
    coverage_cells: int = 100
    """Cells (count) of the equal-area direction grid; each spans about 4π/cells sr."""
    min_flatness: float = 0.2
    """Ratio (0..1) of the smallest to the largest principal spread (std) of the raw
    samples. A sensor turned about one axis only traces a circle (ratio near 0) and
    leaves the ellipsoid undetermined."""
    max_rms_residual_pct: float = 5.0
    """RMS of (|m_cal| − radius), % of the radius. Above it the field was not constant
    during the recording (a magnet or steel nearby, or a strong gradient)."""
    min_spread_pct: float = 5.0
    """Largest principal spread (std) of the raw samples, % of their mean magnitude |m|.
    A sensor held still shows its noise only (under 2% even on BROAD's noisy sensor),
    which an ellipsoid would fit as a sphere of noise. A full tumble spreads the samples
    by about 0.58 times the field, above 5% of |m| unless the hard iron exceeds ten
    times the field."""

    def __post_init__(self) -> None:
        if self.min_samples < 10:
            raise ValueError(
                f"min_samples must be >= 10 (a quadric has 10 coefficients), got {self.min_samples}"
            )
        if not 0.0 <= self.min_coverage <= 1.0:
            raise ValueError(f"min_coverage must be in [0, 1], got {self.min_coverage}")
        if self.coverage_cells < 12:
            raise ValueError(f"coverage_cells must be >= 12, got {self.coverage_cells}")
        if not 0.0 <= self.min_flatness < 1.0:
            raise ValueError(f"min_flatness must be in [0, 1), got {self.min_flatness}")
        if not self.max_rms_residual_pct > 0.0:
            raise ValueError(f"max_rms_residual_pct must be > 0, got {self.max_rms_residual_pct}")
        if not 0.0 <= self.min_spread_pct < 100.0:
            raise ValueError(f"min_spread_pct must be in [0, 100), got {self.min_spread_pct}")


def _frozen_array(a: np.ndarray, shape: tuple[int, ...], name: str) -> np.ndarray:
    out = np.array(a, dtype=float)  # always a private copy
    if out.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {out.shape}")
    if not np.all(np.isfinite(out)):
        raise ValueError(f"{name} must be finite, got {out}")
    out.flags.writeable = False
    return out


@dataclass(frozen=True, eq=False)
class MagCalibration:
    """A hard-/soft-iron calibration, chip axes: ``m_cal_uT = soft_iron @ (m_uT − hard_iron_uT)``.

    ``condition`` is the condition number of ``soft_iron`` (2-norm), i.e. the ratio of
    the raw ellipsoid's longest to shortest semi-axis; 1 means no soft iron. The
    residuals are of ``|m_cal| − radius_uT`` over the fitted samples. Arrays are
    read-only copies.
    """

    hard_iron_uT: np.ndarray
    """Hard-iron offset, µT, shape (3,)."""
    soft_iron: np.ndarray
    """Symmetric positive definite soft-iron matrix, dimensionless, shape (3, 3)."""
    radius_uT: float
    """Calibrated field magnitude, µT (NaN for the identity calibration)."""
    rms_residual_uT: float
    rms_residual_pct: float
    """RMS residual as % of ``radius_uT``."""
    coverage: float
    """Fraction (0..1) of the equal-area direction grid hit by the calibrated samples."""
    condition: float
    samples: int
    _offset_uT: np.ndarray = field(init=False, repr=False)
    """``soft_iron @ hard_iron_uT``, so applying costs one product and one subtraction."""

    def __post_init__(self) -> None:
        hard = _frozen_array(self.hard_iron_uT, (3,), "hard_iron_uT")
        soft = _frozen_array(self.soft_iron, (3, 3), "soft_iron")
        if not np.allclose(soft, soft.T, rtol=1e-9, atol=1e-12):
            raise ValueError(f"soft_iron must be symmetric, got {soft.tolist()}")
        if np.linalg.eigvalsh(soft)[0] <= 0.0:
            raise ValueError(f"soft_iron must be positive definite, got {soft.tolist()}")
        if not (math.isnan(self.radius_uT) or self.radius_uT > 0.0):
            raise ValueError(f"radius_uT must be positive (or NaN), got {self.radius_uT}")
        if not (math.isnan(self.coverage) or 0.0 <= self.coverage <= 1.0):
            raise ValueError(f"coverage must be in [0, 1] (or NaN: unknown), got {self.coverage}")
        offset = soft @ hard
        offset.flags.writeable = False
        object.__setattr__(self, "hard_iron_uT", hard)
        object.__setattr__(self, "soft_iron", soft)
        object.__setattr__(self, "_offset_uT", offset)

    @classmethod
    def identity(cls) -> MagCalibration:
        """No correction: zero offset, unit soft iron, unknown radius and quality."""
        return cls(
            hard_iron_uT=np.zeros(3),
            soft_iron=np.eye(3),
            radius_uT=math.nan,
            rms_residual_uT=math.nan,
            rms_residual_pct=math.nan,
            coverage=math.nan,
            condition=1.0,
            samples=0,
        )

    def apply(self, m_uT: np.ndarray) -> np.ndarray:
        """Calibrated field, µT, chip axes, for one sample (3,) or many (N, 3); a new array."""
        m = np.asarray(m_uT, dtype=float)
        if m.shape[-1:] != (3,) or m.ndim > 2:
            raise ValueError(f"m_uT must have shape (3,) or (N, 3), got {m.shape}")
        return self.apply_into(m, np.empty_like(m))

    def apply_into(self, m_uT: np.ndarray, out: np.ndarray) -> np.ndarray:
        """Write the calibrated field of ``m_uT`` ((3,) or (N, 3), µT) into ``out``; returns it.

        Allocates nothing when ``out`` is a distinct float64 array of the same shape; for
        the per-sample hot path. ``out`` may be ``m_uT`` itself (numpy then buffers).
        """
        # soft_iron is symmetric, so the row form m @ S equals (S @ m.T).T.
        np.matmul(m_uT, self.soft_iron, out=out)
        np.subtract(out, self._offset_uT, out=out)
        return out


@dataclass(frozen=True, slots=True)
class MagnitudeSpread:
    """Spread of the field magnitude |m| over a set of samples."""

    mean_uT: float
    std_uT: float
    range_uT: float
    """max |m| − min |m|, µT."""
    std_pct: float
    """std as % of the mean magnitude."""
    range_pct: float
    """range as % of the mean magnitude."""


def magnitude_spread(m_uT: np.ndarray) -> MagnitudeSpread:
    """Mean, std and range (max − min) of |m| for (N, 3) samples in µT; % of the mean too."""
    m = _as_samples(m_uT)
    if m.shape[0] == 0:
        raise MagCalError("no samples: cannot compute the magnitude spread")
    norm = np.linalg.norm(m, axis=1)
    mean = float(norm.mean())
    std = float(norm.std())
    rng = float(norm.max() - norm.min())
    scale = 100.0 / mean if mean > 0.0 else math.nan
    return MagnitudeSpread(mean, std, rng, std * scale, rng * scale)


def _fibonacci_grid(cells: int) -> np.ndarray:
    """Unit vectors (cells, 3) of a Fibonacci lattice; its Voronoi cells have near-equal area."""
    i = np.arange(cells, dtype=float)
    z = 1.0 - (2.0 * i + 1.0) / cells
    r = np.sqrt(1.0 - z * z)
    phi = _GOLDEN_ANGLE_RAD * i
    return np.column_stack((r * np.cos(phi), r * np.sin(phi), z))


def direction_coverage(m_uT: np.ndarray, cells: int = 100) -> float:
    """Fraction (0..1) of a ``cells``-cell equal-area sphere grid hit by the directions of m.

    ``m_uT`` is (N, 3), any scale; zero vectors are ignored. N samples can hit at most
    N cells, so coverage is only meaningful with many more samples than cells.
    """
    m = _as_samples(m_uT)
    if cells < 1:
        raise ValueError(f"cells must be >= 1, got {cells}")
    norm = np.linalg.norm(m, axis=1)
    u = m[norm > 0.0] / norm[norm > 0.0, None]
    grid = _fibonacci_grid(cells)
    hit = np.zeros(cells, dtype=bool)
    for start in range(0, u.shape[0], _COVERAGE_CHUNK):
        # The nearest lattice point is the one with the largest dot product.
        hit[np.argmax(u[start : start + _COVERAGE_CHUNK] @ grid.T, axis=1)] = True
    return float(np.count_nonzero(hit)) / cells


def _as_samples(m_uT: np.ndarray) -> np.ndarray:
    try:
        m = np.asarray(m_uT, dtype=float)
    except (TypeError, ValueError) as exc:
        raise MagCalError(f"magnetometer samples are not numeric: {exc}") from exc
    if m.ndim != 2 or m.shape[1] != 3:
        raise MagCalError(
            f"magnetometer samples must be an (N, 3) array in µT, got shape {m.shape}"
        )
    bad = ~np.all(np.isfinite(m), axis=1)
    if bad.any():
        first = int(np.flatnonzero(bad)[0])
        raise MagCalError(
            f"{int(bad.sum())} of {m.shape[0]} magnetometer samples are not "
            f"finite (first at row {first}): drop them before calibrating"
        )
    return m


@dataclass(frozen=True, slots=True)
class _Ellipsoid:
    """An ellipsoid (m − h)ᵀ E (m − h) = 1 in µT, decomposed into the calibration."""

    hard_iron_uT: np.ndarray
    soft_iron: np.ndarray
    radius_uT: float
    condition: float
    rms_residual_uT: float


def _reduce(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Reduce σᵀβᵀβσ to the quadratic coefficients σ₆ for points u (N, 3).

    With the linear terms at their optimum σ₄ = [p q r d] = G σ₆ the cost is σ₆ᵀMσ₆,
    M the Schur complement of βᵀβ. Returns G and W = V diag(d^-½) from M = V diag(d) Vᵀ,
    so that WᵀMW = I. Noise-free samples make M singular (they lie exactly on the
    quadric); its eigenvalues are floored far below any noise so that such data still
    give their exact quadric.
    """
    x, y, z = u[:, 0], u[:, 1], u[:, 2]
    beta = np.column_stack(
        (x * x, y * y, z * z, 2 * x * y, 2 * x * z, 2 * y * z, 2 * x, 2 * y, 2 * z, np.ones_like(x))
    )
    scatter = beta.T @ beta
    s11, s12, s22 = scatter[:6, :6], scatter[:6, 6:], scatter[6:, 6:]
    try:
        lin_from_quad = -np.linalg.solve(s22, s12.T)
    except np.linalg.LinAlgError as exc:
        raise MagCalError(
            "the samples do not determine a quadric (design matrix is "
            "singular): rotate the sensor through all orientations"
        ) from exc
    schur = s11 + s12 @ lin_from_quad
    d, v = np.linalg.eigh(0.5 * (schur + schur.T))
    d = np.maximum(d, _EIG_FLOOR * d[-1])
    return lin_from_quad, v / np.sqrt(d)


def _solve_constrained(
    lin_from_quad: np.ndarray, whiten: np.ndarray, constraint: np.ndarray
) -> np.ndarray | None:
    """Coefficients [a b c f g h p q r d] minimising σ₆ᵀMσ₆ subject to σ₆ᵀ C σ₆ = 1.

    With σ₆ = W w (WᵀMW = I) the generalized eigenproblem M σ₆ = λ C σ₆ becomes the
    symmetric (WᵀCW) w = (1/λ) w; the cost at a solution is λ, so the minimiser is the
    eigenvector of the largest positive 1/λ. None when C admits no solution.
    """
    mu, w = np.linalg.eigh(whiten.T @ constraint @ whiten)
    if not mu[-1] > 0.0:
        return None
    quad = whiten @ w[:, -1]
    return np.concatenate((quad, lin_from_quad @ quad))


def _decode(
    sigma: np.ndarray, centre: np.ndarray, scale: float, m: np.ndarray
) -> _Ellipsoid | np.ndarray:
    """The calibration of quadric σ fitted to (m − centre)/scale, or its axis eigenvalues
    (normalised so an ellipsoid has all of them positive) when it is no ellipsoid."""
    a, b, c, f, g, h, p, q, r, d0 = sigma
    # uᵀ A u + 2 vᵀ u + d0 = 0  <=>  (u − u0)ᵀ A (u − u0) = u0ᵀ A u0 − d0 =: k.
    quad = np.array([[a, f, g], [f, b, h], [g, h, c]])
    lam, vec = np.linalg.eigh(quad)
    if lam[0] * lam[-1] <= 0.0:  # indefinite or singular: not a closed surface
        return lam / max(abs(lam[0]), abs(lam[-1]))
    u0 = -np.linalg.solve(quad, np.array([p, q, r]))
    k = float(u0 @ quad @ u0 - d0)
    lam = lam / k if k != 0.0 else np.full(3, -1.0)
    if not (lam[0] > 0.0 and np.all(np.isfinite(lam))):  # imaginary ellipsoid
        return lam
    # Back to µT: u = (m − centre) / scale, so E's eigenvalues scale by 1/scale².
    hard_iron = centre + scale * u0
    lam_uT = lam / (scale * scale)
    semi_axes = 1.0 / np.sqrt(lam_uT)
    radius = float(np.exp(np.mean(np.log(semi_axes))))  # geometric mean, so det S = 1
    soft_iron = (vec * (radius * np.sqrt(lam_uT))) @ vec.T
    soft_iron = 0.5 * (soft_iron + soft_iron.T)
    resid = np.linalg.norm((m - hard_iron) @ soft_iron, axis=1) - radius
    return _Ellipsoid(
        hard_iron_uT=hard_iron,
        soft_iron=soft_iron,
        radius_uT=radius,
        condition=float(semi_axes.max() / semi_axes.min()),
        rms_residual_uT=float(np.sqrt(np.mean(resid * resid))),
    )


def fit_ellipsoid(mag_uT: np.ndarray, params: MagCalParams = MagCalParams()) -> MagCalibration:
    """Fit a hard-/soft-iron calibration to raw magnetometer samples (N, 3), µT, chip axes.

    The sensor must have been turned through all orientations in a constant field.
    Two least-squares fits share one design matrix: Li & Griffiths' ``4J − I² = 1``,
    which can only return an ellipsoid, and ``‖A‖_F = 1`` (A the quadric's 3×3 part),
    which can return any quadric and so also fits ellipsoids flatter than 2:1 that the
    first cannot express. The ellipsoid with the smaller rms residual of |m_cal| wins;
    on well-spread data ellipsoids within 2:1 come out the same from both.

    Raises :class:`MagCalError` when the samples cannot give a trustworthy
    calibration (too few, non-finite, near a plane, too little of the sphere
    covered, not an ellipsoid, or a field that was not constant).
    """
    m = _as_samples(mag_uT)
    n = m.shape[0]
    if n < params.min_samples:
        raise MagCalError(
            f"only {n} samples; need at least {params.min_samples} spread over all orientations"
        )

    # Centre and scale uniformly before building βᵀβ (X² ~ 10³ µT² against 1 would
    # ruin its conditioning). Both constraints involve only the quadratic terms and are
    # rotation invariant, so this changes nothing but the scale of σ.
    centre = m.mean(axis=0)
    d = m - centre
    spread = np.sqrt(np.clip(np.linalg.eigvalsh(d.T @ d / n), 0.0, None))
    if not spread[-1] > 0.0:
        raise MagCalError("all samples are identical: rotate the sensor through all orientations")
    magnitude = float(np.mean(np.linalg.norm(m, axis=1)))
    spread_pct = 100.0 * spread[-1] / magnitude
    if spread_pct < params.min_spread_pct:
        raise MagCalError(
            f"the sensor was hardly turned: the samples vary by {spread[-1]:.2g} µT (std "
            f"along their widest axis, {spread_pct:.2g}% of the {magnitude:.1f} µT they "
            f"read, need {params.min_spread_pct:g}%) and {_directions(m, params)}: turn "
            f"the sensor slowly through all orientations (a full turn about each axis, "
            f"then tumble it) and record again"
        )
    flatness = spread[0] / spread[-1]
    if flatness < params.min_flatness:
        raise MagCalError(
            f"points lie near a plane (smallest spread axis "
            f"{100 * flatness:.0f}% of the largest, need "
            f"{100 * params.min_flatness:.0f}%): tumble the sensor about all axes"
        )
    scale = math.sqrt(float(np.mean(np.sum(d * d, axis=1))))
    lin_from_quad, whiten = _reduce(d / scale)

    fits: list[_Ellipsoid] = []
    rejected: np.ndarray | None = None
    for constraint in (_CONSTRAINT, _FROBENIUS):
        sigma = _solve_constrained(lin_from_quad, whiten, constraint)
        if sigma is None:
            continue
        decoded = _decode(sigma, centre, scale, m)
        if isinstance(decoded, _Ellipsoid):
            fits.append(decoded)
        elif rejected is None:
            rejected = decoded
    if not fits:
        detail = (
            ""
            if rejected is None
            else (f" (axis eigenvalues {np.array2string(rejected, precision=3)})")
        )
        raise MagCalError(
            f"the fitted quadric is not an ellipsoid{detail}: the samples do "
            f"not outline a closed surface; rotate the sensor through all "
            f"orientations away from magnetic disturbances"
        )
    best = min(fits, key=lambda e: e.rms_residual_uT)

    result = MagCalibration(
        hard_iron_uT=best.hard_iron_uT,
        soft_iron=best.soft_iron,
        radius_uT=best.radius_uT,
        rms_residual_uT=best.rms_residual_uT,
        rms_residual_pct=100.0 * best.rms_residual_uT / best.radius_uT,
        coverage=direction_coverage(
            (m - best.hard_iron_uT) @ best.soft_iron, params.coverage_cells
        ),
        condition=best.condition,
        samples=n,
    )
    if result.coverage < params.min_coverage:
        raise MagCalError(
            f"samples cover {100 * result.coverage:.0f}% of directions (need "
            f"{100 * params.min_coverage:.0f}%): rotate the sensor through all "
            f"orientations",
            result,
        )
    if result.rms_residual_pct > params.max_rms_residual_pct:
        if result.radius_uT < 0.5 * magnitude:
            # A small cap of the sphere, fitted by a small sphere: no field has this radius.
            cause = (
                f"the fitted sphere is far smaller than the {magnitude:.1f} µT the samples "
                f"read, so the sensor was most likely hardly turned: the samples "
                f"{_directions(m, params)}"
            )
        else:
            cause = "the field was not constant or the sensor was hardly turned"
        raise MagCalError(
            f"calibrated field magnitude varies too much (rms residual "
            f"{result.rms_residual_pct:.1f}% of the fitted radius {result.radius_uT:.3g} µT, "
            f"limit {params.max_rms_residual_pct:.1f}%): {cause}; tumble it through all "
            f"orientations, away from magnets, steel and motors",
            result,
        )
    return result


def _directions(m: np.ndarray, params: MagCalParams) -> str:
    """How many cells of the direction grid the raw samples point into, for a refusal."""
    cells = params.coverage_cells
    hit = round(direction_coverage(m, cells) * cells)
    return f"point in {hit} of {cells} directions (need {math.ceil(params.min_coverage * cells)})"
