"""The lockstep fast paths give what the generic code gives: link.Packer's frames are pymavlink's bytes (unsigned
and signed), the PX4 bridge's wire-order values pack to the same frames as its pymavlink messages, the scalar
geodetic conversion matches heli_sitl.frames, and the scalar actuator check keeps the numpy path's rules."""
from __future__ import annotations

import math
import socket

import numpy as np
import pytest

from autopilot_bridge.link import MavLink, Packer, Unpacker, mavlink2
from autopilot_bridge.px4_hil import _SENSOR, _STATE, HomeGeodetic, _quat_from_euler
from autopilot_bridge.testing import px4_encode_sensor, px4_encode_state
from heli_sitl.frames import WGS84_A, WGS84_E2, geodetic_to_ned, ned_to_geodetic, quat_from_euler
from sitl_helpers import build

KEY = bytes(range(32))


def _codec(seq: int, sysid: int = 1, compid: int = 51, key: bytes | None = None, ts: int = 0):
    mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    mav.seq = seq
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.link_id = 3
        mav.signing.timestamp = ts
    return mav


def _sensor_fields(rng):
    f = [int(rng.integers(0, 2**63))] + rng.standard_normal(13).astype(np.float32).astype(float).tolist()
    return f + [int(rng.integers(0, 2**32)), int(rng.integers(0, 256))]


def _state_fields(rng):
    q = rng.standard_normal(4).tolist()
    return [int(rng.integers(0, 2**63)), q, *rng.standard_normal(3).tolist(),
            *(int(v) for v in rng.integers(-2**31, 2**31, 3)), *(int(v) for v in rng.integers(-2**15, 2**15, 3)),
            *(int(v) for v in rng.integers(0, 2**16, 2)), *(int(v) for v in rng.integers(-2**15, 2**15, 3))]


def _flat(fields):
    out = []
    for v in fields:
        out.extend(v if isinstance(v, list) else [v])
    return out


@pytest.mark.parametrize("signed", [False, True])
def test_packer_bytes_equal_pymavlink(signed):
    rng = np.random.default_rng(7)
    cases = []
    for _ in range(300):
        cases.append((mavlink2.MAVLink_hil_sensor_message, _sensor_fields(rng), None))
        cases.append((mavlink2.MAVLink_hil_state_quaternion_message, _state_fields(rng), None))
        c = rng.uniform(-1, 1, 16).tolist()
        # wire order of HIL_ACTUATOR_CONTROLS differs from the declaration order (time, flags, controls, mode)
        t, mode, flags = int(rng.integers(0, 2**63)), int(rng.integers(0, 256)), int(rng.integers(0, 2**63))
        cases.append((mavlink2.MAVLink_hil_actuator_controls_message, [t, c, mode, flags], [t, flags, *c, mode]))
    # trailing zeros are cut (MAVLink 2), an all-zero payload keeps one byte
    cases.append((mavlink2.MAVLink_hil_sensor_message, [0] * 16, None))
    cases.append((mavlink2.MAVLink_hil_sensor_message, [5] + [0.0] * 13 + [0, 0], None))
    cases.append((mavlink2.MAVLink_hil_sensor_message, [0] * 15 + [1], None))
    n_short = 0
    for i, (cls, fields, wire) in enumerate(cases):
        seq, sysid, compid, ts = i % 256, 1 + i % 250, i % 200, 10**9 + 17 * i
        ref_mav = _codec(seq, sysid, compid, KEY if signed else None, ts)
        fast_mav = _codec(seq, sysid, compid, KEY if signed else None, ts)
        ref = cls(*fields).pack(ref_mav)
        fast = Packer(cls).pack(fast_mav, wire if wire is not None else _flat(fields))
        assert fast == ref, (cls.msgname, i)
        assert fast_mav.signing.timestamp == ref_mav.signing.timestamp == (ts + 1 if signed else 0)
        n_short += len(ref) < 12 + cls.unpacker.size + (13 if signed else 0)
        # and pymavlink reads the frame back (signature checked when signed)
        rx = _codec(0, key=KEY if signed else None)
        m = rx.parse_char(fast)
        assert m is not None and m.get_type() == cls.msgname and m.get_signed() == signed
    assert n_short >= 3   # the truncation cases were exercised


@pytest.mark.network
def test_send_values_on_the_wire_equals_pymavlink_send():
    """Through a real TCP link: a mix of send() and send_values() writes pymavlink's bytes and sequence numbers."""
    srv = MavLink("tcpin:127.0.0.1:0", system_id=1, component_id=51)
    cli = socket.create_connection(("127.0.0.1", srv.local_port), timeout=2.0)
    try:
        for _ in range(100):
            srv.poll()
            if srv.connected:
                break
            srv.wait_readable(0.02)
        assert srv.connected
        rng = np.random.default_rng(3)
        ref_mav = _codec(srv.mav.seq, 1, 51)
        expected = b""
        for i in range(600):      # wraps the 8-bit sequence number twice
            sf, st = _sensor_fields(rng), _state_fields(rng)
            if i % 3 == 0:
                srv.begin_batch()
            if i % 2:
                assert srv.send(mavlink2.MAVLink_hil_sensor_message(*sf))
            else:
                assert srv.send_values(_SENSOR, sf)
            assert srv.send_values(_STATE, _flat(st))
            if i % 3 == 0:
                assert srv.end_batch()
            for cls, f in ((mavlink2.MAVLink_hil_sensor_message, sf),
                           (mavlink2.MAVLink_hil_state_quaternion_message, st)):
                buf = cls(*f).pack(ref_mav)
                ref_mav.seq = (ref_mav.seq + 1) % 256
                expected += buf
        got = b""
        while len(got) < len(expected):
            got += cli.recv(65536)
        assert got == expected
        assert srv.counters.tx_msgs == 1200 and srv.mav.total_packets_sent == 1200
        assert srv.mav.total_bytes_sent == len(expected) == srv.counters.tx_bytes
    finally:
        cli.close()
        srv.close()


@pytest.mark.network
def test_send_values_without_peer_is_a_counted_drop():
    srv = MavLink("tcpin:127.0.0.1:0")
    try:
        seq = srv.mav.seq
        assert not srv.send_values(_SENSOR, [1] + [0.0] * 13 + [0, 0])
        assert srv.counters.tx_dropped == 1 and srv.mav.seq == seq
    finally:
        srv.close()


@pytest.mark.network
def test_bridge_values_pack_like_its_pymavlink_messages():
    """Frames of a real (afap) loop run, plus IMU values beyond PX4's clip limits: sensor_values / state_values
    give the bytes of the pymavlink references px4_encode_sensor / px4_encode_state."""
    s = build("--autopilot", "px4", "--px4", "tcpin:127.0.0.1:0", "--gcs", "none", "--pacing", "afap")
    try:
        px4 = s.extra["px4"]
        frames = [s.loop.step_frame() for _ in range(300)]
        imu = frames[-1].imu
        wild = imu.__class__(np.array([200.0, -200.0, 1.0]), np.array([-40.0, 40.0, math.nan]),
                             imu.mag_frd_gauss, imu.abs_pressure_hpa, imu.diff_pressure_hpa, imu.pressure_alt_m,
                             imu.temperature_c)
        frames.append(frames[-1].__class__(**{**frames[-1].__dict__, "imu": wild, "step": None}))
        for f in frames:
            for enc, values, packer in ((px4_encode_sensor, px4.sensor_values, _SENSOR),
                                        (px4_encode_state, px4.state_values, _STATE)):
                a, b = _codec(9), _codec(9)
                assert Packer.pack(packer, b, values(f)) == enc(px4, f).pack(a)
        v = px4.sensor_values(frames[-1])
        assert v[1:4] == (16 * 9.80665, -16 * 9.80665, 1.0)
        assert v[4] == -math.radians(2000.0) and v[5] == math.radians(2000.0) and math.isnan(v[6])
    finally:
        s.close()


def _numpy_geodetic(n, e, d, lat0_deg, lon0_deg, alt0_m):
    """An independent reference: the ECEF point by numpy's matrix product, the same WGS-84 fixed point in
    CPython floats (CPython's math.hypot, not the compiled one)."""
    lat0, lon0 = math.radians(lat0_deg), math.radians(lon0_deg)
    sl0, cl0, so0, co0 = math.sin(lat0), math.cos(lat0), math.sin(lon0), math.cos(lon0)
    n0 = WGS84_A / math.sqrt(1 - WGS84_E2 * sl0 * sl0)
    o = np.array([(n0 + alt0_m) * cl0 * co0, (n0 + alt0_m) * cl0 * so0, (n0 * (1 - WGS84_E2) + alt0_m) * sl0])
    rot = np.array([[-sl0 * co0, -sl0 * so0, cl0], [-so0, co0, 0.0], [-cl0 * co0, -cl0 * so0, -sl0]])
    x, y, z = o + rot.T @ np.array([n, e, d])
    lon, p = math.atan2(y, x), math.hypot(x, y)
    lat = math.atan2(z, p * (1 - WGS84_E2))
    for _ in range(8):
        sl = math.sin(lat)
        nn = WGS84_A / math.sqrt(1 - WGS84_E2 * sl * sl)
        lat = math.atan2(z, p * (1 - WGS84_E2 * nn / (nn + p / math.cos(lat) - nn)))
    sl = math.sin(lat)
    return math.degrees(lat), math.degrees(lon), p / math.cos(lat) - WGS84_A / math.sqrt(1 - WGS84_E2 * sl * sl)


def test_home_geodetic_is_frames_geodetic():
    """One ECEF -> geodetic implementation (frames.geodetic_about): the bridge's fixed-home HomeGeodetic gives
    ned_to_geodetic's numbers exactly; both agree with an independent numpy / CPython reference to a few ulp
    (its matrix product and math.hypot round differently in the last bits), the degE7 / mm integers equal, and
    geodetic_to_ned takes the point back."""
    rng = np.random.default_rng(11)
    for home in ((47.397742, 8.545594, 488.0), (-33.9, 151.2, 5.0), (78.2, 15.6, 0.0), (0.0, -179.9, 1000.0)):
        g = HomeGeodetic(*home)
        for _ in range(2000):
            n, e, d = (rng.standard_normal(3) * rng.choice([1.0, 100.0, 1e4])).tolist()
            mine, ref = g(n, e, d), ned_to_geodetic(n, e, d, *home)
            assert mine == ref
            other = _numpy_geodetic(n, e, d, *home)
            assert mine[0] == pytest.approx(other[0], abs=1e-12) and mine[1] == pytest.approx(other[1], abs=1e-12)
            assert mine[2] == pytest.approx(other[2], abs=1e-8)
            assert round(mine[0] * 1e7) == round(other[0] * 1e7) and round(mine[1] * 1e7) == round(other[1] * 1e7)
            assert round(mine[2] * 1000) == round(other[2] * 1000)
            assert np.allclose(geodetic_to_ned(*mine, *home), (n, e, d), atol=1e-6)
    # at the home point itself: the home
    lat, lon, alt = HomeGeodetic(47.397742, 8.545594, 488.0)(0.0, 0.0, 0.0)
    assert (lat, lon, alt) == pytest.approx((47.397742, 8.545594, 488.0), abs=1e-9)


def test_scalar_quaternion_equals_frames():
    rng = np.random.default_rng(5)
    for phi, theta, psi in rng.uniform(-4, 4, (5000, 3)).tolist():
        assert _quat_from_euler(phi, theta, psi) == tuple(quat_from_euler(phi, theta, psi).tolist())


@pytest.mark.network
def test_actuator_check_scalar_path_rules():
    """The scalar check of a decoded HIL_ACTUATOR_CONTROLS: clip to [-1, 1], NaN / inf rejected and counted,
    wrong length rejected (numpy path), as before."""
    s = build("--autopilot", "px4", "--px4", "tcpin:127.0.0.1:0", "--gcs", "none", "--pacing", "afap")
    try:
        px4 = s.extra["px4"]
        c = [0.5, 1.5, -3.0, -0.0, 1.0, -1.0] + [0.25] * 10
        px4._on_actuators(mavlink2.MAVLink_hil_actuator_controls_message(1, c, 128, 1))
        assert isinstance(px4.hil.controls, np.ndarray)
        assert px4.hil.controls.tolist() == np.clip(np.array(c), -1, 1).tolist()
        assert math.copysign(1.0, px4.hil.controls[3]) == -1.0
        for bad in ([math.nan] + [0.0] * 15, [0.0] * 15 + [math.inf], [0.0] * 15):
            px4._on_actuators(mavlink2.MAVLink_hil_actuator_controls_message(2, bad, 128, 1))
        assert px4.counters.actuator_rejected == 3 and px4.counters.actuator_msgs == 1
        assert px4.hil.controls.tolist() == np.clip(np.array(c), -1, 1).tolist()   # the last good one kept
    finally:
        s.close()


def _attrs(m):
    h = m.get_header()
    return (m.get_type(), m.to_dict(), bytes(m.get_msgbuf()), bytes(m.get_payload()), m.get_crc(), m.get_signed(),
            type(m), type(m.get_msgbuf()), (h.msgId, h.incompat_flags, h.compat_flags, h.mlen, h.seq, h.srcSystem,
                                            h.srcComponent))


def test_unpacker_gives_pymavlink_decode():
    rng = np.random.default_rng(21)
    u = Unpacker(mavlink2.MAVLink_hil_actuator_controls_message)
    tx = _codec(0, 1, 1)
    for i in range(500):
        tx.seq, tx.srcSystem, tx.srcComponent = i % 256, 1 + i % 254, i % 256
        c = (rng.uniform(-1, 1, 16) * (rng.random(16) < 0.5)).tolist()   # zeros: varied truncated lengths
        if i % 50 == 0:
            c = [0.0] * 16
        mode, flags = int(rng.integers(0, 256)), int(rng.integers(0, 2)) * int(rng.integers(0, 2**40))
        frame = mavlink2.MAVLink_hil_actuator_controls_message(int(rng.integers(0, 2**63)), c, mode, flags).pack(tx)
        ref = _codec(0).parse_char(frame)
        pad = b"\x01\x02" + frame + b"\x03"
        mine = u.decode(pad, 2, 2 + len(frame))
        assert _attrs(mine) == _attrs(ref)
        assert mine.controls == ref.controls and mine.mode == ref.mode and mine.flags == ref.flags
        bad = bytearray(frame)
        bad[12] ^= 0x40
        assert u.decode(bytes(bad), 0, len(bad)) is None          # bad CRC: left to pymavlink


class _CountingUnpacker(Unpacker):
    __slots__ = ("taken",)

    def decode(self, data, i, end):
        m = super().decode(data, i, end)
        self.taken += m is not None
        return m


def _messages(stream, fast: bool, chunk: int = 0):
    srv = MavLink("udpin:127.0.0.1:0")   # the parser only: bytes handed to _parse as a TCP read would give them
    try:
        u = _CountingUnpacker(mavlink2.MAVLink_hil_actuator_controls_message)
        u.taken = 0
        if fast:
            srv._fast_rx[u.msg_id] = u
        out, tapped = [], []
        srv.tap = lambda f, outgoing: tapped.append(bytes(f))
        reads = stream if isinstance(stream, list) else [stream[k:k + chunk] for k in range(0, len(stream), chunk)]
        for data in reads:
            srv._parse(data, out)
        return [_attrs(m) for m in out], tapped, srv.counters.as_dict(), u.taken
    finally:
        srv.close()


@pytest.mark.network
def test_link_fast_decode_same_messages_and_counters():
    """A stream of answers, other messages, garbage, bad CRC, false frame starts and a signed frame, cut into
    reads of several sizes: the fast decode gives the same messages, taps and reject counters as pymavlink."""
    rng = np.random.default_rng(4)
    tx = _codec(0, 1, 1)
    stx = _codec(0, 1, 1, key=KEY, ts=5)
    parts = []
    for i in range(400):
        r = rng.random()
        c = rng.uniform(-1, 1, 16).tolist()
        msg = mavlink2.MAVLink_hil_actuator_controls_message(i, c, 128, 1)
        if r < 0.5:
            parts.append(msg.pack(tx))
        elif r < 0.6:
            parts.append(mavlink2.MAVLink_heartbeat_message(6, 12, 0, 0, 3, 3).pack(tx))
        elif r < 0.7:
            parts.append(rng.bytes(int(rng.integers(1, 40))))
        elif r < 0.8:
            b = bytearray(msg.pack(tx))
            b[-1] ^= 0xFF
            parts.append(bytes(b))
        elif r < 0.9:
            parts.append(b"\xfd" + rng.bytes(3))
        else:
            parts.append(msg.pack(stx))
        tx.seq = (tx.seq + 1) % 256
    stream = b"".join(parts)
    for chunk in (len(stream), 4096, 300, 61):
        ref = _messages(stream, False, chunk)
        fast = _messages(stream, True, chunk)
        assert fast[:3] == ref[:3]
        assert ref[2]["rx_msgs"] > 200 and ref[2]["rx_bad_crc"] > 10 and ref[3] == 0
    # one read per part (as the peer wrote them): the fast decode takes answers between the rejects
    ref, fast = _messages(parts, False), _messages(parts, True)
    assert fast[:3] == ref[:3] and 50 < fast[3] < len(ref[0])
    # reads that start on frame boundaries (a lockstep link): the fast decode takes every answer
    answers = [mavlink2.MAVLink_hil_actuator_controls_message(i, [0.1] * 16, 128, 1).pack(tx) for i in range(50)]
    stream = b"".join(answers)
    ref, fast = _messages(stream, False, len(answers[0])), _messages(stream, True, len(answers[0]))
    assert fast[:3] == ref[:3] and fast[3] == 50 and len(ref[0]) == 50


def test_test_autopilot_codec_equals_pymavlink():
    """The test autopilot's own framing (tests/px4_test_autopilot.py): its HIL_ACTUATOR_CONTROLS bytes are
    pymavlink's, and its reader gives pymavlink's messages for the sensor stream, handing anything else on."""
    from px4_test_autopilot import Px4TestAutopilot, pack_actuator_controls, read_plain_frames
    rng = np.random.default_rng(8)
    for i in range(300):
        a, b = _codec(i % 256, 1 + i % 200, i % 256), _codec(i % 256, 1 + i % 200, i % 256)
        c = (rng.uniform(-1, 1, 16) * (rng.random(16) < 0.6)).tolist()
        t, mode, flags = int(rng.integers(0, 2**63)), int(rng.integers(0, 256)), int(rng.integers(0, 2))
        if i % 40 == 0:
            c, mode, flags = [0.0] * 16, 0, 0
        assert pack_actuator_controls(a, t, c, mode, flags) == \
            mavlink2.MAVLink_hil_actuator_controls_message(t, c, mode, flags).pack(b)
    tx = _codec(0)
    parts = []
    for i in range(300):
        r = rng.random()
        if r < 0.4:
            parts.append(mavlink2.MAVLink_hil_sensor_message(*_sensor_fields(rng)).pack(tx))
        elif r < 0.8:
            parts.append(mavlink2.MAVLink_hil_state_quaternion_message(*_state_fields(rng)).pack(tx))
        elif r < 0.9:
            parts.append(mavlink2.MAVLink_heartbeat_message(4, 8, 0, 0, 4, 3).pack(tx))
        else:
            b = bytearray(mavlink2.MAVLink_hil_sensor_message(*_sensor_fields(rng)).pack(tx))
            b[-2] ^= 1
            parts.append(bytes(b))
        tx.seq = (tx.seq + 1) % 256
    stream = b"".join(parts)

    def key(m):
        # the fields (what the autopilot reads; its objects carry no frame bytes or header)
        return ("BAD_DATA", bytes(m.data)) if m.get_type() == "BAD_DATA" else (m.get_type(), m.to_dict(), type(m))

    rx = _codec(0)
    rx.robust_parsing = True     # as the test autopilot's own codec
    ref = [key(m) for m in (rx.parse_buffer(stream) or [])]
    msgs, used = read_plain_frames(stream)
    assert 0 < used < len(stream) and [key(m) for m in msgs] == ref[:len(msgs)]
    for reads in ([stream], parts, [stream[k:k + 97] for k in range(0, len(stream), 97)]):
        ap = Px4TestAutopilot(0)
        got = []
        for data in reads:
            got += [key(m) for m in ap._parse(data)]
        assert got == ref
    assert sum(r[0] == "HIL_SENSOR" for r in ref) > 100 and sum(r[0] == "BAD_DATA" for r in ref) > 10


def test_compiled_pose_is_the_interpreted_one_bit_for_bit():
    """state_values' compiled pose (quaternion and geodetic position) gives exactly the numbers of the same
    code interpreted by CPython (py_func): numba contracts or reorders nothing."""
    from autopilot_bridge.px4_hil import _pose
    rng = np.random.default_rng(3)
    g = HomeGeodetic(47.397742, 8.545594, 488.0)
    for _ in range(3000):
        v = (rng.normal(size=6) * rng.choice([0.5, 50.0, 5e3])).tolist()
        assert _pose(*v, g.o, g.r) == _pose.py_func(*v, g.o, g.r)
