"""The daemon as a process: sd_notify and its watchdog, and start-up failures.

Every run has its own free port and state directory and a hard timeout, so a hang is a
test failure, never a stuck suite.
"""

from __future__ import annotations

import itertools
import socket
import time

import pytest
from daemon_helpers import free_port, run_daemon, start_daemon, stop, write_config

WATCHDOG_USEC = 400_000  # pings every 0.2 s
STALL_AFTER_S = 3.0  # after the start: numba's load (~0.7 s) and the alignment first
STALL_S = 1.5


def _notify_socket(tmp_path):
    path = str(tmp_path / "notify.sock")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(path)
    sock.settimeout(0.2)
    return sock, path


def test_ready_then_watchdog_pings_that_a_stalled_loop_stops(tmp_path):
    sock, path = _notify_socket(tmp_path)
    cfg = write_config(
        tmp_path / "sinsd.toml",
        free_port(),
        tmp_path / "state",
        "status_period_s = 0.25\n"
        f"[sim]\nloop_stall_after_s = {STALL_AFTER_S}\nloop_stall_s = {STALL_S}\n",
    )
    env = {"NOTIFY_SOCKET": path, "WATCHDOG_USEC": str(WATCHDOG_USEC)}
    proc = start_daemon(cfg, "static", env, "--duration", "7")
    messages: list[tuple[float, str]] = []
    try:
        deadline = time.monotonic() + 25.0
        while time.monotonic() < deadline and proc.poll() is None:
            try:
                data = sock.recv(4096)
            except TimeoutError:
                continue
            messages.append((time.monotonic(), data.decode()))
        while True:  # what arrived before the exit
            try:
                messages.append((time.monotonic(), sock.recv(4096).decode()))
            except (TimeoutError, BlockingIOError):
                break
        _, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        sock.close()
    assert proc.returncode == 0, err
    lines = [(t, line) for t, m in messages for line in m.split("\n")]
    ready = [t for t, line in lines if line == "READY=1"]
    pings = [t for t, line in lines if line == "WATCHDOG=1"]
    assert len(ready) == 1, messages
    assert any(line.startswith("STATUS=running") for _, line in lines)
    assert lines[-2][1] == "STOPPING=1" or any(line == "STOPPING=1" for _, line in lines)
    gaps = [b - a for a, b in itertools.pairwise(pings)]
    assert len(pings) > 10
    # Regular pings at half the watchdog timeout, except across the stall.
    assert sorted(gaps)[len(gaps) // 2] == pytest.approx(WATCHDOG_USEC / 2e6, abs=0.08)
    long_gaps = [g for g in gaps if g > WATCHDOG_USEC / 1e6]
    assert len(long_gaps) == 1 and long_gaps[0] > STALL_S - 0.1
    # Pings resume after the stall.
    i = gaps.index(long_gaps[0])
    assert len(pings) - (i + 1) >= 3


def _run_expecting_failure(tmp_path, extra: str, *, scenario: str = "static"):
    cfg = write_config(tmp_path / "sinsd.toml", free_port(), tmp_path / "state", extra)
    return run_daemon(cfg, scenario)


@pytest.mark.parametrize(
    ("extra", "needle"),
    [
        ('[hardware]\nimu_rate_hz = "fast"\n', "hardware.imu_rate_hz: expected a number"),
        ("[hardware]\nimu_rate_hz = 4000.0\n", "hardware.imu_rate_hz: must be ≤ 2000, got 4000.0"),
        # Appended to the helper's [daemon] table:
        (
            "publish_rat_hz = 1.0\n",
            "daemon.publish_rat_hz: unknown key; did you mean 'publish_rate_hz'?",
        ),
    ],
)
def test_bad_configuration_is_a_clear_error(tmp_path, extra, needle):
    rc, err, _ = _run_expecting_failure(tmp_path, extra)
    assert rc == 2, err
    assert needle in err
    assert "Traceback" not in err


@pytest.mark.parametrize(
    ("extra", "needle"),
    [
        (
            '[sim]\nimu_dead = "zeros"\n',
            "ADIS16470: PROD_ID read 0x0000, expected 0x4056; MISO reads all zeros",
        ),
        ("[sim]\nimu_prod_id = 16475\n", "PROD_ID read 0x405B, expected 0x4056; this looks "),
        ('[sim]\nmag_dead = "ones"\n', "RM3100: REVID read 0xFF, expected 0x22; MISO reads all"),
        ("[sim]\nmag_revid = 0x21\n", "RM3100: REVID read 0x21, expected 0x22"),
    ],
)
def test_dead_or_wrong_chip_is_a_clear_error_without_hang(tmp_path, extra, needle):
    rc, err, took_s = _run_expecting_failure(tmp_path, extra)
    assert rc == 1, err
    assert needle in err
    assert "Traceback" not in err
    assert took_s < 20.0


def test_second_daemon_on_the_same_port_fails_at_once(tmp_path):
    port = free_port()
    first = start_daemon(write_config(tmp_path / "a.toml", port, tmp_path / "sa"))
    try:
        time.sleep(3.0)
        assert first.poll() is None
        cfg = write_config(tmp_path / "b.toml", port, tmp_path / "sb")
        rc2, err2, _ = run_daemon(cfg)
        assert rc2 == 1
        assert "address already in use" in err2
    finally:
        rc, _, err = stop(first)
    assert rc == 0, err


@pytest.mark.parametrize(
    ("extra", "needle"),
    [
        ("", "RM3100 at 146.1 Hz (polled)"),
        ("[sim]\nmag_drdy_line = true\n", "RM3100 at 146.1 Hz (DRDY pin)"),
        ("[hardware]\nmag_enabled = false\n", "ADIS16470 at 200 Hz, no magnetometer"),
    ],
)
def test_the_magnetometers_mode_is_logged_and_runs_to_its_duration(tmp_path, extra, needle):
    cfg = write_config(tmp_path / "sinsd.toml", free_port(), tmp_path / "state", extra)
    rc, err, took_s = run_daemon(cfg, "static", "--duration", "2")
    assert rc == 0, err
    assert needle in err
    assert "stopped" in err and "Traceback" not in err
    assert took_s < 20.0


def test_a_sampling_process_that_dies_ends_the_daemon_with_its_cause(tmp_path):
    """The reader gone, the daemon exits 1 naming why (systemd then restarts it)."""
    import os
    import signal

    from sinsd.client import query_status

    port = free_port()
    proc = start_daemon(write_config(tmp_path / "sinsd.toml", port, tmp_path / "state"))
    try:
        status = None
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline and proc.poll() is None:
            status = query_status(f"sinsd/test{port}", f"tcp/127.0.0.1:{port}", 2.0)
            if status is not None and "sampler" in status.threads:
                break
            time.sleep(0.5)
        assert status is not None and "sampler" in status.threads, "no status with a sampler"
        os.kill(status.threads["sampler"], signal.SIGKILL)
        _, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 1, err
    assert "the sampling process ended (killed by signal 9)" in err
    assert "Traceback" not in err
