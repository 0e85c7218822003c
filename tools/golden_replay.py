#!/usr/bin/env python3
"""Golden replay: a fixed sensor CSV and the exact pose CSV ``sinsd replay`` makes of it.

Any change to the numerics (navigator, attitude filter, gating, dead reckoning, the
pose CSV format) changes ``tests/data/golden_poses.csv``, and
``tests/test_golden_replay.py`` fails with the first differing row. That is the point:
the diff must be made on purpose, and reviewed, in the same commit as the change.

Files (all under ``tests/data``):

* ``golden_sensors.csv``: ``sinsd simulate chair`` (fixed seed, 100 Hz IMU, 38 Hz
  magnetometer), then edited so that it holds every kind of row the reader accepts and
  stays small: most of the initial rest is cut out (the times after the cut are moved
  back, so the recording stays continuous, and 3 s of rest remain for the alignment);
  every other magnetometer row is merged into the IMU row that follows it (combined
  rows; the others stay magnetometer-only rows beside IMU-only rows); and a handful of
  IMU rows are deleted during the first push (a time gap of a few IMU periods; the
  magnetometer rows in it stay).
* ``golden.toml``: the ``chair`` dead-reckoning profile, so that the kinematic rules,
  the ZUPT and the accelerometer hold take part.
* ``golden_poses.csv``: ``sinsd replay golden_sensors.csv --config golden.toml``.

Usage::

    python tools/golden_replay.py            # replay, compare with golden_poses.csv
    python tools/golden_replay.py --update   # regenerate all three files

Without ``--update`` the poses are replayed into a temporary file and compared with the
committed ones, exactly, as text; exit status 1 and the largest difference of each
column if they differ. Run ``--update`` only after a deliberate change to the numerics
(or to the simulator, which also rebuilds the sensor CSV), and commit the regenerated
files together with that change, saying why the poses moved.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
import tempfile
from pathlib import Path

from sinsd.cli import main as sinsd_main
from sinsd.recording import SensorCsvWriter, SensorRow, read_pose_csv, read_sensor_csv

ROOT = Path(__file__).resolve().parent.parent
DATA = ROOT / "tests" / "data"
SENSORS = DATA / "golden_sensors.csv"
CONFIG = DATA / "golden.toml"
POSES = DATA / "golden_poses.csv"

# Every choice that shapes the golden input. Changing one changes both files.
SCENARIO = "chair"
SEED = 2  # initial rest 11.3 s; push, stop, turn in place, stop, push, stop
DURATION_S = 28.0
IMU_RATE_HZ = 100.0
MAG_RATE_HZ = 37.0  # TMRC rounds up to 38 Hz: fewer magnetometer than IMU rows
KEEP_REST_S = 3.0
"""Initial rest kept after the first row (the alignment needs at least 1 s)."""
CUT_S = 7.0
"""Rest cut out after it (motion starts 11.1 s after the first row): 1.1 s of rest follow."""
GAP_AFTER_S = 5.0
"""The time gap starts this long after the first row of the edited file (first push)."""
GAP_IMU_ROWS = 5
"""IMU rows deleted there: an IMU interval of 6 periods."""
MERGE_EVERY = 2
"""Every MERGE_EVERY-th magnetometer row is merged into the next IMU row."""

CONFIG_TEXT = """\
# Golden replay configuration (tools/golden_replay.py): the article's filter with the chair
# dead-reckoning profile, so that the kinematic rules, the ZUPT and the accelerometer hold
# take part.

[attitude]
filter = "article"

[dead_reckoning]
profile = "chair"
"""

NS = 1_000_000_000


def _simulate(out: Path, truth: Path) -> None:
    argv = [
        "simulate",
        SCENARIO,
        "--duration",
        str(DURATION_S),
        "--seed",
        str(SEED),
        "--imu-rate",
        str(IMU_RATE_HZ),
        "--mag-rate",
        str(MAG_RATE_HZ),
        "--out",
        str(out),
        "--truth",
        str(truth),
    ]
    if sinsd_main(argv) != 0:
        raise SystemExit(f"golden_replay: sinsd {' '.join(argv)} failed")


def _check_cut_at_rest(truth: Path, t0_ns: int, cut_from_ns: int, cut_to_ns: int) -> None:
    """The cut must lie in the initial rest (truth at rest from the start to the cut's end)."""
    table = read_pose_csv(truth)
    t_ns = [round(t * NS) for t in table.t_s]
    q_first = table.q_nb[0]
    for k, t in enumerate(t_ns):
        if t > cut_to_ns + NS // 2:
            break
        if t < t0_ns:
            continue
        moving = max(abs(float(v)) for v in table.v_n_m_s[k]) > 0.0
        turned = max(abs(float(a - b)) for a, b in zip(table.q_nb[k], q_first, strict=True))
        if moving or turned > 1e-9:
            raise SystemExit(
                f"golden_replay: the truth moves at t = {t / NS:.3f} s, inside the initial rest "
                f"cut ({cut_from_ns / NS:.3f} … {cut_to_ns / NS:.3f} s); adjust CUT_S"
            )


def _edit(rows: list[SensorRow]) -> tuple[list[SensorRow], tuple[int, int, int]]:
    """Cut most of the initial rest, merge magnetometer rows, delete a few IMU rows."""
    t0 = rows[0].t_ns
    cut_from = t0 + round(KEEP_REST_S * NS)
    cut_to = cut_from + round(CUT_S * NS)
    # Cut between two IMU rows and move the later rows back by the same amount, so that
    # the IMU interval across the cut is the one after it.
    imu_t = [r.t_ns for r in rows if r.omega_s_rad_s is not None]
    a = max(t for t in imu_t if t <= cut_from)
    b = max(t for t in imu_t if t <= cut_to)
    shift = b - a
    kept = []
    for r in rows:
        if r.t_ns <= a:
            kept.append(r)
        elif r.t_ns > b:
            kept.append(SensorRow(r.t_ns - shift, r.omega_s_rad_s, r.f_s_m_s2, r.mag_s_uT))

    # Merge every MERGE_EVERY-th magnetometer-only row into the next IMU-only row.
    merged: list[SensorRow] = []
    pending = None
    n_mag = 0
    for r in kept:
        if r.omega_s_rad_s is None:
            n_mag += 1
            if n_mag % MERGE_EVERY == 0 and pending is None:
                pending = r
            else:
                merged.append(r)
        elif pending is not None and r.mag_s_uT is None:
            merged.append(SensorRow(r.t_ns, r.omega_s_rad_s, r.f_s_m_s2, pending.mag_s_uT))
            pending = None
        else:
            merged.append(r)
    if pending is not None:
        merged.append(pending)

    # Delete GAP_IMU_ROWS IMU rows (and their magnetometer values, if merged) in the push.
    gap_start = merged[0].t_ns + round(GAP_AFTER_S * NS)
    out = []
    deleted = 0
    for r in merged:
        if r.omega_s_rad_s is not None and r.t_ns >= gap_start and deleted < GAP_IMU_ROWS:
            deleted += 1
            continue
        out.append(r)
    return out, (t0, a, b)


def build_sensors() -> None:
    """Simulate, edit and write ``golden_sensors.csv``; write ``golden.toml``."""
    with tempfile.TemporaryDirectory() as tmp:
        raw, truth = Path(tmp) / "raw.csv", Path(tmp) / "truth.csv"
        _simulate(raw, truth)
        rows, (t0, a, b) = _edit(list(read_sensor_csv(raw)))
        _check_cut_at_rest(truth, t0, a, b)
    DATA.mkdir(parents=True, exist_ok=True)
    with SENSORS.open("w", encoding="utf-8", newline="") as fh:
        w = SensorCsvWriter(fh)
        for r in rows:
            w.write(r.t_ns, r.omega_s_rad_s, r.f_s_m_s2, r.mag_s_uT)
    CONFIG.write_text(CONFIG_TEXT, encoding="utf-8")
    print(f"golden_replay: wrote {SENSORS.relative_to(ROOT)} ({len(rows)} rows)", file=sys.stderr)


def replay(out: Path) -> None:
    argv = ["replay", str(SENSORS), "--config", str(CONFIG), "--out", str(out)]
    if sinsd_main(argv) != 0:
        raise SystemExit(f"golden_replay: sinsd {' '.join(argv)} failed")


def _read_rows(path: Path) -> tuple[list[str], list[list[str]]]:
    with path.open(newline="", encoding="utf-8") as fh:
        reader = csv.reader(fh)
        header = next(reader, [])
        return header, list(reader)


def diff_summary(expected: Path, actual: Path) -> list[str]:
    """Lines describing how ``actual`` differs from ``expected``; empty if the text is equal."""
    if expected.read_bytes() == actual.read_bytes():
        return []
    h_exp, r_exp = _read_rows(expected)
    h_act, r_act = _read_rows(actual)
    lines = []
    if h_exp != h_act:
        lines.append(f"header: golden {','.join(h_exp)}")
        lines.append(f"        now    {','.join(h_act)}")
        return lines
    if len(r_exp) != len(r_act):
        lines.append(f"rows: golden {len(r_exp)}, now {len(r_act)} (compared the first ones)")
    n = min(len(r_exp), len(r_act))
    first = next((i for i in range(n) if r_exp[i] != r_act[i]), None)
    if first is not None:
        lines.append(f"first differing data row: {first + 1} (line {first + 2})")
    lines.append(f"{'column':<16} {'rows differ':>11} {'largest |difference|':>21}  at row")
    for j, name in enumerate(h_exp):
        differ = [i for i in range(n) if r_exp[i][j] != r_act[i][j]]
        if not differ:
            continue
        if name == "flags":
            i = differ[0]
            flags = f"first: {r_exp[i][j]} → {r_act[i][j]}"
            lines.append(f"{name:<16} {len(differ):>11} {flags:>21}  {i + 1}")
            continue
        worst, at = -math.inf, differ[0]
        for i in differ:
            d = abs(float(r_act[i][j]) - float(r_exp[i][j]))
            if d > worst:
                worst, at = d, i
        lines.append(f"{name:<16} {len(differ):>11} {worst:>21.6g}  {at + 1}")
    return lines


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    p.add_argument(
        "--update",
        action="store_true",
        help="regenerate golden_sensors.csv, golden.toml and golden_poses.csv",
    )
    args = p.parse_args(argv)
    if args.update:
        build_sensors()
        replay(POSES)
        print(f"golden_replay: wrote {POSES.relative_to(ROOT)}", file=sys.stderr)
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        now = Path(tmp) / "poses.csv"
        replay(now)
        lines = diff_summary(POSES, now)
    if not lines:
        print(f"golden_replay: the poses equal {POSES.relative_to(ROOT)}")
        return 0
    print(f"golden_replay: the poses differ from {POSES.relative_to(ROOT)}:")
    for line in lines:
        print("  " + line)
    print(
        "if the change to the numerics is deliberate, run `python tools/golden_replay.py "
        "--update` and commit the new files with it"
    )
    return 1


if __name__ == "__main__":
    sys.exit(main())
