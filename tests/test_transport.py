"""sd_notify, keys and Zenoh settings, and the client library against a live session."""

from __future__ import annotations

import json
import os
import socket
import threading
import time

import pytest
import zenoh
from daemon_helpers import free_port

from sinsd import client, conventions
from sinsd.cli import main
from sinsd.config import ZenohConfig
from sinsd.samples import NavSolution
from sinsd.transport import session as ts
from sinsd.transport import wire
from sinsd.transport.sdnotify import SdNotifier

# --- sd_notify --------------------------------------------------------------------------------


def _receiver(address: str) -> socket.socket:
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(address)
    sock.settimeout(1.0)
    return sock


def test_sd_notify_to_a_path_socket(tmp_path):
    path = str(tmp_path / "notify")
    rx = _receiver(path)
    n = SdNotifier({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "2000000"})
    try:
        assert n.enabled and n.watchdog_period_s == 1.0
        assert n.ready("aligned\nnow")
        assert rx.recv(100) == b"READY=1\nSTATUS=aligned now"
        assert n.watchdog()
        assert rx.recv(100) == b"WATCHDOG=1"
        n.stopping()
        assert rx.recv(100) == b"STOPPING=1"
        rx.close()
        assert not n.watchdog()  # the receiver is gone: reported, not raised
    finally:
        n.close()


def test_sd_notify_to_an_abstract_socket():
    name = f"sinsd-test-{os.getpid()}-{time.monotonic_ns()}"
    rx = _receiver("\0" + name)
    n = SdNotifier({"NOTIFY_SOCKET": "@" + name})
    try:
        assert n.status("x" * 1000)
        data = rx.recv(2000)
        assert data.startswith(b"STATUS=x") and len(data) == len("STATUS=") + 512
        assert n.watchdog_period_s is None
    finally:
        n.close()
        rx.close()


def test_sd_notify_is_off_without_a_socket_or_for_another_pid():
    n = SdNotifier({})
    assert not n.enabled and not n.ready() and n.watchdog_period_s is None
    other = SdNotifier({"WATCHDOG_USEC": "1000000", "WATCHDOG_PID": str(os.getpid() + 1)})
    assert other.watchdog_period_s is None
    assert not SdNotifier({"NOTIFY_SOCKET": "vsock:1:2"}).enabled


# --- keys and settings ------------------------------------------------------------------------


def test_keys_and_prefixes():
    k = ts.Keys("robot7/sinsd")
    assert (k.pose, k.imu, k.mag, k.status) == (
        "robot7/sinsd/pose",
        "robot7/sinsd/imu",
        "robot7/sinsd/mag",
        "robot7/sinsd/status",
    )
    assert k.alive == "robot7/sinsd/@alive"
    assert k.queryable("reset") == "robot7/sinsd/@cfg/reset"
    assert k.queryable("status") == k.status
    # A wildcard query under the prefix can never reach the verbatim @cfg queryables.
    assert not zenoh.KeyExpr("robot7/sinsd/**").intersects(zenoh.KeyExpr(k.reset))
    assert ts.default_prefix("my host#1") == "sinsd/my_host_1"
    for bad in ("", "/a", "a/", "a//b", "a/*", "a/@x", "a?b"):
        with pytest.raises(ts.TransportError, match="key prefix"):
            ts.Keys(bad)


def test_zenoh_settings():
    # The daemon's defaults are declared once, in [zenoh] (config.ZenohConfig).
    with pytest.raises(TypeError):
        ts.ZenohSettings()  # type: ignore[call-arg]
    z = ZenohConfig()
    conf = ts.zenoh_config(ts.ZenohSettings(z.mode, z.listen, z.connect, z.multicast_scouting))
    assert json.loads(conf.get_json("mode")) == "peer"
    assert json.loads(conf.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7447"]
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    assert ts.DEFAULT_ENDPOINT == client.DEFAULT_ENDPOINT == conventions.DEFAULT_ENDPOINT
    assert z.listen == (conventions.DEFAULT_ENDPOINT,)
    c = ts.ZenohSettings.for_client()
    assert c.mode == "peer" and c.listen == () and c.connect == (ts.DEFAULT_ENDPOINT,)
    with pytest.raises(ts.TransportError, match="needs at least one connect"):
        ts.zenoh_config(ts.ZenohSettings(mode="client", listen=(), connect=()))
    with pytest.raises(ts.TransportError, match="'router'"):
        ts.zenoh_config(ts.ZenohSettings(mode="router", listen=z.listen, connect=()))


# --- the client against a DaemonTransport in this process -------------------------------------


@pytest.fixture
def served():
    """A DaemonTransport on a free port whose queries a thread answers like the daemon."""
    port = free_port()
    keys = ts.Keys(f"sinsd/unit{port}")
    session = ts.open_session(ts.ZenohSettings("peer", (f"tcp/127.0.0.1:{port}",), ()))
    pending: list[tuple[str, zenoh.Query]] = []
    cond = threading.Condition()

    def on_query(name, query):
        with cond:
            pending.append((name, query))
            cond.notify()

    tp = ts.DaemonTransport(session, keys, on_query)
    stop = threading.Event()

    def serve():
        while not stop.is_set():
            with cond:
                if not pending:
                    cond.wait(0.05)
                    continue
                name, q = pending.pop(0)
            if name == "reset":
                ts.reply_error(q, "refused")
            elif name == "status":
                ts.reply_json(q, keys.status, STATUS.to_dict())
            else:
                ts.reply_json(q, keys.queryable(name), {"name": name, "payload": ts.query_text(q)})

    th = threading.Thread(target=serve, daemon=True)
    th.start()
    try:
        yield keys, tp, f"tcp/127.0.0.1:{port}"
    finally:
        stop.set()
        th.join(2.0)
        tp.close()


STATUS = client.Status(t_ns=123, state="running", aligned=True, prefix="sinsd/unit")
"""What the fixture's status queryable answers."""


def _wait_matching(pub, timeout_s=3.0):
    deadline = time.monotonic() + timeout_s
    while not pub.matching_status.matching:
        assert time.monotonic() < deadline, "subscriber never matched"
        time.sleep(0.01)


def test_subscription_decodes_counts_gaps_and_closes(served):
    keys, tp, endpoint = served
    enc = wire.PoseEncoder("enu")
    sol = NavSolution()
    with client.subscribe_poses(keys.prefix, endpoint) as poses:
        _wait_matching(tp.pose)
        for k in range(10):
            sol.t_ns = 1000 + k
            buf = enc.pack(sol, 0)
            if k != 4:  # seq 4 never sent
                tp.pose.put(buf)
        tp.pose.put(b"junk")
        got = [poses.get(timeout=2.0) for _ in range(9)]
        assert [p.seq for p in got] == [0, 1, 2, 3, 5, 6, 7, 8, 9]
        assert [p.t_ns for p in got][:2] == [1000, 1001]
        deadline = time.monotonic() + 2.0
        while poses.malformed == 0 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert (poses.gaps, poses.malformed, poses.received) == (1, 1, 9)
        assert poses.get(timeout=0.05) is None
    assert poses.closed
    assert list(poses) == []  # a closed subscription iterates to its end


def test_subscription_drops_the_oldest_when_full(served):
    keys, tp, endpoint = served
    enc = wire.ImuEncoder()
    with client.subscribe_imu(keys.prefix, endpoint, capacity=3) as sub:
        _wait_matching(tp.imu)
        for k in range(6):
            tp.imu.put(enc.pack(k + 1, 0, (0, 0, 0), (0, 0, 0), 0.0, 0))
        deadline = time.monotonic() + 2.0
        while sub.received < 6 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert sub.dropped == 3
        assert [sub.get(0.1).seq for _ in range(3)] == [3, 4, 5]


def test_queries_reach_the_queryables(served):
    keys, _, endpoint = served
    [(ok, v)] = client.query("config", '{"a": 1}', prefix=keys.prefix, connect=endpoint)
    assert ok and v == {"name": "config", "payload": '{"a": 1}'}
    [(ok, v)] = client.query("reset", prefix=keys.prefix, connect=endpoint)
    assert not ok and v == {"error": "refused"}
    status = client.query_status(keys.prefix, endpoint)
    assert isinstance(status, client.Status) and status == STATUS


def test_status_without_a_daemon_fails_fast_with_a_message(capsys):
    port = free_port()
    t0 = time.monotonic()
    rc = main(["status", "--connect", f"tcp/127.0.0.1:{port}", "--timeout", "0.5"])
    assert rc == 1
    assert time.monotonic() - t0 < 5.0
    err = capsys.readouterr().err
    assert "no daemon answered on sinsd/" in err and f"tcp/127.0.0.1:{port}" in err


@pytest.mark.parametrize(
    "body",
    [
        # Never closed: the atexit hook closes it.
        "s = client.Subscription('sinsd/x/pose', client.decode_pose, ENDPOINT)\n",
        # An exception escapes the with block.
        "with client.subscribe_poses('sinsd/x', ENDPOINT) as p:\n    raise SystemExit(3)\n",
    ],
)
def test_a_client_never_keeps_the_interpreter_alive(body):
    import subprocess
    import sys

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    code = f"from sinsd import client\nENDPOINT = {endpoint!r}\n{body}"
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, timeout=20)
    assert proc.returncode in (0, 3), proc.stderr
    assert time.monotonic() - t0 < 10.0
