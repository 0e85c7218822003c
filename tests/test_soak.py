"""The soak of ``tools/soak.py``, short: ``--quick`` (about 20 s of ``sinsd run --sim``
under every kind of injected fault, every invariant checked). Marked ``soak``:
``pytest -m soak`` runs it alone, ``pytest -m "not soak"`` leaves it out. A longer soak
is ``python tools/soak.py`` (600 s) or ``--duration S``.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.soak

TOOL = Path(__file__).resolve().parents[1] / "tools" / "soak.py"


@pytest.fixture(scope="module")
def zenoh_here() -> None:
    """Skip, saying why, where no Zenoh session can be opened (no loopback TCP, a
    sandbox, no zenoh)."""
    try:
        from sinsd.transport.session import ZenohSettings, open_session

        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        open_session(ZenohSettings("peer", (f"tcp/127.0.0.1:{port}",), ())).close()
    except Exception as exc:
        pytest.skip(f"zenoh cannot open a session here: {exc}")


def test_quick_soak_keeps_every_invariant(zenoh_here: None, tmp_path: Path) -> None:
    out = tmp_path / "soak.json"
    proc = subprocess.run(
        [sys.executable, str(TOOL), "--quick", "--seed", "1", "--json", str(out)],
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert out.exists(), proc.stdout + proc.stderr
    summary = json.loads(out.read_text(encoding="utf-8"))
    log = "\n".join(summary["log"][-40:])
    assert proc.returncode == 0, f"{proc.stdout}\n--- the daemon's log, last lines:\n{log}"
    assert summary["violations"] == []
    # It did inject, the daemon's counters were held against it, and it kept publishing.
    injected = summary["injected"]
    assert injected["checksum"] > 0 and injected["imu_dead"] == 2 and injected["mag_dead"] == 1
    assert injected["mag_disturbance"] == 1 and injected["time_jump"] == 2
    assert summary["counter_pairs"] > 0
    assert summary["poses"]["seconds_checked"] >= 5
    assert summary["exit_status"] == 0
