"""What other processes on the robot use: payload decoders and subscriptions to a daemon.

::

    from sinsd.client import subscribe_poses

    with subscribe_poses() as poses:          # sinsd/<hostname> via tcp/127.0.0.1:7447
        for pose in poses:
            print(pose.seq, pose.t_ns, pose.q_nb, pose.p_n_m, pose.v_n_m_s, pose.flags)

A subscription decodes each record on Zenoh's network thread and hands it over
through a bounded, locked queue (the oldest is dropped when the consumer falls
behind, and counted); iteration blocks in the consumer's thread and ends when the
subscription is closed. No Python thread is created, and the session is closed when
the ``with`` block ends (or at interpreter exit, for a subscription never closed), so
a client never keeps the interpreter from exiting.

:func:`query` asks the control queryables (config, calibration, reset) over the
daemon's Unix-domain control socket when this process may open it: with the default
``[zenoh] control = "local"`` they answer nowhere else.
"""

from __future__ import annotations

import atexit
import collections
import contextlib
import threading
import time
import weakref
from collections.abc import Callable, Iterator, Sequence
from typing import Any, Generic, TypeVar

import zenoh

from sinsd.transport.session import (
    CONTROL_QUERYABLES,
    DEFAULT_ENDPOINT,
    RESET_REQUEST,
    Keys,
    ZenohSettings,
    default_prefix,
    find_control_socket,
    get_json,
    open_session,
    unix_endpoint,
)
from sinsd.transport.status import Status
from sinsd.transport.wire import (
    ImuMessage,
    MagMessage,
    PoseMessage,
    WireError,
    decode_imu,
    decode_mag,
    decode_pose,
    decode_status,
)

__all__ = [
    "DEFAULT_ENDPOINT",
    "ImuMessage",
    "MagMessage",
    "PoseMessage",
    "Status",
    "Subscription",
    "WireError",
    "control_endpoint",
    "decode_imu",
    "decode_mag",
    "decode_pose",
    "decode_status",
    "query",
    "query_status",
    "subscribe_imu",
    "subscribe_mag",
    "subscribe_poses",
]

T = TypeVar("T")

_OPEN_SESSIONS: weakref.WeakSet[Any] = weakref.WeakSet()


@atexit.register
def _close_leftover_sessions() -> None:
    for sub in list(_OPEN_SESSIONS):
        sub.close()


class Subscription(Generic[T]):
    """Decoded records of one key, in arrival order; an iterator until ``close()``.

    ``received`` counts decoded records, ``dropped`` those pushed out of the full
    queue, ``malformed`` payloads the decoder refused, and ``gaps`` the records missing
    between consecutive sequence numbers (lost anywhere on the way).
    """

    def __init__(
        self,
        key: str,
        decode: Callable[[bytes], T],
        connect: str | Sequence[str] | None = None,
        capacity: int = 4096,
    ) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        self.key = key
        self.received = 0
        self.dropped = 0
        self.malformed = 0
        self.gaps = 0
        self._decode = decode
        self._queue: collections.deque[T] = collections.deque()
        self._capacity = capacity
        self._cond = threading.Condition()
        self._closed = False
        self._last_seq: int | None = None
        self._session = open_session(ZenohSettings.for_client(connect))
        try:
            # indirect=False: runs on Zenoh's thread; no Python thread to outlive us.
            self._sub = self._session.declare_subscriber(
                key, zenoh.handlers.Callback(self._on_sample, self._on_drop, indirect=False)
            )
        except BaseException:
            self._session.close()
            raise
        _OPEN_SESSIONS.add(self)

    def _on_sample(self, sample: zenoh.Sample) -> None:  # Zenoh thread
        try:
            item = self._decode(sample.payload.to_bytes())
        except WireError:
            self.malformed += 1
            return
        with self._cond:
            seq = getattr(item, "seq", None)
            if seq is not None:
                if self._last_seq is not None and seq > self._last_seq + 1:
                    self.gaps += seq - self._last_seq - 1
                self._last_seq = seq
            if len(self._queue) >= self._capacity:
                self._queue.popleft()
                self.dropped += 1
            self._queue.append(item)
            self.received += 1
            self._cond.notify()

    def _on_drop(self) -> None:  # the subscriber is gone
        with self._cond:
            self._closed = True
            self._cond.notify_all()

    def get(self, timeout: float | None = None) -> T | None:
        """The next record; None after ``timeout`` seconds, or once closed and drained."""
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._cond:
            while not self._queue:
                if self._closed:
                    return None
                if deadline is None:
                    # Short waits keep Ctrl-C responsive in the waiting thread.
                    self._cond.wait(0.25)
                    continue
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return None
                self._cond.wait(remaining)
            return self._queue.popleft()

    def __iter__(self) -> Iterator[T]:
        return self

    def __next__(self) -> T:
        while True:
            item = self.get(1.0)
            if item is not None:
                return item
            if self.closed:
                raise StopIteration

    @property
    def closed(self) -> bool:
        with self._cond:
            return self._closed and not self._queue

    def close(self) -> None:
        """Undeclare the subscriber and close the session. Idempotent."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        session = self.__dict__.pop("_session", None)
        if session is not None:
            _OPEN_SESSIONS.discard(self)
            with contextlib.suppress(zenoh.ZError):
                self._sub.undeclare()
            session.close()

    def __enter__(self) -> Subscription[T]:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _keys(prefix: str | None) -> Keys:
    return Keys(prefix if prefix is not None else default_prefix())


def subscribe_poses(
    prefix: str | None = None,
    connect: str | Sequence[str] | None = None,
    *,
    capacity: int = 4096,
) -> contextlib.closing[Subscription[PoseMessage]]:
    """Poses of the daemon under ``prefix`` (default ``sinsd/<hostname>``), reached via
    ``connect`` (default tcp/127.0.0.1:7447, or a zenoh router's endpoint)."""
    return contextlib.closing(Subscription(_keys(prefix).pose, decode_pose, connect, capacity))


def subscribe_imu(
    prefix: str | None = None,
    connect: str | Sequence[str] | None = None,
    *,
    capacity: int = 8192,
) -> contextlib.closing[Subscription[ImuMessage]]:
    """Scaled IMU samples (chip axes) with their edge timestamps."""
    return contextlib.closing(Subscription(_keys(prefix).imu, decode_imu, connect, capacity))


def subscribe_mag(
    prefix: str | None = None,
    connect: str | Sequence[str] | None = None,
    *,
    capacity: int = 4096,
) -> contextlib.closing[Subscription[MagMessage]]:
    """Magnetometer samples (chip axes, uncalibrated) with their measurement times."""
    return contextlib.closing(Subscription(_keys(prefix).mag, decode_mag, connect, capacity))


def control_endpoint(
    prefix: str | None = None, control_socket: str | None = None
) -> tuple[str | None, str]:
    """The endpoint of the control socket of the daemon under ``prefix`` when a process
    here may connect to it (``control_socket``, else where a daemon puts it by default:
    its runtime directory, /run/sinsd, /tmp/sinsd-<uid>), and a note on what was tried
    when none is usable."""
    path, note = find_control_socket(_keys(prefix).prefix, control_socket)
    return (None, note) if path is None else (unix_endpoint(path), "")


def query(
    name: str,
    payload: str | bytes | None = None,
    *,
    prefix: str | None = None,
    connect: str | Sequence[str] | None = None,
    timeout_s: float = 2.0,
    control_socket: str | None = None,
) -> list[tuple[bool, Any]]:
    """Ask the daemon's queryable ``name`` (status, config, calibration, reset).

    A payload sets (config: JSON or TOML overrides; calibration: JSON with
    ``hard_iron_uT`` and ``soft_iron``); ``reset`` sends the request ``{"reset": true}``
    unless given another payload. The control queryables (config, calibration, reset)
    are asked over the daemon's control socket when one is usable here
    (:func:`control_endpoint`; ``control_socket`` names it), else via ``connect``, where
    a daemon with ``[zenoh] control = "local"`` does not answer them. Returns every reply
    as (ok, JSON value); an empty list when no daemon answered within ``timeout_s``.
    """
    keys = _keys(prefix)
    key = keys.queryable(name)
    if name == "reset" and payload is None:
        payload = RESET_REQUEST
    data = payload.encode() if isinstance(payload, str) else payload
    if name in CONTROL_QUERYABLES:
        if control_socket:
            connect = unix_endpoint(control_socket)
        else:
            local, _ = control_endpoint(keys.prefix)
            connect = local or connect
    session = open_session(ZenohSettings.for_client(connect))
    try:
        # A fresh peer needs a moment to learn the daemon's queryables.
        deadline = time.monotonic() + timeout_s
        while True:
            replies = get_json(session, key, data, max(0.1, deadline - time.monotonic()))
            if replies or time.monotonic() >= deadline:
                return replies
            time.sleep(0.05)
    finally:
        session.close()


def query_status(
    prefix: str | None = None,
    connect: str | Sequence[str] | None = None,
    timeout_s: float = 2.0,
) -> Status | None:
    """The daemon's current status, or None when no daemon answered."""
    for ok, value in query("status", prefix=prefix, connect=connect, timeout_s=timeout_s):
        if ok and isinstance(value, dict):
            try:
                return Status.from_dict(value)
            except ValueError:
                continue  # not a sinsd status: another answer may be
    return None
