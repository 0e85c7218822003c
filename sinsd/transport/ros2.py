"""ROS 2 over Zenoh as rmw_zenoh does it: data keys, the per-message attachment, and the
liveliness tokens that make a node and its publishers visible to ``ros2 topic list``.

Grammar (rmw_zenoh, Jazzy and later)::

    data key     <domain>/<topic without leading '/'>/<pkg>::msg::dds_::<Type>_/RIHS01_<hex>
    node token   @ros2_lv/<domain>/<zid>/<nid>/<nid>/NN/<enclave>/<namespace>/<node>
    publisher    @ros2_lv/<domain>/<zid>/<nid>/<id>/MP/<enclave>/<namespace>/<node>/<topic>/
                 <dds type>/<type hash>/<qos>

In tokens every ``/`` inside a name is ``%`` (the root namespace ``/`` is ``%``); the QoS
field leaves rmw_zenoh's defaults (reliable, volatile, keep last 42, no deadline,
lifespan or lease) empty. Payloads are CDR (``sinsd.rosmsg``); a sample without the
attachment is dropped by the receiving rmw_zenoh.
"""

from __future__ import annotations

import hashlib
import struct
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Final

import zenoh

from sinsd.rosmsg import TYPE_HASHES, dds_type_name

__all__ = [
    "ATTACHMENT_STYLES",
    "QOS_SENSOR_DATA",
    "Ros2Node",
    "Topic",
    "attachment",
    "data_key",
    "fully_qualified",
    "mangle",
    "node_token",
    "publisher_token",
]

QOS_SENSOR_DATA: Final = "2::,5:,:,:,,"
"""rclcpp's SensorDataQoS in a token: best effort, volatile, keep last 5 (sinsd's puts
are dropped, never queued, when the link is congested)."""

ATTACHMENT_STYLES: Final = ("current", "labelled")

_CURRENT: Final = struct.Struct("<qqB16s")
# The labelled form of Jazzy's rmw_zenoh <= 0.2.3: zenoh-ext serialisation of
# ("sequence_number", i64, "source_timestamp", i64, "source_gid", 16 bytes), strings and
# bytes behind a LEB128 length.
_LABELLED: Final = struct.Struct("<B15sqB16sqB10sB16s")


def attachment(seq: int, source_timestamp_ns: int, gid: bytes, style: str = "current") -> bytes:
    """The attachment rmw_zenoh requires with each sample (sequence number, wall-clock
    source time in ns, the publisher's 16-byte gid)."""
    if len(gid) != 16:
        raise ValueError(f"a gid has 16 bytes, got {len(gid)}")
    if style == "current":
        return _CURRENT.pack(seq, source_timestamp_ns, 16, gid)
    if style == "labelled":
        return _LABELLED.pack(
            15, b"sequence_number", seq, 16, b"source_timestamp", source_timestamp_ns,
            10, b"source_gid", 16, gid,
        )  # fmt: skip
    raise ValueError(f"attachment style must be one of {', '.join(ATTACHMENT_STYLES)}")


def mangle(name: str) -> str:
    """A ROS name as one key chunk of a token: ``/`` → ``%``."""
    return name.replace("/", "%")


def fully_qualified(namespace: str, topic: str) -> str:
    """``/robot1`` + ``imu/data`` → ``/robot1/imu/data`` (``/imu/data`` without one)."""
    parts = [p for p in (namespace.strip("/"), topic.strip("/")) if p]
    return "/" + "/".join(parts)


def data_key(domain_id: int, fq_topic: str, dds_type: str, type_hash: str) -> str:
    return f"{domain_id}/{fq_topic.strip('/')}/{dds_type}/{type_hash}"


def node_token(
    domain_id: int, zid: str, nid: int, namespace: str, node: str, enclave: str = "/"
) -> str:
    ns = namespace or "/"
    return f"@ros2_lv/{domain_id}/{zid}/{nid}/{nid}/NN/{mangle(enclave)}/{mangle(ns)}/{node}"


def publisher_token(
    domain_id: int,
    zid: str,
    nid: int,
    entity_id: int,
    namespace: str,
    node: str,
    fq_topic: str,
    dds_type: str,
    type_hash: str,
    qos: str = QOS_SENSOR_DATA,
    enclave: str = "/",
) -> str:
    ns = namespace or "/"
    return (
        f"@ros2_lv/{domain_id}/{zid}/{nid}/{entity_id}/MP/{mangle(enclave)}/{mangle(ns)}/"
        f"{node}/{mangle(fq_topic)}/{dds_type}/{type_hash}/{qos}"
    )


@dataclass(frozen=True, slots=True)
class Topic:
    """One publisher of the node: its topic (relative to the namespace) and message type."""

    name: str
    msg_type: str


class _Pub:
    __slots__ = ("att", "gid", "pub", "seq", "token")

    def __init__(self, pub: Any, token: Any, gid: bytes) -> None:
        self.pub, self.token, self.gid = pub, token, gid
        self.seq = 0
        self.att = bytearray(_CURRENT.size)


class Ros2Node:
    """A ROS 2 node of publishers on a Zenoh session, as rmw_zenoh declares one.

    ``topics`` maps a stream name to its :class:`Topic`. :meth:`put` sends a CDR payload
    with its attachment; the tokens live until :meth:`close` (or the session's end).
    """

    def __init__(
        self,
        session: zenoh.Session,
        *,
        domain_id: int,
        namespace: str,
        node_name: str,
        topics: Mapping[str, Topic],
        attachment_style: str = "current",
        node_id: int = 0,
    ) -> None:
        if attachment_style not in ATTACHMENT_STYLES:
            raise ValueError(f"attachment_style must be one of {', '.join(ATTACHMENT_STYLES)}")
        self.style = attachment_style
        zid = str(session.info.zid())
        self.tokens: list[str] = [node_token(domain_id, zid, node_id, namespace, node_name)]
        self._liveliness = [session.liveliness().declare_token(self.tokens[0])]
        self._pubs: dict[str, _Pub] = {}
        self.keys: dict[str, str] = {}
        for i, (name, topic) in enumerate(topics.items(), start=1):
            fq = fully_qualified(namespace, topic.name)
            dds, h = dds_type_name(topic.msg_type), TYPE_HASHES[topic.msg_type]
            key = data_key(domain_id, fq, dds, h)
            tok = publisher_token(domain_id, zid, node_id, i, namespace, node_name, fq, dds, h)
            gid = hashlib.blake2b(tok.encode(), digest_size=16).digest()
            pub = session.declare_publisher(
                key,
                encoding=zenoh.Encoding.APPLICATION_CDR,
                congestion_control=zenoh.CongestionControl.DROP,
                priority=zenoh.Priority.DATA_HIGH,
                express=True,
            )
            self._pubs[name] = _Pub(pub, session.liveliness().declare_token(tok), gid)
            self.keys[name] = key
            self.tokens.append(tok)

    def put(self, name: str, payload: bytearray, source_timestamp_ns: int) -> None:
        p = self._pubs[name]
        if self.style == "current":
            _CURRENT.pack_into(p.att, 0, p.seq, source_timestamp_ns, 16, p.gid)
            att: bytes | bytearray = p.att
        else:
            att = attachment(p.seq, source_timestamp_ns, p.gid, self.style)
        p.pub.put(payload, attachment=att)
        p.seq += 1

    def close(self) -> None:
        """Undeclare publishers and tokens (idempotent)."""
        pubs, self._pubs = self._pubs, {}
        try:
            for p in pubs.values():
                p.token.undeclare()
                p.pub.undeclare()
            for t in self._liveliness:
                t.undeclare()
        except zenoh.ZError:
            pass  # the session is closing anyway
        self._liveliness = []
