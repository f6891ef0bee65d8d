"""PX4 HIL bridge over a real TCP socket: message units, lockstep clock rule, a full flight, reconnect."""
from __future__ import annotations

import socket
import threading
import time

import numpy as np
import pytest

from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from heli_sitl.state import O, S  # noqa: E402
from px4_test_autopilot import Plan, Px4TestAutopilot  # noqa: E402
from sitl_helpers import ClientThread, build  # noqa: E402

pytestmark = pytest.mark.network

HOME_ALT_M = 488.0


def px4_served(*extra):
    return build("--autopilot", "px4", "--px4", "tcpin:127.0.0.1:0", "--gcs", "none", *extra)


def raw_client(port: int):
    s = socket.create_connection(("127.0.0.1", port), timeout=5.0)
    s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    mav.robust_parsing = True
    return s, mav


def recv_msgs(sock, mav, types, n_sensor: int, timeout_s: float = 5.0) -> dict:
    got: dict = {}
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end and len(got.get("HIL_SENSOR", [])) < n_sensor:
        try:
            data = sock.recv(65536)
        except socket.timeout:
            break                      # everything sent so far has been read
        for m in mav.parse_buffer(data) or []:
            if m.get_type() in types:
                got.setdefault(m.get_type(), []).append(m)
    return got


def test_sensor_messages_units_and_fields():
    """At rest on the ground: HIL_SENSOR, HIL_GPS, HIL_STATE_QUATERNION decoded by pymavlink, checked against
    independent values (ISA, jMAVSim field, home position)."""
    s = px4_served("--sensor-profile", "ideal")
    try:
        port = s.links[0].local_port
        sock, mav = raw_client(port)
        loop = s.loop
        for _ in range(60):          # realtime before the first answer: drive frames by hand
            loop.step_frame()
        got = {}
        sock.settimeout(0.5)
        got = recv_msgs(sock, mav, {"HIL_SENSOR", "HIL_GPS", "HIL_STATE_QUATERNION", "HEARTBEAT"}, 40)
        sock.close()
    finally:
        s.close()
    hs = got["HIL_SENSOR"]
    times = [m.time_usec for m in hs]
    assert all(b - a == 4000 for a, b in zip(times, times[1:]))     # 250 Hz, strictly increasing
    m = hs[-1]
    assert m.fields_updated == 0x1BFF and m.id == 0
    assert m.zacc == pytest.approx(-s.sim.params.g_m_s2, abs=1e-5) and abs(m.xacc) < 1e-6 and abs(m.yacc) < 1e-6
    assert abs(m.xgyro) < 1e-9 and abs(m.zgyro) < 1e-9
    assert (m.xmag, m.ymag, m.zmag) == pytest.approx((0.21523, 0.00771, 0.42741), abs=1e-6)  # level, north
    z_ground = s.sim.state[S["z"]]
    alt = HOME_ALT_M - z_ground
    p_isa = 1013.25 * (1 - 0.0065 * alt / 288.15) ** 5.25588     # ISA troposphere, independent formula
    assert m.abs_pressure == pytest.approx(p_isa, abs=0.01)
    assert m.pressure_alt == pytest.approx(alt, abs=1e-3)
    assert m.temperature == pytest.approx(15.0 - 0.0065 * alt, abs=1e-3)
    g = got["HIL_GPS"][-1]
    assert g.fix_type == 3 and g.lat == round(47.397742e7) and g.lon == round(8.545594e7)
    assert g.alt == pytest.approx(alt * 1000, abs=1) and g.cog == 65535 and g.vel == 0
    # Unix-epoch microseconds = injected epoch (1.7e9 s) + sim time; 10 Hz on the sim-time grid
    gt = [m.time_usec - 1_700_000_000_000_000 for m in got["HIL_GPS"]]
    assert all(t % 100_000 == 0 and 0 < t <= times[-1] for t in gt)
    assert len(gt) >= 1 and all(b - a == 100_000 for a, b in zip(gt, gt[1:]))
    q = got["HIL_STATE_QUATERNION"][-1]
    assert q.attitude_quaternion == pytest.approx([1.0, 0.0, 0.0, 0.0], abs=1e-7)
    assert q.zacc == pytest.approx(-1000, abs=1)                            # mG
    assert got["HEARTBEAT"][0].type == mavlink2.MAV_TYPE_HELICOPTER


def test_set_message_interval_and_ack():
    s = px4_served()
    try:
        sock, mav = raw_client(s.links[0].local_port)
        sock.sendall(mav.command_long_encode(1, 51, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                             mavlink2.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, 12000, 0, 0, 0, 0,
                                             0).pack(mav))
        for _ in range(3):
            s.loop.step_frame()
            time.sleep(0.01)
        px4 = s.extra["px4"]
        for _ in range(100):
            s.loop.step_frame()
        got = recv_msgs(sock, mav, {"HIL_SENSOR", "HIL_STATE_QUATERNION", "COMMAND_ACK"}, 100)
        sock.close()
    finally:
        s.close()
    assert px4.hil.state_interval_us == 12000
    assert got["COMMAND_ACK"][0].result == mavlink2.MAV_RESULT_ACCEPTED
    ts = [m.time_usec for m in got["HIL_STATE_QUATERNION"]]
    assert set(np.diff(ts[-10:])) == {12000}      # every third 4 ms frame


@pytest.mark.slow
def test_takeoff_hover_land_over_socket_and_clock_rule():
    """The test autopilot flies a full mission over TCP only; PX4's clock rule holds on >= 10,000 steps."""
    s = px4_served()
    try:
        port = s.links[0].local_port
        ap = Px4TestAutopilot(port, plan=Plan(hover_s=32.0))
        th = ClientThread(lambda: ap.run(timeout_s=240))
        ap.connect()
        th.start()
        px4 = s.extra["px4"]
        rec, rule_breaks = [], [0]

        steps = [0]

        def on_frame(f):
            h = px4.hil
            if s.loop._lockstep_active() and h.steps_on_answer != steps[0] + 1:
                rule_breaks[0] += 1    # a lockstep frame without an answer since the previous sensor message
            steps[0] = h.steps_on_answer
            x = f.state
            rec.append((f.t_s, -x[S["z"]], x[S["phi"]], x[S["theta"]], x[S["omega_rotor"]],
                        f.command.throttle, f.step.out[O["on_ground"]]))

        s.loop.on_frame = on_frame
        s.loop.run(until=lambda f: not th.is_alive() or f.t_s > 80.0)
        lg = th.join_checked(10)
        stats = s.loop.stats
    finally:
        s.close()
    r = np.array(rec)
    plan = ap.plan
    hover = r[(r[:, 0] >= plan.t_descend_s - 30.0) & (r[:, 0] <= plan.t_descend_s)]   # the last 30 s at 2 m
    assert hover[-1, 0] - hover[0, 0] >= 29.9
    alt_err = np.max(np.abs(hover[:, 1] - 2.0))
    att_err = np.degrees(np.max(np.abs(hover[:, 2:4])))
    print(f"hover 30 s: max |alt - 2 m| = {alt_err:.3f} m, max |attitude| = {att_err:.2f} deg; "
          f"lockstep frames {stats.lockstep_frames}")
    assert alt_err < 0.5
    assert att_err < 5.0
    before = r[r[:, 0] < plan.t_arm_s]
    assert np.all(before[:, 4] == 0.0) and np.all(before[:, 5] == 0.0)     # disarmed: rotor stopped
    assert r[:, 1].max() > 1.9                                             # it took off
    assert lg.landed_t_s is not None and r[-1, 6] > 0                      # landed, skids on the ground
    assert r[-1, 5] == 0.0                                                 # motor cut after landing
    # clock rule
    assert lg.sensors >= 10_000 and stats.lockstep_frames >= 10_000
    assert lg.time_violations == 0 and lg.step_violations == 0
    # PX4's boot (45 sensors unanswered), then one answer per sensor: the sim stepped on each answer
    assert lg.boot_unanswered == 45 and lg.answers + lg.unanswered == lg.sensors
    assert lg.answers - 1 <= px4.counters.actuator_msgs <= lg.answers    # the last may come after the stop
    assert set(lg.per_answer[10:]) == {1}       # one sensor in flight (the first few: PX4's boot, in real time)
    assert rule_breaks[0] == 0
    assert px4.counters.actuator_rejected == 0 and s.links[0].counters.rx_rejects == 0


def test_slow_autopilot_makes_the_sim_wait(compiled):
    s = _served(compiled)
    try:
        ap = Px4TestAutopilot(s.links[0].local_port, answer_delay_s=0.01, max_sensors=80, boot_reads=0)
        ap.connect()
        lg = _fly_client(s, ap, wall_s=30.0, sim_s=10.0)
        st = s.loop.stats
    finally:
        s.close()
    assert lg.sensors == 80 and lg.step_violations == 0 and lg.time_violations == 0
    # sim time advanced one 4 ms frame per answer although each answer took >= 10 ms of wall time
    assert lg.last_time_usec - lg.first_time_usec == 79 * 4000
    assert st.lockstep_frames >= 75 and st.wait_s >= 0.5


def _fly_client(s, ap, wall_s: float = 15.0, sim_s: float = 60.0):
    """Serve ap (a Px4TestAutopilot) until it stops; a watchdog stops a deadlocked loop after wall_s. The stop
    is checked at the loop's checkpoints (every frame on the Python path, after each call of the compiled frame
    loop), so the compiled frames run when the loop allows them (the ``compiled`` fixture)."""
    th = ClientThread(lambda: ap.run(until_landed=False, timeout_s=wall_s + 5))
    th.start()
    dog = threading.Timer(wall_s, s.loop.stop)
    dog.start()
    s.loop.on_checkpoint = lambda f: s.loop.stop() if not th.is_alive() or f.t_s > sim_s else None
    try:
        s.loop.run()
    finally:
        dog.cancel()
        s.loop.on_checkpoint = None
    ap.stop()
    return th.join_checked(wall_s + 10)


@pytest.fixture(params=[True, False], ids=["compiled-frames", "python-frames"])
def compiled(request):
    """Run a test with the compiled PX4 frame loop allowed and with every frame in Python."""
    return request.param


def _served(compiled: bool, *extra):
    s = px4_served(*extra)
    s.loop.compiled_frames = compiled
    return s


def _check_kernel(s, compiled: bool) -> None:
    """The compiled frame loop ran frames when allowed, none when not."""
    n = s.extra["px4"].frame_kernel.frames
    assert (n > 50) if compiled else (n == 0), n


def test_boot_reads_without_answering_then_answers_each(compiled):
    """PX4 reads sensors while it boots before its first answer (lockstep must follow its rule, not count
    sensors against answers). A client that reads 20 HIL_SENSOR without answering, then answers each one, must
    not deadlock the lockstep (it did: 21 sent, 1 answer)."""
    s = _served(compiled)
    try:
        ap = Px4TestAutopilot(s.links[0].local_port, boot_reads=20, answer_newest=False, max_sensors=400)
        ap.connect()
        lg = _fly_client(s, ap)
        px4, st = s.extra["px4"], s.loop.stats
        _check_kernel(s, compiled)
    finally:
        s.close()
    assert lg.sensors == 400 and lg.answers == 380 and lg.boot_unanswered == 20
    assert st.lockstep_frames >= 370 and lg.step_violations == 0 and lg.time_violations == 0
    assert 379 <= px4.counters.actuator_msgs <= 380


def test_boot_stall_backlog_answers_the_newest_and_drains(compiled):
    """PX4 boots, stalls 0.1 s (the sim sends ~25 sensors meanwhile, in real time), then reads them all at once
    and answers only the newest, as PX4 does. The sim steps on the answer to its newest sensor (answers to older
    ones do not step) and from then on sends exactly one sensor per answer: the backlog does not stay in
    flight."""
    s = _served(compiled)
    try:
        ap = Px4TestAutopilot(s.links[0].local_port, boot_reads=45, boot_stall_s=0.1, max_sensors=600)
        ap.connect()
        lg = _fly_client(s, ap)
        px4, st = s.extra["px4"], s.loop.stats
        _check_kernel(s, compiled)
    finally:
        s.close()
    assert lg.sensors == 600 and lg.boot_unanswered == 45
    assert lg.per_answer[0] >= 45 + 10               # the boot and the stall: read together, one answer
    assert lg.unanswered - lg.boot_unanswered >= 10  # skipped for the newest
    assert set(lg.per_answer[5:]) == {1}             # then one sensor per answer
    assert lg.answers + lg.unanswered == lg.sensors and px4.counters.actuator_stale <= 5
    assert st.lockstep_frames >= lg.answers - 5 and lg.step_violations == 0


def test_px4_restart_reconnects_without_restarting_the_sim(compiled):
    """Two PX4 boots in a row (each reads 45 sensors before answering, as PX4 after a restart)."""
    s = _served(compiled)
    try:
        port = s.links[0].local_port
        px4 = s.extra["px4"]
        logs = []
        for _ in range(2):
            ap = Px4TestAutopilot(port, max_sensors=300, boot_reads=45)
            ap.connect()
            logs.append(_fly_client(s, ap))
            # PX4 gone: the loop notices the closed connection and carries on (real time) without it
            s.loop.run(max_frames=5)
            assert not px4.holds_clock()
        t_end = s.loop.t_us
        lockstep = s.loop.stats.lockstep_frames
        _check_kernel(s, compiled)
    finally:
        s.close()
    first, second = logs
    assert first.sensors == 300 and second.sensors == 300
    for lg in logs:          # both booted, then were served (one answer per sensor, or per batch read together)
        assert lg.boot_unanswered == 45 and lg.answers + lg.unanswered == 300
        assert set(lg.per_answer[-200:]) == {1}   # in lockstep: one sensor per answer (before it, real time)
    assert lockstep >= 2 * 200             # one step per answer to the newest sensor
    assert second.first_time_usec > first.last_time_usec      # time kept increasing across the restart
    assert px4.counters.reconnects == 1 and s.links[0].counters.connects == 2
    assert t_end >= second.last_time_usec


def _lost_mid_air(*extra):
    """Fly the test autopilot into the hover (2 m, t = 12 s), drop its connection, run 2 s more. -> (the frames
    of the 2 s, the bridge's counters, its link status, the sim time of the frame where the bridge noticed the
    loss: the flight stops when the client's thread has ended, which may be a few frames after it)."""
    s = px4_served(*extra)
    try:
        ap = Px4TestAutopilot(s.links[0].local_port, max_sensors=3000)
        ap.connect()
        _fly_client(s, ap, wall_s=60.0)
        rec = []
        s.loop.on_frame = lambda f: rec.append((f.t_s, f.command.source, f.command.throttle, -f.state[S["z"]]))
        s.loop.run(duration_s=2.0)
        px4 = s.extra["px4"]
        return rec, px4.counters, px4.status()["link"], px4._lost_t
    finally:
        s.close()


def test_px4_lost_mid_air_holds_the_last_command_then_the_failsafe():
    rec, c, _, t0 = _lost_mid_air()
    rec = [r for r in rec if r[1] != "px4"]
    held = [r for r in rec if r[1] == "px4-hold"]
    after = [r for r in rec if r[1] == "default"]
    assert held and after and rec[0][1] == "px4-hold"
    assert held[-1][0] - t0 == pytest.approx(1.0, abs=0.01)      # --px4-loss-hold 1 s (sim time)
    assert all(r[2] > 0.5 for r in held) and all(r[2] == 0.0 for r in after)   # motor on, then off
    assert held[-1][3] > 1.5                                      # still flying while held
    assert c.loss_holds == 1 and c.loss_failsafes == 1
    rec0, c0, _, _ = _lost_mid_air("--px4-loss-hold", "0")
    assert [r[1] for r in rec0 if r[1] != "px4"][0] == "default" and c0.loss_failsafes == 1   # the failsafe at once


def test_status_says_lockstep_only_when_paced_by_lockstep():
    out = {}
    for pacing in ("lockstep", "realtime"):
        s = px4_served("--pacing", pacing)
        try:
            ap = Px4TestAutopilot(s.links[0].local_port, max_sensors=120, boot_reads=5)
            ap.connect()
            seen = []
            s.loop.on_frame = lambda f: seen.append(s.extra["px4"].status()["link"])
            _fly_client(s, ap)
            out[pacing] = set(seen)
        finally:
            s.close()
    assert "lockstep" in out["lockstep"]
    assert "lockstep" not in out["realtime"] and "connected" in out["realtime"]


def test_gcs_rc_reaches_px4_as_rc_channels():
    """RC_CHANNELS_OVERRIDE from a ground station (sysid 255) goes out to PX4 as RC_CHANNELS (PX4's RC path)."""
    gcs_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs_sock.bind(("127.0.0.1", 0))
    gcs_sock.settimeout(2.0)
    s = build("--autopilot", "px4", "--px4", "tcpin:127.0.0.1:0", "--gcs",
              f"udpout:127.0.0.1:{gcs_sock.getsockname()[1]}")
    try:
        sock, mav = raw_client(s.extra["px4"].link.local_port)
        for _ in range(3):
            s.loop.step_frame()
        _, sim_addr = gcs_sock.recvfrom(65536)
        gmav = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
        gcs_sock.sendto(gmav.rc_channels_override_encode(1, 1, 1600, 1450, 1700, 1520, 1900, 65535, 65535,
                                                         65535).pack(gmav), sim_addr)
        time.sleep(0.02)
        for _ in range(30):
            s.loop.step_frame()
        sock.settimeout(0.5)
        got = recv_msgs(sock, mav, {"HIL_SENSOR", "RC_CHANNELS"}, 1000)
        sock.close()
    finally:
        s.close()
        gcs_sock.close()
    rc = got["RC_CHANNELS"][-1]
    assert (rc.chan1_raw, rc.chan2_raw, rc.chan3_raw, rc.chan4_raw, rc.chan5_raw) == (1600, 1450, 1700, 1520, 1900)
    assert rc.chan6_raw == 1500 and rc.chan17_raw == 65535 and rc.chancount == 16   # neutral / unused
    assert len(got["RC_CHANNELS"]) >= 5                                              # 50 Hz
