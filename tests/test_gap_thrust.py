"""The linkage-compliance candidate against the generator's thrust-proportional pitch relief (tuning-half seed).

The generator takes k T off the collective command itself, so everything downstream of the command sees the
relieved pitch, the rotor torque of eq. 23 (K_m times the collective) included. The candidate relieves the
blade pitch in eq. 19; its torque must follow the relieved pitch too, or the relief that explains the thrust
leaves the yaw trim wrong (docs/gap.md, section 3).
"""
import numpy as np

from heli_sitl.gap.candidates import LinkageCompliance, build_case
from heli_sitl.gap.data import GapData
from heli_sitl.gap.diagnose import Diagnoser
from heli_sitl.logs.flightlog import read_flight_log
from heli_sitl.model import SimOptions
from heli_sitl.params import load_params
from heli_sitl.sim import hover_trim
from heli_sitl.testing.generator import generate


def test_compliance_at_the_generators_relief_explains_its_free_flight_log(tmp_path):
    p = load_params()
    g = generate(["linkage_compliance"], stand="free", seed=200, duration_s=40.0)   # bench_gap's tuning seed 0
    data = GapData.from_log(read_flight_log(g.write(tmp_path / "lc.csv")))
    d = Diagnoser(data, p)
    eng = d.engine
    # the generator's relief in the candidate's units: k = relief x (nominal hover collective) / weight
    d0 = hover_trim(p, SimOptions(flybar="averaged", stand="free"), z=-1.5).delta[0]
    k = g.truth["linkage_compliance"]["relief_at_hover"] * d0 / (p.m_kg * p.g_m_s2)
    lc = LinkageCompliance()
    theta = np.array([1.0, 1.0, 1e3 * k])
    case = build_case([(lc, theta)], eng.ctx)
    held = build_case([(lc, theta)], eng.ctx)
    held.scales.pop("k_m_n_m_per_deg", None)                # the torque left at the commanded collective
    r = eng.residuals([case, held], d.test)
    j_follow, j_held = (float(x @ x) for x in r)
    floor = eng.noise_ms * eng.n_finite(d.test)
    # the torque scale is the blade pitch share at the log's hover command: 1 - k m g / d_h, about 0.82 here
    d_h = float(np.median(data.delta[:, 0]))
    assert abs(case.scales.get("k_m_n_m_per_deg", 1.0) - (1.0 - k * p.m_kg * p.g_m_s2 / d_h)) < 1e-9
    # held at the commanded collective the right relief leaves ~10x the floor (psi and r); following it, the
    # rest is the forms' difference away from hover thrust: under 3x (an effect-free log reads ~1.4x)
    assert j_follow < 3.0 * floor, (j_follow / floor, j_held / floor)
    assert j_follow < 0.4 * j_held, (j_follow / floor, j_held / floor)


def test_compliance_fit_finds_the_generators_relief_on_the_heave_rig(tmp_path):
    """The hover thrust pins a narrow valley in static gain and relief; the fit must reach it at the linkage's
    own stiffness (the generator does not change it), not stop at a softer one the held-out segments do not
    share (before: stiffness 0.46, relief 0.50 mrad/N against the truth's 1 and 0.379)."""
    p = load_params()
    g = generate(["linkage_compliance"], stand="heave", seed=100, duration_s=30.0)   # bench_gap's tuning seed 0
    d = Diagnoser(GapData.from_log(read_flight_log(g.write(tmp_path / "lc.csv"))), p)
    d0 = hover_trim(p, SimOptions(flybar="averaged", stand="heave"), z=-0.6).delta[0]
    k = 1e3 * g.truth["linkage_compliance"]["relief_at_hover"] * d0 / (p.m_kg * p.g_m_s2)   # mrad/N
    lc = LinkageCompliance()
    parts, _ = d.fit_candidate([], lc, d.train_a)                  # the screening, then the refit from it
    parts, res = d.fit_candidate([], lc, d.train, warm=parts)
    gain, stiff, relief = parts[-1][1]
    assert abs(relief - k) < 0.15 * k, (relief, k)
    assert 0.7 < stiff < 1.3, stiff
    # and it explains the held-out segments as well as the candidate at the true values does
    assert d.cost(parts, d.test) <= d.cost([(lc, np.array([1.0, 1.0, k]))], d.test)
