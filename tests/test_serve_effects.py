"""serve --effect: servo effects between the autopilot and the model (heli_sitl.effects), over real sockets.

Flown with the PX4-like test autopilot on 127.0.0.1: a servo delay of 0.04 s makes every command reach the model
exactly 10 frames (4 ms each) after the autopilot gave it; without the effect the model gets it in the same
frame. Bad effect texts are one-line errors that open nothing."""
from __future__ import annotations

import numpy as np
import pytest

from autopilot_bridge import serve
from px4_test_autopilot import Px4TestAutopilot
from sitl_helpers import ClientThread, build, serve_args

pytestmark = pytest.mark.network


def fly_px4(*extra, sensors: int = 2500):
    """The test autopilot through arm, spool-up and the start of its climb (10 s at 250 Hz); per frame the
    command PX4's bridge gave and the delta the model was stepped with."""
    s = build("--autopilot", "px4", "--px4", "tcpin:127.0.0.1:0", "--gcs", "none", "--sensor-profile", "ideal",
              *extra)
    px4 = s.extra["px4"]
    given, applied = [], []
    bridge_command = px4.command

    def command(t_s):
        c = bridge_command(t_s)
        given.append(None if c is None else np.array(c.delta, dtype=float))
        return c
    px4.command = command
    s.loop.frame_hooks.append(lambda f: applied.append(np.array(f.command.delta, dtype=float)))
    try:
        ap = Px4TestAutopilot(s.links[0].local_port, max_sensors=sensors)
        ap.connect()
        th = ClientThread(lambda: ap.run(until_landed=False, timeout_s=120.0))
        th.start()
        s.loop.run(until=lambda f: not th.is_alive() or f.t_s > 60.0)
        ap.stop()
        th.join_checked(30)
        frame_s = s.loop.frame_us * 1e-6
    finally:
        s.close()
    first = next(i for i, g in enumerate(given) if g is not None)      # PX4's first answer
    return np.array(given[first:]), np.array(applied[first:]), frame_s


def best_shift(given, applied, max_shift=40):
    """The shift k (frames) for which applied[n] == given[n - k] over the most frames, and its largest error."""
    errs = [np.max(np.abs(applied[k:] - given[:len(given) - k])) for k in range(max_shift)]
    k = int(np.argmin(errs))
    return k, errs[k]


def test_a_servo_delay_delays_the_autopilots_commands_by_that_time():
    given, applied, frame_s = fly_px4("--effect", "delay=0.04")
    assert np.ptp(given[:, 1:3], axis=0).max() > 1e-4 and np.ptp(given[:, 0]) > 1e-3   # the commands move
    k, err = best_shift(given, applied)
    assert k * frame_s == pytest.approx(0.04, abs=1e-12) and k == 10
    assert err == 0.0                                                   # a whole number of frames: exact
    assert np.array_equal(applied[:k - 1], np.repeat(applied[:1], k - 1, axis=0))   # at rest before
    # the same flight without the effect: the model gets each command in the frame it was given
    given0, applied0, _ = fly_px4()
    assert best_shift(given0, applied0) == (0, 0.0)


def test_a_delay_on_one_group_leaves_the_others_alone():
    given, applied, frame_s = fly_px4("--effect", "delay@cyclic=0.02", sensors=2000)
    k, err = best_shift(given[:, 1:3], applied[:, 1:3])
    assert (k, err) == (5, 0.0)
    assert np.array_equal(given[:, [0, 3]], applied[:, [0, 3]])          # collective and tail undelayed


@pytest.mark.parametrize("text, words", [
    ("servo_dely=0.04", ("unknown kind", "servo_dely")),
    ("delay=-0.01", ("delay", "-0.01")),
    ("delay=abc", ("numbers", "abc")),
    ("delay@rotor=0.04", ("rotor",)),
    ("latency=0.01", ("sensor effect", "servo effects only")),
])
def test_bad_effects_are_one_line_errors(text, words, capsys):
    rc = serve.main(serve_args("--autopilot", "px4", "--px4", "tcpin:127.0.0.1:0", "--gcs", "none",
                               "--effect", text))
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and err.startswith("heli-sitl serve: --effect")
    for w in words:
        assert w in err, err
