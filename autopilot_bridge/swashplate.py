"""Re-export of heli_sitl.swashplate, the one implementation of PX4's and ArduPilot's helicopter mixing.

The mixing is actuator geometry, not protocol: it lives in heli_sitl so that log replay (heli_sitl.replay) uses
the same code as the live links here (px4_hil, ardupilot_json, serve), and heli_sitl never imports
autopilot_bridge. Existing imports ``from autopilot_bridge.swashplate import ...`` keep working.
"""
from heli_sitl.swashplate import (DEFAULT_PX4_PATH, DEG, H_SW_TYPE, N_CONTROLS, PX4_FORMAT, SWASH_KINDS,
                                  ArduPilotParams, ArduPilotSwash, MixerConfigError, MotorMap, Px4HeliMixer,
                                  Px4Setpoint, interpolate_n, invert_curve, load_ardupilot_parm, load_px4_mixer,
                                  px4_mixer_from_mapping)

__all__ = ["DEG", "N_CONTROLS", "DEFAULT_PX4_PATH", "PX4_FORMAT", "SWASH_KINDS", "H_SW_TYPE", "MixerConfigError",
           "interpolate_n", "invert_curve", "MotorMap", "Px4Setpoint", "Px4HeliMixer", "px4_mixer_from_mapping",
           "load_px4_mixer", "ArduPilotSwash", "ArduPilotParams", "load_ardupilot_parm"]
