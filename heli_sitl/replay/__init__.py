"""Replay: an RC or actuator log through the same model and step function as the live loop.

Offline data flow (docs/architecture.md): flight log -> input schedule (delta per log row) -> zero-order hold onto
the loop's steps -> ``Simulator.run`` (the compiled RK4 the live loop steps) -> trajectory -> .rrd and
flight-log CSV.

Inputs, by file suffix:

* ``.csv``  flight log v1 (heli_sitl.logs.flightlog): the four delta columns, or rc1_us..rc16_us with an RC map;
* ``.tlog`` MAVLink (heli_sitl.logs.tlog): RC_CHANNELS, RC_CHANNELS_OVERRIDE, HIL_ACTUATOR_CONTROLS,
  SERVO_OUTPUT_RAW;
* ``.bin``  ArduPilot DataFlash (heli_sitl.logs.dataflash): RCIN, RCOU;
* ``.ulg``  PX4 ULog (heli_sitl.logs.ulog): input_rc, actuator_outputs.

RC pulse widths become delta through an RC map (heli_sitl.rc). Actuator outputs go through the same swashplate
code as the live links (heli_sitl.swashplate, re-exported as autopilot_bridge.swashplate), so a replayed log and
the live link turn the same outputs into the same delta, bit for bit:

* PX4 (HIL_ACTUATOR_CONTROLS, actuator_outputs): ``Px4HeliMixer.actuators_to_delta`` of params/px4_heli.toml
  (or a user file); PWM actuator_outputs are first normalised with PX4's output law (1000..2000 us);
* ArduPilot (SERVO_OUTPUT_RAW, RCOU): ``ArduPilotSwash.pwm_to_delta`` (H3_120 by default, or H3_140, H1), servo
  8 the rotor speed (RSC) output with the motor interlock.

``source="auto"`` takes actuator outputs when the log holds them (they are what drove the vehicle), else RC.

Timing: a row's inputs are in force from its time until the next row. Step k covers [k dt, (k+1) dt) and uses
the last row with t_row <= k dt (a tolerance of 1e-6 dt absorbs microsecond rounding). The replay starts at the
first input row (t = 0) and ends at the last row's time.

Deterministic: the same log, params and options give the same trajectory bit for bit, paced or not: real-time
pacing runs the same steps in blocks and sleeps on an injected clock between them.

Two files: ``schedule`` (a log's input streams -> an InputSchedule: delta per row, through rc.py or
swashplate.py) and ``run`` (the schedule on the model's steps, flown by heli_sitl.runner.fly; the result
as a flight log).
"""
from __future__ import annotations

from heli_sitl.replay.run import (AFAP_BLOCK, GAP_NOTE_S, PACINGS, ReplayResult, initial_state, longest_gap, replay,
                                  resample, write_result_csv)
from heli_sitl.replay.schedule import (SERVO_PWM, SOURCES, InputSchedule, ReplayError, ScheduleKind, ardupilot_swash,
                                       load_schedule, px4_mixer, schedule_from_streams)
from heli_sitl.runner import zoh_index

__all__ = ["AFAP_BLOCK", "GAP_NOTE_S", "PACINGS", "SERVO_PWM", "SOURCES", "InputSchedule", "ReplayError",
           "ReplayResult", "ScheduleKind", "ardupilot_swash", "initial_state", "load_schedule", "longest_gap",
           "px4_mixer", "replay", "resample", "schedule_from_streams", "write_result_csv", "zoh_index"]
