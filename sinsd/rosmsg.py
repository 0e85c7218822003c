"""ROS 2 messages without ROS: CDR encoders, ``ros2msg`` schemas, RIHS01 type hashes.

Standard messages (``sensor_msgs/msg/Imu``, ``sensor_msgs/msg/MagneticField``,
``nav_msgs/msg/Odometry``) go to ROS 2 and Foxglove; sinsd's own records
(``sinsd_msgs/msg/ImuRaw``, ``MagRaw``, ``NavPose``) keep what a replay needs: chip axes,
CLOCK_MONOTONIC ``t_ns``, sequence numbers and flags. Payloads are XCDR1 little-endian
(encapsulation ``00 01 00 00``), primitives aligned to their size counted from the end of
the encapsulation header, strings as a u32 length that includes the NUL. Each encoder is
one precompiled ``struct.Struct`` packed into a reused buffer (the frame ids are fixed per
encoder); ``tests/test_rosmsg.py`` compares every byte with the ``rosbags`` package.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Any, Final

from sinsd.transport.wire import PoseMessage

__all__ = [
    "CDR_LE",
    "TYPE_HASHES",
    "CdrError",
    "ImuCdr",
    "ImuRaw",
    "ImuRawCdr",
    "MagRaw",
    "MagRawCdr",
    "MagneticFieldCdr",
    "NavPoseCdr",
    "OdometryCdr",
    "RosView",
    "dds_type_name",
    "decode_imu_raw",
    "decode_mag_raw",
    "decode_nav_pose",
    "schema_text",
]

CDR_LE: Final = b"\x00\x01\x00\x00"
"""Encapsulation header of little-endian plain CDR (what ROS 2 writes)."""

# Message definitions as ROS 2 ships them (comments and constants left out); a nested type
# is named without its ``msg/`` part, as in the ``ros2msg`` schemas rosbag2 writes.
_DEFS: Final[dict[str, str]] = {
    "builtin_interfaces/Time": "int32 sec\nuint32 nanosec\n",
    "std_msgs/Header": "builtin_interfaces/Time stamp\nstring frame_id\n",
    "geometry_msgs/Quaternion": "float64 x\nfloat64 y\nfloat64 z\nfloat64 w\n",
    "geometry_msgs/Vector3": "float64 x\nfloat64 y\nfloat64 z\n",
    "geometry_msgs/Point": "float64 x\nfloat64 y\nfloat64 z\n",
    "geometry_msgs/Pose": "geometry_msgs/Point position\ngeometry_msgs/Quaternion orientation\n",
    "geometry_msgs/PoseWithCovariance": "geometry_msgs/Pose pose\nfloat64[36] covariance\n",
    "geometry_msgs/Twist": "geometry_msgs/Vector3 linear\ngeometry_msgs/Vector3 angular\n",
    "geometry_msgs/TwistWithCovariance": "geometry_msgs/Twist twist\nfloat64[36] covariance\n",
    "sensor_msgs/Imu": (
        "std_msgs/Header header\n"
        "geometry_msgs/Quaternion orientation\nfloat64[9] orientation_covariance\n"
        "geometry_msgs/Vector3 angular_velocity\nfloat64[9] angular_velocity_covariance\n"
        "geometry_msgs/Vector3 linear_acceleration\nfloat64[9] linear_acceleration_covariance\n"
    ),
    "sensor_msgs/MagneticField": (
        "std_msgs/Header header\n"
        "geometry_msgs/Vector3 magnetic_field\nfloat64[9] magnetic_field_covariance\n"
    ),
    "nav_msgs/Odometry": (
        "std_msgs/Header header\nstring child_frame_id\n"
        "geometry_msgs/PoseWithCovariance pose\ngeometry_msgs/TwistWithCovariance twist\n"
    ),
    # sinsd's records: exactly what crosses the pipeline, for replay.
    "sinsd_msgs/ImuRaw": (
        "int64 t_ns\nint64 wall_ns\nuint64 seq\n"
        "float64[3] omega_s_rad_s\nfloat64[3] f_s_m_s2\nfloat64 temp_c\n"
        "uint32 missed\nuint32 diag\n"
    ),
    "sinsd_msgs/MagRaw": (
        "int64 t_ns\nint64 wall_ns\nuint64 seq\nint64 t_sigma_ns\nfloat64[3] mag_s_uT\n"
    ),
    "sinsd_msgs/NavPose": (
        "int64 t_ns\nint64 wall_ns\nuint64 seq\n"
        "float64[4] q_nb\nfloat64[3] p_n_m\nfloat64[3] v_n_m_s\nfloat64[3] omega_b_rad_s\n"
        "float64[3] att_var_rad2\nfloat64[3] p_var_m2\nuint32 flags\nstring frame\n"
    ),
}

TYPE_HASHES: Final[dict[str, str]] = {
    "sensor_msgs/msg/Imu": (
        "RIHS01_7d9a00ff131080897a5ec7e26e315954b8eae3353c3f995c55faf71574000b5b"
    ),
    "sensor_msgs/msg/MagneticField": (
        "RIHS01_e80f32f56a20486c9923008fc1a1db07bbb273cbbf6a5b3bfa00835ee00e4dff"
    ),
    "nav_msgs/msg/Odometry": (
        "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0"
    ),
}
"""REP-2016 type hashes (Iron and later) of the standard messages sinsd publishes."""


class CdrError(ValueError):
    """A payload that is not the CDR record expected."""


def _short(name: str) -> str:
    pkg, _, typ = name.rpartition("/")
    return pkg.removesuffix("/msg") + "/" + typ


def schema_text(name: str) -> str:
    """The ``ros2msg`` schema of ``pkg/msg/Type``: its definition, then each nested type's
    after a line of 80 ``=`` and ``MSG: pkg/Type``, in first-use order."""
    order: list[str] = []

    def visit(short: str) -> None:
        for line in _DEFS[short].splitlines():
            typ = line.split()[0].split("[")[0]
            if "/" in typ and typ not in order:
                order.append(typ)
                visit(typ)

    root = _short(name)
    visit(root)
    return _DEFS[root] + "".join(f"{'=' * 80}\nMSG: {t}\n{_DEFS[t]}" for t in order)


def dds_type_name(name: str) -> str:
    """``sensor_msgs/msg/Imu`` → ``sensor_msgs::msg::dds_::Imu_`` (rmw_zenoh's key part)."""
    pkg, _, typ = name.split("/")
    return f"{pkg}::msg::dds_::{typ}_"


class _Layout:
    """A CDR body as one ``struct`` format: fields appended in order, pad bytes where the
    alignment (to the primitive's size, from the body's start) needs them."""

    def __init__(self) -> None:
        self.fmt = ["<4s"]
        self.offset = 0

    def add(self, code: str, count: int = 1) -> _Layout:
        size = struct.calcsize("<" + code)
        pad = -self.offset % size
        if pad:
            self.fmt.append(f"{pad}x")
        self.fmt.append(f"{count}{code}")
        self.offset += pad + size * count
        return self

    def string(self, text: bytes) -> _Layout:
        self.add("I")
        self.fmt.append(f"{len(text) + 1}s")
        self.offset += len(text) + 1
        return self

    def header(self, frame_id: bytes) -> _Layout:
        return self.add("i").add("I").string(frame_id)

    def build(self) -> struct.Struct:
        return struct.Struct("".join(self.fmt))


def _frame(frame_id: str, what: str) -> bytes:
    b = frame_id.encode("utf-8")
    if b"\x00" in b:
        raise ValueError(f"{what} must not contain NUL: {frame_id!r}")
    return b


def _stamp(wall_ns: int) -> tuple[int, int]:
    sec, nsec = divmod(wall_ns, 1_000_000_000)
    return sec, nsec


class _Encoder:
    __slots__ = ("buffer", "layout")

    def __init__(self, layout: struct.Struct) -> None:
        self.layout = layout
        self.buffer = bytearray(layout.size)


class ImuCdr(_Encoder):
    """``sensor_msgs/msg/Imu`` in ``frame_id``: orientation (x y z w in the message; given
    here scalar first), rate, specific force, each with a 3×3 covariance (row major)."""

    __slots__ = ("frame_id",)
    TYPE: Final = "sensor_msgs/msg/Imu"

    def __init__(self, frame_id: str) -> None:
        self.frame_id = f = _frame(frame_id, "frame_id")
        super().__init__(
            _Layout().header(f).add("d", 4).add("d", 9).add("d", 3).add("d", 9).add("d", 3)
            .add("d", 9).build()
        )  # fmt: skip

    def pack(
        self, wall_ns: int, q_wxyz: Any, q_cov: Any, omega: Any, omega_cov: Any, f: Any,
        f_cov: Any,
    ) -> bytearray:  # fmt: skip
        sec, nsec = _stamp(wall_ns)
        self.layout.pack_into(
            self.buffer, 0, CDR_LE, sec, nsec, len(self.frame_id) + 1, self.frame_id,
            q_wxyz[1], q_wxyz[2], q_wxyz[3], q_wxyz[0], *q_cov, omega[0], omega[1], omega[2],
            *omega_cov, f[0], f[1], f[2], *f_cov,
        )  # fmt: skip
        return self.buffer


class MagneticFieldCdr(_Encoder):
    """``sensor_msgs/msg/MagneticField`` in ``frame_id``: the field in tesla, covariance
    3×3 (T², row major; zeros: unknown)."""

    __slots__ = ("frame_id",)
    TYPE: Final = "sensor_msgs/msg/MagneticField"

    def __init__(self, frame_id: str) -> None:
        self.frame_id = f = _frame(frame_id, "frame_id")
        super().__init__(_Layout().header(f).add("d", 3).add("d", 9).build())

    def pack(self, wall_ns: int, field_T: Any, cov_T2: Any) -> bytearray:
        sec, nsec = _stamp(wall_ns)
        self.layout.pack_into(
            self.buffer, 0, CDR_LE, sec, nsec, len(self.frame_id) + 1, self.frame_id,
            field_T[0], field_T[1], field_T[2], *cov_T2,
        )  # fmt: skip
        return self.buffer


class OdometryCdr(_Encoder):
    """``nav_msgs/msg/Odometry``: pose of ``child_frame_id`` in ``frame_id`` with a 6×6
    covariance (x y z, rotation about x y z), twist in ``child_frame_id`` with its own."""

    __slots__ = ("child_frame_id", "frame_id")
    TYPE: Final = "nav_msgs/msg/Odometry"

    def __init__(self, frame_id: str, child_frame_id: str) -> None:
        self.frame_id = f = _frame(frame_id, "frame_id")
        self.child_frame_id = c = _frame(child_frame_id, "child_frame_id")
        super().__init__(
            _Layout().header(f).string(c).add("d", 3).add("d", 4).add("d", 36).add("d", 3)
            .add("d", 3).add("d", 36).build()
        )  # fmt: skip

    def pack(
        self, wall_ns: int, p: Any, q_wxyz: Any, pose_cov: Any, v: Any, omega: Any,
        twist_cov: Any,
    ) -> bytearray:  # fmt: skip
        sec, nsec = _stamp(wall_ns)
        f, c = self.frame_id, self.child_frame_id
        self.layout.pack_into(
            self.buffer, 0, CDR_LE, sec, nsec, len(f) + 1, f, len(c) + 1, c,
            p[0], p[1], p[2], q_wxyz[1], q_wxyz[2], q_wxyz[3], q_wxyz[0], *pose_cov,
            v[0], v[1], v[2], omega[0], omega[1], omega[2], *twist_cov,
        )  # fmt: skip
        return self.buffer


# --- sinsd's records ---------------------------------------------------------------------------

_IMU_RAW: Final = _Layout().add("q", 2).add("Q").add("d", 7).add("I", 2).build()
_MAG_RAW: Final = _Layout().add("q", 2).add("Q").add("q").add("d", 3).build()
_POSE_PREFIX: Final = _Layout().add("q", 2).add("Q").add("d", 19).add("I").add("I").build()


@dataclass(frozen=True, slots=True)
class ImuRaw:
    """A decoded ``sinsd_msgs/msg/ImuRaw``: one ADIS16470 sample as the pipeline got it."""

    t_ns: int
    wall_ns: int
    seq: int
    omega_s_rad_s: tuple[float, float, float]
    f_s_m_s2: tuple[float, float, float]
    temp_c: float
    missed: int
    diag: int


@dataclass(frozen=True, slots=True)
class MagRaw:
    """A decoded ``sinsd_msgs/msg/MagRaw``: one RM3100 sample (chip axes, µT)."""

    t_ns: int
    wall_ns: int
    seq: int
    t_sigma_ns: int
    mag_s_uT: tuple[float, float, float]


class ImuRawCdr(_Encoder):
    """Packs ``sinsd_msgs/msg/ImuRaw``."""

    __slots__ = ()
    TYPE: Final = "sinsd_msgs/msg/ImuRaw"

    def __init__(self) -> None:
        super().__init__(_IMU_RAW)

    def pack(
        self, seq: int, t_ns: int, wall_ns: int, omega_s_rad_s: Any, f_s_m_s2: Any,
        temp_c: float, missed: int, diag: int,
    ) -> bytearray:  # fmt: skip
        w, f = omega_s_rad_s, f_s_m_s2
        self.layout.pack_into(
            self.buffer, 0, CDR_LE, t_ns, wall_ns, seq, w[0], w[1], w[2], f[0], f[1], f[2],
            temp_c, min(missed, 0xFFFFFFFF), diag & 0xFFFFFFFF,
        )  # fmt: skip
        return self.buffer


class MagRawCdr(_Encoder):
    """Packs ``sinsd_msgs/msg/MagRaw``."""

    __slots__ = ()
    TYPE: Final = "sinsd_msgs/msg/MagRaw"

    def __init__(self) -> None:
        super().__init__(_MAG_RAW)

    def pack(self, seq: int, t_ns: int, wall_ns: int, t_sigma_ns: int, mag_s_uT: Any) -> bytearray:
        m = mag_s_uT
        self.layout.pack_into(
            self.buffer, 0, CDR_LE, t_ns, wall_ns, seq, t_sigma_ns, m[0], m[1], m[2]
        )
        return self.buffer


class NavPoseCdr(_Encoder):
    """Packs ``sinsd_msgs/msg/NavPose`` for nav frame ``frame``."""

    __slots__ = ("frame",)
    TYPE: Final = "sinsd_msgs/msg/NavPose"

    def __init__(self, frame: str) -> None:
        self.frame = fr = _frame(frame, "frame")
        super().__init__(_Layout().add("q", 2).add("Q").add("d", 19).add("I").string(fr).build())

    def pack(self, seq: int, pose: Any, wall_ns: int) -> bytearray:
        """A ``NavSolution`` or a decoded pose record (read, not kept)."""
        q, p, v = pose.q_nb, pose.p_n_m, pose.v_n_m_s
        w, a, c = pose.omega_b_rad_s, pose.att_var_rad2, pose.p_var_m2
        self.layout.pack_into(
            self.buffer, 0, CDR_LE, pose.t_ns, wall_ns, seq,
            q[0], q[1], q[2], q[3], p[0], p[1], p[2], v[0], v[1], v[2],
            w[0], w[1], w[2], a[0], a[1], a[2], c[0], c[1], c[2],
            int(pose.flags) & 0xFFFFFFFF, len(self.frame) + 1, self.frame,
        )  # fmt: skip
        return self.buffer


def _body(data: bytes | bytearray | memoryview, layout: struct.Struct, name: str) -> tuple:
    if len(data) < layout.size:
        raise CdrError(f"{name}: {len(data)} bytes, expected at least {layout.size}")
    if bytes(data[:4]) != CDR_LE:
        raise CdrError(f"{name}: not little-endian CDR (header {bytes(data[:4]).hex()})")
    return layout.unpack_from(data)


def decode_imu_raw(data: bytes | bytearray | memoryview) -> ImuRaw:
    v = _body(data, _IMU_RAW, "sinsd_msgs/msg/ImuRaw")
    return ImuRaw(v[1], v[2], v[3], v[4:7], v[7:10], v[10], v[11], v[12])


def decode_mag_raw(data: bytes | bytearray | memoryview) -> MagRaw:
    v = _body(data, _MAG_RAW, "sinsd_msgs/msg/MagRaw")
    return MagRaw(v[1], v[2], v[3], v[4], v[5:8])


def decode_nav_pose(data: bytes | bytearray | memoryview) -> PoseMessage:
    """A ``sinsd_msgs/msg/NavPose`` as the pose record Zenoh clients get
    (``sinsd.transport.wire.PoseMessage``)."""
    v = _body(data, _POSE_PREFIX, "sinsd_msgs/msg/NavPose")
    n = v[-1]
    start = _POSE_PREFIX.size
    if n < 1 or len(data) < start + n:
        raise CdrError(f"sinsd_msgs/msg/NavPose: frame string of {n} bytes runs past the end")
    frame = bytes(data[start : start + n - 1]).decode("utf-8", "replace")
    return PoseMessage(
        seq=v[3], t_ns=v[1], wall_ns=v[2], frame=frame, flags=v[23], q_nb=v[4:8],
        p_n_m=v[8:11], v_n_m_s=v[11:14], omega_b_rad_s=v[14:17], att_var_rad2=v[17:20],
        p_var_m2=v[20:23],
    )  # fmt: skip


# --- sinsd's solution in ROS conventions ------------------------------------------------------

_H: Final = 0.7071067811865476


def _mat3(m: Any) -> tuple[float, ...]:
    return tuple(float(m[i][j]) for i in range(3) for j in range(3))


def _mul3(m: tuple[float, ...], v: Any) -> tuple[float, float, float]:
    x, y, z = v[0], v[1], v[2]
    return (
        m[0] * x + m[1] * y + m[2] * z,
        m[3] * x + m[4] * y + m[5] * z,
        m[6] * x + m[7] * y + m[8] * z,
    )


def _rotate_back(q: Any, v: Any) -> tuple[float, float, float]:
    """``C_nbᵀ v``: a nav-frame vector in body axes, ``q`` = q_nb scalar first."""
    w, x, y, z = q[0], -q[1], -q[2], -q[3]  # the conjugate, q_bn
    vx, vy, vz = v[0], v[1], v[2]
    tx, ty, tz = 2 * (y * vz - z * vy), 2 * (z * vx - x * vz), 2 * (x * vy - y * vx)
    return (
        vx + w * tx + (y * tz - z * ty),
        vy + w * ty + (z * tx - x * tz),
        vz + w * tz + (x * ty - y * tx),
    )


def _diag9(a: float, b: float, c: float) -> tuple[float, ...]:
    return (a, 0.0, 0.0, 0.0, b, 0.0, 0.0, 0.0, c)


_NO_ORIENTATION: Final = (-1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
_UNKNOWN9: Final = (0.0,) * 9
_UNKNOWN36: Final = (0.0,) * 36


class RosView:
    """sinsd's samples and solution as ``sensor_msgs/Imu``, ``sensor_msgs/MagneticField``
    and ``nav_msgs/Odometry`` payloads, in ROS conventions.

    REP-103: the world frame ``world_frame_id`` is the nav frame, turned from NED to ENU
    when the nav frame is ``ned`` (``enu`` and ``initial`` go as they are); the body frame
    ``body_frame_id`` is FLU, which is sinsd's body frame. REP-145: the IMU message is in
    the body frame (rate and specific force through the IMU's mounting), stamped with wall
    time, covariance all zeros where unknown and ``orientation_covariance[0] = -1`` before
    the alignment. The field is calibrated and in the body frame, in tesla. The twist is in
    the body frame; its covariance is unknown (zeros).
    """

    __slots__ = ("_C_imu", "_C_mag", "_hard", "_imu", "_mag", "_ned", "_odom", "_soft")

    def __init__(
        self,
        nav_frame: str,
        *,
        world_frame_id: str,
        body_frame_id: str,
        C_bs_imu: Any,
        C_bs_mag: Any,
        mag_hard_iron_uT: Any,
        mag_soft_iron: Any,
    ) -> None:
        self._ned = nav_frame == "ned"
        self._imu = ImuCdr(body_frame_id)
        self._mag = MagneticFieldCdr(body_frame_id)
        self._odom = OdometryCdr(world_frame_id, body_frame_id)
        self._C_imu = _mat3(C_bs_imu)
        self._C_mag = _mat3(C_bs_mag)
        self._hard = (0.0, 0.0, 0.0)
        self._soft = _mat3(((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)))
        self.set_calibration(mag_hard_iron_uT, mag_soft_iron)

    def set_calibration(self, hard_iron_uT: Any, soft_iron: Any) -> None:
        """A new magnetometer calibration (µT, 3×3)."""
        self._hard = (float(hard_iron_uT[0]), float(hard_iron_uT[1]), float(hard_iron_uT[2]))
        self._soft = _mat3(soft_iron)

    def _world(self, q: Any, p: Any, var: Any) -> tuple[tuple, tuple, tuple]:
        """q_nb, p_n and the attitude variance about the nav axes, in the ROS world frame."""
        if not self._ned:
            return (q[0], q[1], q[2], q[3]), (p[0], p[1], p[2]), (var[0], var[1], var[2])
        # q_(enu←ned) = (0, ½√2, ½√2, 0), applied on the left.
        w2, x2, y2, z2 = q[0], q[1], q[2], q[3]
        qw, qx, qy, qz = -_H * (x2 + y2), _H * (w2 + z2), _H * (w2 - z2), _H * (y2 - x2)
        if qw < 0:
            qw, qx, qy, qz = -qw, -qx, -qy, -qz
        return (qw, qx, qy, qz), (p[1], p[0], -p[2]), (var[1], var[0], var[2])

    def imu(
        self,
        wall_ns: int,
        q_nb: Any,
        att_var_rad2: Any,
        aligned: bool,
        omega_b_rad_s: Any,
        f_s_m_s2: Any,
        noise_var: tuple[float, float],
    ) -> bytearray:
        """``sensor_msgs/Imu``: orientation and rate from the solution, specific force of
        the sample (chip axes) turned into the body frame; ``noise_var`` per sample (rate,
        force), 0 for unknown."""
        q, _, var = self._world(q_nb, (0.0, 0.0, 0.0), att_var_rad2)
        q_cov = _diag9(*var) if aligned else _NO_ORIENTATION
        rg, ra = noise_var
        return self._imu.pack(
            wall_ns, q, q_cov, omega_b_rad_s, _diag9(rg, rg, rg),
            _mul3(self._C_imu, f_s_m_s2), _diag9(ra, ra, ra),
        )  # fmt: skip

    def magnetic_field(self, wall_ns: int, mag_s_uT: Any) -> bytearray:
        """``sensor_msgs/MagneticField``: the raw sample calibrated, body frame, tesla."""
        h = self._hard
        m = (mag_s_uT[0] - h[0], mag_s_uT[1] - h[1], mag_s_uT[2] - h[2])
        b = _mul3(self._C_mag, _mul3(self._soft, m))
        return self._mag.pack(wall_ns, (b[0] * 1e-6, b[1] * 1e-6, b[2] * 1e-6), _UNKNOWN9)

    def odometry(
        self,
        wall_ns: int,
        q_nb: Any,
        p_n_m: Any,
        v_n_m_s: Any,
        omega_b_rad_s: Any,
        att_var_rad2: Any,
        p_var_m2: Any,
    ) -> bytearray:
        """``nav_msgs/Odometry``: pose with its variances (position, then rotation about
        the world axes), twist in the body frame."""
        q, p, var = self._world(q_nb, p_n_m, att_var_rad2)
        _, pv, _ = self._world(q_nb, p_var_m2, att_var_rad2)
        pv = (abs(pv[0]), abs(pv[1]), abs(pv[2]))
        cov = [0.0] * 36
        for i, x in enumerate((*pv, *var)):
            cov[7 * i] = x
        v_b = _rotate_back(q_nb, v_n_m_s)
        return self._odom.pack(wall_ns, p, q, cov, v_b, omega_b_rad_s, _UNKNOWN36)
