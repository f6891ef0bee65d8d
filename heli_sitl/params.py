"""Airframe parameters: params/*.toml -> a frozen dataclass -> the flat float64 vector the compiled model reads.

Kim & Tilbury (2004), Table III. The TOML file groups keys in sections; every key is unique across sections,
so the dataclass is flat (``p.i_xx_kg_m2``) and ``p.replace(i_xx_kg_m2=0.15)`` overrides any value in code.

Errors name the file, the key and the value: an unknown key, a missing key, a non-finite value, a
non-positive mass, inertia or other physically positive quantity.
"""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np

from heli_sitl.resources import data_path, find

DEG = math.pi / 180.0
RPM = 2.0 * math.pi / 60.0

# section -> keys. Every key must appear in the file; nothing else may.
SCHEMA: dict[str, tuple[str, ...]] = {
    "rigid_body": ("m_kg", "g_m_s2", "i_xx_kg_m2", "i_yy_kg_m2", "i_zz_kg_m2", "i_xz_kg_m2"),
    "main_rotor": ("n_blades", "a_per_rad", "b_tip_loss", "c_m", "r_m", "rho_kg_m3", "omega_rpm",
                   "alpha3", "alpha4", "l_r_m", "h_r_m"),
    "flybar": ("c2_m", "i_f_kg_m2", "r1_m", "r2_m", "alpha1", "alpha2"),
    "linkage": ("l1_m", "l2_m", "l3_m", "l4_m", "l5_m", "l6_m", "l7_m", "l8_m", "l9_m", "swash_phase_deg"),
    "collective": ("k5_per_s", "k6_per_s2", "k4_per_s2"),
    "heave_id": ("k1_per_s", "k2_per_s2", "k3k4_as_printed"),
    "tail": ("l_t_m", "k_g_n_m_s_per_rad", "k_m_n_m_per_deg", "m_delta_psi_n_m_per_deg"),
    "fuselage": ("cd_a_x_m2", "cd_a_y_m2", "cd_a_z_m2"),
    "ground": ("skid_x_m", "skid_y_m", "skid_z_m", "k_n_per_m", "c_n_s_per_m", "mu", "v_slip_m_s"),
    "rotor_speed": ("tau_spool_s", "droop_rad_s_per_n_m"),
    "effects": ("ground_effect", "tau_inflow_s", "pitch_relief_rad_per_n"),
}
KEY_SECTION = {k: s for s, keys in SCHEMA.items() for k in keys}
FIELDS = tuple(KEY_SECTION)

# values that must be > 0
POSITIVE = {
    "m_kg", "g_m_s2", "i_xx_kg_m2", "i_yy_kg_m2", "i_zz_kg_m2", "n_blades", "a_per_rad", "b_tip_loss", "c_m",
    "r_m", "rho_kg_m3", "omega_rpm", "c2_m", "i_f_kg_m2", "r1_m", "r2_m", "l1_m", "l2_m", "l3_m", "l4_m",
    "l5_m", "l6_m", "l7_m", "l8_m", "l9_m", "k5_per_s", "k6_per_s2", "k4_per_s2", "l_t_m", "skid_z_m",
    "k_n_per_m", "tau_spool_s", "v_slip_m_s", "tau_inflow_s",
}
# values that must be >= 0
NON_NEGATIVE = {
    "alpha1", "alpha2", "alpha3", "alpha4", "k_g_n_m_s_per_rad", "k_m_n_m_per_deg", "m_delta_psi_n_m_per_deg",
    "cd_a_x_m2", "cd_a_y_m2", "cd_a_z_m2", "skid_x_m", "skid_y_m", "c_n_s_per_m", "mu", "droop_rad_s_per_n_m",
    "ground_effect", "k1_per_s", "k2_per_s2", "k3k4_as_printed", "pitch_relief_rad_per_n",
}

DEFAULT_PATH = data_path("params/ikarus_eco.toml")


class ParamsError(ValueError):
    """A parameter file or override that cannot be used; the message names file, key and value."""


def _check_value(source: str, key: str, value, shown: str | None = None) -> float:
    """Check one value; `key` picks the rule, `shown` (default key) is the name printed."""
    name = shown or key
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ParamsError(f"{source}: key '{name}' must be a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise ParamsError(f"{source}: key '{name}' has non-finite value {value!r}")
    if key in POSITIVE and v <= 0.0:
        raise ParamsError(f"{source}: key '{name}' must be > 0, got {value!r}")
    if key in NON_NEGATIVE and v < 0.0:
        raise ParamsError(f"{source}: key '{name}' must be >= 0, got {value!r}")
    if key == "n_blades" and v != int(v):
        raise ParamsError(f"{source}: key 'n_blades' must be a whole number, got {value!r}")
    if key == "b_tip_loss" and v > 1.0:
        raise ParamsError(f"{source}: key 'b_tip_loss' must be <= 1, got {value!r}")
    return v


class _Derived:
    """Derived quantities: computed from the stored values, never stored themselves (no two copies to disagree)."""

    # --- unit conversions done once -------------------------------------------------------------------
    @property
    def omega_rad_s(self) -> float:
        return self.omega_rpm * RPM

    @property
    def k_m_n_m_per_rad(self) -> float:
        """K_m of eq. 23 per radian of delta_o."""
        return self.k_m_n_m_per_deg / DEG

    @property
    def m_delta_psi_n_m_per_rad(self) -> float:
        """M_delta_psi of section 4.2 per radian of tail pitch."""
        return self.m_delta_psi_n_m_per_deg / DEG

    # --- groups of section 3/4 ------------------------------------------------------------------------
    @property
    def p1_per_s2(self) -> float:
        """P1 = n Omega^2 rho a c2 (B^4 R2^4 - R1^4) / (8 I_f) (section 4.1)."""
        return self.p1_coef * self.omega_rad_s ** 2

    @property
    def p1_coef(self) -> float:
        """P1 / Omega^2."""
        b = self.b_tip_loss
        return (self.n_blades * self.rho_kg_m3 * self.a_per_rad * self.c2_m
                * (b ** 4 * self.r2_m ** 4 - self.r1_m ** 4) / (8.0 * self.i_f_kg_m2))

    @property
    def p2_per_m(self) -> float:
        """P2 = L7 L8 / (L5 L6 L9) (section 4.1)."""
        return self.l7_m * self.l8_m / (self.l5_m * self.l6_m * self.l9_m)

    @property
    def p3_coef(self) -> float:
        """P3 / Omega^2, P3 = n rho a c Omega^2 R^4 B^4 / (16 L1 (L2 + L3)) (section 4.1)."""
        return (self.n_blades * self.rho_kg_m3 * self.a_per_rad * self.c_m * self.r_m ** 4 * self.b_tip_loss ** 4
                / (16.0 * self.l1_m * (self.l2_m + self.l3_m)))

    @property
    def p3_n_m(self) -> float:
        return self.p3_coef * self.omega_rad_s ** 2

    @property
    def thrust_coef(self) -> float:
        """(n/2) a c rho pi R^3 of eq. 20 (multiply by Omega^2 (B^3/3 theta_o - B^2/2 lambda))."""
        return 0.5 * self.n_blades * self.a_per_rad * self.c_m * self.rho_kg_m3 * math.pi * self.r_m ** 3

    @property
    def disc_area_m2(self) -> float:
        return math.pi * self.r_m ** 2

    @property
    def flybar_tau_s(self) -> float:
        """Tip-path-plane time constant of the averaged flybar, 2 Omega / (alpha2 P1)."""
        return 2.0 * self.omega_rad_s / (self.alpha2 * self.p1_per_s2)

    def replace(self, **changes) -> "HeliParams":
        """A copy with some values changed; each new value passes the same checks as the file's."""
        for k, v in changes.items():
            if k not in KEY_SECTION:
                raise ParamsError(f"override: unknown key '{k}'")
            _check_value("override", k, v)
        return dataclasses.replace(self, **{k: float(v) for k, v in changes.items()})

    def to_dict(self) -> dict[str, float]:
        return {k: getattr(self, k) for k in FIELDS}

    def to_toml(self, uncertainty: dict[str, float] | None = None, name: str = "heli_sitl export") -> str:
        """The params file text for these values (used by `identify --params-out`)."""
        lines = ["[meta]", 'format = "heli-params/1"', f'name = "{name}"', ""]
        for sec, keys in SCHEMA.items():
            lines.append(f"[{sec}]")
            lines += [f"{k} = {getattr(self, k)!r}" for k in keys]
            lines.append("")
        unc = self.uncertainty if uncertainty is None else uncertainty
        if unc:
            lines.append("[uncertainty]")
            lines += [f"{k} = {v!r}" for k, v in unc.items()]
        return "\n".join(lines) + "\n"


HeliParams = dataclasses.make_dataclass(
    "HeliParams",
    [(k, float) for k in FIELDS] + [("uncertainty", dict, dataclasses.field(default_factory=dict, compare=False)),
                                    ("source", str, dataclasses.field(default="<code>", compare=False))],
    bases=(_Derived,),
    frozen=True,
    namespace={"__doc__": "Airframe parameters (flat; sections only group the TOML file). Fields: see SCHEMA."},
)
HeliParams.__module__ = __name__


def params_from_mapping(data: dict, source: str = "<mapping>") -> HeliParams:
    """Validate a parsed params mapping (TOML sections) and build HeliParams."""
    if not isinstance(data, dict):
        raise ParamsError(f"{source}: top level must be a table")
    meta = data.get("meta", {})
    fmt = meta.get("format") if isinstance(meta, dict) else None
    if fmt is not None and fmt != "heli-params/1":
        raise ParamsError(f"{source}: key 'meta.format' must be 'heli-params/1', got {fmt!r}")
    values: dict[str, float] = {}
    for sec, table in data.items():
        if sec in ("meta", "uncertainty"):
            continue
        if sec not in SCHEMA:
            raise ParamsError(f"{source}: unknown section '[{sec}]' (known: {', '.join(SCHEMA)})")
        if not isinstance(table, dict):
            raise ParamsError(f"{source}: '{sec}' must be a table, got {table!r}")
        for key, value in table.items():
            if key not in SCHEMA[sec]:
                hint = f" (it belongs in [{KEY_SECTION[key]}])" if key in KEY_SECTION else ""
                raise ParamsError(f"{source}: unknown key '{sec}.{key}' = {value!r}{hint}")
            values[key] = _check_value(source, key, value, f"{sec}.{key}")
    missing = [f"{KEY_SECTION[k]}.{k}" for k in FIELDS if k not in values]
    if missing:
        raise ParamsError(f"{source}: missing key(s) {', '.join(missing)}")
    unc_raw = data.get("uncertainty", {})
    if not isinstance(unc_raw, dict):
        raise ParamsError(f"{source}: '[uncertainty]' must be a table")
    unc: dict[str, float] = {}
    for key, value in unc_raw.items():
        if key not in KEY_SECTION:
            raise ParamsError(f"{source}: unknown key 'uncertainty.{key}' = {value!r}")
        v = _check_value(source, key, value, f"uncertainty.{key}")
        if v < 0:
            raise ParamsError(f"{source}: key 'uncertainty.{key}' must be >= 0, got {value!r}")
        unc[key] = v
    return HeliParams(**values, uncertainty=unc, source=source)


def load_params(path: str | Path | None = None, **overrides) -> HeliParams:
    """Load a params TOML (default params/ikarus_eco.toml), optionally overriding values."""
    path = find(path) if path is not None else DEFAULT_PATH
    from heli_sitl.safeio import read_toml
    _, data = read_toml(path, "params file", ParamsError)
    p = params_from_mapping(data, str(path))
    return p.replace(**overrides) if overrides else p


# ---------------------------------------------------------------------------------------------------------
# The flat vector read by the compiled model (heli_sitl/model.py). Layout defined here only.
# ---------------------------------------------------------------------------------------------------------
PV_FIELDS = (
    "m", "g", "ixx", "iyy", "izz", "ixz",
    "n", "a", "B", "c", "R", "rho", "omega_nom", "alpha1", "alpha2", "alpha3", "alpha4", "l_r", "h_r",
    "p1_coef", "p2", "p3_coef", "thrust_coef", "disc_area",
    "l1", "l2", "l3", "l4", "l8_l9", "swash_phase",
    "k4", "k5", "k6",
    "l_t", "k_g", "k_m", "m_dpsi",
    "cdax", "cday", "cdaz",
    "skid_x", "skid_y", "skid_z", "k_n", "c_n", "mu", "v_slip",
    "tau_spool", "droop",
    "ground_effect", "tau_inflow", "relief",
)
PV = {name: i for i, name in enumerate(PV_FIELDS)}
N_PV = len(PV_FIELDS)


def to_vector(p: HeliParams) -> np.ndarray:
    """Pack HeliParams into the float64 vector of the compiled model (SI, per radian)."""
    v = np.empty(N_PV)
    vals = {
        "m": p.m_kg, "g": p.g_m_s2, "ixx": p.i_xx_kg_m2, "iyy": p.i_yy_kg_m2, "izz": p.i_zz_kg_m2,
        "ixz": p.i_xz_kg_m2, "n": p.n_blades, "a": p.a_per_rad, "B": p.b_tip_loss, "c": p.c_m, "R": p.r_m,
        "rho": p.rho_kg_m3, "omega_nom": p.omega_rad_s, "alpha1": p.alpha1, "alpha2": p.alpha2,
        "alpha3": p.alpha3, "alpha4": p.alpha4, "l_r": p.l_r_m, "h_r": p.h_r_m, "p1_coef": p.p1_coef,
        "p2": p.p2_per_m, "p3_coef": p.p3_coef, "thrust_coef": p.thrust_coef, "disc_area": p.disc_area_m2,
        "l1": p.l1_m, "l2": p.l2_m, "l3": p.l3_m, "l4": p.l4_m, "l8_l9": p.l8_m / p.l9_m,
        "swash_phase": p.swash_phase_deg * DEG, "k4": p.k4_per_s2, "k5": p.k5_per_s, "k6": p.k6_per_s2,
        "l_t": p.l_t_m, "k_g": p.k_g_n_m_s_per_rad, "k_m": p.k_m_n_m_per_rad, "m_dpsi": p.m_delta_psi_n_m_per_rad,
        "cdax": p.cd_a_x_m2, "cday": p.cd_a_y_m2, "cdaz": p.cd_a_z_m2, "skid_x": p.skid_x_m,
        "skid_y": p.skid_y_m, "skid_z": p.skid_z_m, "k_n": p.k_n_per_m, "c_n": p.c_n_s_per_m, "mu": p.mu,
        "v_slip": p.v_slip_m_s, "tau_spool": p.tau_spool_s, "droop": p.droop_rad_s_per_n_m,
        "ground_effect": p.ground_effect, "tau_inflow": p.tau_inflow_s,
        "relief": p.pitch_relief_rad_per_n,
    }
    for name, i in PV.items():
        v[i] = vals[name]
    return v
