"""The compiled lockstep frame gives what the Python references give, bit for bit: the actuator scanner =
pymavlink's decode + clamp_counted, the compiled mixer = Px4HeliMixer.actuators_to_delta + the arming rule,
the compiled HIL_STATE_QUATERNION / HIL_SENSOR = link.Packer of the bridge's values (decoded by pymavlink), the
loop's fused step = Simulator.step + SensorSuite.imu, and a whole lockstep session over a real socket sends
the same bytes and ends in the same state with every compiled path on as with every one off."""
from __future__ import annotations

import math
import socket

import numpy as np
import pytest

from autopilot_bridge import px4_kernels as K
from autopilot_bridge.link import Packer, mavlink2
from autopilot_bridge.px4_hil import _SENSOR, _STATE
from autopilot_bridge.testing import px4_encode_sensor, px4_encode_state
from autopilot_bridge.swashplate import load_px4_mixer
from heli_sitl.frames import WGS84_A, WGS84_E2, geodetic_about, home_ecef, ned_to_geodetic
from heli_sitl.jit import njit
from heli_sitl.state import N_STATE, POS, VEL
from heli_sitl.limits import clamp_counted
from heli_sitl.loop import Command, _fusable
from px4_test_autopilot import pack_actuator_controls, read_plain_frames
from sitl_helpers import build

ACT = mavlink2.MAVLink_hil_actuator_controls_message


def _controls(rng, k):
    c = rng.uniform(-1.3, 1.3, 16)
    c[rng.random(16) < 0.3] = 0.0                       # trailing zeros: payloads cut short on the wire
    if k % 5 == 1:
        c[rng.integers(16)] = rng.choice([math.nan, math.inf, -math.inf])
    if k % 7 == 2:
        c[:] = 0.0
    return c.astype(np.float32).astype(float).tolist()


def test_scanner_equals_pymavlink_decode_and_clamp_counted():
    rng = np.random.default_rng(5)
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    dec = mavlink2.MAVLink(None)
    rec_i, rec_c = np.zeros((K.MAX_RECORDS, 7), np.int64), np.zeros((K.MAX_RECORDS, 16))
    checked = 0
    for k in range(400):
        frames, ref = [], []
        for j in range(int(rng.integers(1, 4))):
            t = int(rng.integers(0, 2**64, dtype=np.uint64)) if j == 1 else int(rng.integers(0, 2**40))
            c = _controls(rng, k + j)
            mode, flags = int(rng.integers(0, 256)), int(rng.integers(0, 2**64, dtype=np.uint64))
            frames.append(pack_actuator_controls(mav, t, c, mode, flags))
            mav.seq = (mav.seq + 1) % 256
            m = dec.decode(bytearray(frames[-1]))
            vals, clamped, bad = clamp_counted(m.controls, -1.0, 1.0)
            ref.append((m.time_usec, vals, m.mode, m.flags & 1, clamped, bad))
        tail = b""
        if k % 3 == 0:      # then something the scanner must leave: a heartbeat, a bad CRC, a cut frame
            choice = k % 9
            if choice == 0:
                tail = mav.heartbeat_encode(2, 12, 0, 0, 0).pack(mav)
            elif choice == 3:
                bad = bytearray(pack_actuator_controls(mav, 1, [0.5] * 16, 1, 1))
                bad[-1] ^= 0xFF
                tail = bytes(bad)
            else:
                tail = pack_actuator_controls(mav, 1, [0.5] * 16, 1, 1)[:-3]
        buf = np.frombuffer(bytearray(b"".join(frames) + tail + bytes(8)), np.uint8)
        n = len(buf) - 8
        got = K.scan_actuators(buf, n, rec_i, rec_c)
        assert got == len(frames)
        assert rec_i[got - 1, 5] == n - len(tail)
        for j, (t, vals, mode, lock, clamped, bad) in enumerate(ref):
            assert (int(rec_i[j, 6]) & 0xFFFFFFFFFFFFFFFF) == t
            assert rec_i[j, 0] == mode and rec_i[j, 1] == lock and rec_i[j, 2] == clamped and rec_i[j, 3] == bad
            np.testing.assert_array_equal(rec_c[j], vals)
            assert [math.copysign(1, v) for v in rec_c[j]] == [math.copysign(1, v) for v in vals]
            checked += 1
    assert checked > 700


@pytest.mark.parametrize("airframe", [10, 11])
def test_compiled_mixer_equals_python_mixer(airframe):
    mixer = load_px4_mixer(CA_AIRFRAME=airframe, CA_SV_CS1_TRIM=0.03, CA_SP0_COUNT=3)
    mi, mf = K.mixer_config(mixer)
    rng = np.random.default_rng(airframe)
    u = np.zeros(5)
    for k in range(3000):
        c = rng.uniform(-1.0, 1.0, 16)
        if k % 4 == 0:
            c[mixer.ch_motor1] = rng.uniform(0.0, 0.1)      # around the ESC cut-off
        armed = bool(k % 3)
        K.mix_px4(c, armed, mi, mf, u)
        delta, throttle = mixer.actuators_to_delta(c)
        throttle = float(throttle) if armed else 0.0
        assert u[:4].tolist() == np.asarray(delta, dtype=float).tolist()
        assert u[4] == min(max(throttle, 0.0), 1.0)


def test_compiled_state_sensor_frames_equal_packer_and_pymavlink():
    """Frames of a real loop run, states pushed to the integer limits and IMU values beyond PX4's clip
    limits: the compiled frames are Packer's bytes of the bridge's values, and pymavlink decodes them."""
    s = build("--autopilot", "px4", "--px4", "tcpin:127.0.0.1:0", "--gcs", "none", "--pacing", "afap")
    try:
        px4 = s.extra["px4"]
        frames = [s.loop.step_frame() for _ in range(200)]
        rng = np.random.default_rng(2)
        for _ in range(200):
            f = frames[int(rng.integers(len(frames)))]
            x = f.state * (1 + rng.normal(size=f.state.size) * rng.choice([0.0, 1.0, 1e3]))
            imu_v = f.imu.values * (1 + rng.normal(size=13) * rng.choice([0.0, 1.0, 100.0]))
            imu = type(f.imu)(imu_v[0:3], imu_v[3:6], imu_v[6:9], *imu_v[9:13].tolist(), imu_v)
            frames.append(type(f)(**{**f.__dict__, "state": x, "imu": imu}))
        dec = mavlink2.MAVLink(None)
        hdr, tx = px4._tx_hdr, px4._tx
        for k, f in enumerate(frames):
            seq, state_on = k % 256, k % 3 != 0
            hdr[:6] = (f.time_usec, seq, 7, 51, px4.fields_updated, state_on)
            end = K.encode_state_sensor(f.state, f.step.out, f.imu.values, px4._geo, hdr, tx)
            a = int(hdr[K.H_STATE_END])
            mav = mavlink2.MAVLink(None, srcSystem=7, srcComponent=51)
            mav.seq = seq
            want = b""
            if state_on:
                want = Packer.pack(_STATE, mav, px4.state_values(f))
                mav.seq = (seq + 1) % 256
            want += Packer.pack(_SENSOR, mav, px4.sensor_values(f))
            assert bytes(tx[:end]) == want
            sensor = dec.decode(bytearray(tx[a:end]))       # pymavlink takes the frame (CRC, length)
            assert sensor.get_type() == "HIL_SENSOR" and sensor.time_usec == f.time_usec
            assert sensor.get_seq() == (seq + state_on) % 256
            if state_on:
                assert dec.decode(bytearray(tx[:a])).get_type() == "HIL_STATE_QUATERNION"
            if k < 200:     # the loop's own frames: pymavlink's encoder gives the same bytes
                ref = mavlink2.MAVLink(None, srcSystem=7, srcComponent=51)
                ref.seq = seq
                want = px4_encode_state(px4, f).pack(ref) if state_on else b""
                ref.seq = (seq + state_on) % 256
                assert bytes(tx[:end]) == want + px4_encode_sensor(px4, f).pack(ref)
    finally:
        s.close()


def test_fused_step_equals_simulator_step_and_imu():
    a = build("--autopilot", "none", "--gcs", "none", "--pacing", "afap", "--seed", "4")
    b = build("--autopilot", "none", "--gcs", "none", "--pacing", "afap", "--seed", "4")
    try:
        assert _fusable(a.sim, a.loop.sensors)
        b.sim.step = b.sim.step                    # replaced on the instance: the generic calls
        assert not _fusable(b.sim, b.loop.sensors)
        rng = np.random.default_rng(1)
        for k in range(600):
            cmd = rng.normal(size=4) * 0.05
            thr = float(rng.uniform(0.0, 1.0)) if k > 10 else 0.0
            for s in (a, b):
                s.loop._default = lambda t, c=cmd, th=thr: Command(c, th, "test", True)
            fa, fb = a.loop.step_frame(), b.loop.step_frame()
            assert fa.state.tobytes() == fb.state.tobytes() and fa.step.out.tobytes() == fb.step.out.tobytes()
            for name in ("accel_frd", "gyro_frd", "mag_frd_gauss"):
                assert getattr(fa.imu, name).tobytes() == getattr(fb.imu, name).tobytes()
            assert (fa.imu.abs_pressure_hpa, fa.imu.pressure_alt_m, fa.imu.temperature_c, fa.imu.diff_pressure_hpa) \
                == (fb.imu.abs_pressure_hpa, fb.imu.pressure_alt_m, fb.imu.temperature_c, fb.imu.diff_pressure_hpa)
            assert fa.t_s == fb.t_s and a.sim.t == b.sim.t
        assert a.loop.sensors.rng.standard_normal() == b.loop.sensors.rng.standard_normal()
        with pytest.raises(ValueError, match="non-finite"):
            a.loop._default = lambda t: Command(np.array([math.nan, 0, 0, 0]), 0.5, "t", True)
            a.loop.step_frame()
    finally:
        a.close()
        b.close()


def _session(compiled: bool, n: int = 700):
    """A lockstep session over a real socket, one thread: the client answers every HIL_SENSOR (its controls a
    function of the sensor, boot reads of 5 sensors first); -> (every byte the client got, end state, counters)."""
    s = build("--autopilot", "px4", "--px4", "tcpin:127.0.0.1:0", "--gcs", "none")
    px4 = s.extra["px4"]
    if not compiled:
        px4.link.fast_scan = None
        px4._mix = None
        s.sim.step = s.sim.step
    c = socket.create_connection(("127.0.0.1", px4.link.local_port), timeout=5.0)
    c.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    got, buf = bytearray(), bytearray()
    try:
        s.loop.step_frame()
        sensors = 0
        while sensors < n:
            last = None
            while last is None:
                data = c.recv(65536)
                got += data
                buf += data
                while len(buf) >= 12:
                    msgs, used = read_plain_frames(bytes(buf))
                    if used:
                        last = ([m for m in msgs if m.get_type() == "HIL_SENSOR"] or [last])[-1]
                        del buf[:used]
                    elif len(buf) >= 12 + buf[1]:
                        del buf[:12 + buf[1]]      # a frame of another kind (HEARTBEAT, HIL_GPS)
                    else:
                        break
            sensors += 1
            if sensors > 5:
                t = last.time_usec
                ctrl = [min(1.0, 0.2 + sensors / 400), 0.3, 0.01 * (last.zacc + 9.8), -0.02, 1.4] + [0.0] * 10 + [-3.0]
                c.sendall(pack_actuator_controls(mav, t, ctrl, 129 if sensors > 50 else 1, 1))
                mav.seq = (mav.seq + 1) % 256
                if sensors % 97 == 0:       # a stale answer too (an older sensor's stamp): counted, no step
                    c.sendall(pack_actuator_controls(mav, t - 4000, ctrl, 129, 1))
                    mav.seq = (mav.seq + 1) % 256
            s.loop.step_frame()
        engaged = (int(px4._rec_i[0, 5]) > 0, bool(np.any(px4._u)), _fusable(s.sim, s.loop.sensors))
        return (bytes(got), s.sim.state, px4.counters.as_dict(), px4.link.counters.as_dict(), s.loop.stats.frames,
                engaged)
    finally:
        c.close()
        s.close()


def test_lockstep_session_bytes_and_state_equal_with_and_without_compiled_paths():
    a, b = _session(True), _session(False)
    assert a[0] == b[0] and len(a[0]) > 700 * 60
    assert a[1].tobytes() == b[1].tobytes()
    assert a[2] == b[2] and a[3] == b[3] and a[4] == b[4]
    assert a[5] == (True, True, True) and b[5] == (False, False, False)   # the compiled paths ran, or none
    assert a[2]["actuator_clamped"] > 0 and a[2]["actuator_stale"] > 0 and a[2]["gps_sent"] > 20


def _gps_reference(sens, t_s, x, w):
    """SensorSuite.gps's arithmetic in numpy as it was written before it was compiled (the Gauss-Markov error,
    frames.ned_to_geodetic, the velocity noise), on the draws w (6,)."""
    p = sens.profile
    dt = 0.0 if sens._gps_t is None else max(t_s - sens._gps_t, 0.0)
    a = math.exp(-dt / p.gps_pos_tau_s)
    sig = np.array([p.gps_pos_std_h_m, p.gps_pos_std_h_m, p.gps_pos_std_v_m])
    err = a * sens._gps_err + sig * math.sqrt(max(1.0 - a * a, 0.0)) * w[:3]
    n, e, d = x[POS] + err
    lat, lon, alt = ned_to_geodetic(n, e, d, *sens.home)
    return np.array([lat, lon, alt, *(x[VEL] + w[3:] * p.gps_vel_std_m_s)]), err


def test_compiled_gps_sample_equals_its_numpy_arithmetic():
    from heli_sitl.sensors import SensorSuite
    rng = np.random.default_rng(5)
    sens = SensorSuite("jmavsim", rng=np.random.default_rng(1), home=(-33.9, 151.2, 5.0))
    for k in range(400):
        x = np.zeros(N_STATE)
        x[POS] = rng.standard_normal(3) * rng.choice([1.0, 300.0])
        x[VEL] = rng.standard_normal(3) * 5.0
        t = 0.1 * k + (0.0 if k % 7 else 1e-3)
        state = sens.rng.bit_generator.state
        w = sens.rng.standard_normal(6)
        sens.rng.bit_generator.state = state
        want, err = _gps_reference(sens, t, x, w)
        g = sens.gps(t, x)
        got = np.array([g.lat_deg, g.lon_deg, g.alt_m, *g.v_ned])
        assert got.tobytes() == want.tobytes() and sens._gps_err.tobytes() == err.tobytes()


@pytest.mark.network
def test_compiled_hil_gps_equals_pymavlink():
    """px4_kernels.encode_gps = the bridge's HIL_GPS (pymavlink's hil_gps_encode + pack) on the GPS samples of a
    run and on velocities around the course-over-ground threshold and the field limits."""
    s = build("--autopilot", "px4", "--px4", "tcpin:127.0.0.1:0", "--gcs", "none", "--pacing", "afap")
    try:
        px4 = s.extra["px4"]
        frames = [f for f in (s.loop.step_frame() for _ in range(500)) if f.gps is not None]
        rng = np.random.default_rng(3)
        g0 = frames[-1].gps
        for v in [(0.0, 0.0, 0.0), (0.03, -0.03, 1.0), (0.0354, 0.0354, 0.0), (-0.05, 0.0, 0.0), (400.0, -400.0, 9.0),
                  *(rng.standard_normal((40, 3)) * 3.0).tolist()]:
            frames.append(frames[-1].__class__(**{**frames[-1].__dict__, "gps": g0.__class__(
                **{**g0.__dict__, "v_ned": np.array(v)})}))
        tx = np.zeros(K.GPS_BYTES, np.uint8)
        for i, f in enumerate(frames):
            g = f.gps
            ref = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
            ref.seq = i % 256
            want = px4.encode_gps(f).pack(ref)
            end = K.encode_gps(tx, 0, i % 256, 1, 1, px4.unix_epoch_us + f.time_usec, int(g.fix_type), g.lat_deg,
                               g.lon_deg, g.alt_m, g.eph_m, g.epv_m, *(float(v) for v in g.v_ned), int(g.satellites))
            assert bytes(tx[:end]) == want, i
        assert len(frames) > 60
    finally:
        s.close()


def test_compiled_heartbeat_equals_pymavlink():
    """px4_kernels.encode_heartbeat = link.heartbeat's message (pymavlink's heartbeat_encode + pack) for the
    bridge's HEARTBEAT and for other field values, sequence numbers and ids."""
    tx = np.zeros(K.HB_BYTES + 3, np.uint8)
    cases = [(K.PX4_HEARTBEAT, 0, 1, 1), (K.PX4_HEARTBEAT, 255, 7, 200),
             ((2, 12, 129, 0xDEADBEEF, 3), 17, 255, 0), ((0, 0, 0, 0, 0), 3, 1, 1)]
    for (typ, ap, base, custom, status), seq, sysid, compid in cases:
        ref = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        ref.seq = seq
        want = ref.heartbeat_encode(typ, ap, base, custom, status).pack(ref)
        for at in (0, 3):
            end = K.encode_heartbeat(tx, at, seq, sysid, compid, typ, ap, base, custom, status)
            assert bytes(tx[at:end]) == want, (typ, seq, at)


def _six_passes(n, e, d, o, r):
    """frames.geodetic_about as it was written first: always six passes of the latitude's fixed point."""
    x = o[0] + (r[0] * n + r[3] * e + r[6] * d)
    y = o[1] + (r[1] * n + r[4] * e + r[7] * d)
    z = o[2] + (r[2] * n + r[5] * e + r[8] * d)
    lon = math.atan2(y, x)
    p = math.hypot(x, y)
    lat = math.atan2(z, p * (1 - WGS84_E2))
    for _ in range(6):
        sl = math.sin(lat)
        nn = WGS84_A / math.sqrt(1 - WGS84_E2 * sl * sl)
        alt = p / math.cos(lat) - nn
        lat = math.atan2(z, p * (1 - WGS84_E2 * nn / (nn + alt)))
    sl = math.sin(lat)
    nn = WGS84_A / math.sqrt(1 - WGS84_E2 * sl * sl)
    return math.degrees(lat), math.degrees(lon), p / math.cos(lat) - nn


def test_geodetic_stops_at_its_fixed_point_with_the_six_passes_bits():
    """frames.geodetic_about leaves the latitude's iteration once a pass gives the same bits (the passes left
    would too): the same (lat, lon, alt) bit for bit as six passes, over homes from the equator to the poles
    and points km around them (the reference compiled as well: the interpreter's math rounds differently)."""
    six = njit(_six_passes)
    rng = np.random.default_rng(7)
    n_same = 0
    for home in [(47.4, 8.5, 488.0), (0.0, 0.0, 0.0), (-33.9, 151.2, 50.0), (89.9, 10.0, 0.0),
                 (-89.5, -120.0, 3000.0), (60.0, -150.0, 10000.0)]:
        o, r = home_ecef(*home)
        for n, e, d in rng.standard_normal((300, 3)) * [2000.0, 2000.0, 500.0]:
            got = geodetic_about(float(n), float(e), float(d), o, r)
            n_same += got == six(float(n), float(e), float(d), o, r)
    assert n_same == 6 * 300
