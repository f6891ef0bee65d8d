"""The built-in pilot: a stabilising cascade that acts on delta (heli_sitl.pilot, module docstring)."""
from __future__ import annotations

import math
from typing import Literal

import numpy as np

from heli_sitl.effects.core import Delay
from heli_sitl.pilot.gains import PilotGains, design_gains
from heli_sitl.runner import ZOH_TOLERANCE
from heli_sitl.state import COMMANDS, S

DELTA_NAMES = COMMANDS
PilotMode = Literal["attitude", "altitude", "position", "waypoint"]

_X, _Y, _Z, _VX, _VY, _VZ = S["x"], S["y"], S["z"], S["vx"], S["vy"], S["vz"]
_PHI, _THETA, _PSI, _P, _Q, _R = S["phi"], S["theta"], S["psi"], S["p"], S["q"], S["r"]


def _clip(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else (hi if v > hi else v)


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def reaction_delay(delay_s: float, period_s: float) -> Delay:
    """The pilot's delay line at its own sample period: a :class:`heli_sitl.effects.Delay` of delay_s rounded
    up to whole samples (the newest command at least delay_s old). A servo delay interpolates between samples;
    a pilot only has the commands it computed, so a delay of 7.5 samples acts after 8.

    >>> reaction_delay(0.15, 0.02).n, reaction_delay(0.1, 0.02).n, reaction_delay(0.02, 0.004).n
    (8, 5, 5)
    """
    samples = delay_s / period_s
    r = round(samples)
    if abs(samples - r) > 1e-9 * max(1.0, samples):    # whole samples up to the rounding of delay_s / period_s
        r = math.ceil(samples)
    return Delay(r)


class Pilot:
    """Built-in pilot. ``command(t_s, x) -> delta (4,)`` tracks the target set by :meth:`set_target` or
    :meth:`waypoints`.

    params: HeliParams; options: SimOptions (its flybar picks the eq. 32 variant); gains: PilotGains (default
    :func:`design_gains`); delay_s: command delay line, s (:func:`reaction_delay` at the rate the pilot is
    asked, which its first two calls set and a delayed pilot must keep); stick_noise: noise std as a fraction
    of half stick travel; rng: numpy Generator (required when stick_noise > 0); trim: a Trim (``.delta`` (4,),
    ``.state``) or None to compute ``heli_sitl.sim.hover_trim(params, options)``; ground: False when nothing is
    below the vehicle (a stand, heli_sitl.stands): it never lands and its sink rate is not flared.

    Modes (``.mode``): "attitude" (attitude target, collective from the altitude loop if an altitude is set, else
    trim), "altitude" (level attitude, altitude hold), "position" (position and altitude hold), "waypoint".
    """

    def __init__(self, params, options=None, gains: PilotGains | None = None, delay_s: float = 0.0,
                 stick_noise: float = 0.0, rng: np.random.Generator | None = None, trim=None,
                 ground: bool = True):
        if delay_s < 0.0 or not math.isfinite(delay_s):
            raise ValueError(f"Pilot: delay_s must be >= 0, got {delay_s!r}")
        if stick_noise < 0.0 or not math.isfinite(stick_noise):
            raise ValueError(f"Pilot: stick_noise must be >= 0, got {stick_noise!r}")
        if stick_noise > 0.0 and rng is None:
            raise ValueError("Pilot: stick_noise > 0 needs rng (a seeded numpy Generator)")
        self.params = params
        self.options = options
        if trim is None:
            from heli_sitl.sim import hover_trim  # the core model; imported only when a trim is needed
            trim = hover_trim(params, options)
        self.gains = gains if gains is not None else design_gains(params, options, delay_s=delay_s, trim=trim)
        self.delay_s = float(delay_s)
        self.stick_noise = float(stick_noise)
        self.rng = rng
        self._ground_alt = params.skid_z_m   # CG height above z = 0 with the skids resting on the ground
        self._ground = bool(ground)          # False: nothing below (a rig): no landing, no flare
        self.reset(trim)

    # ----------------------------------------------------------------------------------------------------
    def reset(self, trim=None) -> None:
        """Clear integrators, delay line, noise and targets; hold the trim's heading, attitude and altitude."""
        if trim is not None:
            self.trim = trim
        ts = np.asarray(self.trim.state, dtype=float)
        self._delta_trim = np.asarray(self.trim.delta, dtype=float).copy()
        self._d0 = self._delta_trim.tolist()
        self._att_trim = (float(ts[S["phi"]]), float(ts[S["theta"]]))
        self._t_prev: float | None = None
        self._i_alt = 0.0
        self._i_pos = (0.0, 0.0)
        self._i_yaw = 0.0
        self._noise = np.zeros(4)
        self._first_out: np.ndarray | None = None  # the first command: the delay line's rest value
        self._period: float | None = None          # the pilot's sample period, set by its second call
        self._delay: Delay | None = None           # the delay line, built once the period is known
        self._collective_landed: float | None = None
        self._pos: np.ndarray | None = None
        self._alt: float | None = None
        self._psi: float = float(ts[S["psi"]])
        self._att: tuple[float, float] | None = None
        self._wps: list[dict] = []
        self._wp_index = 0
        self._wp_since: float | None = None
        self.landed = False

    def set_target(self, pos_ned=None, alt_m=None, psi=None, attitude=None) -> None:
        """pos_ned: (n, e) or (n, e, d) m (d sets the altitude -d unless alt_m is given); alt_m: CG altitude above
        the ground plane z = 0, m; psi: heading, rad; attitude: (phi, theta) rad, or (phi, theta, psi).
        Giving a position clears an attitude target and vice versa; unspecified targets stay as they were."""
        if pos_ned is not None:
            pos = np.asarray(pos_ned, dtype=float).ravel()
            if pos.size not in (2, 3) or not np.all(np.isfinite(pos)):
                raise ValueError(f"Pilot.set_target: pos_ned must be 2 or 3 finite numbers, got {pos_ned!r}")
            self._pos = pos[:2].copy()
            self._att = None
            if pos.size == 3 and alt_m is None:
                alt_m = -pos[2]
        if attitude is not None:
            att = [float(a) for a in attitude]
            if len(att) not in (2, 3):
                raise ValueError(f"Pilot.set_target: attitude must be (phi, theta) or (phi, theta, psi), got "
                                 f"{attitude!r}")
            self._att = (att[0], att[1])
            self._pos = None
            if len(att) == 3 and psi is None:
                psi = att[2]
        if alt_m is not None:
            self._alt = float(alt_m)
        if psi is not None:
            self._psi = float(psi)
        self._wps = []

    def waypoints(self, wps) -> None:
        """Fly a list of waypoints: each (n, e, d) or a dict {"pos_ned": (n, e, d), "psi": rad, "hold_s": s}."""
        out = []
        for i, w in enumerate(wps):
            if isinstance(w, dict):
                unknown = set(w) - {"pos_ned", "psi", "hold_s"}
                if unknown:
                    raise ValueError(f"Pilot.waypoints: waypoint {i}: unknown key(s) {', '.join(sorted(unknown))}")
                pos = np.asarray(w.get("pos_ned"), dtype=float).ravel()
                psi, hold = w.get("psi"), float(w.get("hold_s", 0.0))
            else:
                pos, psi, hold = np.asarray(w, dtype=float).ravel(), None, 0.0
            if pos.size != 3 or not np.all(np.isfinite(pos)):
                raise ValueError(f"Pilot.waypoints: waypoint {i}: pos_ned must be 3 finite numbers")
            out.append({"pos": pos, "psi": None if psi is None else float(psi), "hold_s": hold})
        if not out:
            raise ValueError("Pilot.waypoints: empty list")
        self._wps = out
        self._wp_index = 0
        self._wp_since = None
        self._apply_waypoint()

    def _apply_waypoint(self) -> None:
        w = self._wps[self._wp_index]
        self._pos = w["pos"][:2].copy()
        self._alt = -float(w["pos"][2])
        self._att = None
        if w["psi"] is not None:
            self._psi = w["psi"]

    @property
    def mode(self) -> PilotMode:
        if self._wps:
            return "waypoint"
        if self._pos is not None:
            return "position"
        if self._att is not None:
            return "attitude"
        return "altitude" if self._alt is not None else "attitude"

    @property
    def waypoint_index(self) -> int:
        return self._wp_index

    @property
    def done(self) -> bool:
        """True once the last waypoint has been reached (and held)."""
        return bool(self._wps) and self._wp_index >= len(self._wps) - 1 and self._wp_since == -1.0

    # ----------------------------------------------------------------------------------------------------
    def _update_waypoint(self, t: float, x: np.ndarray) -> None:
        if not self._wps or self._wp_since == -1.0:
            return
        w = self._wps[self._wp_index]
        pos = np.array([x[S["x"]], x[S["y"]], x[S["z"]]])
        if np.linalg.norm(pos - w["pos"]) > self.gains.accept_radius_m:
            self._wp_since = None
            return
        if self._wp_since is None:
            self._wp_since = t
        if t - self._wp_since >= w["hold_s"]:
            if self._wp_index < len(self._wps) - 1:
                self._wp_index += 1
                self._wp_since = None
                self._apply_waypoint()
            else:
                self._wp_since = -1.0   # final waypoint reached: hold it

    def _law(self, t: float, x: np.ndarray, dt: float) -> np.ndarray:
        g = self.gains
        grav = self.params.g_m_s2
        xl = x.tolist()      # scalar Python maths below: about 4x faster than numpy on 4-vectors
        phi, theta, psi = xl[_PHI], xl[_THETA], xl[_PSI]
        p_rate, q_rate, r_rate = xl[_P], xl[_Q], xl[_R]
        alt = -xl[_Z]
        climb = -xl[_VZ]
        d0 = self._d0
        phi0, theta0 = self._att_trim
        near_ground = self._ground and alt < self._ground_alt + g.ground_margin_m
        alt_ref = self._alt
        landing = near_ground and alt_ref is not None and alt_ref <= self._ground_alt + g.ground_margin_m
        self.landed = landing
        integrate = 0.0 if near_ground else dt

        # --- horizontal: position loop -> tilt reference ---------------------------------------------------
        phi_ref, theta_ref = phi0, theta0
        if self._att is not None:
            phi_ref, theta_ref = self._att
        elif self._pos is not None and not near_ground:
            c, s = math.cos(psi), math.sin(psi)
            vn = g.pos_k1 * (self._pos[0] - xl[_X])
            ve = g.pos_k1 * (self._pos[1] - xl[_Y])
            sp = math.hypot(vn, ve)
            if sp > g.max_speed_m_s:
                vn, ve = vn * g.max_speed_m_s / sp, ve * g.max_speed_m_s / sp
            en, ee = vn - xl[_VX], ve - xl[_VY]
            i_n = _clip(self._i_pos[0] + en * integrate, -1.0, 1.0)
            i_e = _clip(self._i_pos[1] + ee * integrate, -1.0, 1.0)
            self._i_pos = (i_n, i_e)
            an = g.pos_k2 * en + g.pos_ki * i_n
            ae = g.pos_k2 * ee + g.pos_ki * i_e
            amag = math.hypot(an, ae)
            if amag > g.max_accel_m_s2:
                an, ae = an * g.max_accel_m_s2 / amag, ae * g.max_accel_m_s2 / amag
            a_fwd = c * an + s * ae
            a_right = -s * an + c * ae
            theta_ref = theta0 - a_fwd / grav
            phi_ref = phi0 + a_right / grav
        phi_ref = _clip(phi_ref, -g.max_tilt_rad, g.max_tilt_rad)
        theta_ref = _clip(theta_ref, -g.max_tilt_rad, g.max_tilt_rad)
        if landing:
            phi_ref, theta_ref = phi0, theta0

        # --- attitude (eq. 32 plants) ---------------------------------------------------------------------
        d_phi = d0[1] + g.roll_kp * (phi_ref - phi) - g.roll_kd * p_rate
        d_theta = d0[2] + g.pitch_kp * (theta_ref - theta) - g.pitch_kd * q_rate

        # --- vertical: altitude loop -> collective (eq. 20) ------------------------------------------------
        if alt_ref is None:
            d_o = d0[0]
        else:
            # flare: the allowed sink rate shrinks near the ground (0.1 m/s at touchdown)
            sink = min(g.max_descent_m_s, 0.1 + 0.3 * max(0.0, alt - self._ground_alt)) if self._ground else \
                g.max_descent_m_s
            climb_cmd = _clip(g.alt_k1 * (alt_ref - alt), -sink, g.max_climb_m_s)
            c_err = climb_cmd - climb
            self._i_alt = _clip(self._i_alt + c_err * integrate, -g.alt_i_max, g.alt_i_max)
            a_up = _clip(g.alt_k2 * c_err + g.alt_ki * self._i_alt, -g.max_accel_m_s2, g.max_accel_m_s2)
            m = self.params.m_kg
            tilt = max(0.5, math.cos(phi) * math.cos(theta))
            tilt0 = math.cos(phi0) * math.cos(theta0)
            d_o = d0[0] + (m * (grav + a_up) / tilt - m * grav / tilt0) / g.thrust_slope_n_per_rad
        if landing:
            start = d_o if self._collective_landed is None else self._collective_landed
            self._collective_landed = max(g.collective_min_rad, min(start, d_o) - 0.1 * dt)
            d_o = self._collective_landed
        else:
            self._collective_landed = None

        # --- heading (eq. 25), with the eq. 23 motor torque fed forward ------------------------------------
        e_psi = _wrap(self._psi - psi)
        self._i_yaw = _clip(self._i_yaw + e_psi * integrate, -1.0, 1.0)  # frozen on the ground
        if g.yaw_kd > 0:
            # PD as a rate command (limited) and rate feedback
            r_cmd = _clip(g.yaw_kp / g.yaw_kd * e_psi, -g.yaw_rate_max_rad_s, g.yaw_rate_max_rad_s)
            yaw_fb = g.yaw_kd * (r_cmd - r_rate)
        else:
            yaw_fb = g.yaw_kp * e_psi     # K_g already damps enough (yaw_kd = 0 by design)
        d_psi = d0[3] + g.yaw_ff * (d_o - d0[0]) + yaw_fb + g.yaw_ki * self._i_yaw
        return [d_o, d_phi, d_theta, d_psi]

    def _limit(self, d) -> np.ndarray:
        g = self.gains
        return np.array([min(max(d[0], g.collective_min_rad), g.collective_max_rad),
                         min(max(d[1], -g.cyclic_max_m), g.cyclic_max_m),
                         min(max(d[2], -g.cyclic_max_m), g.cyclic_max_m),
                         min(max(d[3], -g.tail_max_rad), g.tail_max_rad)])

    def command(self, t_s: float, x) -> np.ndarray:
        """delta (4,) [delta_o rad, delta_phi m, delta_theta m, delta_psi rad] for state x (N_STATE,) at t_s.

        Call with non-decreasing t_s (once per loop step, or at a slower pilot rate: the output is then held by
        the caller); a pilot with a delay at a fixed rate."""
        x = np.asarray(x, dtype=float)
        t = float(t_s)
        first = self._t_prev is None
        dt = 0.0 if first else t - self._t_prev
        if dt < 0.0:
            raise ValueError(f"Pilot.command: time went backwards ({t!r} after {self._t_prev!r})")
        self._t_prev = t
        self._update_waypoint(t, x)
        d = self._law(t, x, dt)
        if self.stick_noise > 0.0:
            a = 0.0 if first else math.exp(-dt / self.gains.noise_tau_s)   # the first draw starts stationary
            w = self.rng.standard_normal(4)
            self._noise = a * self._noise + math.sqrt(max(0.0, 1.0 - a * a)) * w
            d = np.asarray(d) + self.stick_noise * self.gains.half_travel * self._noise
        d = self._limit(d)
        if self.delay_s <= 0.0:
            return d
        if first:                   # before the first delayed command is due, hold the first one
            self._first_out = d
            return d.copy()
        if self._delay is None:
            if dt <= 0.0:
                raise ValueError(f"Pilot.command: a delayed pilot is asked at a fixed rate; its second call came "
                                 f"at the time of its first ({t!r})")
            self._period = dt
            self._delay = reaction_delay(self.delay_s, dt)
            self._delay.reset(self._first_out)
            self._delay.push(self._first_out)
        elif abs(dt - self._period) > ZOH_TOLERANCE * self._period:
            raise ValueError(f"Pilot.command: a delayed pilot is asked at a fixed rate (its delay counts its own "
                             f"samples): {dt!r} s after the previous call, every {self._period!r} s before")
        return self._delay.push(d)

