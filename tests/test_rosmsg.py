"""ROS 2 messages: sinsd's CDR encoders against the rosbags package, byte for byte; the
schemas and type hashes against rosbags' own; ROS conventions against scipy."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sinsd import rosmsg
from sinsd.samples import NavSolution

rosbags_typesys = pytest.importorskip("rosbags.typesys")
STORE = rosbags_typesys.get_typestore(rosbags_typesys.Stores.ROS2_JAZZY)
for _t in ("sinsd_msgs/msg/ImuRaw", "sinsd_msgs/msg/MagRaw", "sinsd_msgs/msg/NavPose"):
    STORE.register(rosbags_typesys.get_types_from_msg(rosmsg.schema_text(_t), _t))

STANDARD = ("sensor_msgs/msg/Imu", "sensor_msgs/msg/MagneticField", "nav_msgs/msg/Odometry")
WALL_NS = 1_797_561_633_947_884_357


def _serialize(msg, typ: str) -> bytes:
    return bytes(STORE.serialize_cdr(msg, typ))


@pytest.mark.parametrize("typ", STANDARD)
def test_schemas_are_those_rosbag2_writes(typ: str) -> None:
    text, _ = STORE.generate_msgdef(typ, ros_version=2)
    assert rosmsg.schema_text(typ) == text


@pytest.mark.parametrize("typ", STANDARD)
def test_type_hashes_are_the_published_rihs01(typ: str) -> None:
    assert rosmsg.TYPE_HASHES[typ] == STORE.hash_rihs01(typ)


def test_dds_type_names() -> None:
    assert rosmsg.dds_type_name("sensor_msgs/msg/Imu") == "sensor_msgs::msg::dds_::Imu_"
    assert rosmsg.dds_type_name("nav_msgs/msg/Odometry") == "nav_msgs::msg::dds_::Odometry_"


# Frame ids of every length mod 8: the padding after each string differs.
FRAMES = ["a", "ab", "imu", "base", "odom1", "imu_lk", "imu_lnk", "imu_link", "base_link"]


@pytest.mark.parametrize("frame_id", FRAMES)
def test_imu_bytes_equal_rosbags(frame_id: str) -> None:
    rng = np.random.default_rng(len(frame_id))
    q = Rotation.random(random_state=1).as_quat(scalar_first=True)
    q_cov, w_cov, f_cov = (rng.normal(size=9) for _ in range(3))
    w, f = rng.normal(size=3), rng.normal(size=3)
    data = bytes(rosmsg.ImuCdr(frame_id).pack(WALL_NS, q, q_cov, w, w_cov, f, f_cov))
    msg = STORE.deserialize_cdr(data, "sensor_msgs/msg/Imu")
    assert _serialize(msg, "sensor_msgs/msg/Imu") == data
    assert msg.header.frame_id == frame_id
    assert msg.header.stamp.sec == WALL_NS // 10**9
    assert msg.header.stamp.nanosec == WALL_NS % 10**9
    # The message is x, y, z, w; sinsd's quaternions are scalar first.
    o = msg.orientation
    assert (o.w, o.x, o.y, o.z) == tuple(q)
    np.testing.assert_array_equal(msg.orientation_covariance, q_cov)
    np.testing.assert_array_equal(
        [msg.linear_acceleration.x, msg.linear_acceleration.y, msg.linear_acceleration.z], f
    )


@pytest.mark.parametrize("frame_id", FRAMES[:4])
@pytest.mark.parametrize("child", FRAMES[4:])
def test_odometry_bytes_equal_rosbags(frame_id: str, child: str) -> None:
    rng = np.random.default_rng(7)
    p, v, w = rng.normal(size=3), rng.normal(size=3), rng.normal(size=3)
    q = Rotation.random(random_state=3).as_quat(scalar_first=True)
    pc, tc = rng.normal(size=36), rng.normal(size=36)
    data = bytes(rosmsg.OdometryCdr(frame_id, child).pack(WALL_NS, p, q, pc, v, w, tc))
    msg = STORE.deserialize_cdr(data, "nav_msgs/msg/Odometry")
    assert _serialize(msg, "nav_msgs/msg/Odometry") == data
    assert (msg.header.frame_id, msg.child_frame_id) == (frame_id, child)
    np.testing.assert_array_equal(msg.pose.covariance, pc)
    np.testing.assert_array_equal(msg.twist.covariance, tc)


def test_the_layout_of_the_facts_sheet() -> None:
    """An Imu in imu_link is 324 bytes, an Odometry odom/base_link 724 (researched sizes)."""
    imu = rosmsg.ImuCdr("imu_link").pack(
        0, (1, 0, 0, 0), [0] * 9, (0,) * 3, [0] * 9, (0,) * 3, [0] * 9
    )
    odom = rosmsg.OdometryCdr("odom", "base_link").pack(
        0, (0,) * 3, (1, 0, 0, 0), [0] * 36, (0,) * 3, (0,) * 3, [0] * 36
    )
    assert (len(imu), len(odom)) == (324, 724)
    assert imu[:4] == b"\x00\x01\x00\x00"


@pytest.mark.parametrize("frame_id", FRAMES[:3])
def test_magnetic_field_bytes_equal_rosbags(frame_id: str) -> None:
    data = bytes(rosmsg.MagneticFieldCdr(frame_id).pack(WALL_NS, (2e-5, -3e-6, 4e-5), range(9)))
    msg = STORE.deserialize_cdr(data, "sensor_msgs/msg/MagneticField")
    assert _serialize(msg, "sensor_msgs/msg/MagneticField") == data
    assert msg.magnetic_field.z == 4e-5


def test_frame_ids_with_nul_are_refused() -> None:
    with pytest.raises(ValueError, match="NUL"):
        rosmsg.ImuCdr("imu\x00link")


def test_sinsd_records_decode_with_rosbags_and_back() -> None:
    raw = rosmsg.ImuRawCdr().pack(
        17, 123_456, WALL_NS, (0.1, -0.2, 0.3), (1.0, 2.0, 9.8), 31.5, 2, 5
    )
    msg = STORE.deserialize_cdr(bytes(raw), "sinsd_msgs/msg/ImuRaw")
    assert _serialize(msg, "sinsd_msgs/msg/ImuRaw") == bytes(raw)
    assert (msg.t_ns, msg.seq, msg.missed, msg.diag, msg.temp_c) == (123_456, 17, 2, 5, 31.5)
    assert rosmsg.decode_imu_raw(raw) == rosmsg.ImuRaw(
        123_456, WALL_NS, 17, (0.1, -0.2, 0.3), (1.0, 2.0, 9.8), 31.5, 2, 5
    )

    mag = rosmsg.MagRawCdr().pack(3, 99, WALL_NS, 250_000, (20.5, -4.0, 41.25))
    msg = STORE.deserialize_cdr(bytes(mag), "sinsd_msgs/msg/MagRaw")
    assert _serialize(msg, "sinsd_msgs/msg/MagRaw") == bytes(mag)
    assert rosmsg.decode_mag_raw(mag).mag_s_uT == (20.5, -4.0, 41.25)

    sol = NavSolution(t_ns=5_000, frame="initial")
    sol.q_nb[:] = Rotation.random(random_state=4).as_quat(scalar_first=True)
    sol.p_n_m[:] = (1.0, 2.0, 3.0)
    sol.flags = 0b1000000000001  # type: ignore[assignment]
    pose = rosmsg.NavPoseCdr("initial").pack(8, sol, WALL_NS)
    msg = STORE.deserialize_cdr(bytes(pose), "sinsd_msgs/msg/NavPose")
    assert _serialize(msg, "sinsd_msgs/msg/NavPose") == bytes(pose)
    assert msg.frame == "initial"
    got = rosmsg.decode_nav_pose(pose)
    assert got.q_nb == tuple(sol.q_nb) and got.p_n_m == (1.0, 2.0, 3.0) and got.flags == 4097


def test_truncated_and_foreign_records_are_refused() -> None:
    raw = bytes(rosmsg.ImuRawCdr().pack(0, 0, 0, (0,) * 3, (0,) * 3, 0.0, 0, 0))
    with pytest.raises(rosmsg.CdrError, match="bytes"):
        rosmsg.decode_imu_raw(raw[:-3])
    with pytest.raises(rosmsg.CdrError, match="little-endian"):
        rosmsg.decode_imu_raw(b"\x00\x00\x00\x00" + raw[4:])
    pose = bytes(rosmsg.NavPoseCdr("enu").pack(0, NavSolution(), 0))
    with pytest.raises(rosmsg.CdrError, match="runs past"):
        rosmsg.decode_nav_pose(pose[:-2])


def _view(frame: str, **kw) -> rosmsg.RosView:
    args = {
        "world_frame_id": "odom",
        "body_frame_id": "base_link",
        "C_bs_imu": np.eye(3),
        "C_bs_mag": np.eye(3),
        "mag_hard_iron_uT": (0.0, 0.0, 0.0),
        "mag_soft_iron": np.eye(3),
    }
    return rosmsg.RosView(frame, **(args | kw))


@pytest.mark.parametrize("seed", range(5))
def test_ned_is_published_as_enu_rep103(seed: int) -> None:
    """The same body (FLU) attitude and position, seen from ENU instead of NED."""
    rng = np.random.default_rng(seed)
    r_nb = Rotation.random(random_state=seed)
    p, v, w = rng.normal(size=3), rng.normal(size=3), rng.normal(size=3)
    var_att, var_p = rng.uniform(1e-4, 1e-2, 3), rng.uniform(0.1, 1, 3)
    data = _view("ned").odometry(WALL_NS, r_nb.as_quat(scalar_first=True), p, v, w, var_att, var_p)
    msg = STORE.deserialize_cdr(bytes(data), "nav_msgs/msg/Odometry")
    C_enu_ned = np.array([[0, 1, 0], [1, 0, 0], [0, 0, -1]])
    o = msg.pose.pose.orientation
    r_got = Rotation.from_quat([o.x, o.y, o.z, o.w])
    np.testing.assert_allclose(r_got.as_matrix(), C_enu_ned @ r_nb.as_matrix(), atol=1e-12)
    assert o.w >= 0
    pos = msg.pose.pose.position
    np.testing.assert_allclose([pos.x, pos.y, pos.z], C_enu_ned @ p, atol=1e-12)
    # The twist is in the body frame: the same for either world frame.
    tw = msg.twist.twist.linear
    np.testing.assert_allclose([tw.x, tw.y, tw.z], r_nb.inv().apply(v), atol=1e-12)
    cov = np.asarray(msg.pose.covariance).reshape(6, 6)
    np.testing.assert_allclose(np.diag(cov), [*var_p[[1, 0, 2]], *var_att[[1, 0, 2]]])
    assert np.count_nonzero(cov - np.diag(np.diag(cov))) == 0


def test_imu_message_is_in_the_body_frame_rep145() -> None:
    # The chip is mounted upside down about x: body = diag(1, -1, -1) · chip.
    C_bs = np.diag([1.0, -1.0, -1.0])
    view = _view("enu", C_bs_imu=C_bs)
    q = Rotation.from_euler("z", 30, degrees=True).as_quat(scalar_first=True)
    data = view.imu(WALL_NS, q, (1e-4, 2e-4, 3e-4), True, (0.1, 0.2, 0.3), (0.0, 0.5, -9.8),
                    (1e-6, 4e-4))  # fmt: skip
    msg = STORE.deserialize_cdr(bytes(data), "sensor_msgs/msg/Imu")
    a = msg.linear_acceleration
    assert (a.x, a.y, a.z) == (0.0, -0.5, 9.8)
    assert msg.header.frame_id == "base_link"
    np.testing.assert_array_equal(np.diag(np.reshape(msg.orientation_covariance, (3, 3))),
                                  [1e-4, 2e-4, 3e-4])  # fmt: skip
    assert msg.angular_velocity_covariance[0] == 1e-6
    assert msg.linear_acceleration_covariance[8] == 4e-4
    # Before the alignment there is no orientation (REP-145: covariance[0] = -1).
    unaligned = view.imu(WALL_NS, q, (0, 0, 0), False, (0, 0, 0), (0, 0, 9.8), (0.0, 0.0))
    msg = STORE.deserialize_cdr(bytes(unaligned), "sensor_msgs/msg/Imu")
    assert msg.orientation_covariance[0] == -1.0


def test_field_message_is_calibrated_in_tesla() -> None:
    hard = np.array([10.0, -5.0, 2.0])
    soft = np.array([[1.1, 0.02, 0.0], [0.02, 0.9, 0.0], [0.0, 0.0, 1.0]])
    C_bs = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    view = _view("enu", C_bs_mag=C_bs, mag_hard_iron_uT=hard, mag_soft_iron=soft)
    m_s = np.array([30.0, 12.0, -40.0])
    msg = STORE.deserialize_cdr(
        bytes(view.magnetic_field(WALL_NS, m_s)), "sensor_msgs/msg/MagneticField"
    )
    f = msg.magnetic_field
    np.testing.assert_allclose([f.x, f.y, f.z], C_bs @ soft @ (m_s - hard) * 1e-6, rtol=1e-14)
    view.set_calibration((0.0, 0.0, 0.0), np.eye(3))
    msg = STORE.deserialize_cdr(
        bytes(view.magnetic_field(WALL_NS, m_s)), "sensor_msgs/msg/MagneticField"
    )
    assert math.isclose(msg.magnetic_field.x, 12e-6)
