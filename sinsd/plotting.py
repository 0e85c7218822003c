"""Figures for humans: the magnetometer calibration plot.

matplotlib is an optional dependency (``sinsd[plot]``) and is imported only
inside the functions, with the Agg canvas, so nothing here touches a display
or the pyplot global state. The numerical core (``sinsd.nav``) never imports
this module.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sinsd.nav.magcal import MagCalibration, magnitude_spread

__all__ = ["PlottingUnavailableError", "plot_magcal", "require_matplotlib"]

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
