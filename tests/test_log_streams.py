"""Stream kinds are a StreamKind (a StrEnum), and the unit of PX4's actuator_outputs is the caller's choice or
a stated rule, noted on the stream."""
from __future__ import annotations

import numpy as np
import pytest

from heli_sitl.logs.streams import InputStream, StreamKind
from heli_sitl.logs.ulog import ulog_input_streams
from heli_sitl.testing.logwriters import write_ulog_rc


def test_kinds_are_an_enum_that_still_reads_as_text():
    s = InputStream("rc_us", [0.0, 1.0], [[1500.0], [1600.0]])
    assert s.kind is StreamKind.RC_US and s.kind == "rc_us" and f"{s.kind}" == "rc_us"
    with pytest.raises(ValueError, match="unknown kind 'rc_pwm'"):
        InputStream("rc_pwm", [0.0], [[1500.0]])


def test_actuator_outputs_unit_given_or_stated(tmp_path):
    t_us = 1_000_000 + 20_000 * np.arange(5)
    pwm = np.full((5, 8), 1500.0)
    write_ulog_rc(tmp_path / "p.ulg", t_us, actuator_outputs=pwm)
    auto = ulog_input_streams(tmp_path / "p.ulg")
    assert list(auto) == [StreamKind.PX4_PWM_US]
    assert any("taken as pulse widths (us): the largest |value| is 1500 (> 100)" in n
               for n in auto[StreamKind.PX4_PWM_US].notes)
    given = ulog_input_streams(tmp_path / "p.ulg", actuator_units="norm")   # the caller knows better
    assert list(given) == [StreamKind.ACTUATOR_NORM] and given["actuator_norm"].notes == []
    with pytest.raises(ValueError, match="actuator_units 'pwm'"):
        ulog_input_streams(tmp_path / "p.ulg", actuator_units="pwm")
