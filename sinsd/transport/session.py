"""The Zenoh session, sinsd's keys, and the daemon's publishers, token and queryables.

Keys under a prefix (default ``sinsd/<hostname>``)::

    <prefix>/pose                 pose records (wire.py), every IMU step or decimated
    <prefix>/imu  <prefix>/mag    scaled raw samples with their timestamps
    <prefix>/status               status JSON, once a second; also a queryable (latest)
    <prefix>/@alive               liveliness token while the daemon runs
    <prefix>/@cfg/config          queryable: get the configuration; set overrides
    <prefix>/@cfg/calibration     queryable: get / set the magnetometer calibration
    <prefix>/@cfg/reset           queryable: redo the initial alignment, zero position

The ``@`` chunks are verbatim: ``<prefix>/**`` matches none of them, so a wildcard
query can never reset the navigator. Zenoh runs its callbacks on its own threads;
the daemon's queryables only hand the query over (``on_query``), and whoever answers
must call :func:`reply_json` or :func:`reply_error`, which always drop the query.
"""

from __future__ import annotations

import json
import re
import socket
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Final

import zenoh

from sinsd.conventions import DEFAULT_ENDPOINT

__all__ = [
    "DEFAULT_ENDPOINT",
    "QUERYABLES",
    "DaemonTransport",
    "Keys",
    "TransportError",
    "ZenohSettings",
    "default_prefix",
    "get_json",
    "open_session",
    "query_text",
    "reply_error",
    "reply_json",
    "validate_prefix",
    "zenoh_config",
]

QUERYABLES: Final = ("status", "config", "calibration", "reset")


class TransportError(RuntimeError):
    """The Zenoh session could not be set up; the message says what to change."""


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

    @classmethod
    def for_client(cls, connect: str | Sequence[str] | None = None) -> ZenohSettings:
        """A peer that listens nowhere and connects to ``connect`` (default: the daemon's)."""
        if connect is None:
            endpoints: tuple[str, ...] = (DEFAULT_ENDPOINT,)
        elif isinstance(connect, str):
            endpoints = (connect,)
        else:
            endpoints = tuple(connect)
        return cls(mode="peer", listen=(), connect=endpoints)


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
    doc = {
        "mode": settings.mode,
        "scouting": {"multicast": {"enabled": settings.multicast_scouting}},
        "listen": {"endpoints": list(settings.listen)},
        "connect": {"endpoints": list(settings.connect)},
    }
    try:
        return zenoh.Config.from_json5(json.dumps(doc))
    except zenoh.ZError as exc:
        raise TransportError(f"invalid zenoh settings {doc}: {exc}") from None


def open_session(settings: ZenohSettings) -> zenoh.Session:
    """Open a session; a clear TransportError when an endpoint is unusable."""
    conf = zenoh_config(settings)
    try:
        return zenoh.open(conf)
    except zenoh.ZError as exc:
        text = str(exc)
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

    ``on_query(name, query)`` is called on a Zenoh thread for every query to one of the
    QUERYABLES; it must hand the query over (e.g. ``loop.call_soon_threadsafe``) and
    return at once. ``close()`` undeclares everything and closes the session.
    """

    def __init__(
        self,
        session: zenoh.Session,
        keys: Keys,
        on_query: Callable[[str, zenoh.Query], None],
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
        for name in QUERYABLES:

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
