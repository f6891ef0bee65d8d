"""The autopilot and ground-station side of heli_sitl: MAVLink links, the PX4 and ArduPilot bridges, serve.

Its compiled functions (px4_kernels, px4_frames, codec) call heli_sitl's kernels (the integrator, the IMU), so
they are cached by heli_sitl.jit's rule: stamped with every source of both packages they import, so an edit of
the physics is a cache miss here too."""
from pathlib import Path

from heli_sitl.jit import register

register(Path(__file__).parent, __name__)
