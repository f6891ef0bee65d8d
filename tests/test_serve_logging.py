"""serve's log records (heli_sitl.verbosity, serve.EventLog): what happens on the links is logged while the loop
runs, at the frame it is seen, through the heli_sitl.serve logger; -v / -q set the level."""
from __future__ import annotations

import logging
import socket

import pytest

from autopilot_bridge import serve
from heli_sitl import cli
from pymavlink.dialects.v20 import common as mavlink2
from sitl_helpers import build, serve_args


class Records(logging.Handler):
    def __init__(self, loop):
        super().__init__(logging.DEBUG)
        self.loop = loop
        self.got = []                          # (sim time of the loop when logged, level, message)

    def emit(self, record):
        self.got.append((self.loop.t_us * 1e-6, record.levelno, record.getMessage()))


@pytest.mark.network
def test_link_events_are_logged_at_the_frame_they_are_seen():
    s = build("--gcs", "udpin:127.0.0.1:0", "--sensor-profile", "ideal", "--pacing", "realtime")
    log = logging.getLogger("heli_sitl.serve")
    rec = Records(s.loop)
    log.addHandler(rec)
    old_level = log.level
    log.setLevel(logging.DEBUG)
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        port = s.links[0].local_port
        ev = serve.EventLog(s, period_s=0.0)           # check every frame
        s.loop.frame_hooks.append(ev.check)
        s.loop.run(0.2)
        assert rec.got == []                           # nothing happened yet
        mav = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
        gcs.sendto(mav.heartbeat_encode(6, 8, 0, 0, 0).pack(mav), ("127.0.0.1", port))
        s.loop.run(0.2)
        for _ in range(5):
            stranger.sendto(b"\xfe" * 100, ("127.0.0.1", port))
        s.loop.run(0.2)
    finally:
        log.removeHandler(rec)
        log.setLevel(old_level)
        gcs.close()
        stranger.close()
        s.close()
    msgs = [(round(t, 1), lvl, m) for t, lvl, m in rec.got]
    assert msgs == [(0.2, logging.INFO, "gcs: connected (1 so far)"),
                    (0.4, logging.WARNING, "gcs: ignored 5 datagram(s) from other addresses than its peer")], msgs
    assert 0.2 < rec.got[0][0] < 0.25 and 0.4 < rec.got[1][0] < 0.45   # within a few frames of the event


@pytest.mark.parametrize("argv, level", [((), logging.INFO), (("-v",), logging.DEBUG), (("-q",), logging.WARNING),
                                         (("-qq",), logging.ERROR), (("-v", "-q"), logging.INFO)])
def test_verbosity_switches_set_the_level(argv, level):
    assert serve.ServeConfig.from_args(serve_args(*argv)).log_level == level


def test_top_level_switches_reach_every_command(capsys):
    """heli-sitl -q COMMAND: the heli_sitl loggers at WARNING (a debug or info record is not written)."""
    parser = cli.build_parser()
    args = parser.parse_args(["-q", "serve", "--gcs", "none"])
    assert (args.top_quiet, args.quiet) == (1, 0)
    from heli_sitl.verbosity import log_level, setup_logging
    setup_logging(log_level(args.top_verbose, args.top_quiet), prog="heli-sitl serve")
    logging.getLogger("heli_sitl.serve").info("not shown")
    logging.getLogger("heli_sitl.serve").warning("shown")
    assert capsys.readouterr().err == "heli-sitl serve: shown\n"
