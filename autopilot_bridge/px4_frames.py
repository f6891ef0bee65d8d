"""The PX4 lockstep frame loop, compiled: whole steady-state frames (read the answer, mix, step, sense, encode,
send) in one ``nogil`` numba call that makes its own system calls (libc ``recv``, ``send``, ``poll``: a frame
is one blocking ``recv`` for the wait and the answer, and one ``send``), with the Python loop (heli_sitl.loop.SitlLoop with autopilot_bridge.px4_hil.Px4HilBridge) as the checked reference.

What runs here is the arithmetic of the per-frame kernels the Python path already uses (px4_kernels
.scan_actuators, .mix_px4, .encode_heartbeat, .encode_gps, .encode_state_sensor; heli_sitl.loop._step_sense, heli_sitl.sensors
._gps_kernel), in the order the Python path runs them, and the Python path's bookkeeping on plain integers:
the bridge's answer rule (stale, unsolicited, the clamp count), its counters, the link's counters and MAVLink
sequence, the loop's frame count, statistics and schedules (the HEARTBEAT's included), the GPS error walk, the
random draws.
:class:`FrameKernel` hands every one of them back to the Python objects after each call, so
the next Python frame starts from exactly the state the Python path would have left.

It runs only frames the Python path would run the same way, and returns to Python for anything else, before
that thing has changed any state:

- the connection's first HEARTBEAT frame (Python starts the once-a-second schedule that the loop then keeps);
- a read that is not only whole, valid, in-range HIL_ACTUATOR_CONTROLS frames (a reject, a clamp to NaN, any
  other message, a partial frame, a full receive buffer): the bytes stay in the link's receive buffer and the
  Python poll frames them (``link._rx_have``);
- the end of the connection, a socket error, a client knocking on the listener (looked at as often as the
  link's accept, transports.ACCEPT_PERIOD_S, and when a wait slice ends), a wait longer than one wait slice
  of the loop (its ``on_wait`` and ``stop()`` keep working), a send that did not take the whole frame
  (the Python send path finishes it with its timeout and counts), a non-finite command.

SitlLoop decides whether a frame may be compiled at all (SitlLoop.run: lockstep as fast as the autopilot
answers, one participant, no per-frame Python callback, the package's own Simulator and SensorSuite, the real
monotonic clock); :meth:`FrameKernel.ready` adds the bridge's conditions (an unsigned TCP link without a tap,
the compiled mixer, no RC source, lockstep held, controls in force, a GPS without latency).
tests/test_px4_frames.py runs the same session with the compiled loop on and off and compares every byte sent,
the states and every counter.
"""
from __future__ import annotations

import socket
import struct

import numpy as np
from numba import types

from autopilot_bridge import px4_kernels as K
from autopilot_bridge.transports import ACCEPT_NOW, ACCEPT_PERIOD_S
from heli_sitl.jit import njit
from heli_sitl.loop import Command, CommandLog, Frame, _step_sense
from heli_sitl.sensors import N_GPS_OUT, N_IMU_OUT, _gps_kernel
from heli_sitl.sim import StepOutput
from heli_sitl.state import N_OUT

# libc, by symbol name (resolved when the code is linked, so the compiled code can be cached)
_recv = types.ExternalFunction("recv", types.intp(types.int32, types.voidptr, types.uintp, types.int32))
_send = types.ExternalFunction("send", types.intp(types.int32, types.voidptr, types.uintp, types.int32))
_poll = types.ExternalFunction("poll", types.int32(types.voidptr, types.uint64, types.int32))
_clock_gettime = types.ExternalFunction("clock_gettime", types.int32(types.int32, types.voidptr))
CLOCK_MONOTONIC = 1             # what time.perf_counter (heli_sitl.loop.MonotonicClock) reads on Linux
MSG_DONTWAIT, MSG_NOSIGNAL = 0x40, 0x4000
POLLIN, POLLERR, POLLHUP, POLLNVAL = 0x1, 0x8, 0x10, 0x20

# the integer state handed in and back (int64 array st)
(S_K, S_T0_US, S_FRAME_US, S_SEQ, S_ANSWER_IN, S_FIRST_US, S_LAST_US, S_MODE, S_NEXT_STATE_US, S_STATE_IV,
 S_ACT_MSGS, S_CLAMPED, S_STALE, S_UNSOL, S_N_ANSWERS, S_N_SENT, S_STEPS_ON_ANSWER, S_SENSORS_SENT, S_STATE_SENT,
 S_RX_BYTES, S_RX_MSGS, S_TX_MSGS, S_TX_BYTES, S_PKTS, S_PKT_BYTES, S_DONE, S_EVENT, S_HAVE, S_SENT, S_END,
 S_FD, S_LISTEN_FD, S_BUDGET, S_RECORDS, S_SYSCALLS, S_NOISE, S_NEXT_GPS, S_GPS_US, S_GPS_SENT, S_LAST_GPS,
 S_EPOCH_US, S_SATS, S_NMSG, N_ST) = range(44)
# floats (float64 array fl)
F_T, F_DT, F_WAIT, F_MAX_WAIT, F_GPS_T, F_EPH, F_EPV, F_HB_NEXT, F_HB_PERIOD, F_LISTEN_NEXT, F_LISTEN_S, N_FL = \
    range(12)
# one frame's write: HEARTBEAT, HIL_GPS, HIL_STATE_QUATERNION, HIL_SENSOR
TX_BYTES = K.HB_BYTES + K.GPS_BYTES + K.TX_BYTES
# events (st[S_EVENT]): why the call returned to Python
EV_DONE, EV_RX, EV_TIMEOUT, EV_LISTEN, EV_SOCKET, EV_SEND, EV_NONFINITE = 0, 1, 2, 3, 4, 5, 6
EVENTS = ("done", "read for the Python framing", "wait slice over", "client knocking", "socket error or end",
          "send incomplete", "non-finite command")


@njit(cache=True, nogil=True)
def _now(ts) -> float:
    _clock_gettime(CLOCK_MONOTONIC, ts.ctypes.data)
    return ts[0] + ts[1] * 1e-9


@njit(cache=True, nogil=True)
def _read(st, rx, rec_i, rec_ctrl, ctrl) -> int:
    """One recv into rx (blocking: FrameKernel.run makes the socket blocking with a receive timeout of one wait
    slice for the call, so the wait for the answer and its read are one system call) and, when it brought only
    whole valid HIL_ACTUATOR_CONTROLS frames, the bridge's rule on each (Px4HilBridge._on_actuators on the
    compiled scanner's records). -> 0 nothing read (the slice is over, a signal, or an error: the caller's poll
    tells which), 1 frames taken, -1 hand the read to Python (st[S_HAVE] = its length; nothing counted)."""
    n = _recv(st[S_FD], rx.ctypes.data, st[S_BUDGET], 0)
    st[S_SYSCALLS] += 1
    if n < 0:
        return 0
    if n == 0 or n >= st[S_BUDGET]:
        st[S_HAVE] = n              # the end of the stream, or more than one read's worth: the Python poll
        return -1
    k = K.scan_actuators(rx, n, rec_i, rec_ctrl)
    if k == 0 or rec_i[k - 1, 5] != n:
        st[S_HAVE] = n
        return -1
    for j in range(k):
        if rec_i[j, 3] != 0:        # a non-finite control: rejected and counted by the Python path
            st[S_HAVE] = n
            return -1
    st[S_RX_BYTES] += n
    st[S_RX_MSGS] += k
    for j in range(k):
        st[S_CLAMPED] += rec_i[j, 2]
        st[S_ACT_MSGS] += 1
        st[S_N_ANSWERS] += 1
        t = rec_i[j, 6]
        if st[S_FIRST_US] <= t and t < st[S_LAST_US]:
            st[S_STALE] += 1
        elif st[S_ANSWER_IN]:
            st[S_UNSOL] += 1
        else:
            st[S_ANSWER_IN] = 1
        for c in range(16):
            ctrl[c] = rec_ctrl[j, c]
        st[S_MODE] = rec_i[j, 0]
    st[S_RECORDS] += k
    return 1


@njit(cache=True, nogil=True)
def run_frames(m, st, fl, rx, rec_i, rec_ctrl, ctrl, mi, mf, u, cmds, x, u1, d1, w1, pv, opt, aux, nsub, noise,
               cfg, y, r, geo, hdr, tx, gerr, gcfg, gout) -> None:
    """Up to m lockstep frames as SitlLoop.step_frame runs them with the PX4 bridge (poll, wait for the answer,
    command, step + IMU, GPS on its frames, then HIL_GPS, HIL_STATE_QUATERNION at its interval and HIL_SENSOR in
    one send). cmds[j] = frame j's (delta, throttle); noise: the standard normal draws in the order the Python
    path draws them (10 for the IMU each frame, then 6 for GPS on a GPS frame), st[S_NOISE] of them used; gerr
    the GPS error walk (SensorSuite._gps_err, in place), gout the last GPS sample. st[S_DONE] = frames completed,
    st[S_EVENT] why it stopped."""
    ts = np.zeros(2, np.int64)
    pfd = np.zeros(4, np.int32)     # struct pollfd[2]: the connection, the listener
    pfd[0] = st[S_FD]
    pfd[1] = POLLIN
    pfd[2] = st[S_LISTEN_FD]
    pfd[3] = POLLIN
    nfd = 2 if st[S_LISTEN_FD] >= 0 else 1
    listen = pfd[2:]
    st[S_DONE] = 0
    st[S_EVENT] = EV_DONE
    for j in range(m):
        # SitlLoop._poll then ._wait_answers: read until the answer to the newest sensor is in, in one blocking
        # recv per read (it waits up to one wait slice). The listener is looked at as often as the link's
        # accept (transports.ACCEPT_PERIOD_S of wall time) and when a wait slice ends.
        waited = False
        w0 = _now(ts)
        if nfd == 2 and w0 >= fl[F_LISTEN_NEXT]:
            fl[F_LISTEN_NEXT] = w0 + fl[F_LISTEN_S]
            listen[1] = POLLIN
            st[S_SYSCALLS] += 1
            if _poll(listen.ctypes.data, 1, 0) > 0:
                st[S_EVENT] = EV_LISTEN
                return
        while st[S_ANSWER_IN] == 0:
            waited = True
            got = _read(st, rx, rec_i, rec_ctrl, ctrl)
            if got > 0:
                continue
            w = _now(ts) - w0
            fl[F_WAIT] += w
            if got < 0:
                st[S_EVENT] = EV_RX
                return
            # nothing came within the slice, or a signal or an error ended the recv: which one
            pfd[1] = POLLIN
            pfd[3] = POLLIN
            k = _poll(pfd.ctypes.data, nfd, 0)
            st[S_SYSCALLS] += 1
            if k < 0 or (pfd[1] >> 16) & (POLLERR | POLLHUP | POLLNVAL):
                st[S_EVENT] = EV_SOCKET
            elif nfd == 2 and (pfd[3] >> 16) != 0:
                st[S_EVENT] = EV_LISTEN
            else:
                fl[F_MAX_WAIT] = max(fl[F_MAX_WAIT], w)
                st[S_EVENT] = EV_TIMEOUT
            return
        if waited:
            w = _now(ts) - w0
            fl[F_WAIT] += w
            fl[F_MAX_WAIT] = max(fl[F_MAX_WAIT], w)
        # Px4HilBridge.command: the mixer and the arming rule
        K.mix_px4(ctrl, (st[S_MODE] & 128) != 0, mi, mf, u)
        ok = True
        for i in range(5):
            ok &= np.isfinite(u[i])
        if not ok:
            st[S_EVENT] = EV_NONFINITE
            return
        for i in range(5):
            cmds[j, i] = u[i]
        # SitlLoop._step_sense, then SensorSuite.gps on a GPS frame
        st[S_K] += 1
        t_us = st[S_T0_US] + st[S_K] * st[S_FRAME_US]
        i0 = st[S_NOISE]
        _step_sense(u[:4], u[4], x, u1, d1, w1, pv, opt, aux, fl[F_DT], nsub, y, noise[i0:i0 + 10], cfg, r)
        st[S_NOISE] = i0 + 10
        fl[F_T] += nsub * fl[F_DT]
        t_s = t_us * 1e-6               # frame.t_s
        gps = t_us >= st[S_NEXT_GPS]
        if gps:
            prev = fl[F_GPS_T]
            dt = 0.0 if prev != prev else max(t_s - prev, 0.0)
            fl[F_GPS_T] = t_s
            i0 = st[S_NOISE]
            _gps_kernel(dt, x, gerr, noise[i0:i0 + 6], gcfg, gout)
            st[S_NOISE] = i0 + 6
            while st[S_NEXT_GPS] <= t_us:
                st[S_NEXT_GPS] += st[S_GPS_US]
        st[S_LAST_GPS] = 1 if gps else 0
        # Px4HilBridge.publish: HEARTBEAT when due (its RateLimiter on frame.t_s), HIL_GPS on a GPS frame,
        # HIL_STATE_QUATERNION when due, HIL_SENSOR; one write (Python writes the HEARTBEAT on its own: the same
        # bytes in the stream)
        at = 0
        nmsg = 1
        if fl[F_HB_PERIOD] > 0 and t_s + 1e-9 >= fl[F_HB_NEXT]:
            fl[F_HB_NEXT] += fl[F_HB_PERIOD]
            if fl[F_HB_NEXT] <= t_s:
                fl[F_HB_NEXT] = t_s + fl[F_HB_PERIOD]
            hb = K.PX4_HEARTBEAT
            at = K.encode_heartbeat(tx, 0, st[S_SEQ], hdr[K.H_SYS], hdr[K.H_COMP], hb[0], hb[1], hb[2], hb[3],
                                    hb[4])
            st[S_SEQ] = (st[S_SEQ] + 1) % 256
            st[S_PKTS] += 1
            st[S_PKT_BYTES] += at
            nmsg += 1
        if gps:
            a0 = at
            at = K.encode_gps(tx, a0, st[S_SEQ], hdr[K.H_SYS], hdr[K.H_COMP], st[S_EPOCH_US] + t_us, 3, gout[0],
                              gout[1], gout[2], fl[F_EPH], fl[F_EPV], gout[3], gout[4], gout[5], st[S_SATS])
            st[S_SEQ] = (st[S_SEQ] + 1) % 256
            st[S_PKTS] += 1
            st[S_PKT_BYTES] += at - a0
            st[S_GPS_SENT] += 1
            nmsg += 1
        on = st[S_STATE_IV] > 0 and t_us >= st[S_NEXT_STATE_US]
        if on:
            st[S_NEXT_STATE_US] = max(st[S_NEXT_STATE_US] + st[S_STATE_IV], t_us)
            nmsg += 1
        hdr[K.H_TIME] = t_us
        hdr[K.H_SEQ] = st[S_SEQ]
        hdr[K.H_STATE_ON] = 1 if on else 0
        end = at + K.encode_state_sensor(x, y, r, geo, hdr, tx[at:])
        ns = 2 if on else 1
        st[S_SEQ] = (st[S_SEQ] + ns) % 256
        st[S_PKTS] += ns
        st[S_PKT_BYTES] += end - at
        if on:
            st[S_STATE_SENT] += 1
        sent = _send(st[S_FD], tx.ctypes.data, end, MSG_DONTWAIT | MSG_NOSIGNAL)
        st[S_SYSCALLS] += 1
        if sent != end:
            st[S_SENT] = max(sent, 0)   # the Python send path finishes the write (FrameKernel._finish_send)
            st[S_END] = end
            st[S_NMSG] = nmsg
            st[S_DONE] = j
            st[S_EVENT] = EV_SEND
            return
        st[S_TX_MSGS] += nmsg
        st[S_TX_BYTES] += end
        st[S_SENSORS_SENT] += 1
        st[S_LAST_US] = t_us
        st[S_N_SENT] += 1
        if st[S_ANSWER_IN]:
            st[S_STEPS_ON_ANSWER] += 1
        st[S_ANSWER_IN] = 0
        st[S_DONE] = j + 1


MAX_FRAMES = 1000                       # frames one call runs at most (4 s of sim time at 250 Hz)
_NO_TIMEOUT = struct.pack("@ll", 0, 0)  # struct timeval 0: SO_RCVTIMEO off


def _timeval(s: float) -> bytes:
    """struct timeval of s seconds (at least 1 us: 0 would mean no timeout) for SO_RCVTIMEO."""
    us = max(1, int(round(s * 1e6)))
    return struct.pack("@ll", us // 1_000_000, us % 1_000_000)


class FrameKernel:
    """run_frames for one Px4HilBridge: its scratch arrays, its conditions, and the hand-back of the state."""

    def __init__(self, bridge):
        self.bridge = bridge
        self.st = np.zeros(N_ST, np.int64)
        self.fl = np.zeros(N_FL)
        self.ctrl = np.zeros(16)
        self.y = np.empty(N_OUT)
        self.r = np.empty(N_IMU_OUT)
        self.gout = np.empty(N_GPS_OUT)
        self.tx = np.zeros(TX_BYTES, np.uint8)
        self._cmds = np.zeros((0, 5))
        self.calls = 0
        self.frames = 0
        self.events = [0] * len(EVENTS)
        self.syscalls = 0            # the compiled loop's system calls (recv, send, poll; clock_gettime is none)
        self._listen_next = 0.0      # when the compiled loop next looks at the listener (monotonic s)

    def ready(self, loop) -> bool:
        """The bridge's side of the conditions: lockstep held on an unsigned TCP link without a tap, the
        compiled scanner and mixer, no RC source, controls in force, nothing pending in the framing, no client
        knocking (the Python poll accepts or refuses it first); and the sensors' GPS is the package's own without
        delay."""
        b = self.bridge
        link = b.link
        h = b.hil
        sens = loop.sensors
        return (b._mix is not None and b.rc_source is None and link.fast_scan == b._scan and link.signing is None
                and link.tap is None and link._stream and not link._closed and link._peer.sock is not None
                and not link._pending and not link._rx_have
                and (link._listen is None or link._next_accept_t != ACCEPT_NOW)
                and h.lockstep and h.controls is not None
                and h.first_sensor_usec >= 0 and h.generation == link.generation
                and sens.delay_samples["gps"] == 0 and "gps" not in sens.__dict__)

    def frames_to_run(self, loop, m: int) -> int:
        """How many of the next m frames a call may run: none before the connection's first HEARTBEAT (the
        Python frame starts its schedule, RateLimiter.due), then up to MAX_FRAMES."""
        hb = self.bridge._hb
        if hb.period_s > 0 and hb.next_t < 0:
            return 0
        return min(m, MAX_FRAMES)

    def run(self, loop, m: int) -> int:
        """Up to m frames of loop (SitlLoop) compiled; returns the frames that stepped (their state handed
        back; a frame whose write the kernel left to Python is finished here)."""
        b = self.bridge
        link, h, mav, sim, sens = b.link, b.hil, b.link.mav, loop.sim, loop.sensors
        m = min(m, MAX_FRAMES)
        hb = b._hb
        st, fl = self.st, self.fl
        st[:] = 0
        st[S_K], st[S_T0_US], st[S_FRAME_US] = loop.k, loop.t0_us, loop.frame_us
        st[S_SEQ], st[S_ANSWER_IN], st[S_FIRST_US], st[S_LAST_US] = mav.seq, h.answer_in, h.first_sensor_usec, \
            h.last_sensor_usec
        st[S_MODE], st[S_NEXT_STATE_US], st[S_STATE_IV] = h.mode, h.next_state_us, h.state_interval_us
        st[S_FD] = link._peer.sock.fileno()
        st[S_LISTEN_FD] = link._listen.fileno() if link._listen is not None else -1
        st[S_BUDGET] = min(link.max_rx_bytes, len(link._rx_view))
        st[S_NEXT_GPS], st[S_GPS_US], st[S_EPOCH_US] = loop._next_gps_us, loop.gps_us, b.unix_epoch_us
        p = sens.profile
        st[S_SATS] = p.gps_satellites
        fl[F_T], fl[F_DT], fl[F_WAIT], fl[F_MAX_WAIT] = sim._t, sim.dt, 0.0, loop.stats.max_wait_s
        fl[F_GPS_T] = np.nan if sens._gps_t is None else sens._gps_t
        fl[F_EPH], fl[F_EPV] = p.gps_eph_m, p.gps_epv_m
        fl[F_HB_NEXT], fl[F_HB_PERIOD] = hb.next_t, hb.period_s
        fl[F_LISTEN_NEXT], fl[F_LISTEN_S] = self._listen_next, ACCEPT_PERIOD_S
        self.ctrl[:] = h.controls
        hdr = b._tx_hdr
        hdr[K.H_SYS], hdr[K.H_COMP], hdr[K.H_FIELDS] = mav.srcSystem, mav.srcComponent, b.fields_updated
        if self._cmds.shape[0] < m:
            self._cmds = np.zeros((m, 5))
        # the draws of m frames, in the Python path's order: 10 a frame (IMU), 6 more on a GPS frame
        t_end = loop.t_us + m * loop.frame_us
        n_gps = 1 + (t_end - loop._next_gps_us) // loop.gps_us if t_end >= loop._next_gps_us else 0
        rng = sens.rng
        rng_state = rng.bit_generator.state
        n_draws = 10 * m + 6 * n_gps
        noise = rng.standard_normal(n_draws)
        mi, mf = b._mix
        # the call's recv waits (one system call for the wait and the read): the socket blocking, with a receive
        # timeout of one wait slice; as the link keeps it (non-blocking) again before anything else runs
        sock = link._peer.sock
        timeout = sock.gettimeout()
        sock.setblocking(True)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO, _timeval(loop.wait_slice_s))
            run_frames(m, st, fl, link._rx_arr, b._rec_i, b._rec_ctrl, self.ctrl, mi, mf, b._u, self._cmds,
                       sim._x, sim._u1, sim._d1, sim._w1, sim._pv, sim._opt, sim._aux, loop.substeps, noise,
                       sens._imu_cfg, self.y, self.r, b._geo, hdr, self.tx, sens._gps_err, sens._gps_cfg, self.gout)
        finally:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO, _NO_TIMEOUT)
            sock.settimeout(timeout)
        done, ev = int(st[S_DONE]), int(st[S_EVENT])
        stepped = done + (1 if ev == EV_SEND else 0)     # a frame whose send is left to Python has stepped
        used = int(st[S_NOISE])
        if used != n_draws:
            rng.bit_generator.state = rng_state          # exactly the draws of the frames that stepped
            if used:
                rng.standard_normal(used)
        self.calls += 1
        self.frames += done
        self.events[ev] += 1
        self.syscalls += int(st[S_SYSCALLS])
        hb.next_t = float(fl[F_HB_NEXT])
        self._listen_next = float(fl[F_LISTEN_NEXT])
        self._hand_back(loop, stepped)
        if ev == EV_RX:
            link._rx_have = int(st[S_HAVE])
        elif ev == EV_LISTEN:
            link._next_accept_t = ACCEPT_NOW    # a client is knocking: the next poll accepts (or refuses) it
        elif ev == EV_SEND:
            self._finish_send(loop)
        return stepped

    def _hand_back(self, loop, stepped: int) -> None:
        """Every counter, sequence number and state the compiled frames moved, onto the Python objects."""
        b = self.bridge
        st, fl, link, h, c, lc, mav = self.st, self.fl, b.link, b.hil, b.counters, b.link.counters, b.link.mav
        if st[S_RECORDS]:
            h.controls = self.ctrl.copy()
            h.mode = int(st[S_MODE])
        h.answer_in = bool(st[S_ANSWER_IN])
        h.n_answers += int(st[S_N_ANSWERS])
        h.n_sent += int(st[S_N_SENT])
        h.steps_on_answer += int(st[S_STEPS_ON_ANSWER])
        h.last_sensor_usec = int(st[S_LAST_US])
        h.next_state_us = int(st[S_NEXT_STATE_US])
        c.actuator_msgs += int(st[S_ACT_MSGS])
        c.actuator_clamped += int(st[S_CLAMPED])
        c.actuator_stale += int(st[S_STALE])
        c.actuator_unsolicited += int(st[S_UNSOL])
        c.sensors_sent += int(st[S_SENSORS_SENT])
        c.state_sent += int(st[S_STATE_SENT])
        c.gps_sent += int(st[S_GPS_SENT])
        lc.rx_bytes += int(st[S_RX_BYTES])
        lc.rx_msgs += int(st[S_RX_MSGS])
        lc.tx_msgs += int(st[S_TX_MSGS])
        lc.tx_bytes += int(st[S_TX_BYTES])
        mav.seq = int(st[S_SEQ])
        mav.total_packets_sent += int(st[S_PKTS])
        mav.total_bytes_sent += int(st[S_PKT_BYTES])
        stats = loop.stats
        stats.wait_s += float(fl[F_WAIT])
        stats.max_wait_s = float(fl[F_MAX_WAIT])
        if stepped == 0:
            return
        sim, sens = loop.sim, loop.sensors
        sim._t = float(fl[F_T])
        loop.k = int(st[S_K])
        loop._next_gps_us = int(st[S_NEXT_GPS])
        if fl[F_GPS_T] == fl[F_GPS_T]:
            sens._gps_t = float(fl[F_GPS_T])
        done = int(st[S_DONE])
        stats.frames += done
        stats.lockstep_frames += done
        t_us = loop.t_us
        t_s = t_us * 1e-6
        if done:
            stats.sim_t_s = t_s - loop.t0_us * 1e-6
        # the telemetry schedule over the frames passed (step_frame's while loop on each, in closed form)
        nt, tel_us = loop._next_tel_us, loop.tel_us
        before = t_us - loop.frame_us                    # the frames before the last
        if stepped > 1 and before >= nt:
            nt += ((before - nt) // tel_us + 1) * tel_us
        tel = t_us >= nt
        if tel:
            nt += ((t_us - nt) // tel_us + 1) * tel_us
        loop._next_tel_us = nt
        last = self._cmds[stepped - 1]
        armed = bool(h.mode & 128)
        cmd = Command(last[:4].copy(), float(last[4]), "px4", armed)
        b._last_cmd, b._lost_t = cmd, None
        loop.last_command = cmd
        log = loop.command_log
        if log is not None:
            cm = self._cmds[:stepped]
            if isinstance(log, CommandLog):
                log.add_block(cm)
            else:
                log.extend((cm[j, :4].copy(), float(cm[j, 4])) for j in range(stepped))
        imu = sens.imu_sample(self.r.copy())
        gps = sens._delay["gps"].push(sens.gps_sample(self.gout.copy())) if st[S_LAST_GPS] else None
        step = StepOutput(sim._t, sim._x.copy(), self.y.copy())
        loop.last_frame = Frame(loop.k, t_s, t_us, step.state, step, imu, gps, tel, cmd)

    def _finish_send(self, loop) -> None:
        """The frame whose send the kernel could not complete: the rest of the write as the Python send path
        does it (its timeout, its drop of the peer), then the bridge's and the loop's bookkeeping of the frame."""
        b = self.bridge
        st, link, h, c = self.st, b.link, b.hil, b.counters
        end, sent, nmsg = int(st[S_END]), int(st[S_SENT]), int(st[S_NMSG])
        buf = bytes(self.tx[:end])
        s = link._peer.sock
        ok = (s is not None and link._send_tcp(s, buf[sent:])) if sent < end else True
        lc = link.counters
        if not ok:
            lc.tx_dropped += nmsg
            link._drop_peer()
        else:
            lc.tx_msgs += nmsg
            lc.tx_bytes += end
        if ok and link.connected:
            c.sensors_sent += 1
            h.sensor_sent(loop.t_us)
        else:
            h.lockstep = False
        st_ = loop.stats
        st_.frames += 1
        st_.sim_t_s = loop.t_us * 1e-6 - loop.t0_us * 1e-6
        st_.lockstep_frames += 1


def warm_up() -> None:
    """Compile (or load from the cache) run_frames, once a process."""
    if _WARM:
        return
    from heli_sitl.compile_notice import compiling
    from heli_sitl.params import load_params
    from heli_sitl.sensors import SensorSuite
    from heli_sitl.sim import Simulator
    with compiling("the PX4 frame loop"):
        sim = Simulator(load_params())
        sens = SensorSuite("ideal", rng=np.random.default_rng(0))
        st = np.zeros(N_ST, np.int64)
        st[S_FD] = st[S_LISTEN_FD] = -1
        run_frames(0, st, np.zeros(N_FL), np.zeros(64, np.uint8), np.zeros((K.MAX_RECORDS, 7), np.int64),
                   np.zeros((K.MAX_RECORDS, 16)), np.zeros(16), np.zeros(K.N_MIX_I, np.int64), np.ones(K.N_MIX_F),
                   np.zeros(5), np.zeros((1, 5)), sim._x, sim._u1, sim._d1, sim._w1, sim._pv, sim._opt, sim._aux, 1,
                   np.zeros(16), sens._imu_cfg, np.empty(N_OUT), np.empty(N_IMU_OUT), np.zeros(12),
                   np.zeros(K.N_HDR, np.int64), np.zeros(TX_BYTES, np.uint8), np.zeros(3), sens._gps_cfg,
                   np.empty(N_GPS_OUT))
    _WARM.append(True)


_WARM: list = []
