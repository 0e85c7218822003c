"""A Zenoh peer that disappears and returns: the daemon neither stops nor stalls, and the
peer gets poses again when it is back."""

from __future__ import annotations

import threading
import time

from daemon_helpers import free_port, start_daemon, stop, write_config

from sinsd.transport.session import Keys, ZenohSettings, open_session


def _poses_within(session, key: str, timeout_s: float) -> int:
    got = threading.Event()
    count = [0]

    def on_sample(_sample) -> None:
        count[0] += 1
        if count[0] >= 5:
            got.set()

    sub = session.declare_subscriber(key, on_sample)
    try:
        got.wait(timeout_s)
    finally:
        sub.undeclare()
    return count[0]


def test_a_peer_the_daemon_connects_to_may_vanish_and_return(tmp_path):
    port, peer_port = free_port(), free_port()
    cfg = write_config(tmp_path / "s.toml", port, tmp_path / "state")
    text = cfg.read_text(encoding="utf-8").replace(
        "[zenoh]\n", f'[zenoh]\nconnect = ["tcp/127.0.0.1:{peer_port}"]\n', 1
    )
    cfg.write_text(text, encoding="utf-8")
    # Nothing listens on peer_port yet: the daemon must start anyway and keep trying.
    proc = start_daemon(cfg)
    key = Keys(f"sinsd/test{port}").pose
    settings = ZenohSettings("peer", (f"tcp/127.0.0.1:{peer_port}",), ())
    try:
        time.sleep(3.0)
        assert proc.poll() is None
        for _ in range(2):  # appears, vanishes, appears again
            session = open_session(settings)
            try:
                assert _poses_within(session, key, 15.0) >= 5
            finally:
                session.close()
            time.sleep(2.0)
            assert proc.poll() is None, "the daemon stopped when its peer vanished"
    finally:
        rc, _, err = stop(proc)
    assert rc == 0, err
