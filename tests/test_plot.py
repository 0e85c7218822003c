"""`sinsd plot`: the article's figures from a recording or a pose CSV; the numbers behind
them against independent oracles (scipy's rotation matrices, closed-form integrals)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sinsd.cli import main
from sinsd.plotting import Track, dcm, motion_before_rules
from sinsd.samples import NavFlags

pytest.importorskip("matplotlib")
DATA = Path(__file__).resolve().parent / "data"
PNG = b"\x89PNG\r\n\x1a\n"


def test_dcm_is_scipys():
    r = Rotation.random(50, random_state=2)
    np.testing.assert_allclose(dcm(r.as_quat(scalar_first=True)), r.as_matrix(), atol=1e-12)


def test_motion_before_the_rules_integrates_the_specific_force():
    """Rest for 1 s, then 0.5 m/s² along x: a = 0.5 after the rest, v = 0.5 (t − 1)."""
    t = np.arange(0, 3, 0.01)
    moving = t >= 1.0
    f = np.tile([0.0, 0.0, 9.81], (len(t), 1))
    f[moving, 0] = 0.5
    flags = np.where(moving, 0, int(NavFlags.AT_REST))
    z = np.zeros((len(t), 3))
    q = np.tile([1.0, 0, 0, 0], (len(t), 1))
    a, v = motion_before_rules(Track(t, q, z, z, flags, f), int(NavFlags.AT_REST))
    np.testing.assert_allclose(a[moving, 0], 0.5)
    np.testing.assert_allclose(a[:, 2], 0.0, atol=1e-12)
    np.testing.assert_allclose(v[-1, 0], 0.5 * (t[-1] - 1.0), atol=0.5 * 0.01)
    assert motion_before_rules(Track(t, q, z, z, flags), 1) == (None, None)


def test_a_track_needs_two_poses():
    one = np.zeros((1, 3))
    with pytest.raises(ValueError, match="at least 2"):
        Track(np.zeros(1), np.array([[1.0, 0, 0, 0]]), one, one, np.zeros(1), source="x")


def test_plot_writes_the_three_figures_of_a_pose_csv(tmp_path, capsys):
    poses = tmp_path / "poses.csv"
    assert main(["replay", str(DATA / "golden_sensors.csv"), "--config",
                 str(DATA / "golden.toml"), "--out", str(poses)]) == 0  # fmt: skip
    assert main(["plot", str(poses), "--out", str(tmp_path / "fig")]) == 0
    for name in ("attitude", "track", "motion"):
        png = tmp_path / f"fig-{name}.png"
        assert png.read_bytes()[:8] == PNG and png.stat().st_size > 20_000
    # A folder as --out: the input's name in it.
    (tmp_path / "out").mkdir()
    assert main(["plot", str(poses), "--out", str(tmp_path / "out")]) == 0
    assert (tmp_path / "out" / "poses-track.png").exists()


def test_plot_of_a_recording_draws_the_motion_before_the_rules(tmp_path):
    from test_mcap import _record

    from sinsd.cli import _track_from_mcap

    path = tmp_path / "run.mcap"
    got, _ = _record(path)
    track = _track_from_mcap(str(path))
    a, v = motion_before_rules(track, int(NavFlags.AT_REST))
    assert a is not None and v is not None  # the raw force is there: the grey curves
    assert len(track.t_s) == len(got.solutions)
    # At the recording's first rest the force less gravity is the accelerometer's noise.
    assert np.abs(a[:50]).max() < 0.5
    assert main(["plot", str(path)]) == 0  # beside the input
    assert (tmp_path / "run-motion.png").read_bytes()[:8] == PNG


def test_plot_of_bad_input_names_it(tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("t_s,qw\n1,2\n")
    assert main(["plot", str(bad)]) == 2
    assert "bad.csv:1: not a pose CSV header" in capsys.readouterr().err
