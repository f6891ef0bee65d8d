"""The one state layout of the simulator, and the per-step output layout. Nobody else indexes by number.

State vector x (float64, length N_STATE):

| idx | name        | unit   | meaning                                                                  |
|-----|-------------|--------|--------------------------------------------------------------------------|
| 0-2 | x, y, z     | m      | CG position, NED (z down; the ground is z = 0)                           |
| 3-5 | vx, vy, vz  | m/s    | CG velocity, NED (eq. 5 uses v_I)                                         |
| 6-8 | phi,theta,psi | rad  | ZYX Euler angles (eq. 1)                                                  |
| 9-11| p, q, r     | rad/s  | body rates omega_B, FRD                                                   |
| 12  | beta        | rad    | flybar flapping angle (rotating-frame flybar, section 3.4)                |
| 13  | beta_dot    | rad/s  | its rate                                                                  |
| 14  | xi          | rad    | main-blade azimuth, wrapped to [0, 2 pi)                                  |
| 15  | fb_a        | rad    | flybar tip-path-plane tilt A = beta_max cos xi_max (averaged flybar)      |
| 16  | fb_c        | rad    | C = beta_max sin xi_max (averaged flybar)                                 |
| 17  | theta_o     | rad    | collective pitch in flight (eq. 19)                                       |
| 18  | theta_o_dot | rad/s  |                                                                           |
| 19  | omega_rotor | rad/s  | main rotor speed Omega (constant unless rotor = "governor")               |
| 20  | lambda_i    | -      | induced inflow ratio v_i/(R Omega) (state only when inflow = "dynamic")   |

Output vector y (per step, length N_OUT): see OUT_FIELDS. No output has a state's name: an output that is
"the value the moments used this step" ends in ``_used``.

The input vector (the four commands, units, and their flight-log columns) and the flight log's measured
output columns are here too: every module takes them from this file.
"""
from __future__ import annotations

import numpy as np

# the four commands of the model, in the order of every delta vector, with their units
COMMANDS = ("delta_o", "delta_phi", "delta_theta", "delta_psi")
COMMAND_UNITS = {"delta_o": "rad", "delta_phi": "m", "delta_theta": "m", "delta_psi": "rad"}
N_COMMANDS = len(COMMANDS)
# the three command groups (a servo effect acts on a group): collective pitch, the two cyclic servos, tail pitch
COMMAND_GROUPS = {"collective": ("delta_o",), "cyclic": ("delta_phi", "delta_theta"), "tail": ("delta_psi",)}
# flight log v1 columns of the commands, and of the measured outputs (column -> state field)
DELTA_COLS = tuple(f"{c}_{COMMAND_UNITS[c]}" for c in COMMANDS)
OUTPUT_TO_STATE = {"x_m": "x", "y_m": "y", "z_m": "z", "phi_rad": "phi", "theta_rad": "theta", "psi_rad": "psi",
                   "p_rad_s": "p", "q_rad_s": "q", "r_rad_s": "r", "vx_m_s": "vx", "vy_m_s": "vy", "vz_m_s": "vz"}

STATE_FIELDS = ("x", "y", "z", "vx", "vy", "vz", "phi", "theta", "psi", "p", "q", "r",
                "beta", "beta_dot", "xi", "fb_a", "fb_c", "theta_o", "theta_o_dot", "omega_rotor", "lambda_i")
S = {n: i for i, n in enumerate(STATE_FIELDS)}
N_STATE = len(STATE_FIELDS)

# slices for groups
POS = slice(0, 3)
VEL = slice(3, 6)
EULER = slice(6, 9)
RATES = slice(9, 12)

OUT_FIELDS = (
    "thrust",          # N, main rotor thrust T (eq. 20), along -z_B
    "tail_thrust",     # N, T_T along -y_B (eq. 24 via M_delta_psi)
    "m_phi", "m_theta",  # N m, main-rotor moments (closed form of eqs. 21-22)
    "m_psi",           # N m, M_psi = T_T L_T - K_g r (eq. 25)
    "tau_m",           # N m, motor reaction torque (eq. 23)
    "tau_x", "tau_y", "tau_z",      # N m, total body moment tau_B (eq. 4, plus ground and disturbance)
    "f_x", "f_y", "f_z",            # N, total body force f_B (eq. 3, with gravity)
    "sf_x", "sf_y", "sf_z",         # m/s^2, specific force in FRD (what an accelerometer reads)
    "beta_max", "xi_max",           # rad, the values used by the moments this step
    "fb_a_used", "fb_c_used",       # rad, beta_max cos xi_max, beta_max sin xi_max used by the moments
    "beta_max_rev", "xi_max_rev",   # rad, per-revolution tracker (paper's method), held for a revolution
    "beta_max_demod", "xi_max_demod",  # rad, continuous demodulation of the rotating flybar
    "lambda_total",    # inflow ratio lambda of eq. 8
    "on_ground",       # number of skid contact points touching
    "theta_o_used",    # rad, collective pitch used by thrust and the inflow this step
)
O = {n: i for i, n in enumerate(OUT_FIELDS)}
N_OUT = len(OUT_FIELDS)
assert not set(STATE_FIELDS) & set(OUT_FIELDS), "an output may not have a state's name"


def zero_state(omega_rad_s: float) -> np.ndarray:
    """All zeros but the rotor speed."""
    x = np.zeros(N_STATE)
    x[S["omega_rotor"]] = omega_rad_s
    return x


class Named:
    """Read-only named view over a state or output array (1-D: one sample, 2-D: rows are samples).

    >>> x = zero_state(124.6)
    >>> x[S["phi"]] = 0.1
    >>> float(Named(x, S).phi)        # the same as x[..., S["phi"]]
    0.1
    """

    __slots__ = ("_a", "_idx")

    def __init__(self, array: np.ndarray, index: dict[str, int]):
        object.__setattr__(self, "_a", np.asarray(array))
        object.__setattr__(self, "_idx", index)

    def __getattr__(self, name: str):
        try:
            return self._a[..., self._idx[name]]
        except KeyError:
            raise AttributeError(name) from None

    def __setattr__(self, name, value):
        raise AttributeError("read-only view")

    @property
    def array(self) -> np.ndarray:
        return self._a

    def as_dict(self) -> dict[str, np.ndarray]:
        return {n: self._a[..., i] for n, i in self._idx.items()}

    # groups
    @property
    def pos_ned(self):
        return self._a[..., POS]

    @property
    def v_ned(self):
        return self._a[..., VEL]

    @property
    def euler(self):
        return self._a[..., EULER]

    @property
    def omega_frd(self):
        return self._a[..., RATES]
