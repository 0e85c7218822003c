"""Running `sinsd run --sim` as a subprocess for the daemon tests."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def write_config(path: Path, port: int, state_dir: Path, extra: str = "") -> Path:
    """A config listening on ``port`` with its own state directory and quick alignment."""
    path.write_text(
        "[navigation]\nalign_max_s = 1.0\n"
        f'[zenoh]\nlisten = ["tcp/127.0.0.1:{port}"]\nprefix = "sinsd/test{port}"\n'
        f'[daemon]\nstate_directory = "{state_dir}"\n' + extra,
        encoding="utf-8",
    )
    return path


def daemon_cmd(config: Path, scenario: str = "static", *extra: str) -> list[str]:
    """``sinsd run --sim SCENARIO --config CONFIG`` (the package's CLI, this interpreter)."""
    cmd = [sys.executable, "-m", "sinsd", "run", "--sim", scenario, "--config", str(config)]
    return [*cmd, *extra]


def _env(env: dict[str, str] | None) -> dict[str, str]:
    return {**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})}


def start_daemon(
    config: Path, scenario: str = "static", env: dict[str, str] | None = None, *extra: str
) -> subprocess.Popen[str]:
    """The daemon in the background; stop it with :func:`stop`."""
    return subprocess.Popen(
        daemon_cmd(config, scenario, *extra),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=_env(env),
    )


def run_daemon(
    config: Path, scenario: str = "static", *extra: str, timeout_s: float = 30.0
) -> tuple[int, str, float]:
    """The daemon to its end (a start-up failure, or ``--duration``): (exit status, stderr,
    seconds it took). A hang past ``timeout_s`` fails the test (subprocess.TimeoutExpired)."""
    t0 = time.monotonic()
    proc = subprocess.run(
        daemon_cmd(config, scenario, *extra),
        capture_output=True,
        text=True,
        timeout=timeout_s,
        env=_env(None),
    )
    return proc.returncode, proc.stderr, time.monotonic() - t0


def stop(proc: subprocess.Popen[str], timeout_s: float = 5.0) -> tuple[int, float, str]:
    """SIGTERM; (exit status, seconds it took, stderr). Kills it if it overstays."""
    t0 = time.monotonic()
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    try:
        _, err = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        _, err = proc.communicate()
        return -9, time.monotonic() - t0, err
    return proc.returncode, time.monotonic() - t0, err
