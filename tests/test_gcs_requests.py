"""Ground-station requests: SYS_STATUS health bits a GCS reads without alarms, the sim's
own parameters over the MAVLink parameter protocol, FTP refused with the protocol's NAK. pymavlink as the
ground station's codec on real UDP sockets, and MAVProxy headless."""
from __future__ import annotations

import subprocess
import sys
import time

import pytest

from pymavlink.dialects.v20 import common as mavlink2

from heli_sitl.params import FIELDS, load_params  # noqa: E402
from sitl_helpers import build, process_output, reap  # noqa: E402
from test_gcs import GcsClient, _mavproxy, exchange, gcs_served, run_until_peer_speaks, start  # noqa: E402

pytestmark = pytest.mark.network


def test_sys_status_reports_every_subsystem_healthy_but_missing_rc():
    """A health bit 0 is an error: the geofence (MAVProxy: "fence breach"), AHRS, terrain, logging must read 1;
    the RC receiver reads 0 until RC arrives."""
    c = GcsClient()
    s = gcs_served(c)
    try:
        start(s, c, 1.1)
        st = c.of("SYS_STATUS")[-1]
        for bit in (mavlink2.MAV_SYS_STATUS_GEOFENCE, mavlink2.MAV_SYS_STATUS_AHRS, mavlink2.MAV_SYS_STATUS_TERRAIN,
                    mavlink2.MAV_SYS_STATUS_LOGGING, mavlink2.MAV_SYS_STATUS_SENSOR_3D_GYRO):
            assert st.onboard_control_sensors_health & bit, hex(bit)
        assert not st.onboard_control_sensors_health & mavlink2.MAV_SYS_STATUS_SENSOR_RC_RECEIVER
        assert not st.onboard_control_sensors_present & mavlink2.MAV_SYS_STATUS_GEOFENCE
    finally:
        s.close()
        c.close()


def test_param_ids_fit_mavlink_and_are_unique():
    from autopilot_bridge.gcs import PARAM_ID_SHORT, param_table
    ids = [name for name, _ in param_table(load_params())]
    assert len(ids) == len(FIELDS) and len(set(ids)) == len(ids)
    assert all(len(i) <= 16 for i in ids) and set(PARAM_ID_SHORT) <= set(FIELDS)


def test_param_request_list_read_and_set():
    p = load_params()
    c = GcsClient()
    s = gcs_served(c)
    try:
        start(s, c)
        exchange(s, c, c.mav.param_request_list_encode(1, 1), 0.2)
        got = c.of("PARAM_VALUE")
        assert sorted(m.param_index for m in got) == list(range(len(FIELDS)))
        assert all(m.param_count == len(FIELDS) for m in got)
        byname = {m.param_id: m.param_value for m in got}
        assert byname["M_KG"] == pytest.approx(p.m_kg, rel=1e-6)
        assert byname["K_G_NMS_PER_RAD"] == pytest.approx(p.k_g_n_m_s_per_rad, rel=1e-6)
        c.msgs.clear()
        exchange(s, c, c.mav.param_request_read_encode(1, 1, b"I_XX_KG_M2", -1))
        exchange(s, c, c.mav.param_request_read_encode(1, 1, b"", 3))
        exchange(s, c, c.mav.param_request_read_encode(1, 1, b"NO_SUCH_PARAM", -1))
        exchange(s, c, c.mav.param_set_encode(1, 1, b"M_KG", 99.0, mavlink2.MAV_PARAM_TYPE_REAL32))
        exchange(s, c, c.mav.param_request_list_encode(9, 1))          # another vehicle's
        got = c.of("PARAM_VALUE")
        assert [(m.param_id, m.param_index) for m in got] == [("I_XX_KG_M2", 2), (FIELDS[3].upper(), 3),
                                                             ("M_KG", 0)]
        assert got[-1].param_value == pytest.approx(p.m_kg, rel=1e-6)      # the refused set: unchanged
        gc = s.extra["gcs"].counters
        assert gc.param_unknown == 1 and gc.param_requests == 5
    finally:
        s.close()
        c.close()


def _ftp(c, seq, session, opcode, data=b""):
    body = bytes((seq & 0xFF, seq >> 8, session, opcode, len(data), 0, 0, 0, 0, 0, 0, 0)) + data
    return c.mav.file_transfer_protocol_encode(0, 1, 1, list(body.ljust(251, b"\0")))


@pytest.mark.parametrize("opcode, reply, error", [
    (4, 129, 10),   # OpenFileRO @PARAM/param.pck: NAK FileNotFound
    (3, 129, 10),   # ListDirectory: FileNotFound
    (5, 129, 4),    # ReadFile on a session never opened: InvalidSession
    (7, 129, 4),    # WriteFile: InvalidSession
    (6, 129, 9),    # CreateFile: FileProtected
    (0, 129, 7),    # None: UnknownCommand
    (99, 129, 7),   # not an opcode: UnknownCommand
    (1, 128, None),  # TerminateSession: ACK
    (2, 128, None),  # ResetSessions: ACK
])
def test_ftp_is_refused_with_the_protocols_nak(opcode, reply, error):
    c = GcsClient()
    s = gcs_served(c)
    try:
        start(s, c)
        exchange(s, c, _ftp(c, 41, 3, opcode, b"@PARAM/param.pck"))
        r = c.of("FILE_TRANSFER_PROTOCOL")
        assert len(r) == 1
        r = r[0]
        assert (r.target_system, r.target_component) == (255, 190)
        b = bytes(r.payload)
        assert b[0] | (b[1] << 8) == 42 and b[2] == 3 and b[3] == reply and b[5] == opcode
        if error is None:
            assert b[4] == 0
        else:
            assert b[4] == 1 and b[12] == error
    finally:
        s.close()
        c.close()


@pytest.mark.slow
def test_mavproxy_gets_parameters_after_ftp_refusal_and_sees_no_fence_breach(tmp_path):
    """MAVProxy with its param, ftp and fence modules: it tries FTP for the parameters, gets the NAK, falls back
    to PARAM_REQUEST_LIST and receives every parameter; no "fence breach" (main: the breach on connect and no
    parameters)."""
    exe = _mavproxy()
    if exe is None:
        pytest.skip("MAVProxy is not installed in the venv (see docs/bridge.md)")
    s = build("--gcs", "udpin:127.0.0.1:0", "--pacing", "realtime")
    port = s.links[0].local_port
    proc = subprocess.Popen([sys.executable, str(exe), f"--master=udpout:127.0.0.1:{port}",
                             f"--state-basedir={tmp_path}", "--default-modules=link,param,ftp,fence",
                             "--nowait"],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            cwd=tmp_path, text=True)
    try:
        run_until_peer_speaks(s, s.links[0], 10.0, 40.0)
        proc.stdin.write("exit\n")
        proc.stdin.flush()
        t0 = time.monotonic()
        s.loop.run(until=lambda f: time.monotonic() - t0 > 0.5)
        out = process_output(proc)
    finally:
        reap(proc)
        s.close()
    gc = s.extra["gcs"].counters
    assert f"Received {len(FIELDS)} parameters" in out, out
    assert "fence breach" not in out, out
    assert gc.ftp_requests >= 1 and gc.params_sent >= len(FIELDS), gc
