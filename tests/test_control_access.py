"""Who may change the daemon: ``[zenoh] control``, the control socket, resets, TLS.

The control queryables (``<prefix>/@cfg/config``, ``calibration``, ``reset``) answer
only local processes by default, and Zenoh's access control enforces it: with
``control = "local"`` the daemon also listens on a Unix-domain socket and denies the
``@cfg`` keys on every other link. These tests run the daemon (``sinsd run --sim``) with
each mode and ask it from a TCP client on 127.0.0.1, from its socket, from a session in
another network namespace (over a veth pair made here, root only), and through a Zenoh
router over mutual TLS with throwaway certificates (openssl). Everything stays on this
machine: loopback, a veth pair in 10.200.x.x, Unix sockets.
"""

from __future__ import annotations

import json
import os
import shutil
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh
from daemon_helpers import daemon_cmd, free_port, stop

from sinsd import client, config
from sinsd.cli import main
from sinsd.config import ConfigError
from sinsd.daemon.control import (
    MAGCAL_FILE,
    OVERRIDES_FILE,
    Settings,
    reset_requested,
    zenoh_access,
)
from sinsd.transport import session as ts

ROOT = Path(__file__).resolve().parents[1]
IMU_RATE_HZ = 50.0
RESET_LOG = "reset requested over zenoh"


# --- the pieces, without a daemon ---------------------------------------------------------


def test_the_access_control_hides_only_the_control_keys_from_network_links():
    keys = ts.Keys("robot7/sinsd")
    acl = ts.control_acl(keys)
    assert acl["enabled"] is True and acl["default_permission"] == "allow"
    [rule] = acl["rules"]
    assert rule["permission"] == "deny" and rule["key_exprs"] == ["robot7/sinsd/@cfg/**"]
    assert set(rule["messages"]) == {"query", "declare_queryable", "reply"}
    assert set(rule["flows"]) == {"ingress", "egress"}
    [subject] = acl["subjects"]
    assert "unixsock-stream" not in subject["link_protocols"]
    assert {"tcp", "udp", "tls", "quic", "ws"} <= set(subject["link_protocols"])
    assert "tls" not in ts.control_acl(keys, allow_tls=True)["subjects"][0]["link_protocols"]
    # Zenoh accepts it as it is (an unknown protocol name would be an error here).
    conf = ts.zenoh_config(ts.ZenohSettings("peer", (), (), access_control=acl))
    assert json.loads(conf.get_json("access_control/enabled")) is True


def test_control_modes(tmp_path):
    keys = ts.Keys("sinsd/x")
    sock = str(tmp_path / "x.sock")
    local = ts.Control("local", sock)
    assert local.queryables == ts.QUERYABLES
    assert local.listen == (f"unixsock-stream/{sock}",)
    assert local.access_control(keys) == ts.control_acl(keys)
    off = ts.Control("off")
    assert off.queryables == ("status",) and off.listen == () and off.access_control(keys) is None
    assert ts.Control("open").access_control(keys) is None
    assert ts.Control("open").queryables == ts.QUERYABLES
    with pytest.raises(ts.TransportError, match="one of 'local', 'off', 'open'"):
        ts.Control("everyone")
    with pytest.raises(ts.TransportError, match="longer than 107 bytes"):
        ts.Control("local", "/tmp/" + "x" * 120 + ".sock")


def test_where_the_control_socket_lives():
    assert ts.socket_name("robot7/sinsd") == "robot7_sinsd.sock"
    systemd = {"RUNTIME_DIRECTORY": "/run/sinsd:/run/other", "XDG_RUNTIME_DIR": "/run/user/5"}
    assert ts.runtime_directory(systemd) == Path("/run/sinsd")
    assert ts.runtime_directory({"XDG_RUNTIME_DIR": "/run/user/5"}) == Path("/run/user/5/sinsd")
    assert ts.runtime_directory({}) == Path(f"/tmp/sinsd-{os.getuid()}")
    where = ts.control_socket_candidates("sinsd/h", {"XDG_RUNTIME_DIR": "/run/user/5"})
    assert where[0] == Path("/run/user/5/sinsd/sinsd_h.sock")
    assert Path("/run/sinsd/sinsd_h.sock") in where


def test_zenoh_access_from_the_configuration(tmp_path, caplog):
    keys = ts.Keys("sinsd/cfg")
    env = {"XDG_RUNTIME_DIR": str(tmp_path)}
    settings, control = zenoh_access(config.load(None), keys, env)
    assert control.mode == "local"
    assert control.socket == str(tmp_path / "sinsd" / "sinsd_cfg.sock")
    assert settings.listen == ("tcp/127.0.0.1:7447", f"unixsock-stream/{control.socket}")
    assert settings.access_control == ts.control_acl(keys)
    assert settings.tls is None

    def access(zenoh_table):
        return zenoh_access(config.from_mapping({"zenoh": zenoh_table}, "t.toml"), keys, env)

    settings, control = access({"control": "open"})
    assert settings.listen == ("tcp/127.0.0.1:7447",) and settings.access_control is None
    _, control = access({"control_socket": "ctl/s.sock"})
    assert control.socket == str(Path.cwd() / "ctl" / "s.sock")  # relative to the file
    # A client session cannot listen on the socket: control is off, and the log says so.
    with caplog.at_level("WARNING", logger="sinsd"):
        _, control = access({"mode": "client", "connect": ["tcp/10.0.0.1:7447"]})
    assert control.mode == "off" and "needs mode = 'peer'" in caplog.text
    for table, msg in (
        ({"tls_certificate": "a.pem"}, "t.toml: zenoh.tls_root_ca_certificate: needed with"),
        ({"connect": ["tls/router:7447"]}, "zenoh.tls_certificate: tls/router:7447 needs"),
        ({"control_tls": True}, "zenoh.control_tls: needs tls_root_ca_certificate"),
        (
            {"tls_root_ca_certificate": "/nonexistent/ca.pem", "tls_certificate": "c.pem"}
            | {"tls_private_key": "k.pem"},
            "TLS root_ca_certificate /nonexistent/ca.pem: cannot read",
        ),
        ({"control": "anyone"}, "zenoh.control: 'anyone' is not one of"),
    ):
        with pytest.raises(ConfigError, match=msg):
            access(table)


def test_a_reset_needs_the_explicit_request():
    assert reset_requested('{"reset": true}') and reset_requested(ts.RESET_REQUEST.decode())
    for text in (None, "", "{}", '{"reset": 1}', '{"reset": "yes"}', "[true]", "reset"):
        assert not reset_requested(text), text


def test_the_socket_is_the_owners_alone(tmp_path):
    d = tmp_path / "run" / "sinsd"
    sock = d / "s.sock"
    settings = ts.ZenohSettings("peer", (ts.unix_endpoint(sock),), ())
    session = ts.open_session(settings)
    try:
        assert stat.S_IMODE(d.stat().st_mode) == 0o700
        assert stat.S_ISSOCK(sock.stat().st_mode) and stat.S_IMODE(sock.stat().st_mode) == 0o600
        path, note = ts.find_control_socket("sinsd/x", sock)
        assert path == sock and note == ""
        with pytest.raises(ts.TransportError, match=r"control socket .* is in use"):
            ts.open_session(settings)
    finally:
        session.close()
    path, note = ts.find_control_socket("sinsd/x", sock)
    assert path is None and "absent" in note
    shared = tmp_path / "shared"
    shared.mkdir(mode=0o777)
    shared.chmod(0o777)
    with pytest.raises(ts.TransportError, match="writable by others"):
        ts.open_session(ts.ZenohSettings("peer", (ts.unix_endpoint(shared / "s.sock"),), ()))


def test_a_set_after_config_clear_does_not_bring_cleared_overrides_back(tmp_path):
    cfg = tmp_path / "sinsd.toml"
    cfg.write_text(f'[daemon]\nstate_directory = "{tmp_path / "state"}"\n')
    state = tmp_path / "state"
    state.mkdir()
    (state / OVERRIDES_FILE).write_text("[gating]\nmag_norm_tol_uT = 5.5\n")
    settings = Settings(str(cfg), sim=False, environ={})
    assert settings.overrides == {"gating": {"mag_norm_tol_uT": 5.5}}
    assert main(["config", "clear", "--config", str(cfg), "--yes"]) == 0
    settings.set_config('{"gating": {"recovery_s": 3.0}}')
    assert config.read_toml(state / OVERRIDES_FILE) == {"gating": {"recovery_s": 3.0}}
    assert (
        settings.cfg.navigation.gating.mag_norm_tol_uT
        == config.load(None).navigation.gating.mag_norm_tol_uT
    )


def test_config_show_and_clear(tmp_path, capsys, monkeypatch):
    cfg = tmp_path / "sinsd.toml"
    state = tmp_path / "state"
    cfg.write_text(f'[daemon]\nstate_directory = "{state}"\n')
    args = ["--config", str(cfg)]
    assert main(["config", "show", *args]) == 0
    out = capsys.readouterr().out
    assert f"overrides: none ({state / OVERRIDES_FILE} does not exist)" in out
    assert f"calibration: none ({state / MAGCAL_FILE} does not exist)" in out
    state.mkdir()
    (state / OVERRIDES_FILE).write_text("# set over zenoh\n[gating]\nmag_norm_tol_uT = 5.5\n")
    (state / MAGCAL_FILE).write_text("[magnetometer]\nhard_iron_uT = [1.0, 2.0, 3.0]\n")
    (state / "sim").mkdir()
    (state / "sim" / OVERRIDES_FILE).write_text("[gating]\nrecovery_s = 2.0\n")
    assert main(["config", "show", *args]) == 0
    out = capsys.readouterr().out
    assert f"# overrides: {state / OVERRIDES_FILE}\n# set over zenoh\n[gating]" in out
    assert "mag_norm_tol_uT = 5.5" in out and "hard_iron_uT = [1.0, 2.0, 3.0]" in out
    assert "add --sim to see them" in out
    assert main(["config", "show", "--sim", *args]) == 0
    assert "recovery_s = 2.0" in capsys.readouterr().out
    # Without a terminal to ask, clear wants --yes and removes nothing.
    monkeypatch.setattr(sys, "stdin", open(os.devnull))  # noqa: SIM115
    assert main(["config", "clear", *args]) == 2
    assert "add --yes" in capsys.readouterr().err
    assert (state / OVERRIDES_FILE).exists()
    assert main(["config", "clear", "--yes", *args]) == 0
    err = capsys.readouterr().err
    assert f"removed {state / OVERRIDES_FILE}" in err and "keeps the values" in err
    assert not (state / OVERRIDES_FILE).exists() and (state / MAGCAL_FILE).exists()
    assert main(["config", "clear", "--calibration", "--yes", "--state-directory", str(state)]) == 0
    assert not (state / MAGCAL_FILE).exists()
    assert main(["config", "clear", "--yes", *args]) == 0
    assert "no persisted overrides" in capsys.readouterr().err


# --- daemons, one per mode, started together ----------------------------------------------


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, timeout=10)


@pytest.fixture(scope="module")
def netns():
    """A network namespace joined to this one by a veth pair: (name, host address, address
    inside). None where namespaces cannot be made (the tests that need it skip)."""
    if os.geteuid() != 0 or shutil.which("ip") is None:
        yield None, "network namespaces need root and iproute2's ip"
        return
    n = os.getpid() % 200 + 20
    name, host_if, ns_if = f"sinsdt{os.getpid()}", f"vsd{n}a", f"vsd{n}b"
    host, inside = f"10.200.{n}.1", f"10.200.{n}.2"
    try:
        _ip("netns", "add", name)
    except (subprocess.CalledProcessError, OSError) as exc:
        yield None, f"cannot make a network namespace: {getattr(exc, 'stderr', exc)}"
        return
    try:
        _ip("link", "add", host_if, "type", "veth", "peer", "name", ns_if)
        _ip("link", "set", ns_if, "netns", name)
        _ip("addr", "add", f"{host}/30", "dev", host_if)
        _ip("link", "set", host_if, "up")
        _ip("-n", name, "addr", "add", f"{inside}/30", "dev", ns_if)
        _ip("-n", name, "link", "set", ns_if, "up")
        _ip("-n", name, "link", "set", "lo", "up")
        yield (name, host, inside), ""
    finally:
        subprocess.run(["ip", "netns", "del", name], capture_output=True, timeout=10)
        subprocess.run(["ip", "link", "del", host_if], capture_output=True, timeout=10)


class Daemon:
    """One `sinsd run --sim static` with its own port, prefix, state and runtime dirs."""

    def __init__(self, tmp: Path, control: str, listen: list[str] = (), zenoh_extra: str = ""):
        self.port = free_port()
        self.prefix = f"sinsd/acl{self.port}"
        self.connect = f"tcp/127.0.0.1:{self.port}"
        self.state = tmp / "state" / "sim"
        self.runtime = tmp / "xdg"
        self.log = tmp / "daemon.log"
        self.socket = self.runtime / "sinsd" / ts.socket_name(self.prefix)
        endpoints = json.dumps([self.connect, *listen])
        cfg = tmp / "sinsd.toml"
        cfg.write_text(
            "[navigation]\nalign_max_s = 1.0\n"
            f'[zenoh]\nlisten = {endpoints}\nprefix = "{self.prefix}"\n'
            f'control = "{control}"\n{zenoh_extra}'
            f'[daemon]\nstate_directory = "{tmp / "state"}"\n'
            f"[hardware]\nimu_rate_hz = {IMU_RATE_HZ}\n",
            encoding="utf-8",
        )
        env = {k: v for k, v in os.environ.items() if k != "RUNTIME_DIRECTORY"}
        env |= {"PYTHONUNBUFFERED": "1", "XDG_RUNTIME_DIR": str(self.runtime)}
        self._log = open(self.log, "w")  # noqa: SIM115
        self.proc = subprocess.Popen(
            daemon_cmd(cfg), stdout=subprocess.DEVNULL, stderr=self._log, text=True, env=env
        )

    def wait_up(self, timeout_s: float = 20.0) -> None:
        deadline = time.monotonic() + timeout_s
        while client.query_status(self.prefix, self.connect, timeout_s=0.3) is None:
            assert self.proc.poll() is None, self.text()
            assert time.monotonic() < deadline, f"no status within {timeout_s} s\n{self.text()}"

    def text(self) -> str:
        return self.log.read_text()

    def close(self) -> None:
        stop(self.proc)
        self._log.close()


@pytest.fixture(scope="module")
def daemons(tmp_path_factory, netns):
    ns, _ = netns
    extra = [f"tcp/{ns[1]}:{free_port()}"] if ns else []
    made = {
        "local": Daemon(tmp_path_factory.mktemp("local"), "local", extra),
        "off": Daemon(tmp_path_factory.mktemp("off"), "off"),
        "open": Daemon(tmp_path_factory.mktemp("open"), "open"),
    }
    made["local"].network = extra[0] if extra else None
    try:
        for d in made.values():
            d.wait_up()
        yield made
    finally:
        for d in made.values():
            d.close()


def _session(endpoint: str, mode: str = "peer", tls: ts.TlsSettings | None = None):
    return ts.open_session(ts.ZenohSettings.for_client(endpoint, mode=mode, tls=tls))


def _ask(session, key: str, payload: bytes | None = None, tries: int = 5) -> list:
    """Replies to one get; a fresh session is given a few tries to learn the queryables."""
    for _ in range(tries):
        replies = ts.get_json(session, key, payload, timeout_s=0.5)
        if replies:
            return replies
        time.sleep(0.05)
    return []


def _poses(session, key: str, n: int = 5, timeout_s: float = 5.0) -> int:
    got: list[int] = []
    sub = session.declare_subscriber(key, zenoh.handlers.Callback(lambda s: got.append(1)))
    deadline = time.monotonic() + timeout_s
    while len(got) < n and time.monotonic() < deadline:
        time.sleep(0.02)
    sub.undeclare()
    return len(got)


def _control_keys(prefix: str) -> list[tuple[str, bytes | None]]:
    keys = ts.Keys(prefix)
    return [
        (keys.config, None),
        (keys.calibration, None),
        (keys.reset, ts.RESET_REQUEST),
        (keys.config, b'{"gating": {"mag_norm_tol_uT": 9.0}}'),
        ("sinsd/*/@cfg/*", ts.RESET_REQUEST),
        (f"{prefix}/@cfg/**", None),
    ]


def test_a_tcp_client_on_loopback_is_refused_the_control_keys(daemons):
    d = daemons["local"]
    assert f"control queryables ({d.prefix}/@cfg): local (unix socket {d.socket})" in d.text()
    session = _session(d.connect)
    try:
        assert _poses(session, ts.Keys(d.prefix).pose) >= 5
        [(ok, status)] = _ask(session, ts.Keys(d.prefix).status)
        assert ok and status["prefix"] == d.prefix
        for key, payload in _control_keys(d.prefix):
            assert _ask(session, key, payload, tries=2) == [], key
    finally:
        session.close()
    assert RESET_LOG not in d.text()
    assert not (d.state / OVERRIDES_FILE).exists()


def test_the_socket_is_made_private_and_found_by_the_clients(daemons, monkeypatch):
    d = daemons["local"]
    assert stat.S_IMODE(d.socket.parent.stat().st_mode) == 0o700
    assert stat.S_IMODE(d.socket.stat().st_mode) == 0o600
    monkeypatch.delenv("RUNTIME_DIRECTORY", raising=False)
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(d.runtime))
    assert client.control_endpoint(d.prefix) == (f"unixsock-stream/{d.socket}", "")
    # client.query takes the socket for the control keys although told the TCP endpoint.
    [(ok, doc)] = client.query("config", prefix=d.prefix, connect=d.connect, timeout_s=3.0)
    assert ok and doc["overrides"] == {}
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(d.runtime.parent / "elsewhere"))
    assert client.query("config", prefix=d.prefix, connect=d.connect, timeout_s=0.5) == []


def test_a_unix_socket_client_reaches_them_and_a_wildcard_get_resets_nothing(daemons):
    d = daemons["local"]
    keys = ts.Keys(d.prefix)
    session = _session(ts.unix_endpoint(d.socket))
    try:
        assert _poses(session, keys.pose) >= 5
        [(ok, doc)] = _ask(session, keys.config)
        assert ok and doc["values"]["zenoh"]["control"] == "local"
        # Every @cfg queryable answers a wildcard get; the reset one with an error only.
        replies = _ask(session, "sinsd/*/@cfg/*")
        errors = [v["error"] for ok, v in replies if not ok]
        assert len(replies) == 3 and len(errors) == 1
        assert 'send the payload {"reset": true}' in errors[0]
        # A get on the reset key itself without the request: refused too.
        [(ok, v)] = _ask(session, keys.reset)
        assert not ok and "resets nothing" in v["error"]
        # The request on a wildcard changes nothing either (reset, config, calibration).
        replies = _ask(session, "sinsd/*/@cfg/*", ts.RESET_REQUEST)
        assert len(replies) == 3 and not any(ok for ok, _ in replies)
        replies = _ask(session, f"{d.prefix}/@cfg/*", b'{"gating": {"mag_norm_tol_uT": 9.0}}')
        assert not any(ok for ok, _ in replies)
        time.sleep(0.3)
        assert RESET_LOG not in d.text()
        assert not (d.state / OVERRIDES_FILE).exists()
        # The explicit request on the key: one reset.
        [(ok, v)] = _ask(session, keys.reset, ts.RESET_REQUEST)
        assert ok and v == {"reset": True}
    finally:
        session.close()
    [(ok, v)] = client.query("reset", prefix=d.prefix, control_socket=str(d.socket))
    assert ok and v == {"reset": True}
    deadline = time.monotonic() + 3.0
    while d.text().count(RESET_LOG) < 2 and time.monotonic() < deadline:
        time.sleep(0.05)
    assert d.text().count(RESET_LOG) == 2


_NETNS_CLIENT = """
import json, sys, time, zenoh
from sinsd.transport import session as ts
endpoint, prefix, control = sys.argv[1], sys.argv[2], json.loads(sys.argv[3])
s = ts.open_session(ts.ZenohSettings.for_client(endpoint))
got = []
sub = s.declare_subscriber(prefix + "/pose", zenoh.handlers.Callback(lambda x: got.append(1)))
deadline = time.monotonic() + 5.0
while len(got) < 5 and time.monotonic() < deadline:
    time.sleep(0.02)
status = []
for _ in range(10):
    status = ts.get_json(s, prefix + "/status", timeout_s=0.5)
    if status:
        break
out = {"poses": len(got), "status": [ok for ok, _ in status], "control": {}}
for key, payload in control:
    replies = ts.get_json(s, key, None if payload is None else payload.encode(), timeout_s=0.5)
    out["control"][key + " " + str(payload)] = len(replies)
s.close()
print(json.dumps(out))
"""


def test_a_session_in_another_network_namespace_gets_poses_but_not_the_control_keys(daemons, netns):
    ns, why = netns
    if ns is None:
        pytest.skip(why)
    d = daemons["local"]
    control = [(k, None if p is None else p.decode()) for k, p in _control_keys(d.prefix)]
    resets = d.text().count(RESET_LOG)
    script = [sys.executable, "-c", _NETNS_CLIENT, d.network, d.prefix, json.dumps(control)]
    proc = subprocess.run(
        ["ip", "netns", "exec", ns[0], *script],
        capture_output=True,
        text=True,
        timeout=60,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["poses"] >= 5 and out["status"] == [True]
    assert out["control"] and set(out["control"].values()) == {0}, out["control"]
    time.sleep(0.2)
    assert d.text().count(RESET_LOG) == resets
    assert not (d.state / OVERRIDES_FILE).exists()


def test_off_declares_no_control_queryables(daemons):
    d = daemons["off"]
    assert "off (no control queryables)" in d.text()
    assert not d.socket.exists()
    session = _session(d.connect)
    try:
        [(ok, _)] = _ask(session, ts.Keys(d.prefix).status)
        assert ok
        assert _poses(session, ts.Keys(d.prefix).pose) >= 5
        for key, payload in _control_keys(d.prefix)[:3]:
            assert _ask(session, key, payload, tries=2) == [], key
    finally:
        session.close()


def test_open_answers_anyone_as_before_with_a_warning(daemons):
    d = daemons["open"]
    assert "WARNING: [zenoh] control = 'open': anyone the transport admits" in d.text()
    kw = {"prefix": d.prefix, "connect": d.connect, "timeout_s": 3.0}
    [(ok, doc)] = client.query("config", **kw)
    assert ok and doc["values"]["zenoh"]["control"] == "open"
    [(ok, doc)] = client.query("config", '{"gating": {"mag_norm_tol_uT": 6.5}}', **kw)
    assert ok and doc["overrides"] == {"gating": {"mag_norm_tol_uT": 6.5}}
    assert (d.state / OVERRIDES_FILE).exists()
    [(ok, v)] = client.query("reset", b"", **kw)  # the get without the request
    assert not ok and "resets nothing" in v["error"]
    [(ok, v)] = client.query("reset", **kw)  # sends {"reset": true}
    assert ok and v == {"reset": True}


# --- a fleet: mutual TLS through a router, certificate names in its access control ------------


def _openssl(*args: str, cwd: Path) -> None:
    subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True, timeout=30)


def _pki(d: Path) -> None:
    """A throwaway fleet CA with certificates for the router, a robot, an operator and a
    viewer, and an "operator" certificate from another CA (an intruder's)."""
    ec = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"]
    (d / "ext.cnf").write_text(
        "subjectAltName=DNS:localhost,IP:127.0.0.1\nbasicConstraints=CA:FALSE\n"
        "keyUsage=digitalSignature\nextendedKeyUsage=serverAuth,clientAuth\n"
    )
    for ca in ("fleet-ca", "other-ca"):
        args = ["-keyout", f"{ca}.key", "-out", f"{ca}.pem", "-days", "1", "-subj", f"/CN={ca}"]
        _openssl("req", "-x509", *ec, *args, cwd=d)
    for name, cn, ca in (
        ("router", "router", "fleet-ca"),
        ("robot7", "robot7", "fleet-ca"),
        ("operator", "operator", "fleet-ca"),
        ("viewer", "viewer", "fleet-ca"),
        ("intruder", "operator", "other-ca"),
    ):
        files = ["-keyout", f"{name}.key", "-out", f"{name}.csr", "-subj", f"/CN={cn}"]
        _openssl("req", *ec, *files, cwd=d)
        sign = ["-CA", f"{ca}.pem", "-CAkey", f"{ca}.key", "-CAcreateserial", "-days", "1"]
        out = ["-out", f"{name}.pem", "-extfile", "ext.cnf"]
        _openssl("x509", "-req", "-in", f"{name}.csr", *sign, *out, cwd=d)


def router_acl() -> dict:
    """The router's access control: every fleet certificate may publish, subscribe and
    ask status; the control keys only from "operator" to a robot ("robot7")."""
    data = ["put", "delete", "declare_subscriber", "query", "reply", "declare_queryable"]
    live = ["liveliness_token", "liveliness_query", "declare_liveliness_subscriber"]
    control = ["sinsd/*/@cfg/**"]

    def rule(rid, messages, flows, keys):
        return {
            "id": rid,
            "permission": "allow",
            "messages": messages,
            "flows": flows,
            "key_exprs": keys,
        }

    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": [
            rule("data", [*data, *live], ["ingress", "egress"], ["**", "sinsd/*/@alive"]),
            rule("operator asks", ["query"], ["ingress"], control),
            rule("operator hears", ["declare_queryable", "reply"], ["egress"], control),
            rule("robot serves", ["declare_queryable", "reply"], ["ingress"], control),
            rule("robot is asked", ["query"], ["egress"], control),
        ],
        "subjects": [
            {"id": "fleet"},
            {"id": "operators", "cert_common_names": ["operator"]},
            {"id": "robots", "cert_common_names": ["robot7"]},
        ],
        "policies": [
            {"rules": ["data"], "subjects": ["fleet"]},
            {"rules": ["operator asks", "operator hears"], "subjects": ["operators"]},
            {"rules": ["robot serves", "robot is asked"], "subjects": ["robots"]},
        ],
    }


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    """A Zenoh router on tls/localhost (mutual TLS, the access control above) and two
    robots' daemons connected to it: control_tls on, and off."""
    if shutil.which("openssl") is None:
        pytest.skip("no openssl command to make the throwaway certificates")
    pki = tmp_path_factory.mktemp("pki")
    _pki(pki)

    def tls(name: str, ca: str = "fleet-ca") -> ts.TlsSettings:
        return ts.TlsSettings(*(str(pki / f) for f in (f"{ca}.pem", f"{name}.pem", f"{name}.key")))

    router_ep = f"tls/localhost:{free_port()}"
    doc = {
        "mode": "router",
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "listen": {"endpoints": [router_ep]},
        "transport": {"link": {"tls": tls("router").zenoh()}},
        "access_control": router_acl(),
    }
    router = zenoh.open(zenoh.Config.from_json5(json.dumps(doc)))
    robot = tls("robot7")
    keys = (
        f'connect = ["{router_ep}"]\n'
        f'tls_root_ca_certificate = "{robot.root_ca_certificate}"\n'
        f'tls_certificate = "{robot.certificate}"\ntls_private_key = "{robot.private_key}"\n'
    )
    tls_on = keys + "control_tls = true\n"
    robots = {
        "control_tls": Daemon(tmp_path_factory.mktemp("tls"), "local", [], tls_on),
        "local": Daemon(tmp_path_factory.mktemp("tlslocal"), "local", [], keys),
    }
    try:
        for d in robots.values():
            d.wait_up()
        yield router_ep, tls, robots
    finally:
        for d in robots.values():
            d.close()
        router.close()


def _fleet_client(router_ep, tls, name: str, ca: str = "fleet-ca"):
    try:
        return _session(router_ep, mode="client", tls=tls(name, ca))
    except ts.TransportError:
        return None


def test_fleet_operator_reaches_a_robots_control_keys_over_mutual_tls(fleet):
    router_ep, tls, robots = fleet
    d = robots["control_tls"]
    assert "and mutually authenticated TLS links" in d.text()
    keys = ts.Keys(d.prefix)
    op = _fleet_client(router_ep, tls, "operator")
    assert op is not None
    try:
        assert _poses(op, keys.pose) >= 5
        [(ok, doc)] = _ask(op, keys.config, tries=20)
        assert ok and doc["values"]["zenoh"]["control_tls"] is True
        [(ok, v)] = _ask(op, keys.reset, ts.RESET_REQUEST)
        assert ok and v == {"reset": True}
        # A robot whose daemon keeps control local answers status, not control, over TLS.
        other = ts.Keys(robots["local"].prefix)
        [(ok, _)] = _ask(op, other.status, tries=20)
        assert ok and _ask(op, other.config, tries=2) == []
    finally:
        op.close()


def test_fleet_viewer_gets_poses_not_control_and_a_foreign_certificate_nothing(fleet):
    router_ep, tls, robots = fleet
    keys = ts.Keys(robots["control_tls"].prefix)
    viewer = _fleet_client(router_ep, tls, "viewer")
    assert viewer is not None
    try:
        assert _poses(viewer, keys.pose) >= 5
        [(ok, _)] = _ask(viewer, keys.status, tries=20)
        assert ok
        for key, payload in _control_keys(keys.prefix)[:3]:
            assert _ask(viewer, key, payload, tries=2) == [], key
    finally:
        viewer.close()
    intruder = _fleet_client(router_ep, tls, "intruder", "other-ca")  # CN "operator", wrong CA
    if intruder is not None:
        try:
            assert _poses(intruder, keys.pose, n=1, timeout_s=1.0) == 0
            assert _ask(intruder, keys.config, tries=2) == []
        finally:
            intruder.close()
    assert RESET_LOG not in robots["local"].text()
