"""Encode + send cost of the bridge's outgoing messages, per lockstep frame: HIL_SENSOR per message (through a
pymavlink message object, and the fast path publish() takes), a whole PX4 frame, the GCS telemetry and the
ArduPilot JSON reply. Medians over repeats, microseconds.

    .venv/bin/python benchmarks/bench_hil_encode.py [--n 5000] [--repeats 5]
"""
from __future__ import annotations

import argparse
import os
import socket
import statistics
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "tests"))

from autopilot_bridge.ardupilot_json import encode_state_json  # noqa: E402
from autopilot_bridge.px4_hil import _SENSOR, _STATE  # noqa: E402
from autopilot_bridge.testing import px4_encode_sensor, px4_encode_state  # noqa: E402
from sitl_helpers import build  # noqa: E402


def per_call_us(fn, n, repeats, drain=None):
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for i in range(n):
            fn()
            if drain is not None and i % 64 == 0:
                drain()
        out.append((time.perf_counter() - t0) / n * 1e6)
    return statistics.median(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=5000)
    ap.add_argument("--repeats", type=int, default=5)
    a = ap.parse_args(argv)
    s = build("--autopilot", "px4", "--px4", "tcpin:127.0.0.1:0", "--gcs", "udpout:127.0.0.1:9")
    px4, gcs = s.extra["px4"], s.extra["gcs"]
    client = socket.create_connection(("127.0.0.1", px4.link.local_port))
    client.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
    client.setblocking(False)
    for _ in range(3):
        frame = s.loop.step_frame()           # the connection is accepted; a frame to encode

    def drain():
        try:
            while client.recv(1 << 20):
                pass
        except BlockingIOError:
            pass

    mav = px4.link.mav
    enc = per_call_us(lambda: px4_encode_sensor(px4, frame), a.n, a.repeats)
    pack = per_call_us(lambda: px4_encode_sensor(px4, frame).pack(mav), a.n, a.repeats)
    send = per_call_us(lambda: px4.link.send(px4_encode_sensor(px4, frame)), a.n, a.repeats, drain)
    state = per_call_us(lambda: px4.link.send(px4_encode_state(px4, frame)), a.n, a.repeats, drain)
    # the lockstep path publish() takes: wire-order values framed by link.Packer (the same bytes, no message object)
    f_enc = per_call_us(lambda: px4.sensor_values(frame), a.n, a.repeats)
    f_pack = per_call_us(lambda: _SENSOR.pack(mav, px4.sensor_values(frame)), a.n, a.repeats)
    f_send = per_call_us(lambda: px4.link.send_values(_SENSOR, px4.sensor_values(frame)), a.n, a.repeats, drain)
    f_state = per_call_us(lambda: px4.link.send_values(_STATE, px4.state_values(frame)), a.n, a.repeats, drain)
    t_us = [frame.time_usec]

    def px4_frame():
        t_us[0] += 4000
        f = frame.__class__(**{**frame.__dict__, "time_usec": t_us[0], "t_s": t_us[0] * 1e-6, "gps": None})
        px4.publish(f)

    px4.hil.state_interval_us = 4000          # HIL_STATE_QUATERNION every frame, as the test autopilot asks
    whole = per_call_us(px4_frame, a.n, a.repeats, drain)
    tel_frame = frame.__class__(**{**frame.__dict__, "telemetry": True})
    tel = per_call_us(lambda: gcs.publish(tel_frame), a.n // 5, a.repeats)
    js = per_call_us(lambda: encode_state_json(frame.t_s, frame.state, frame.imu.accel_frd, frame.imu.gyro_frd),
                     a.n, a.repeats)
    client.close()
    s.close()
    print(f"HIL_SENSOR, pymavlink message: encode {enc:.1f} us, encode + pack (CRC) {pack:.1f} us, encode + pack + "
          f"TCP send {send:.1f} us per message")
    print(f"HIL_SENSOR, fast path (values + link.Packer): values {f_enc:.1f} us, + pack (CRC) {f_pack:.1f} us, "
          f"+ TCP send {f_send:.1f} us per message")
    print(f"HIL_STATE_QUATERNION encode + pack + send (geodetic position included): pymavlink {state:.1f} us, "
          f"fast path {f_state:.1f} us")
    print(f"whole PX4 frame as publish() sends it (HIL_STATE_QUATERNION + HIL_SENSOR in one write): {whole:.1f} us")
    print(f"GCS telemetry frame (ATTITUDE, GLOBAL_POSITION_INT, LOCAL_POSITION_NED, VFR_HUD, one datagram): "
          f"{tel:.1f} us")
    print(f"ArduPilot JSON reply encode: {js:.1f} us")
    print(f"  load average: {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    return 0


if __name__ == "__main__":
    sys.exit(main())
