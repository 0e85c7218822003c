"""`sinsd calibrate --live` against `sinsd run --sim tumble` started uncalibrated: the
daemon, in this process, tumbles with its simulated magnetometer's hard and soft iron;
the live calibration collects its field stream, fits, sends; the daemon takes the
calibration without losing its alignment, and its heading against the simulated truth
improves."""

from __future__ import annotations

import asyncio
import threading
import time

import numpy as np
import pytest
from daemon_helpers import free_port
from scipy.spatial.transform import Rotation

from sinsd import livecal
from sinsd.cli import main
from sinsd.daemon import Daemon
from sinsd.nav import magcal
from sinsd.pipeline import Fanout
from sinsd.samples import NavFlags
from sinsd.transport.sdnotify import SdNotifier

COLLECT_S = 52.0
"""The tumble's 10 s rest and 40 s of turning: the half of the sphere a fit needs."""
AFTER_S = 14.0


class Keep:
    """What the daemon's pipeline handed on: poses (t, q, flags) and raw field samples."""

    def __init__(self) -> None:
        self.poses: list[tuple[int, np.ndarray, int]] = []
        self.fields: list[tuple[int, tuple[float, float, float]]] = []

    def imu(self, s): ...

    def mag(self, s):
        self.fields.append((s.t_ns, s.mag_s_uT))

    def solution(self, sol, s):
        self.poses.append((sol.t_ns, sol.q_nb.copy(), int(sol.flags)))


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("live")
    port = free_port()
    cfg = tmp / "sinsd.toml"
    cfg.write_text(
        f'[zenoh]\nlisten = ["tcp/127.0.0.1:{port}"]\nprefix = "sinsd/live{port}"\n'
        f'[daemon]\nstate_directory = "{tmp / "state"}"\n'
        # inline: the test reads the simulated world's truth in this process
        'sampler = "inline"\n'
        "[sim]\nideal_calibration = false\n",
        encoding="utf-8",
    )
    d = Daemon(str(cfg), SdNotifier({}), sim=True, scenario="tumble")
    d.start()
    keep = Keep()
    assert d.pipeline is not None
    d.pipeline.sink = Fanout(d.pipeline.sink, keep)
    world = d.sensors.factory.world
    result: dict = {}
    nav = d.pipeline.nav
    set_calibration = nav.set_calibration

    def taken(hard, soft) -> None:  # when the navigator takes it: the pose time then
        result["t_ns"] = keep.poses[-1][0] if keep.poses else None
        set_calibration(hard, soft)

    nav.set_calibration = taken

    def calibrate() -> None:
        argv = ["calibrate", "--live", "--duration", str(COLLECT_S), "--yes", "--config",
                str(cfg), "--out", str(tmp / "cal.toml")]  # fmt: skip
        try:
            result["exit"] = main(argv)
            # The collection starts at the first field sample, whenever Zenoh connects.
            time.sleep(AFTER_S)
        finally:
            result["stop_requested"] = time.monotonic()
            d.request_stop()

    t = threading.Thread(target=calibrate)
    t.start()
    code = asyncio.run(d.main(COLLECT_S + AFTER_S + 60.0))  # (a bound: stopped above)
    result["stopped"] = time.monotonic()
    t.join(30)
    truth = world.truth_at(np.array([p[0] for p in keep.poses]))
    return keep, truth, result, code, d


def test_the_live_calibration_is_sent_and_taken(live):
    _, _, result, code, d = live
    assert code == 0
    assert result["exit"] == 0
    assert d.settings.calibration_source.startswith("set over zenoh")
    assert result["stopped"] - result["stop_requested"] < 10.0  # request_stop, not the bound


def test_the_daemons_calibrated_field_magnitude_spread_is_below_one_percent(live):
    keep, _, result, _, d = live
    p = d.settings.cfg.navigation
    cal = magcal.MagCalibration(
        hard_iron_uT=p.mag_hard_iron_uT, soft_iron=p.mag_soft_iron, radius_uT=1.0,
        rms_residual_uT=0.0, rms_residual_pct=0.0, coverage=float("nan"), condition=1.0,
        samples=1,
    )  # fmt: skip
    after = np.array([m for t, m in keep.fields if t > result["t_ns"]])
    assert len(after) > 0.8 * AFTER_S * 100
    raw_spread = magcal.magnitude_spread(after).std_pct
    cal_spread = magcal.magnitude_spread(cal.apply(after)).std_pct
    assert raw_spread > 3.0  # the simulated hard and soft iron show in the raw field
    assert cal_spread < 1.0


def _heading_err_deg(q_est: np.ndarray, q_true: np.ndarray) -> np.ndarray:
    e = (
        Rotation.from_quat(q_est, scalar_first=True)
        * Rotation.from_quat(q_true, scalar_first=True).inv()
    )
    return np.degrees(np.abs(e.as_rotvec()[:, 2]))


def test_heading_against_the_simulated_truth_improves_without_a_new_alignment(live):
    keep, truth, result, _, d = live
    t = np.array([p[0] for p in keep.poses])
    q = np.array([p[1] for p in keep.poses])
    flags = np.array([p[2] for p in keep.poses])
    aligned = (flags & NavFlags.ALIGNED) > 0
    t_cal = result["t_ns"]
    first = int(np.argmax(aligned))
    assert aligned[first:].all()  # the calibration did not restart the alignment
    err = _heading_err_deg(q, truth.q_nb)
    before = err[(t < t_cal) & aligned][-2000:]  # the last 10 s before it
    after = err[t > t_cal + 6e9]
    assert len(before) > 1000 and len(after) > 1000
    c = d.pipeline.nav.ins.counters
    why = f"calibration taken {(t_cal - t[0]) * 1e-9:.1f} s in; {c}"
    assert np.median(after) < 0.2 * np.median(before), why


def test_sphere_map_marks_seen_and_missing_directions():
    up = np.array([[0.0, 0.0, 1.0]])
    rows = livecal.sphere_map(up)
    assert len(rows) == livecal.MAP_ROWS
    assert rows[0].endswith("#" + "·" * (livecal.MAP_COLS - 1))
    assert all("#" not in r.split("  ")[1] for r in rows[1:])
    ring = np.array([[np.cos(a), np.sin(a), 0.0] for a in np.linspace(0, 2 * np.pi, 200)])
    rows = livecal.sphere_map(ring)
    assert rows[3].split("  ")[1] == "#" * livecal.MAP_COLS  # just below the equator


class FakeSubscription:
    """A daemon's field stream, from a list of samples (µT)."""

    def __init__(self, samples) -> None:
        self._it = iter(samples)

    def get(self, timeout=None):
        m = next(self._it, None)
        return None if m is None else type("M", (), {"mag_s_uT": tuple(m)})()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return None


def _cap(n: int = 800) -> np.ndarray:
    """A 45 µT field seen only from directions with z > 0.3 (35 % of the sphere)."""
    rng = np.random.default_rng(0)
    d = rng.normal(size=(4 * n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    d = d[d[:, 2] > 0.3][:n]
    return 45.0 * d + np.array([5.0, -3.0, 2.0]) + 0.05 * rng.normal(size=d.shape)


def test_a_fit_outside_the_quality_bounds_is_refused_and_not_sent(monkeypatch, capsys):
    from sinsd import client

    sent = []
    stream = []
    monkeypatch.setattr(client, "subscribe_mag", lambda *a, **k: FakeSubscription(stream.pop()))
    monkeypatch.setattr(client, "query", lambda *a, **k: sent.append(a) or [(True, {})])
    # Turned about one axis only: nothing can be fitted, and nothing can be forced.
    ring = [(30 * np.cos(a) + 5, 30 * np.sin(a), -20.0) for a in np.linspace(0, 12, 600)]
    stream.append(ring)
    assert main(["calibrate", "--live", "--duration", "0.5", "--yes", "--force"]) == 2
    err = capsys.readouterr().err
    assert "calibration refused" in err and "nothing was fitted" in err
    # A third of the sphere: a fit, refused for its coverage unless forced.
    stream.append(_cap())
    assert main(["calibrate", "--live", "--duration", "0.5", "--yes"]) == 2
    err = capsys.readouterr().err
    assert "calibration refused" in err and "of directions" in err and "--force" in err
    assert sent == []
    stream.append(_cap())
    assert main(["calibrate", "--live", "--duration", "0.5", "--yes", "--force"]) == 0
    assert "warning: --force" in capsys.readouterr().err
    assert len(sent) == 1 and sent[0][0] == "calibration"


def test_live_options_need_live(capsys):
    assert main(["calibrate", "x.csv", "--out", "c.toml", "--yes"]) == 2
    assert "--yes goes with --live" in capsys.readouterr().err
    assert main(["calibrate"]) == 2
    assert "or --live" in capsys.readouterr().err
