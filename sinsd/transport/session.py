"""The Zenoh session, sinsd's keys, and the daemon's publishers, token and queryables.

Keys under a prefix (default ``sinsd/<hostname>``)::

    <prefix>/pose                 pose records (wire.py), every IMU step or decimated
    <prefix>/imu  <prefix>/mag    scaled raw samples with their timestamps
    <prefix>/status               status JSON, once a second; also a queryable (latest)
    <prefix>/@alive               liveliness token while the daemon runs
    <prefix>/@cfg/config          queryable: get the configuration; set overrides
    <prefix>/@cfg/calibration     queryable: get / set the magnetometer calibration
    <prefix>/@cfg/reset           queryable: redo the initial alignment, zero position

The ``@`` chunks are verbatim: ``<prefix>/**`` matches none of them. A wildcard such
as ``sinsd/*/@cfg/*`` does reach them, so the daemon changes nothing unless a query
names the key exactly and carries a payload (:func:`is_exact`). Zenoh runs its
callbacks on its own threads; the daemon's queryables only hand the query over
(``on_query``), and whoever answers must call :func:`reply_json` or
:func:`reply_error`, which always drop the query.

Who reaches the ``@cfg`` queryables is the session's business, not Python's
(:class:`Control`): with ``local`` the daemon also listens on a Unix-domain socket and
Zenoh's access control denies the ``@cfg`` keys on every other link, so the socket
file's owner and mode decide who may reconfigure, recalibrate or reset it.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import re
import socket
import stat
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

import zenoh

from sinsd.conventions import DEFAULT_ENDPOINT

__all__ = [
    "CONTROL_MODES",
    "CONTROL_QUERYABLES",
    "DEFAULT_ENDPOINT",
    "NETWORK_PROTOCOLS",
    "QUERYABLES",
    "RESET_REQUEST",
    "Control",
    "DaemonTransport",
    "Keys",
    "TlsSettings",
    "TransportError",
    "ZenohSettings",
    "control_acl",
    "default_prefix",
    "find_control_socket",
    "get_json",
    "is_exact",
    "open_session",
    "query_text",
    "reply_error",
    "reply_json",
    "runtime_directory",
    "socket_name",
    "unix_endpoint",
    "validate_prefix",
    "zenoh_config",
]

QUERYABLES: Final = ("status", "config", "calibration", "reset")
CONTROL_QUERYABLES: Final = ("config", "calibration", "reset")
"""The queryables under ``<prefix>/@cfg``: they change the daemon."""
CONTROL_MODES: Final = ("local", "off", "open")
RESET_REQUEST: Final = b'{"reset": true}'
"""The payload a reset needs; a get without it is refused."""
NETWORK_PROTOCOLS: Final = ("tcp", "udp", "tls", "quic", "ws", "serial", "unixpipe", "vsock")
"""Every link protocol Zenoh's access control names (1.10), except ``unixsock-stream``."""


class TransportError(RuntimeError):
    """The Zenoh session could not be set up; the message says what to change."""


@dataclass(frozen=True, slots=True)
class TlsSettings:
    """Mutual TLS on ``tls/`` endpoints (Zenoh's ``transport/link/tls``): this session
    presents ``certificate`` when it listens and when it connects, and admits only peers
    whose certificate ``root_ca_certificate`` signed; a connection also checks that the
    listener's certificate names the host it dialled. Paths to PEM files."""

    root_ca_certificate: str
    certificate: str
    private_key: str

    def check(self) -> None:
        """TransportError naming the file that is missing or unreadable."""
        for name in ("root_ca_certificate", "certificate", "private_key"):
            path = getattr(self, name)
            if not path:
                raise TransportError(f"TLS needs {name} (a PEM file)")
            try:
                Path(path).read_bytes()
            except OSError as exc:
                raise TransportError(f"TLS {name} {path}: cannot read: {exc.strerror}") from None

    def zenoh(self) -> dict[str, Any]:
        """The ``transport/link/tls`` table."""
        return {
            "root_ca_certificate": self.root_ca_certificate,
            "listen_certificate": self.certificate,
            "listen_private_key": self.private_key,
            "connect_certificate": self.certificate,
            "connect_private_key": self.private_key,
            "enable_mtls": True,
            "verify_name_on_connect": True,
        }


@dataclass(frozen=True, slots=True)
class ZenohSettings:
    """What sinsd sets in a Zenoh session's configuration (everything else: Zenoh's defaults)."""

    mode: str
    """``peer`` or ``client`` (``router`` is zenohd's job)."""
    listen: tuple[str, ...]
    connect: tuple[str, ...]
    multicast_scouting: bool = False
    """UDP multicast discovery on 224.0.0.224:7446 (off: endpoints are explicit). The
    daemon's values come from ``[zenoh]`` (``sinsd.config.ZenohConfig``)."""
    tls: TlsSettings | None = None
    access_control: Mapping[str, Any] | None = None
    """Zenoh's ``access_control`` table (:func:`control_acl`); None: none."""

    @classmethod
    def for_client(
        cls,
        connect: str | Sequence[str] | None = None,
        *,
        mode: str = "peer",
        tls: TlsSettings | None = None,
    ) -> ZenohSettings:
        """A session that listens nowhere and connects to ``connect`` (default: the
        daemon's); ``mode="client"`` for a Zenoh router's clients."""
        if connect is None:
            endpoints: tuple[str, ...] = (DEFAULT_ENDPOINT,)
        elif isinstance(connect, str):
            endpoints = (connect,)
        else:
            endpoints = tuple(connect)
        return cls(mode=mode, listen=(), connect=endpoints, tls=tls)


def default_prefix(hostname: str | None = None) -> str:
    """``sinsd/<hostname>``, the hostname reduced to characters valid in a key chunk."""
    host = (hostname if hostname is not None else socket.gethostname()).strip()
    host = re.sub(r"[^A-Za-z0-9_.\-]", "_", host) or "localhost"
    return f"sinsd/{host}"


def validate_prefix(prefix: str) -> str:
    """The prefix if it is a valid, canonical key expression without wildcards."""
    if not prefix or prefix.startswith("/") or prefix.endswith("/") or "//" in prefix:
        raise TransportError(
            f"key prefix {prefix!r}: must be non-empty '/'-separated chunks without a leading "
            "or trailing '/'"
        )
    if any(c in prefix for c in "*$?#") or any(
        chunk.startswith("@") for chunk in prefix.split("/")
    ):
        raise TransportError(
            f"key prefix {prefix!r}: no wildcards (*, $), '?', '#' or '@' chunks allowed"
        )
    try:
        zenoh.KeyExpr(prefix)
    except zenoh.ZError as exc:
        raise TransportError(
            f"key prefix {prefix!r} is not a valid key expression: {exc}"
        ) from None
    return prefix


@dataclass(frozen=True, slots=True)
class Keys:
    """Every key sinsd uses under one prefix."""

    prefix: str
    pose: str = field(init=False)
    imu: str = field(init=False)
    mag: str = field(init=False)
    status: str = field(init=False)
    alive: str = field(init=False)
    config: str = field(init=False)
    calibration: str = field(init=False)
    reset: str = field(init=False)

    def __post_init__(self) -> None:
        p = validate_prefix(self.prefix)
        for name in ("pose", "imu", "mag", "status"):
            object.__setattr__(self, name, f"{p}/{name}")
        object.__setattr__(self, "alive", f"{p}/@alive")
        for name in ("config", "calibration", "reset"):
            object.__setattr__(self, name, f"{p}/@cfg/{name}")

    def queryable(self, name: str) -> str:
        """Key of the queryable ``name`` (one of QUERYABLES)."""
        if name not in QUERYABLES:
            raise ValueError(f"no queryable {name!r}; one of {', '.join(QUERYABLES)}")
        return str(getattr(self, name))


def zenoh_config(settings: ZenohSettings) -> zenoh.Config:
    """A ``zenoh.Config`` from the settings (values go in as JSON5 text)."""
    if settings.mode not in ("peer", "client"):
        raise TransportError(f"zenoh mode {settings.mode!r}: sinsd runs as 'peer' or 'client'")
    if settings.mode == "client" and not settings.connect:
        raise TransportError("zenoh mode 'client' needs at least one connect endpoint")
    doc: dict[str, Any] = {
        "mode": settings.mode,
        "scouting": {"multicast": {"enabled": settings.multicast_scouting}},
        "listen": {"endpoints": list(settings.listen)},
        "connect": {"endpoints": list(settings.connect)},
    }
    # No shared-memory transport: a reply over 3 kB to a client on the same host would
    # make Zenoh allocate a 16 MB pool in the daemon, and sinsd's records are small.
    doc["transport"] = {"shared_memory": {"enabled": False}}
    if settings.tls is not None:
        doc["transport"]["link"] = {"tls": settings.tls.zenoh()}
    if settings.access_control is not None:
        doc["access_control"] = dict(settings.access_control)
    try:
        return zenoh.Config.from_json5(json.dumps(doc))
    except zenoh.ZError as exc:
        raise TransportError(f"invalid zenoh settings {doc}: {exc}") from None


def open_session(settings: ZenohSettings) -> zenoh.Session:
    """Open a session; a clear TransportError when an endpoint is unusable.

    A Unix-domain socket it listens on is created with mode 0600 (its directory, if
    missing, 0700), so that only its owner (and root) may connect."""
    conf = zenoh_config(settings)
    sockets = [p for p in map(_unix_path, settings.listen) if p is not None]
    for path in sockets:
        _prepare_socket_directory(path)
    try:
        with _umask(0o077 if sockets else None):
            session = zenoh.open(conf)
    except zenoh.ZError as exc:
        text = str(exc)
        if "unable to acquire lock" in text.lower():
            path = next((p for p in sockets if str(p) in text), sockets[0] if sockets else "")
            raise TransportError(
                f"zenoh: the control socket {path} is in use: another sinsd with this prefix "
                "runs here; stop it, or give this one its own [zenoh] prefix or control_socket"
            ) from None
        if "in use" in text.lower():
            raise TransportError(
                f"zenoh: cannot listen on {', '.join(settings.listen)}: address already in "
                "use (another sinsd, or a zenoh router, is there); set [zenoh] listen to a "
                "free endpoint or stop the other process"
            ) from None
        raise TransportError(
            f"zenoh: cannot open a {settings.mode} session (listen {list(settings.listen)}, "
            f"connect {list(settings.connect)}): {text}"
        ) from None
    for path in sockets:
        with contextlib.suppress(OSError):
            path.chmod(0o600)
    return session


@contextlib.contextmanager
def _umask(mask: int | None) -> Iterator[None]:
    if mask is None:
        yield
        return
    old = os.umask(mask)
    try:
        yield
    finally:
        os.umask(old)


# --- who may change the daemon ----------------------------------------------------------------

_UNIX: Final = "unixsock-stream/"
_SUN_PATH_MAX: Final = 107
"""Bytes of a Unix-domain socket path (``sun_path`` is 108 with its terminating NUL)."""


def _unix_path(endpoint: str) -> Path | None:
    if not endpoint.startswith(_UNIX):
        return None
    return Path(re.split(r"[?#]", endpoint[len(_UNIX) :], maxsplit=1)[0])


def unix_endpoint(path: str | Path) -> str:
    """The Zenoh endpoint of a Unix-domain socket (``unixsock-stream/`` + absolute path)."""
    p = Path(path).absolute()
    if len(os.fsencode(p)) > _SUN_PATH_MAX:
        raise TransportError(
            f"control socket {p}: longer than {_SUN_PATH_MAX} bytes, the limit of a Unix "
            "socket's path; set [zenoh] control_socket to a shorter one"
        )
    return f"{_UNIX}{p}"


def runtime_directory(environ: Mapping[str, str] | None = None) -> Path:
    """Where the control socket lives by default: systemd's ``$RUNTIME_DIRECTORY`` (its
    first entry), else ``$XDG_RUNTIME_DIR/sinsd``, else ``/tmp/sinsd-<uid>``."""
    env = os.environ if environ is None else environ
    if env.get("RUNTIME_DIRECTORY"):
        return Path(env["RUNTIME_DIRECTORY"].split(":")[0])
    if env.get("XDG_RUNTIME_DIR"):
        return Path(env["XDG_RUNTIME_DIR"]) / "sinsd"
    return Path(f"/tmp/sinsd-{os.getuid()}")


def socket_name(prefix: str) -> str:
    """The control socket's file name for a key prefix: ``sinsd/robot7`` → ``sinsd_robot7.sock``."""
    return re.sub(r"[^A-Za-z0-9_.\-]", "_", validate_prefix(prefix)) + ".sock"


def _prepare_socket_directory(path: Path) -> None:
    """The socket's directory exists (created 0700), and no other user may replace the
    socket in it: owned by this user or root, not writable by others unless sticky."""
    parent = path.parent
    try:
        parent.mkdir(mode=0o700, parents=True, exist_ok=True)
        st = parent.stat()
    except OSError as exc:
        raise TransportError(
            f"control socket directory {parent}: cannot create: {exc.strerror}; set [zenoh] "
            "control_socket to a path in a directory this user may write"
        ) from None
    foreign = st.st_uid not in (os.getuid(), 0)
    shared = bool(st.st_mode & 0o022) and not st.st_mode & stat.S_ISVTX
    if foreign or shared:
        mode = f"{st.st_mode & 0o777:o}"
        who = f"owned by uid {st.st_uid}" if foreign else f"writable by others (mode {mode})"
        raise TransportError(
            f"control socket directory {parent}: {who}, so another user could replace the "
            "socket; use a directory of this user's own (mode 0700)"
        )


def control_acl(keys: Keys, *, allow_tls: bool = False) -> dict[str, Any]:
    """Zenoh access control that hides ``<prefix>/@cfg/**`` from every link except a
    Unix-domain socket (and, with ``allow_tls``, a mutually authenticated TLS link): the
    daemon neither announces those queryables there nor accepts queries or sends replies
    on them. Everything else stays allowed."""
    protocols = [p for p in NETWORK_PROTOCOLS if not (allow_tls and p == "tls")]
    rule = "sinsd control is local"
    subject = "network links"
    return {
        "enabled": True,
        "default_permission": "allow",
        "rules": [
            {
                "id": rule,
                "permission": "deny",
                "flows": ["ingress", "egress"],
                "messages": ["query", "declare_queryable", "reply"],
                "key_exprs": [f"{keys.prefix}/@cfg/**"],
            }
        ],
        "subjects": [{"id": subject, "link_protocols": protocols}],
        "policies": [{"rules": [rule], "subjects": [subject]}],
    }


@dataclass(frozen=True, slots=True)
class Control:
    """Who may use the daemon's ``@cfg`` queryables (``[zenoh] control``).

    ``local``: the session also listens on ``socket`` and :func:`control_acl` keeps the
    ``@cfg`` keys off every other link (``tls``: except mutually authenticated TLS);
    ``off``: the ``@cfg`` queryables are not declared; ``open``: anyone the transport
    admits. Status and the data streams are the same in all three.
    """

    mode: str = "open"
    socket: str = ""
    tls: bool = False

    def __post_init__(self) -> None:
        if self.mode not in CONTROL_MODES:
            raise TransportError(
                f"control {self.mode!r}: one of {', '.join(map(repr, CONTROL_MODES))}"
            )
        if self.mode == "local":
            if not self.socket:
                raise TransportError("control 'local' needs a control socket path")
            unix_endpoint(self.socket)  # a path too long fails here, before anything opens

    @property
    def queryables(self) -> tuple[str, ...]:
        return ("status",) if self.mode == "off" else QUERYABLES

    @property
    def listen(self) -> tuple[str, ...]:
        """The endpoints the daemon listens on for it (the socket, for ``local``)."""
        return (unix_endpoint(self.socket),) if self.mode == "local" else ()

    def access_control(self, keys: Keys) -> dict[str, Any] | None:
        return control_acl(keys, allow_tls=self.tls) if self.mode == "local" else None

    def describe(self) -> str:
        if self.mode == "local":
            tls = " and mutually authenticated TLS links" if self.tls else ""
            return f"local (unix socket {self.socket}{tls})"
        if self.mode == "off":
            return "off (no control queryables)"
        return "open (anyone the transport admits)"


def _probe(path: Path) -> str | None:
    """None when a process accepts connections on the socket ``path``, else why not."""
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.settimeout(0.5)
    try:
        s.connect(os.fspath(path))
    except FileNotFoundError:
        return "absent"
    except PermissionError:
        return "permission denied"
    except ConnectionRefusedError:
        return "nobody listens there (a daemon that ended without removing it)"
    except OSError as exc:
        return exc.strerror or errno.errorcode.get(exc.errno or 0, str(exc))
    finally:
        s.close()
    return None


def control_socket_candidates(
    prefix: str, environ: Mapping[str, str] | None = None
) -> tuple[Path, ...]:
    """Where a daemon with ``prefix`` puts its control socket by default, as a client
    here can see it: its runtime directory, systemd's ``/run/sinsd``, ``/tmp/sinsd-<uid>``."""
    name = socket_name(prefix)
    dirs = [runtime_directory(environ), Path("/run/sinsd"), Path(f"/tmp/sinsd-{os.getuid()}")]
    return tuple(dict.fromkeys(d / name for d in dirs))


def find_control_socket(
    prefix: str,
    explicit: str | Path | None = None,
    environ: Mapping[str, str] | None = None,
) -> tuple[Path | None, str]:
    """The control socket a client here may use for the daemon under ``prefix``
    (``explicit``, else the first default that accepts a connection), and a note saying
    what was tried when there is none."""
    paths = (Path(explicit),) if explicit else control_socket_candidates(prefix, environ)
    notes = []
    for path in paths:
        why = _probe(path)
        if why is None:
            return path, ""
        notes.append(f"{path}: {why}")
    return None, "; ".join(notes)


def is_exact(query: zenoh.Query, key: str) -> bool:
    """True when the query names ``key`` itself, not a wildcard that includes it."""
    return str(query.key_expr) == key


# --- queries ----------------------------------------------------------------------------------


def query_text(query: zenoh.Query) -> str | None:
    """The query's payload as text (None without one)."""
    payload = query.payload
    if payload is None:
        return None
    return payload.to_bytes().decode("utf-8", "replace")


def reply_json(query: zenoh.Query, key: str, obj: Any) -> None:
    """Answer ``query`` on ``key`` with ``obj`` as JSON, then drop it."""
    try:
        query.reply(key, json.dumps(obj).encode(), encoding=zenoh.Encoding.APPLICATION_JSON)
    finally:
        query.drop()


def reply_error(query: zenoh.Query, message: str) -> None:
    """Answer ``query`` with an error (JSON ``{"error": message}``), then drop it."""
    try:
        query.reply_err(
            json.dumps({"error": message}).encode(), encoding=zenoh.Encoding.APPLICATION_JSON
        )
    finally:
        query.drop()


def get_json(
    session: zenoh.Session, key: str, payload: bytes | None = None, timeout_s: float = 2.0
) -> list[tuple[bool, Any]]:
    """Query ``key``; every reply as (ok, parsed JSON or text). Blocks until done."""
    out: list[tuple[bool, Any]] = []
    kwargs: dict[str, Any] = {"timeout": timeout_s}
    if payload is not None:
        kwargs["payload"] = payload
    for reply in session.get(key, **kwargs):
        ok = reply.ok is not None
        sample = reply.ok if ok else reply.err
        raw = sample.payload.to_bytes()
        try:
            value: Any = json.loads(raw.decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError):
            value = raw.decode("utf-8", "replace")
        out.append((ok, value))
    return out


# --- the daemon's side ------------------------------------------------------------------------


class DaemonTransport:
    """Publishers for pose/imu/mag/status, the liveliness token and the queryables.

    ``on_query(name, query)`` is called on a Zenoh thread for every query to one of
    ``queryables`` (default all QUERYABLES; ``Control.queryables``); it must hand the
    query over (e.g. ``loop.call_soon_threadsafe``) and return at once. ``close()``
    undeclares everything and closes the session.
    """

    def __init__(
        self,
        session: zenoh.Session,
        keys: Keys,
        on_query: Callable[[str, zenoh.Query], None],
        queryables: Sequence[str] = QUERYABLES,
    ) -> None:
        self.session = session
        self.keys = keys
        self._closed = False
        octet = zenoh.Encoding.APPLICATION_OCTET_STREAM
        drop = zenoh.CongestionControl.DROP

        def publisher(key: str, priority: zenoh.Priority, encoding: zenoh.Encoding) -> Any:
            # DROP: a slow subscriber must never block (and after 5 s close) the daemon.
            return session.declare_publisher(
                key, encoding=encoding, congestion_control=drop, priority=priority, express=True
            )

        self.pose = publisher(keys.pose, zenoh.Priority.REAL_TIME, octet)
        self.imu = publisher(keys.imu, zenoh.Priority.DATA_HIGH, octet)
        self.mag = publisher(keys.mag, zenoh.Priority.DATA_HIGH, octet)
        self.status = publisher(keys.status, zenoh.Priority.DATA, zenoh.Encoding.APPLICATION_JSON)
        self.token = session.liveliness().declare_token(keys.alive)
        self.queryables = []
        for name in queryables:

            def handler(query: zenoh.Query, _name: str = name) -> None:
                on_query(_name, query)

            # indirect=False: run on Zenoh's own thread, which needs no Python thread of
            # ours and so cannot keep the interpreter alive at exit.
            self.queryables.append(
                session.declare_queryable(
                    keys.queryable(name), zenoh.handlers.Callback(handler, indirect=False)
                )
            )

    def close(self) -> None:
        """Undeclare the token, queryables and publishers, then close the session."""
        if self._closed:
            return
        self._closed = True
        try:
            self.token.undeclare()
            for q in self.queryables:
                q.undeclare()
            for pub in (self.pose, self.imu, self.mag, self.status):
                pub.undeclare()
        except zenoh.ZError:
            pass  # the session is closed below either way
        finally:
            self.session.close()
