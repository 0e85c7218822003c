"""Golden replay: the committed sensor CSV must replay to the committed pose CSV, exactly.

A change to the numerics shows here as a failure naming the first differing row; if the
change is deliberate, regenerate with ``python tools/golden_replay.py --update`` and
commit the new golden files with it.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from sinsd.cli import main
from sinsd.recording import read_sensor_csv
from sinsd.samples import NavFlags

DATA = Path(__file__).resolve().parent / "data"
SENSORS = DATA / "golden_sensors.csv"
CONFIG = DATA / "golden.toml"
POSES = DATA / "golden_poses.csv"
UPDATE = "python tools/golden_replay.py --update"


def _rows(path: Path) -> list[list[str]]:
    with path.open(newline="", encoding="utf-8") as fh:
        return list(csv.reader(fh))


def _first_difference(golden: list[list[str]], now: list[list[str]]) -> str | None:
    """None if equal, else a description of the first differing row."""
    if golden[:1] != now[:1]:
        return f"header differs:\n  golden: {golden[:1]}\n  now:    {now[:1]}"
    header = golden[0]
    for i, (g, n) in enumerate(zip(golden[1:], now[1:], strict=False), start=1):
        if g != n:
            if len(g) != len(n):
                return f"data row {i} has {len(n)} fields, golden {len(g)}"
            cols = [
                f"{name}: golden {a}, now {b}"
                for name, a, b in zip(header, g, n, strict=True)
                if a != b
            ]
            return f"data row {i} (line {i + 1}) differs in " + "; ".join(cols)
    if len(golden) != len(now):
        return f"{len(now) - 1} data rows, golden {len(golden) - 1} (the common ones are equal)"
    return None


def test_replay_reproduces_the_golden_poses(tmp_path):
    out = tmp_path / "poses.csv"
    rc = main(["replay", str(SENSORS), "--config", str(CONFIG), "--out", str(out)])
    assert rc == 0
    diff = _first_difference(_rows(POSES), _rows(out))
    assert diff is None, (
        f"replay of {SENSORS.name} no longer gives {POSES.name}: {diff}\n"
        f"If this change to the numerics is deliberate, run `{UPDATE}` "
        "and commit the regenerated files with it."
    )


def test_golden_input_has_every_kind_of_row():
    rows = list(read_sensor_csv(SENSORS))
    imu_only = sum(r.omega_s_rad_s is not None and r.mag_s_uT is None for r in rows)
    mag_only = sum(r.omega_s_rad_s is None and r.mag_s_uT is not None for r in rows)
    both = sum(r.omega_s_rad_s is not None and r.mag_s_uT is not None for r in rows)
    assert imu_only > 0, "no IMU-only rows"
    assert mag_only > 0, "no magnetometer-only rows"
    assert both > 0, "no rows with both IMU and magnetometer values"
    dt = np.diff([r.t_ns for r in rows if r.omega_s_rad_s is not None])
    nominal = float(np.median(dt))
    assert dt.max() > 2.0 * nominal, (
        f"no IMU time gap: longest interval {dt.max()} ns, nominal {nominal:.0f} ns"
    )


def test_golden_poses_exercise_the_filter():
    with POSES.open(newline="", encoding="utf-8") as fh:
        flags = [NavFlags(int(r["flags"])) for r in csv.DictReader(fh)]
    seen = NavFlags.NONE
    for f in flags:
        seen |= f
    for flag in (NavFlags.ALIGNED, NavFlags.ACC_USED, NavFlags.MAG_USED):
        assert flag in seen, f"{flag.name} never set in {POSES.name}"
    assert seen & (NavFlags.AT_REST | NavFlags.ZUPT), f"no AT_REST or ZUPT in {POSES.name}"
