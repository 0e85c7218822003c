"""``sinsd calibrate --live``: the magnetometer calibrated on the robot, against its daemon.

The raw field stream of a running daemon is collected while the user turns the robot;
a terminal screen, redrawn in place, shows the samples so far, which directions of the
sphere are still missing and the fit's residual. The final fit (``nav.magcal``) is
reported, refused outside its quality bounds unless forced, and on acceptance sent to
the daemon's calibration queryable, which validates, persists and applies it.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TextIO

import numpy as np

from sinsd.nav import magcal

__all__ = ["LiveCalibration", "collect", "sphere_map"]

MAP_ROWS = 6
"""Elevation bands of the sphere map (30° each, +90° at the top)."""
MAP_COLS = 24
"""Azimuth columns of the sphere map (15° each, from +x towards +y)."""
REFIT_S = 2.0
"""Seconds between the fits shown while collecting."""


def sphere_map(directions: np.ndarray) -> list[str]:
    """Rows of a coarse latitude-longitude map of unit vectors (chip axes): ``#`` where a
    direction was seen, ``·`` where none was, with the elevation of each row."""
    hit = np.zeros((MAP_ROWS, MAP_COLS), dtype=bool)
    d = np.asarray(directions, dtype=float).reshape(-1, 3)
    if len(d):
        el = np.arcsin(np.clip(d[:, 2], -1.0, 1.0))
        az = np.arctan2(d[:, 1], d[:, 0]) % (2 * math.pi)
        r = np.minimum(((math.pi / 2 - el) / math.pi * MAP_ROWS).astype(int), MAP_ROWS - 1)
        c = np.minimum((az / (2 * math.pi) * MAP_COLS).astype(int), MAP_COLS - 1)
        hit[r, c] = True
    rows = []
    for i in range(MAP_ROWS):
        top = 90 - 180 * i // MAP_ROWS
        label = f"{top:+3d}°..{top - 180 // MAP_ROWS:+3d}°"
        rows.append(f"{label}  " + "".join("#" if h else "·" for h in hit[i]))
    return rows


@dataclass
class LiveCalibration:
    """The samples collected so far and the latest fit shown."""

    samples: list[tuple[float, float, float]] = field(default_factory=list)
    fit: magcal.MagCalibration | None = None
    refusal: str = ""
    t_start: float = field(default_factory=time.monotonic)

    @property
    def raw(self) -> np.ndarray:
        return np.array(self.samples, dtype=float).reshape(-1, 3)

    def refit(self) -> None:
        raw = self.raw
        if len(raw) < magcal.MagCalParams().min_samples:
            self.refusal = f"{len(raw)} samples so far"
            return
        try:
            self.fit, self.refusal = magcal.fit_ellipsoid(raw), ""
        except magcal.MagCalError as exc:
            self.fit, self.refusal = exc.calibration, str(exc)

    def directions(self) -> np.ndarray:
        """Unit field directions: through the latest fit when its residual is within bounds
        (a fit refused only for its coverage is good for this), else about the samples' box
        centre."""
        raw = self.raw
        if not len(raw):
            return raw
        f = self.fit
        if f is not None and f.rms_residual_pct <= magcal.MagCalParams().max_rms_residual_pct:
            m = f.apply(raw)
        else:
            m = raw - 0.5 * (raw.min(axis=0) + raw.max(axis=0))
        n = np.linalg.norm(m, axis=1, keepdims=True)
        return m / np.where(n > 0, n, 1.0)

    def screen(self, title: str, remaining_s: float | None) -> list[str]:
        n = len(self.samples)
        el = time.monotonic() - self.t_start
        rate = n / el if el > 0 else 0.0
        left = "" if remaining_s is None else f", {max(remaining_s, 0.0):.0f} s left"
        need = magcal.MagCalParams()
        d = self.directions()
        cover = magcal.direction_coverage(d, need.coverage_cells) if len(d) else 0.0
        lines = [
            f"{title}: {n} samples ({rate:.0f} Hz){left}; Ctrl-C to finish",
            "turn the robot slowly through every orientation, away from steel and motors",
            f"directions covered: {100 * cover:.0f} % (need {100 * need.min_coverage:.0f} %)"
            "   # seen, · still missing",
            *sphere_map(d),
        ]
        f = self.fit
        if f is not None:
            lines.append(
                f"fit: radius {f.radius_uT:.2f} µT, rms residual {f.rms_residual_uT:.3f} µT "
                f"({f.rms_residual_pct:.2f} %)"
            )
        else:
            lines.append("fit: none yet")
        lines.append(f"     {self.refusal or 'within the quality bounds'}"[:160])
        return lines


def collect(
    get: Callable[[float], tuple[float, float, float] | None],
    *,
    duration_s: float | None,
    out: TextIO,
    title: str,
    tty: bool,
) -> LiveCalibration:
    """Collect field samples from ``get(timeout_s)`` until ``duration_s`` or Ctrl-C, the
    screen redrawn in place on a terminal (a line every few seconds otherwise)."""
    live = LiveCalibration()
    t_end = None if duration_s is None else live.t_start + duration_s
    t_draw = t_fit = 0.0
    drawn = 0
    try:
        while True:
            now = time.monotonic()
            if t_end is not None and now >= t_end:
                break
            m = get(0.05)
            if m is not None:
                live.samples.append(m)
            now = time.monotonic()
            if now >= t_fit:
                t_fit = now + REFIT_S
                live.refit()
            if now >= t_draw:
                t_draw = now + (0.5 if tty else 5.0)
                remaining = None if t_end is None else t_end - now
                lines = live.screen(title, remaining)
                if tty:
                    # Back to the top of the previous screen, each line cleared.
                    up = f"\x1b[{drawn}F" if drawn else ""
                    out.write(up + "".join(f"\x1b[2K{line}\n" for line in lines))
                    drawn = len(lines)
                else:
                    out.write(lines[0] + "; " + lines[2] + "\n")
                out.flush()
    except KeyboardInterrupt:
        out.write("\n")
    return live
