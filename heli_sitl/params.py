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

from heli_sitl.basics import DEG, RPM
from heli_sitl.resources import data_path, find


# ---------------------------------------------------------------------------------------------------------
# The one parameter table: the fields of HeliParams below. Each row gives the key (and its unit), the TOML
# section, the check and, where the compiled model reads it as it is, its name in the flat vector. SCHEMA,
# the checks, to_toml, the vector layout (PV) and to_vector all come from it; docs/model.md has a worked
# example of adding a parameter.
# ---------------------------------------------------------------------------------------------------------
_MISSING = dataclasses.MISSING


@dataclasses.dataclass(frozen=True)
class Rule:
    """The check on one value (beyond "a finite number")."""
    positive: bool = False       # > 0
    nonneg: bool = False         # >= 0
    at_most: float | None = None
    whole: bool = False

    def check(self, source: str, key: str, name: str, value, v: float) -> None:
        if self.positive and v <= 0.0:
            raise ParamsError(f"{source}: key '{name}' must be > 0, got {value!r}")
        if self.nonneg and v < 0.0:
            raise ParamsError(f"{source}: key '{name}' must be >= 0, got {value!r}")
        if self.whole and v != int(v):
            raise ParamsError(f"{source}: key '{key}' must be a whole number, got {value!r}")
        if self.at_most is not None and v > self.at_most:
            raise ParamsError(f"{source}: key '{key}' must be <= {self.at_most:g}, got {value!r}")


POS, NONNEG, ANY = Rule(positive=True), Rule(nonneg=True), Rule()


def param(section: str, rule: Rule = POS, vec: str | None = None, default: float = _MISSING):
    """A row of the table: a HeliParams field in TOML section ``section``, checked by ``rule``, read by the
    compiled model as ``pv[PV[vec]]`` when ``vec`` is given. With a ``default`` the key may be left out of a
    file (a new effect that is off unless a file sets it); without one it is required."""
    return dataclasses.field(default=default, metadata={"section": section, "rule": rule, "vec": vec})


DEFAULT_PATH = data_path("params/ikarus_eco.toml")


class ParamsError(ValueError):
    """A parameter file or override that cannot be used; the message names file, key and value."""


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
    def l8_l9(self) -> float:
        """L8 / L9 of the closed-form moments (section 3.6)."""
        return self.l8_m / self.l9_m

    @property
    def swash_phase_rad(self) -> float:
        return self.swash_phase_deg * DEG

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


@dataclasses.dataclass(frozen=True, kw_only=True)
class HeliParams(_Derived):
    """Airframe parameters, flat (sections only group the TOML file). THE PARAMETER TABLE: one row per key."""
    # rigid_body
    m_kg: float = param("rigid_body", POS, "m")
    g_m_s2: float = param("rigid_body", POS, "g")
    i_xx_kg_m2: float = param("rigid_body", POS, "ixx")
    i_yy_kg_m2: float = param("rigid_body", POS, "iyy")
    i_zz_kg_m2: float = param("rigid_body", POS, "izz")
    i_xz_kg_m2: float = param("rigid_body", ANY, "ixz")
    # main_rotor
    n_blades: float = param("main_rotor", Rule(positive=True, whole=True), "n")
    a_per_rad: float = param("main_rotor", POS, "a")
    b_tip_loss: float = param("main_rotor", Rule(positive=True, at_most=1.0), "B")
    c_m: float = param("main_rotor", POS, "c")
    r_m: float = param("main_rotor", POS, "R")
    rho_kg_m3: float = param("main_rotor", POS, "rho")
    omega_rpm: float = param("main_rotor", POS)                  # vector: omega_nom (rad/s)
    alpha3: float = param("main_rotor", NONNEG, "alpha3")
    alpha4: float = param("main_rotor", NONNEG, "alpha4")
    l_r_m: float = param("main_rotor", ANY, "l_r")
    h_r_m: float = param("main_rotor", ANY, "h_r")
    # flybar
    c2_m: float = param("flybar", POS)                           # these four through p1_coef
    i_f_kg_m2: float = param("flybar", POS)
    r1_m: float = param("flybar", POS)
    r2_m: float = param("flybar", POS)
    alpha1: float = param("flybar", NONNEG, "alpha1")
    alpha2: float = param("flybar", NONNEG, "alpha2")
    # linkage
    l1_m: float = param("linkage", POS, "l1")
    l2_m: float = param("linkage", POS, "l2")
    l3_m: float = param("linkage", POS, "l3")
    l4_m: float = param("linkage", POS, "l4")
    l5_m: float = param("linkage", POS)                          # l5..l9 through p2 and l8_l9
    l6_m: float = param("linkage", POS)
    l7_m: float = param("linkage", POS)
    l8_m: float = param("linkage", POS)
    l9_m: float = param("linkage", POS)
    swash_phase_deg: float = param("linkage", ANY)               # vector: swash_phase (rad)
    # collective
    k5_per_s: float = param("collective", POS, "k5")
    k6_per_s2: float = param("collective", POS, "k6")
    k4_per_s2: float = param("collective", POS, "k4")
    # heave_id (section 4.3's identified heave model; not read by the compiled model)
    k1_per_s: float = param("heave_id", NONNEG)
    k2_per_s2: float = param("heave_id", NONNEG)
    k3k4_as_printed: float = param("heave_id", NONNEG)
    # tail
    l_t_m: float = param("tail", POS, "l_t")
    k_g_n_m_s_per_rad: float = param("tail", NONNEG, "k_g")
    k_m_n_m_per_deg: float = param("tail", NONNEG)               # vector: k_m (per rad)
    m_delta_psi_n_m_per_deg: float = param("tail", NONNEG)       # vector: m_dpsi (per rad)
    # fuselage
    cd_a_x_m2: float = param("fuselage", NONNEG, "cdax")
    cd_a_y_m2: float = param("fuselage", NONNEG, "cday")
    cd_a_z_m2: float = param("fuselage", NONNEG, "cdaz")
    # ground
    skid_x_m: float = param("ground", NONNEG, "skid_x")
    skid_y_m: float = param("ground", NONNEG, "skid_y")
    skid_z_m: float = param("ground", POS, "skid_z")
    k_n_per_m: float = param("ground", POS, "k_n")
    c_n_s_per_m: float = param("ground", NONNEG, "c_n")
    mu: float = param("ground", NONNEG, "mu")
    v_slip_m_s: float = param("ground", POS, "v_slip")
    # rotor_speed
    tau_spool_s: float = param("rotor_speed", POS, "tau_spool")
    droop_rad_s_per_n_m: float = param("rotor_speed", NONNEG, "droop")
    # effects
    ground_effect: float = param("effects", NONNEG, "ground_effect")
    tau_inflow_s: float = param("effects", POS, "tau_inflow")
    pitch_relief_rad_per_n: float = param("effects", NONNEG, "relief")
    # not parameters: where the values came from
    uncertainty: dict = dataclasses.field(default_factory=dict, compare=False)
    source: str = dataclasses.field(default="<code>", compare=False)


# everything below comes from the table
_ROWS = tuple(f for f in dataclasses.fields(HeliParams) if "section" in f.metadata)
FIELDS = tuple(f.name for f in _ROWS)
KEY_SECTION = {f.name: f.metadata["section"] for f in _ROWS}
SCHEMA: dict[str, tuple[str, ...]] = {}
for _f in _ROWS:
    SCHEMA.setdefault(_f.metadata["section"], ())
    SCHEMA[_f.metadata["section"]] += (_f.name,)
RULES = {f.name: f.metadata["rule"] for f in _ROWS}
DEFAULTS = {f.name: f.default for f in _ROWS if f.default is not _MISSING}
POSITIVE = {k for k, r in RULES.items() if r.positive}
NON_NEGATIVE = {k for k, r in RULES.items() if r.nonneg}


def _check_value(source: str, key: str, value, shown: str | None = None) -> float:
    """Check one value; `key` picks the rule, `shown` (default key) is the name printed."""
    name = shown or key
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ParamsError(f"{source}: key '{name}' must be a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise ParamsError(f"{source}: key '{name}' has non-finite value {value!r}")
    RULES[key].check(source, key, name, value, v)
    return v


for _k, _v in DEFAULTS.items():      # a default obeys its own rule (a mistake in the table fails at import)
    _check_value("the parameter table", _k, _v)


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
    missing = [f"{KEY_SECTION[k]}.{k}" for k in FIELDS if k not in values and k not in DEFAULTS]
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
# vector entries computed from the table's values (derived properties of HeliParams: the same expressions
# as the docs' formulas), after the table's own "vec" entries
VECTOR_DERIVED = (
    ("omega_nom", "omega_rad_s"), ("p1_coef", "p1_coef"), ("p2", "p2_per_m"), ("p3_coef", "p3_coef"),
    ("thrust_coef", "thrust_coef"), ("disc_area", "disc_area_m2"), ("l8_l9", "l8_l9"),
    ("swash_phase", "swash_phase_rad"), ("k_m", "k_m_n_m_per_rad"), ("m_dpsi", "m_delta_psi_n_m_per_rad"),
)
_VECTOR_SOURCE = tuple((f.metadata["vec"], f.name) for f in _ROWS if f.metadata["vec"]) + VECTOR_DERIVED
PV_FIELDS = tuple(name for name, _ in _VECTOR_SOURCE)
PV = {name: i for i, name in enumerate(PV_FIELDS)}
N_PV = len(PV_FIELDS)


def to_vector(p: HeliParams) -> np.ndarray:
    """Pack HeliParams into the float64 vector of the compiled model (SI, per radian)."""
    return np.array([getattr(p, attr) for _, attr in _VECTOR_SOURCE], dtype=float)
