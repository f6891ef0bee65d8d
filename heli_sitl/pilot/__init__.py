"""A built-in pilot: a stabilising cascade controller that acts on delta, so missions fly free without an autopilot.

Loops (docs/replay_missions.md, "Pilot"):

* attitude: PD on roll and pitch angle with body-rate damping, designed on eq. 32 of Kim & Tilbury (2004)
  section 4.1, Phi/delta_phi = K/(s (s + a)) (roll K = 1241 rad/(m s^2), a = 6.84 1/s with Table III; pitch 770,
  4.24): delta_phi = delta_phi_trim + kp (phi_ref - phi) - kd p places the poles at wn, zeta
  (K kp = wn^2, a + K kd = 2 zeta wn);
* heading: PID on psi; plant M_delta_psi / (I_zz s (s + K_g / I_zz)) (eq. 25 with the section 4.2 gains), with the
  motor reaction torque of eq. 23 fed forward (delta_psi += K_m / M_delta_psi * (delta_o - delta_o_trim));
* altitude: climb-rate command from the altitude error, vertical acceleration command with an integrator, turned
  into collective through the thrust slope dT/d theta_o of eq. 20 (static gain of eq. 19 is K4/K6) and divided by
  cos(phi) cos(theta);
* position: velocity command from the position error (clipped to a top speed), acceleration command with an
  integrator, turned into a tilt reference about the trim attitude: a_forward = -g dtheta, a_right = g dphi
  (heading frame);
* waypoints: the position target steps through a list; a waypoint is reached within ``accept_radius_m`` and after
  ``hold_s`` seconds there.

Human-like extras: a pure delay line on the command (``delay_s``: a heli_sitl.effects.Delay of whole pilot
samples, rounded up, at the fixed rate the pilot is asked; controller.reaction_delay) and coloured stick noise
(first-order, time constant ``noise_tau_s``, std ``stick_noise`` times each channel's half travel) from a seeded
numpy Generator.
The loop bandwidths shrink with the delay (wn <= 0.6/delay_s for attitude) so a delayed pilot stays stable.

Near the ground (CG within ``ground_margin_m`` of its resting height) and with a target at or below it, the
pilot lands: integrators freeze, tilt references return to trim and the collective ramps down to
``collective_min_rad``.

Two files: ``gains`` (the loop gains placed on the reduced plants, PilotGains) and ``controller`` (the Pilot:
targets, waypoints, the control law, delay line and stick noise).
"""
from __future__ import annotations

from heli_sitl.pilot.controller import DELTA_NAMES, Pilot, PilotMode
from heli_sitl.pilot.gains import PilotGains, design_gains, eq32_roll_pitch, model_thrust_slope, thrust_slope

__all__ = ["DELTA_NAMES", "Pilot", "PilotGains", "PilotMode", "design_gains", "eq32_roll_pitch",
           "model_thrust_slope", "thrust_slope"]
