#!/usr/bin/env python3
"""Dead-reckoning figures in the spirit of the article's Fig. 8–11 and 15, simulated chair.

One simulated chair run (``sinsd simulate chair``, calibrated as in the README), the
navigator with the ``chair`` profile, against the simulation's truth:

* ``dr_acceleration.png`` (Fig. 8): nav-frame acceleration, eq. 14 (``C_nb f_b − a_n0``)
  before drift removal and the rules, as integrated after them, and the truth;
* ``dr_velocity.png`` (Fig. 9–10): velocity from eq. 14 and trapezoidal integration
  alone (the chair profile's attitude, but no ZUPT, rules or drift removal), with
  the chair profile, and the truth;
* ``dr_drift.png`` (Fig. 11): the estimated baseline drift against the actual offset
  of eq. 14 (its error against the true acceleration, low-passed over 1 s);
* ``dr_track.png`` (Fig. 15): the XY track of the chair and generic profiles and of
  eq. 14 alone, against the truth.

    python tools/dr_plot.py --seed 0 --out plots/
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np

from sinsd.nav.dead_reckoning import dead_reckoning_profile
from sinsd.recording import read_sensor_csv
from sinsd.samples import NavFlags

try:
    import dr_trace
except ModuleNotFoundError:  # imported as tools.dr_plot
    from tools import dr_trace


def _lowpass(x: np.ndarray, n: int) -> np.ndarray:
    k = np.ones(n) / n
    return np.column_stack([np.convolve(x[:, i], k, mode="same") for i in range(x.shape[1])])


def _shade_rests(ax, t: np.ndarray, flags: np.ndarray) -> None:
    rest = (flags & int(NavFlags.AT_REST)) > 0
    d = np.diff(np.r_[0, rest.astype(np.int8), 0])
    for a, b in zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1), strict=True):
        ax.axvspan(t[a], t[b - 1], color="0.9", lw=0)


def make_plots(seed: int, duration_s: float, workdir: Path, out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cal = dr_trace.tumble_calibration(workdir)
    sensors, truth_csv = dr_trace.simulated_chair(workdir, seed, duration_s)
    rows = tuple(read_sensor_csv(sensors))
    base = replace(dr_trace.navigator_params(cal), filter="article")  # the article's rules
    chair_dr = dead_reckoning_profile("chair")
    # The same attitude (accelerometer held while moving), nothing else of dead reckoning.
    bare_dr = replace(
        chair_dr,
        rules=replace(
            chair_dr.rules,
            zupt=False,
            planar=False,
            turns_after_stops=False,
            const_acc=False,
            clip=False,
        ),
        drift=replace(chair_dr.drift, enabled=False),
    )
    runs = {
        "chair profile": dr_trace.run_rows(replace(base, dead_reckoning=chair_dr), rows),
        "generic profile": dr_trace.run_rows(base, rows),
        "eq. 14 + trapezoid only": dr_trace.run_rows(replace(base, dead_reckoning=bare_dr), rows),
    }
    tr = runs["chair profile"]
    truth = dr_trace.chair_truth(truth_csv, tr)
    t = tr.t_s - tr.t_s[0]
    k0 = int(np.argmax(tr.aligned))
    a_true = np.gradient(truth.v_n_m_s, tr.t_s, axis=0)
    out.mkdir(parents=True, exist_ok=True)
    files = []

    fig, axes = plt.subplots(2, 1, figsize=(12, 6.5), sharex=True)
    for i, ax in enumerate(axes):
        _shade_rests(ax, t, tr.flags)
        ax.plot(t, tr.a_raw_n_m_s2[:, i], lw=0.5, color="tab:red", label="eq. 14 (before)")
        ax.plot(t, tr.a_n_m_s2[:, i], lw=0.7, color="tab:blue", label="drift removed, rules")
        ax.plot(t, a_true[:, i], lw=0.9, color="k", ls="--", label="truth")
        ax.set_ylabel(f"a_{'EN'[i]}, m/s²")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("t, s (grey: at rest)")
    axes[0].set_title(f"Nav-frame acceleration, simulated chair seed {seed}")
    files.append(out / "dr_acceleration.png")
    fig.tight_layout()
    fig.savefig(files[-1], dpi=120)
    plt.close(fig)

    fig, axes = plt.subplots(2, 1, figsize=(12, 6.5), sharex=True)
    bare = runs["eq. 14 + trapezoid only"]
    for i, ax in enumerate(axes):
        _shade_rests(ax, t, tr.flags)
        ax.plot(t, bare.v_n_m_s[:, i], lw=0.8, color="tab:red", label="eq. 14 + trapezoid only")
        ax.plot(t, tr.v_n_m_s[:, i], lw=0.8, color="tab:blue", label="chair profile")
        ax.plot(t, truth.v_n_m_s[:, i], lw=0.9, color="k", ls="--", label="truth")
        ax.set_ylabel(f"v_{'EN'[i]}, m/s")
        ax.set_ylim(-1.6, 1.6)
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("t, s (grey: at rest)")
    axes[0].set_title("Nav-frame velocity before and after the rules")
    files.append(out / "dr_velocity.png")
    fig.tight_layout()
    fig.savefig(files[-1], dpi=120)
    plt.close(fig)

    fig, axes = plt.subplots(2, 1, figsize=(12, 6.5), sharex=True)
    rate = 1.0 / np.median(np.diff(tr.t_s))
    offset = _lowpass(tr.a_raw_n_m_s2 - a_true, max(1, round(rate)))
    for i, ax in enumerate(axes):
        _shade_rests(ax, t, tr.flags)
        ax.plot(t[k0:], 1e3 * offset[k0:, i], lw=0.7, color="tab:red", label="actual (1 s mean)")
        ax.plot(t[k0:], 1e3 * tr.drift_n_m_s2[k0:, i], lw=1.2, color="tab:blue", label="estimated")
        ax.set_ylabel(f"offset {'EN'[i]}, mm/s²")
        ax.set_ylim(-60, 60)
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("t, s (grey: at rest)")
    axes[0].set_title("Baseline drift of the projected acceleration")
    files.append(out / "dr_drift.png")
    fig.tight_layout()
    fig.savefig(files[-1], dpi=120)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(8, 8))
    rel = truth.p_n_m - truth.p_n_m[k0]
    ax.plot(rel[:, 0], rel[:, 1], color="k", lw=2.0, label="truth")
    styles = {"chair profile": "tab:blue", "generic profile": "tab:orange"}
    for name, colour in styles.items():
        e = dr_trace.horizontal_errors(runs[name], truth.p_n_m)
        p = runs[name].p_n_m
        ax.plot(p[:, 0], p[:, 1], color=colour, lw=1.2, label=f"{name} ({e.final_pct:.1f} %)")
    p = bare.p_n_m
    near = np.max(np.abs(rel[:, :2])) * 3.0
    ok = np.all(np.abs(p[:, :2]) < near, axis=1)
    ax.plot(p[ok, 0], p[ok, 1], color="tab:red", lw=0.8, label="eq. 14 + trapezoid only")
    ax.plot(0.0, 0.0, "ko")
    ax.set_aspect("equal")
    lim = np.max(np.abs(rel[:, :2])) * 1.3
    ax.set_xlim(-lim, lim)
    ax.set_ylim(-lim, lim)
    ax.set_xlabel("east, m")
    ax.set_ylabel("north, m")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper right", fontsize=8)
    ax.set_title(f"XY track, simulated chair seed {seed} (final error, % of path)")
    files.append(out / "dr_track.png")
    fig.tight_layout()
    fig.savefig(files[-1], dpi=120)
    plt.close(fig)
    return files


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--duration", type=float, default=120.0, help="run length, s")
    p.add_argument("--workdir", type=Path, help="keep the simulated CSVs here and reuse them")
    p.add_argument("--out", type=Path, default=Path("."), help="directory for the PNGs")
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="dr_plot_") as tmp:
        workdir = (args.workdir or Path(tmp)).resolve()
        for f in make_plots(args.seed, args.duration, workdir, args.out):
            print(f"wrote {f}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
