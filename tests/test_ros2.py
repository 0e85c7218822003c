"""ROS 2 over Zenoh: keys, tokens and attachments against rmw_zenoh's documented grammar
and zenoh-ext's own serialiser; then a daemon with ``[ros2] enabled`` received as a
rmw_zenoh subscriber would receive it, every message decoded with rosbags."""

from __future__ import annotations

import itertools
import re
import time

import pytest
from daemon_helpers import free_port, start_daemon, stop
from zenoh.ext import Int64, z_serialize

from sinsd import rosmsg
from sinsd.transport import ros2
from sinsd.transport.session import ZenohSettings, open_session

TYPES = {
    "imu": "sensor_msgs/msg/Imu",
    "odom": "nav_msgs/msg/Odometry",
    "mag": "sensor_msgs/msg/MagneticField",
}


STRING_HASH = "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"


def test_data_key_is_rmw_zenohs():
    fq = ros2.fully_qualified("/robot1", "imu/data")
    assert fq == "/robot1/imu/data"
    key = ros2.data_key(0, fq, rosmsg.dds_type_name("sensor_msgs/msg/Imu"),
                        rosmsg.TYPE_HASHES["sensor_msgs/msg/Imu"])  # fmt: skip
    assert key == (
        "0/robot1/imu/data/sensor_msgs::msg::dds_::Imu_/"
        "RIHS01_7d9a00ff131080897a5ec7e26e315954b8eae3353c3f995c55faf71574000b5b"
    )
    assert ros2.fully_qualified("", "odom") == "/odom"
    assert ros2.fully_qualified("/", "/odom") == "/odom"


def test_publisher_token_reproduces_the_rmw_zenoh_documentation():
    token = ros2.publisher_token(
        2, "8b20917502ee955ac4476e0266340d5c", 0, 10, "", "talker", "/chatter",
        "std_msgs::msg::dds_::String_", STRING_HASH, qos="::,7:,:,:,,",
    )  # fmt: skip
    assert token == (
        "@ros2_lv/2/8b20917502ee955ac4476e0266340d5c/0/10/MP/%/%/talker/%chatter/"
        f"std_msgs::msg::dds_::String_/{STRING_HASH}/::,7:,:,:,,"
    )
    node = ros2.node_token(2, "8b20917502ee955ac4476e0266340d5c", 0, "/robot1", "talker")
    assert node == "@ros2_lv/2/8b20917502ee955ac4476e0266340d5c/0/0/NN/%/%robot1/talker"


def test_sensor_qos_differs_from_rmw_zenohs_defaults_only_where_it_must():
    # reliability:durability:history,depth:deadline s,ns:lifespan s,ns:liveliness,s,ns
    rel, dur, hist, deadline, lifespan, live = ros2.QOS_SENSOR_DATA.split(":")
    assert (rel, dur, hist) == ("2", "", ",5")  # best effort, volatile, keep last 5
    assert (deadline, lifespan, live) == (",", ",", ",,")


def test_attachments_are_zenoh_ext_serialisations():
    gid = bytes(range(16))
    assert ros2.attachment(41, 1_797_000_000_123, gid) == z_serialize(
        (Int64(41), Int64(1_797_000_000_123), gid)
    )
    assert ros2.attachment(41, 5, gid, "labelled") == z_serialize(
        ("sequence_number", Int64(41), "source_timestamp", Int64(5), "source_gid", gid)
    )
    assert len(ros2.attachment(0, 0, gid)) == 33
    with pytest.raises(ValueError, match="16 bytes"):
        ros2.attachment(0, 0, b"short")


TOKEN = re.compile(
    r"@ros2_lv/(?P<domain>\d+)/(?P<zid>[0-9a-f]+)/(?P<nid>\d+)/(?P<id>\d+)/(?P<kind>NN|MP)/"
    r"(?P<enclave>[^/]+)/(?P<ns>[^/]+)/(?P<node>[^/]+)"
    r"(/(?P<topic>[^/]+)/(?P<type>[^/]+)/(?P<hash>RIHS01_[0-9a-f]{64})/(?P<qos>[^/]*))?"
)


@pytest.fixture(scope="module")
def ros_daemon(tmp_path_factory):
    """A daemon publishing ROS 2 (domain 7, namespace /robot1, NED nav frame) and what a
    rmw_zenoh subscriber session receives on the exact keys for three seconds."""
    typesys = pytest.importorskip("rosbags.typesys")
    store = typesys.get_typestore(typesys.Stores.ROS2_JAZZY)
    tmp = tmp_path_factory.mktemp("ros2")
    port = free_port()
    cfg = tmp / "sinsd.toml"
    cfg.write_text(
        '[navigation]\nalign_max_s = 1.0\nframe = "ned"\n'
        f'[zenoh]\nlisten = ["tcp/127.0.0.1:{port}"]\nprefix = "sinsd/test{port}"\n'
        f'[daemon]\nstate_directory = "{tmp / "state"}"\npublish_rate_hz = 50\n'
        '[ros2]\nenabled = true\ndomain_id = 7\nnamespace = "/robot1"\n'
        'world_frame_id = "map"\n',
        encoding="utf-8",
    )
    proc = start_daemon(cfg)
    keys = {
        name: ros2.data_key(
            7,
            ros2.fully_qualified("/robot1", topic),
            rosmsg.dds_type_name(t),
            rosmsg.TYPE_HASHES[t],
        )
        for name, topic, t in (
            ("imu", "imu/data", "sensor_msgs/msg/Imu"),
            ("odom", "odom", "nav_msgs/msg/Odometry"),
            ("mag", "imu/mag", "sensor_msgs/msg/MagneticField"),
        )
    }
    got: dict[str, list] = {k: [] for k in keys}
    session = open_session(ZenohSettings.for_client(f"tcp/127.0.0.1:{port}"))
    try:
        subs = [
            session.declare_subscriber(
                key,
                lambda s, n=name: got[n].append(
                    (s.payload.to_bytes(), s.attachment.to_bytes() if s.attachment else None)
                ),
            )
            for name, key in keys.items()
        ]
        deadline = time.monotonic() + 20
        while not got["odom"] and time.monotonic() < deadline:
            time.sleep(0.1)
        time.sleep(3.0)
        tokens = [str(r.ok.key_expr) for r in session.liveliness().get("@ros2_lv/7/**") if r.ok]
        for s in subs:
            s.undeclare()
    finally:
        session.close()
        code, _, err = stop(proc)
    assert code == 0, err
    return got, tokens, store


def test_every_message_decodes_with_rosbags(ros_daemon):
    got, _, store = ros_daemon
    for name, typ in TYPES.items():
        assert len(got[name]) > 50, name
        for payload, _ in got[name]:
            msg = store.deserialize_cdr(payload, typ)
            assert bytes(store.serialize_cdr(msg, typ)) == payload
    odom = store.deserialize_cdr(got["odom"][-1][0], "nav_msgs/msg/Odometry")
    assert (odom.header.frame_id, odom.child_frame_id) == ("map", "base_link")
    # Static scenario, level, body x east: in NED that is yaw 90°; published in ENU
    # (REP-103) the body's attitude is the identity, up to the alignment's error.
    o = odom.pose.pose.orientation
    assert o.w > 0.999
    imu = store.deserialize_cdr(got["imu"][-1][0], "sensor_msgs/msg/Imu")
    assert imu.linear_acceleration.z == pytest.approx(9.8, abs=0.1)  # FLU: up is +z
    assert imu.orientation_covariance[0] > 0  # aligned: a real variance, not -1
    assert imu.angular_velocity_covariance[0] > 0
    mag = store.deserialize_cdr(got["mag"][-1][0], "sensor_msgs/msg/MagneticField")
    assert 20e-6 < abs(mag.magnetic_field.z) < 70e-6  # tesla


def test_every_sample_carries_rmw_zenohs_attachment(ros_daemon):
    got, _, store = ros_daemon
    for name in ("imu", "odom", "mag"):
        seqs, gids = [], set()
        for payload, att in got[name]:
            assert att is not None and len(att) == 33, name
            seq, ts, n, gid = ros2._CURRENT.unpack(att)
            assert n == 16
            seqs.append(seq)
            gids.add(gid)
            msg = store.deserialize_cdr(payload, TYPES[name])
            assert ts == msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
            assert abs(ts - time.time_ns()) < 60 * 10**9  # wall clock
        # One more per put; a put may be dropped on a congested link (best effort).
        assert all(b > a for a, b in itertools.pairwise(seqs)), name
        assert seqs[-1] - seqs[0] + 1 - len(seqs) <= 0.01 * len(seqs), name
        assert len(gids) == 1


def test_liveliness_tokens_show_the_node_and_its_publishers(ros_daemon):
    _, tokens, _ = ros_daemon
    parsed = [TOKEN.fullmatch(t) for t in tokens]
    assert all(parsed), tokens
    kinds = sorted((m["kind"], m["topic"]) for m in parsed)
    assert kinds == [
        ("MP", "%robot1%imu%data"), ("MP", "%robot1%imu%mag"), ("MP", "%robot1%odom"),
        ("NN", None),
    ]  # fmt: skip
    assert {m["ns"] for m in parsed} == {"%robot1"}
    assert {m["node"] for m in parsed} == {"sinsd"}
    assert len({m["zid"] for m in parsed}) == 1
    for m in parsed:
        if m["kind"] == "MP":
            assert m["hash"] in rosmsg.TYPE_HASHES.values()
            assert m["qos"] == ros2.QOS_SENSOR_DATA


def test_bad_ros2_names_are_configuration_errors(tmp_path):
    from sinsd import config

    for key, value in (("namespace", "robot1"), ("imu_topic", "/imu"), ("odom_topic", "1odom"),
                       ("body_frame_id", "base link")):  # fmt: skip
        with pytest.raises(config.ConfigError, match=rf"ros2\.{key}"):
            config.from_mapping({"ros2": {key: value}})
    with pytest.raises(config.ConfigError, match=r"ros2\.domain_id"):
        config.from_mapping({"ros2": {"domain_id": 233}})
