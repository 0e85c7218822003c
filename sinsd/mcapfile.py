"""MCAP recordings of sinsd: its streams as ROS 2 messages, its configuration as metadata.

Channels (``ros2msg`` schemas, CDR; Foxglove and the ROS 2 tools open the file as it is)::

    /sinsd/imu_raw   sinsd_msgs/msg/ImuRaw          every IMU sample the pipeline admitted
    /sinsd/mag_raw   sinsd_msgs/msg/MagRaw          every field sample it admitted
    /sinsd/pose      sinsd_msgs/msg/NavPose         every published pose, in full
    /imu/data        sensor_msgs/msg/Imu            } with each pose, in ROS conventions
    /odom            nav_msgs/msg/Odometry          } (``sinsd.rosmsg.RosView``)
    /imu/mag         sensor_msgs/msg/MagneticField  with each field sample, calibrated
    /sinsd/status    JSON                           the daemon's status, once a period

Messages are written in the order the pipeline handled them (a replay feeds them in that
order, so it meets every field sample at the IMU step the daemon did); ``log_time`` is
the measurement's wall time. Metadata ``sinsd`` (version, IMU period, nav frame,
host, source), ``sinsd.config`` (the effective configuration as TOML) and
``sinsd.calibration`` (hard and soft iron as JSON).

Chunks are closed and flushed to the file every ``flush_period_s`` of sample time, so a
writer that is killed loses at most that much, and :func:`read` reads a truncated file
up to its last whole chunk.
"""

from __future__ import annotations

import io
import json
import struct
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, Final

from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, get_chunk_data_stream
from mcap.writer import CompressionType, Writer

from sinsd import rosmsg
from sinsd.conventions import NS_PER_S
from sinsd.recording import RecordingError
from sinsd.samples import ImuSample, MagSample
from sinsd.transport.wire import PoseMessage

__all__ = [
    "COMPRESSIONS",
    "TOPICS",
    "McapRecording",
    "McapWriter",
    "Recalibration",
    "RecordingReadError",
    "Reset",
    "Restart",
    "is_mcap",
    "read",
]

TOPICS: Final = {
    "imu_raw": ("/sinsd/imu_raw", rosmsg.ImuRawCdr.TYPE),
    "mag_raw": ("/sinsd/mag_raw", rosmsg.MagRawCdr.TYPE),
    "pose": ("/sinsd/pose", rosmsg.NavPoseCdr.TYPE),
    "imu": ("/imu/data", rosmsg.ImuCdr.TYPE),
    "odom": ("/odom", rosmsg.OdometryCdr.TYPE),
    "mag": ("/imu/mag", rosmsg.MagneticFieldCdr.TYPE),
    "status": ("/sinsd/status", ""),
}
"""Channel name → (topic, ROS 2 message type; empty for JSON)."""

COMPRESSIONS: Final = {
    "zstd": CompressionType.ZSTD,
    "lz4": CompressionType.LZ4,
    "none": CompressionType.NONE,
}
PROFILE: Final = "ros2"
FORMAT_VERSION: Final = "1"
"""Value of ``format`` in the ``sinsd`` metadata: what this module writes and reads."""


class RecordingReadError(RecordingError):
    """An MCAP file sinsd cannot replay; the message names the file and the problem."""


class McapWriter:
    """Writes one MCAP recording; see the module's docstring for its channels.

    ``view`` gives the standard ROS messages (None leaves them out); ``compression`` and
    ``flush_period_s`` as in ``[record]`` (``sinsd.config.RecordConfig``, their defaults).
    """

    def __init__(
        self,
        out: str | Path | IO[bytes],
        *,
        nav_frame: str,
        view: rosmsg.RosView | None,
        metadata: Mapping[str, Mapping[str, str]],
        compression: str,
        flush_period_s: float,
        chunk_size: int = 1 << 20,
    ) -> None:
        if compression not in COMPRESSIONS:
            raise ValueError(f"compression must be one of {', '.join(COMPRESSIONS)}")
        if not flush_period_s > 0:
            raise ValueError(f"flush_period_s must be > 0, got {flush_period_s!r}")
        self.path = None if hasattr(out, "write") else Path(out)  # type: ignore[arg-type]
        self._fh: IO[bytes] = out if self.path is None else open(self.path, "wb")  # type: ignore[assignment]  # noqa: SIM115
        self._w = w = Writer(self._fh, chunk_size=chunk_size, compression=COMPRESSIONS[compression])
        w.start(profile=PROFILE, library="sinsd")
        self._flush_ns = round(flush_period_s * NS_PER_S)
        self._next_flush_ns: int | None = None
        self._view = view
        self._ch: dict[str, int] = {}
        for name, (topic, typ) in TOPICS.items():
            if view is None and name in ("imu", "odom", "mag"):
                continue
            if typ:
                sid = w.register_schema(typ, "ros2msg", rosmsg.schema_text(typ).encode())
                self._ch[name] = w.register_channel(topic, "cdr", sid)
            else:
                self._ch[name] = w.register_channel(topic, "json", 0)
        for name, data in metadata.items():
            w.add_metadata(name, dict(data))
        self._imu_raw = rosmsg.ImuRawCdr()
        self._mag_raw = rosmsg.MagRawCdr()
        self._pose = rosmsg.NavPoseCdr(nav_frame)
        self.closed = False

    def _put(self, name: str, seq: int, t_ns: int, wall_ns: int, data: bytearray) -> None:
        self._w.add_message(self._ch[name], wall_ns, bytes(data), wall_ns, seq & 0xFFFFFFFF)
        nxt = self._next_flush_ns
        if nxt is None:
            self._next_flush_ns = t_ns + self._flush_ns
        elif t_ns >= nxt:
            self.flush()
            self._next_flush_ns = t_ns + self._flush_ns

    def imu_raw(
        self, seq: int, t_ns: int, wall_ns: int, omega_s_rad_s: Any, f_s_m_s2: Any,
        temp_c: float, missed: int, diag: int = 0,
    ) -> None:  # fmt: skip
        data = self._imu_raw.pack(seq, t_ns, wall_ns, omega_s_rad_s, f_s_m_s2, temp_c, missed, diag)
        self._put("imu_raw", seq, t_ns, wall_ns, data)

    def mag_raw(self, seq: int, t_ns: int, wall_ns: int, t_sigma_ns: int, mag_s_uT: Any) -> None:
        self._put(
            "mag_raw",
            seq,
            t_ns,
            wall_ns,
            self._mag_raw.pack(seq, t_ns, wall_ns, t_sigma_ns, mag_s_uT),
        )
        if self._view is not None:
            self._put("mag", seq, t_ns, wall_ns, self._view.magnetic_field(wall_ns, mag_s_uT))

    def pose(
        self,
        seq: int,
        pose: Any,
        wall_ns: int,
        f_s_m_s2: Any | None = None,
        noise_var: tuple[float, float] = (0.0, 0.0),
    ) -> None:
        """A ``NavSolution`` or decoded pose record; ``f_s_m_s2`` is its IMU sample's
        specific force (chip axes) for ``/imu/data``, which is left out without it."""
        t = pose.t_ns
        self._put("pose", seq, t, wall_ns, self._pose.pack(seq, pose, wall_ns))
        view = self._view
        if view is None:
            return
        q, var, w = pose.q_nb, pose.att_var_rad2, pose.omega_b_rad_s
        odom = view.odometry(wall_ns, q, pose.p_n_m, pose.v_n_m_s, w, var, pose.p_var_m2)
        self._put("odom", seq, t, wall_ns, odom)
        if f_s_m_s2 is not None:
            aligned = bool(int(pose.flags) & 1)  # NavFlags.ALIGNED
            imu = view.imu(wall_ns, q, var, aligned, w, f_s_m_s2, noise_var)
            self._put("imu", seq, t, wall_ns, imu)

    def status(self, seq: int, t_ns: int, wall_ns: int, doc_json: bytes) -> None:
        self._put("status", seq, t_ns, wall_ns, bytearray(doc_json))

    def set_calibration(self, hard_iron_uT: Any, soft_iron: Any) -> None:
        if self._view is not None:
            self._view.set_calibration(hard_iron_uT, soft_iron)

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """A metadata record now (a configuration that changed during the recording),
        after the messages before it: the chunk in progress is closed first."""
        self._w.flush()
        self._w.add_metadata(name, dict(data))

    def flush(self) -> None:
        """Close the chunk in progress and hand everything to the operating system."""
        self._w.flush()

    @property
    def size_bytes(self) -> int:
        return self._fh.tell()

    def close(self) -> None:
        """Write the summary and close the file (idempotent)."""
        if self.closed:
            return
        self.closed = True
        try:
            self._w.finish()
        finally:
            if self.path is not None:
                self._fh.close()


# --- reading ------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Recalibration:
    """A magnetometer calibration the daemon took while recording (chip axes, µT)."""

    hard_iron_uT: tuple[float, ...]
    soft_iron: tuple[tuple[float, ...], ...]


@dataclass(frozen=True, slots=True)
class Restart:
    """The daemon's navigator restarted with a new configuration (TOML) and calibration."""

    config_toml: str
    calibration: Recalibration


@dataclass(frozen=True, slots=True)
class Reset:
    """The daemon's navigator was told to align again."""


def _recalibration(cal: Mapping[str, Any]) -> Recalibration:
    return Recalibration(tuple(cal["hard_iron_uT"]), tuple(map(tuple, cal["soft_iron"])))


@dataclass
class McapRecording:
    """What :func:`read` found: metadata first, then the messages on demand."""

    path: Path
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    truncated: str = ""
    """Empty, or why reading stopped before the file's end (the messages before it stand)."""
    counts: dict[str, int] = field(default_factory=dict)
    """Messages read per topic (after iterating)."""

    @property
    def imu_period_s(self) -> float | None:
        v = self.metadata.get("sinsd", {}).get("imu_period_s")
        return float(v) if v else None

    @property
    def config_toml(self) -> str | None:
        return self.metadata.get("sinsd.config", {}).get("toml")

    @property
    def calibration(self) -> dict[str, Any] | None:
        text = self.metadata.get("sinsd.calibration", {}).get("json")
        return json.loads(text) if text else None

    def messages(self, *, changes: bool = False) -> Iterator[tuple[str, str, int, bytes]]:
        """(topic, schema name, log time ns, data) in file order; with ``changes``, a
        metadata record written after the first message comes as ("", its name, 0, its
        JSON) where it was written (a calibration set during the recording)."""
        channels: dict[int, tuple[str, str]] = {}
        schemas: dict[int, str] = {0: ""}
        counts = self.counts
        counts.clear()
        self.truncated = ""
        try:
            with open(self.path, "rb") as fh:
                reader = _InOrderReader(fh, validate_crcs=True, emit_chunks=True)
                for rec in reader.records:
                    if isinstance(rec, Chunk):
                        for ch, log_time, data in _chunk_messages(rec, channels, schemas):
                            topic, schema = channels[ch]
                            counts[topic] = counts.get(topic, 0) + 1
                            yield topic, schema, log_time, data
                    elif isinstance(rec, Message):
                        topic, schema = channels[rec.channel_id]
                        counts[topic] = counts.get(topic, 0) + 1
                        yield topic, schema, rec.log_time, rec.data
                    elif isinstance(rec, Channel):
                        channels[rec.id] = (rec.topic, schemas.get(rec.schema_id, ""))
                    elif isinstance(rec, Schema):
                        schemas[rec.id] = rec.name
                    elif isinstance(rec, Metadata):
                        if counts:  # a change during the recording, not its start
                            if changes:
                                yield "", rec.name, 0, json.dumps(dict(rec.metadata)).encode()
                        else:
                            self.metadata[rec.name] = dict(rec.metadata)
        except (McapError, struct.error, EOFError, ValueError, KeyError) as exc:
            n = sum(counts.values())
            self.truncated = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
            self.truncated += f" (after {n} messages)"

    def samples(
        self, *, events: bool = False
    ) -> Iterator[ImuSample | MagSample | Recalibration | Restart | Reset]:
        """The raw IMU and field samples in the order the pipeline handled them; with
        ``events``, what the daemon did to its navigator during the recording comes
        between them where it did it: a :class:`Recalibration`, a :class:`Restart` (new
        configuration) or a :class:`Reset`."""
        imu_t, mag_t = rosmsg.ImuRawCdr.TYPE, rosmsg.MagRawCdr.TYPE
        for topic, schema, _, data in self.messages(changes=events):
            if not topic:
                doc = json.loads(data)
                if schema == "sinsd.calibration":
                    yield _recalibration(json.loads(doc["json"]))
                elif schema == "sinsd.restart":
                    yield Restart(doc["toml"], _recalibration(json.loads(doc["calibration"])))
                elif schema == "sinsd.reset":
                    yield Reset()
            elif schema == imu_t:
                r = rosmsg.decode_imu_raw(data)
                yield ImuSample(r.t_ns, r.omega_s_rad_s, r.f_s_m_s2, r.temp_c, r.missed, r.diag)
            elif schema == mag_t:
                m = rosmsg.decode_mag_raw(data)
                yield MagSample(m.t_ns, m.mag_s_uT, m.t_sigma_ns)

    def poses(self) -> Iterator[PoseMessage]:
        """The recorded poses (``/sinsd/pose``), as Zenoh clients get them."""
        for _, schema, _, data in self.messages():
            if schema == rosmsg.NavPoseCdr.TYPE:
                yield rosmsg.decode_nav_pose(data)


class _InOrderReader(StreamReader):
    """The library's stream reader without the message indexes (a replay reads in file
    order; parsing them entry by entry cost as much as the messages)."""

    def _read_record(self, opcode: int, length: int) -> Any:
        if opcode == Opcode.MESSAGE_INDEX:
            self._stream.read(length)  # (read, not skipped: the data section's CRC needs it)
            return None
        return super()._read_record(opcode, length)


_RECORD_HEAD = struct.Struct("<BQ")
_MESSAGE_HEAD = struct.Struct("<HIQQ")
"""A message record's fields before its data: channel id, sequence, log and publish time."""


def _chunk_messages(
    chunk: Chunk, channels: dict[int, tuple[str, str]], schemas: dict[int, str]
) -> Iterator[tuple[int, int, bytes]]:
    """(channel id, log time ns, data) of the messages in ``chunk`` (its CRC checked
    first), the channels and schemas it holds entered into ``channels``/``schemas``.

    The messages are cut out here, one struct call each: the library reads a message
    field by field, which cost more than the navigator's step per IMU sample."""
    try:
        stream, n = get_chunk_data_stream(chunk, validate_crc=True)
    except McapError:
        raise
    except Exception as exc:  # (each decompressor raises its own: zstd, lz4)
        raise McapError(f"a {chunk.compression} chunk does not decompress: {exc}") from None
    data = stream.read(n) if n else b""
    pos = 0
    while pos < n:
        op, length = _RECORD_HEAD.unpack_from(data, pos)
        start = pos + _RECORD_HEAD.size
        pos = start + length
        if pos > n:
            raise McapError(f"a record in a chunk runs {pos - n} bytes past the chunk's end")
        if op == Opcode.MESSAGE:
            if length < _MESSAGE_HEAD.size:
                raise McapError(f"a message record of {length} bytes in a chunk")
            ch, _, log_time, _ = _MESSAGE_HEAD.unpack_from(data, start)
            yield ch, log_time, data[start + _MESSAGE_HEAD.size : pos]
        elif op == Opcode.CHANNEL:
            c = Channel.read(ReadDataStream(io.BytesIO(data[start:pos])))
            channels[c.id] = (c.topic, schemas.get(c.schema_id, ""))
        elif op == Opcode.SCHEMA:
            sc = Schema.read(ReadDataStream(io.BytesIO(data[start:pos])))
            schemas[sc.id] = sc.name


_MAGIC: Final = b"\x89MCAP0\r\n"


def read(path: str | Path) -> McapRecording:
    """Open an MCAP recording and read its metadata (a first pass over the file).

    Raises :class:`RecordingReadError` for a file that is missing, is no MCAP, or holds no
    sinsd samples."""
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            magic = fh.read(len(_MAGIC))
    except OSError as exc:
        raise RecordingReadError(f"{path}: cannot read: {exc.strerror}") from None
    if magic != _MAGIC:
        raise RecordingReadError(f"{path}: not an MCAP file (no MCAP magic at its start)")
    rec = McapRecording(path)
    # Metadata comes before the first chunk: read up to the first IMU sample.
    found = False
    messages = rec.messages()
    for _, schema, _, _ in messages:
        if schema == rosmsg.ImuRawCdr.TYPE:
            found = True
            break
    messages.close()
    fmt = rec.metadata.get("sinsd", {}).get("format", FORMAT_VERSION)
    if fmt != FORMAT_VERSION:
        raise RecordingReadError(
            f"{path}: recording format {fmt!r}; this sinsd reads format {FORMAT_VERSION!r}"
        )
    if not found:
        why = f"; {rec.truncated}" if rec.truncated else ""
        raise RecordingReadError(
            f"{path}: no {rosmsg.ImuRawCdr.TYPE} messages (not a sinsd recording, or "
            f"truncated before its first chunk){why}"
        )
    return rec


def is_mcap(path: str | Path) -> bool:
    """Whether ``path`` starts with the MCAP magic (the CLI's choice of reader)."""
    try:
        with open(path, "rb") as fh:
            return fh.read(len(_MAGIC)) == _MAGIC
    except OSError:
        return False
