"""Payload layouts against the documented byte offsets (written out here, independently)."""

from __future__ import annotations

import json
import struct

import numpy as np
import pytest

from sinsd.samples import NavFlags, NavSolution
from sinsd.transport import wire


def _header(kind: int, frame: int, aux: int, seq: int, t_ns: int, wall_ns: int) -> bytes:
    out = bytearray(32)
    out[0], out[1], out[2], out[3] = 1, kind, frame, 0
    out[4:8] = aux.to_bytes(4, "little")
    out[8:16] = seq.to_bytes(8, "little")
    out[16:24] = t_ns.to_bytes(8, "little", signed=True)
    out[24:32] = wall_ns.to_bytes(8, "little", signed=True)
    return bytes(out)


def _f64(*values: float) -> bytes:
    return b"".join(struct.pack("<d", v) for v in values)


def _solution() -> NavSolution:
    sol = NavSolution(frame="ned")
    sol.t_ns = 123_456_789_012
    sol.q_nb[:] = [0.5, 0.5, -0.5, 0.5]
    sol.p_n_m[:] = [1.0, -2.0, 3.5]
    sol.v_n_m_s[:] = [0.1, 0.2, -0.3]
    sol.omega_b_rad_s[:] = [0.01, -0.02, 0.03]
    sol.att_var_rad2[:] = [1e-4, 2e-4, 3e-4]
    sol.p_var_m2[:] = [0.5, 0.6, 0.7]
    sol.flags = NavFlags.ALIGNED | NavFlags.MAG_USED | NavFlags.MISSED_INPUT
    return sol


def test_pose_bytes_match_the_documented_layout():
    enc = wire.PoseEncoder("ned")
    enc.seq = 41
    sol = _solution()
    wall = 1_700_000_000_000_000_000
    buf = bytes(enc.pack(sol, wall))
    expected = _header(1, 1, int(sol.flags), 41, sol.t_ns, wall) + _f64(
        *sol.q_nb, *sol.p_n_m, *sol.v_n_m_s, *sol.omega_b_rad_s, *sol.att_var_rad2, *sol.p_var_m2
    )
    assert len(buf) == 184
    assert buf == expected
    assert enc.seq == 42
    msg = wire.decode_pose(buf)
    assert msg.seq == 41 and msg.t_ns == sol.t_ns and msg.wall_ns == wall
    assert msg.frame == "ned"
    assert NavFlags(msg.flags) == sol.flags
    np.testing.assert_array_equal(msg.q_nb, sol.q_nb)
    np.testing.assert_array_equal(msg.p_n_m, sol.p_n_m)
    np.testing.assert_array_equal(msg.v_n_m_s, sol.v_n_m_s)
    np.testing.assert_array_equal(msg.omega_b_rad_s, sol.omega_b_rad_s)
    np.testing.assert_array_equal(msg.att_var_rad2, sol.att_var_rad2)
    np.testing.assert_array_equal(msg.p_var_m2, sol.p_var_m2)


def test_imu_and_mag_bytes_match_the_documented_layout():
    imu = wire.ImuEncoder()
    buf = bytes(imu.pack(10, 20, (0.1, 0.2, 0.3), (0.0, 0.0, 9.8), 25.5, 3))
    assert buf == _header(2, 0, 3, 0, 10, 20) + _f64(0.1, 0.2, 0.3, 0.0, 0.0, 9.8, 25.5)
    m = wire.decode_imu(buf)
    assert (m.seq, m.t_ns, m.wall_ns, m.missed, m.temp_c) == (0, 10, 20, 3, 25.5)
    assert m.omega_s_rad_s == (0.1, 0.2, 0.3) and m.f_s_m_s2 == (0.0, 0.0, 9.8)

    mag = wire.MagEncoder()
    mag.pack(1, 2, (0, 0, 0), 0)
    buf = bytes(mag.pack(-5, 7, (20.0, -3.0, -45.0), 250_000))
    assert buf == _header(3, 0, 250_000, 1, -5, 7) + _f64(20.0, -3.0, -45.0)
    m = wire.decode_mag(buf)
    assert (m.seq, m.t_ns, m.t_sigma_ns, m.mag_s_uT) == (1, -5, 250_000, (20.0, -3.0, -45.0))


def test_decoders_refuse_other_records_and_read_later_versions():
    pose = bytes(wire.PoseEncoder("enu").pack(_solution(), 0))
    imu = bytes(wire.ImuEncoder().pack(1, 1, (0, 0, 0), (0, 0, 0), 0.0, 0))
    with pytest.raises(wire.WireError, match="expected a pose record, got a imu record"):
        wire.decode_pose(imu)
    with pytest.raises(wire.WireError, match="needs 184"):
        wire.decode_pose(pose[:100])
    with pytest.raises(wire.WireError, match="too short"):
        wire.decode_mag(b"")
    with pytest.raises(wire.WireError, match="older than version 1"):
        wire.decode_pose(b"\x00" + pose[1:])
    with pytest.raises(wire.WireError, match="frame code 9"):
        wire.decode_pose(pose[:2] + b"\x09" + pose[3:])
    # A version-2 record appends fields: a version-1 decoder reads its prefix.
    later = b"\x02" + pose[1:] + _f64(1.0, 2.0)
    msg = wire.decode_pose(later)
    assert msg.version == 2 and msg.p_n_m == (1.0, -2.0, 3.5)


def test_status_json_round_trip_and_refusals():
    payload = wire.encode_status({"uptime_s": 1.5, "imu": {"missed": 0}})
    doc = json.loads(payload)
    assert next(iter(doc)) == "version" and doc["version"] == wire.STATUS_VERSION
    assert wire.decode_status(payload) == doc
    with pytest.raises(wire.WireError, match="not UTF-8 JSON"):
        wire.decode_status(b"{")
    with pytest.raises(wire.WireError, match="integer 'version'"):
        wire.decode_status(b"[1, 2]")


def test_the_typed_status_is_this_status_json():
    from sinsd.transport.status import STATUS_VERSION, ImuHealth, Status

    assert STATUS_VERSION == wire.STATUS_VERSION
    # What the daemon publishes (Status.to_json) is a status document to wire's decoder…
    payload = Status(uptime_s=2.5, imu=ImuHealth(samples=500, missed=1)).to_json()
    doc = wire.decode_status(payload)
    assert next(iter(doc)) == "version" and doc["version"] == wire.STATUS_VERSION
    assert doc["uptime_s"] == 2.5 and doc["imu"]["missed"] == 1 and doc["mag"] is None
    # …and a document encoded from a plain dict reads as the typed tree, defaults filled in.
    st = Status.from_json(wire.encode_status({"uptime_s": 1.5, "imu": {"missed": 2}}))
    assert st.uptime_s == 1.5 and st.imu.missed == 2 and st.imu.samples == 0
    assert st.mag is None and st.rates_hz.imu == 0.0
