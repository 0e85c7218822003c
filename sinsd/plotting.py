"""Figures for humans: the magnetometer calibration, and a run's attitude, track and motion.

matplotlib is an optional dependency (``sinsd[plot]``) and is imported only
inside the functions, with the Agg canvas, so nothing here touches a display
or the pyplot global state. The numerical core (``sinsd.nav``) never imports
this module.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sinsd.nav.magcal import MagCalibration, magnitude_spread

__all__ = [
    "PlottingUnavailableError",
    "Track",
    "dcm",
    "motion_before_rules",
    "plot_attitude",
    "plot_magcal",
    "plot_motion",
    "plot_track",
    "require_matplotlib",
]

_MAX_POINTS = 20_000  # points drawn per cloud; more only slows rendering


class PlottingUnavailableError(RuntimeError):
    """matplotlib cannot be imported; the message says how to install sinsd's plot extra."""


def require_matplotlib() -> None:
    """Raise :class:`PlottingUnavailableError` unless matplotlib imports; cheap to call first."""
    try:
        import matplotlib  # noqa: F401
    except ImportError as exc:
        what = "is not installed" if exc.name == "matplotlib" else f"cannot be imported ({exc})"
        raise PlottingUnavailableError(
            f"plotting needs matplotlib, which {what}: install sinsd's plot extra, "
            "pip install 'sinsd[plot]' (from a source checkout: pip install '.[plot]')"
        ) from exc


def plot_magcal(raw_uT: np.ndarray, cal: MagCalibration, path: str | Path) -> Path:
    """Write a PNG of raw vs calibrated magnetometer samples ((N, 3), µT, chip axes).

    Three axis-plane projections of both point clouds with the calibrated sphere's
    outline, and histograms of |m| before and after calibration. Returns the path.
    """
    require_matplotlib()
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    raw = np.asarray(raw_uT, dtype=float)
    if raw.ndim != 2 or raw.shape[1] != 3 or raw.shape[0] == 0:
        raise ValueError(f"raw_uT must be a non-empty (N, 3) array in µT, got shape {raw.shape}")
    calibrated = cal.apply(raw)
    stride = max(1, raw.shape[0] // _MAX_POINTS)
    shown_raw, shown_cal = raw[::stride], calibrated[::stride]
    spread_raw, spread_cal = magnitude_spread(raw), magnitude_spread(calibrated)

    fig = Figure(figsize=(12.0, 9.0), layout="constrained")
    FigureCanvasAgg(fig)
    grid = fig.add_gridspec(2, 3)
    theta = np.linspace(0.0, 2.0 * np.pi, 256)
    for col, (i, j) in enumerate(((0, 1), (0, 2), (1, 2))):
        ax = fig.add_subplot(grid[0, col])
        ax.scatter(
            shown_raw[:, i],
            shown_raw[:, j],
            s=1,
            c="tab:gray",
            alpha=0.4,
            label="raw",
            rasterized=True,
        )
        ax.scatter(
            shown_cal[:, i],
            shown_cal[:, j],
            s=1,
            c="tab:blue",
            alpha=0.4,
            label="calibrated",
            rasterized=True,
        )
        if np.isfinite(cal.radius_uT):
            ax.plot(
                cal.radius_uT * np.cos(theta),
                cal.radius_uT * np.sin(theta),
                "k--",
                lw=0.8,
                label=f"sphere r = {cal.radius_uT:.1f} µT",
            )
        ax.plot(*cal.hard_iron_uT[[i, j]], "r+", ms=10, label="hard iron")
        axis = "xyz"
        ax.set_xlabel(f"m_{axis[i]} [µT]")
        ax.set_ylabel(f"m_{axis[j]} [µT]")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(True, lw=0.3)
        if col == 0:
            legend = ax.legend(loc="best", fontsize=7)
            for handle in legend.legend_handles[:2]:  # the two clouds' 1-pixel dots
                handle.set_sizes([16.0])

    ax = fig.add_subplot(grid[1, :])
    norm_raw = np.linalg.norm(raw, axis=1)
    norm_cal = np.linalg.norm(calibrated, axis=1)
    lo = float(min(norm_raw.min(), norm_cal.min()))
    hi = float(max(norm_raw.max(), norm_cal.max()))
    bins = np.linspace(lo, hi if hi > lo else lo + 1.0, 120)
    ax.hist(
        norm_raw,
        bins=bins,
        color="tab:gray",
        alpha=0.6,
        label=f"raw: std {spread_raw.std_uT:.2f} µT ({spread_raw.std_pct:.1f}%), "
        f"range {spread_raw.range_uT:.1f} µT",
    )
    ax.hist(
        norm_cal,
        bins=bins,
        color="tab:blue",
        alpha=0.6,
        label=f"calibrated: std {spread_cal.std_uT:.2f} µT ({spread_cal.std_pct:.1f}%), "
        f"range {spread_cal.range_uT:.1f} µT",
    )
    ax.set_xlabel("|m| [µT]")
    ax.set_ylabel("samples")
    ax.legend(fontsize=8)
    ax.grid(True, lw=0.3)

    h = cal.hard_iron_uT
    fig.suptitle(
        f"Magnetometer calibration: {cal.samples} samples, coverage {100 * cal.coverage:.0f}%, "
        f"rms residual {cal.rms_residual_uT:.2f} µT ({cal.rms_residual_pct:.2f}%), "
        f"soft-iron condition {cal.condition:.3f}, "
        f"hard iron [{h[0]:.2f}, {h[1]:.2f}, {h[2]:.2f}] µT",
        fontsize=10,
    )
    out = Path(path)
    fig.savefig(out, dpi=110, format="png")
    return out


# --- a run: attitude, track, motion (the article's Fig. 8-11, 14, 15) -------------------------


@dataclass(frozen=True)
class Track:
    """A run's solutions as arrays, nav frame: t_s (N,), q_nb (N, 4), p_n_m, v_n_m_s
    (N, 3), flags (N,) (0 where unknown); ``f_n_m_s2`` (N, 3) is the measured specific
    force turned into the nav frame, present when the raw samples are (an MCAP
    recording), for the motion before the rules."""

    t_s: np.ndarray
    q_nb: np.ndarray
    p_n_m: np.ndarray
    v_n_m_s: np.ndarray
    flags: np.ndarray
    f_n_m_s2: np.ndarray | None = None
    source: str = ""

    def __post_init__(self) -> None:
        n = len(self.t_s)
        if n < 2:
            raise ValueError(f"{self.source}: {n} poses; a plot needs at least 2")


def dcm(q: np.ndarray) -> np.ndarray:
    """(N, 3, 3) C_nb of scalar-first unit quaternions (N, 4)."""
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=1,
    )


def _figure(size: tuple[float, float]):
    require_matplotlib()
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=size, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _rests(ax, t: np.ndarray, track: Track, rest_bit: int) -> None:
    """Shade the intervals the navigator took for rests (``t``: the plot's time axis)."""
    rest = (track.flags.astype(np.int64) & rest_bit) > 0
    if not rest.any():
        return
    edges = np.flatnonzero(np.diff(np.concatenate([[0], rest.astype(int), [0]])))
    for a, b in zip(edges[::2], edges[1::2], strict=True):
        ax.axvspan(t[a], t[b - 1], color="tab:green", alpha=0.12, lw=0)


def plot_attitude(track: Track, path: str | Path) -> Path:
    """Attitude over time as the quaternion q_nb and as the DCM C_nb (Fig. 14)."""
    fig = _figure((12.0, 8.0))
    grid = fig.add_gridspec(3, 4)
    ax = fig.add_subplot(grid[:, 0:2])
    t = track.t_s - track.t_s[0]
    for i, name in enumerate("wxyz"):
        ax.plot(t, track.q_nb[:, i], lw=1, label=f"q{name}")
    ax.set(xlabel="t (s)", ylabel="q_nb", title=f"attitude quaternion ({track.source})")
    ax.legend(loc="upper right")
    ax.grid(alpha=0.3)
    C = dcm(track.q_nb)
    sub = grid[:, 2:].subgridspec(3, 3)
    for i in range(3):
        for j in range(3):
            a = fig.add_subplot(sub[i, j])
            a.plot(t, C[:, i, j], lw=0.8, color="tab:purple")
            a.set_ylim(-1.05, 1.05)
            a.set_title(f"C[{i + 1},{j + 1}]", fontsize=8)
            a.tick_params(labelsize=7)
            if i == 2:
                a.set_xlabel("t (s)", fontsize=8)
    return _save(fig, path)


def plot_track(track: Track, path: str | Path) -> Path:
    """The track in 2-D (the nav frame's first two axes) and in 3-D (Fig. 15)."""
    fig = _figure((12.0, 6.0))
    p = track.p_n_m
    ax = fig.add_subplot(1, 2, 1)
    ax.plot(p[:, 0], p[:, 1], lw=1)
    ax.plot(p[0, 0], p[0, 1], "o", color="tab:green", label="start")
    ax.plot(p[-1, 0], p[-1, 1], "s", color="tab:red", label="end")
    ax.set(xlabel="x (m)", ylabel="y (m)", title=f"track ({track.source})", aspect="equal")
    ax.legend()
    ax.grid(alpha=0.3)
    ax3 = fig.add_subplot(1, 2, 2, projection="3d")
    ax3.plot(p[:, 0], p[:, 1], p[:, 2], lw=1)
    ax3.set(xlabel="x (m)", ylabel="y (m)", zlabel="z (m)")
    return _save(fig, path)


def motion_before_rules(
    track: Track, rest_bit: int
) -> tuple[np.ndarray, np.ndarray] | tuple[None, None]:
    """Acceleration (N, 3) and velocity (N, 3) along the nav axes from the measured
    specific force alone: gravity (its median over the rests, else over the first 5 %)
    removed, integrated by trapezoids from zero, no rest or rule applied. (None, None)
    without the specific force."""
    f = track.f_n_m_s2
    if f is None:
        return None, None
    rest = (track.flags.astype(np.int64) & rest_bit) > 0
    g_n = np.median(f[rest] if rest.sum() > 10 else f[: max(10, len(f) // 20)], axis=0)
    a = f - g_n
    dt = np.diff(track.t_s)[:, None]
    v = np.concatenate([np.zeros((1, 3)), np.cumsum(0.5 * (a[1:] + a[:-1]) * dt, axis=0)])
    return a, v


def plot_motion(track: Track, path: str | Path, rest_bit: int) -> Path:
    """Acceleration and velocity along the nav axes, before and after the rules (Fig.
    8-11): before is the measured specific force less gravity, integrated (trapezoids)
    without any rest; after is the navigator's velocity and its derivative. Rests shaded.
    Without raw samples (a pose CSV) only the after curves are drawn."""
    fig = _figure((12.0, 8.0))
    t = track.t_s - track.t_s[0]
    after_v = track.v_n_m_s
    after_a = np.gradient(after_v, t, axis=0)
    before_a, before_v = motion_before_rules(track, rest_bit)
    axes = fig.subplots(2, 3, sharex=True)
    for k in range(3):
        for row, (after, before, unit) in enumerate(
            ((after_a, before_a, "m/s²"), (after_v, before_v, "m/s"))
        ):
            ax = axes[row, k]
            _rests(ax, t, track, rest_bit)
            if before is not None:
                ax.plot(t, before[:, k], lw=0.8, color="tab:gray", label="before the rules")
            ax.plot(t, after[:, k], lw=1, color="tab:blue", label="after")
            what = "acceleration" if row == 0 else "velocity"
            ax.set_title(f"{what} {'xyz'[k]} ({unit})", fontsize=9)
            ax.grid(alpha=0.3)
            if row == 1:
                ax.set_xlabel("t (s)")
    axes[0, 0].legend(fontsize=8)
    return _save(fig, path)


def _save(fig, path: str | Path) -> Path:
    out = Path(path)
    fig.savefig(out, dpi=110)
    return out
