"""Simulated sensors (heli_sitl/sensors.py): IMU, magnetometer, ISA barometer, GPS, Polhemus, noise, latency."""
from __future__ import annotations

import math

import numpy as np
import pytest

from heli_sitl.frames import WGS84_A, WGS84_E2, dcm_from_euler, geodetic_to_ned
from heli_sitl.sensors import (ACCEL_RANGE_M_S2, DEFAULT_HOME, G0_M_S2, JMAVSIM_MAG_NED_GAUSS, PROFILES,
                               DelayLine, NoiseProfile, SensorSuite, dipole_field_ned_gauss, isa_altitude_m,
                               isa_pressure_hpa, isa_temperature_c)
from heli_sitl.state import N_OUT, N_STATE, O, S, zero_state

G = 9.80665


def state(**kw) -> np.ndarray:
    x = zero_state(124.6)
    for k, v in kw.items():
        x[S[k]] = v
    return x


def out(sf=(0.0, 0.0, -G)) -> np.ndarray:
    y = np.zeros(N_OUT)
    y[O["sf_x"]], y[O["sf_y"]], y[O["sf_z"]] = sf
    return y


def rot_zyx(phi, theta, psi) -> np.ndarray:
    """Independent R_IB = Rz Ry Rx built from elementary rotations (cross-check of frames.dcm_from_euler)."""
    c, s = math.cos, math.sin
    rx = np.array([[1, 0, 0], [0, c(phi), -s(phi)], [0, s(phi), c(phi)]])
    ry = np.array([[c(theta), 0, s(theta)], [0, 1, 0], [-s(theta), 0, c(theta)]])
    rz = np.array([[c(psi), -s(psi), 0], [s(psi), c(psi), 0], [0, 0, 1]])
    return rz @ ry @ rx


def test_at_rest_level_accel_is_minus_g_within_noise():
    s = SensorSuite("jmavsim", rng=np.random.default_rng(0))
    x, y = state(z=0.0), out()
    acc = np.array([s.imu(k * 0.004, x, y).accel_frd for k in range(2000)])
    sigma = PROFILES["jmavsim"].accel_std_m_s2
    np.testing.assert_allclose(acc.mean(axis=0), [0, 0, -G], atol=4 * sigma / math.sqrt(2000))
    np.testing.assert_allclose(acc.std(axis=0), sigma, rtol=0.1)
    gyro = np.array([s.imu(k * 0.004, x, y).gyro_frd for k in range(2000)])
    np.testing.assert_allclose(gyro.std(axis=0), PROFILES["jmavsim"].gyro_std_rad_s, rtol=0.1)
    ideal = SensorSuite("ideal", rng=np.random.default_rng(0)).imu(0.0, x, y)
    np.testing.assert_array_equal(ideal.accel_frd, [0, 0, -G])
    np.testing.assert_array_equal(ideal.gyro_frd, [0, 0, 0])


def test_step_output_object_is_accepted():
    class StepOutputLike:
        out = out((1.0, 2.0, -3.0))
    a = SensorSuite("ideal", rng=np.random.default_rng(0)).imu(0.0, state(), StepOutputLike()).accel_frd
    np.testing.assert_array_equal(a, [1.0, 2.0, -3.0])


@pytest.mark.parametrize("phi, theta, psi", [(0, 0, math.pi / 2), (0.3, -0.4, 2.5), (-1.0, 1.2, -0.7)])
def test_mag_is_earth_field_rotated_into_frd(phi, theta, psi):
    s = SensorSuite("ideal", rng=np.random.default_rng(1))
    m = s.imu(0.0, state(phi=phi, theta=theta, psi=psi), out()).mag_frd_gauss
    np.testing.assert_allclose(m, rot_zyx(phi, theta, psi).T @ np.array(JMAVSIM_MAG_NED_GAUSS), atol=1e-15)
    np.testing.assert_allclose(m, dcm_from_euler(phi, theta, psi).T @ np.array(JMAVSIM_MAG_NED_GAUSS), atol=1e-15)
    if (phi, theta, psi) == (0, 0, math.pi / 2):   # facing east: forward sees east, right sees south
        n, e, d = JMAVSIM_MAG_NED_GAUSS
        np.testing.assert_allclose(m, [e, -n, d], atol=1e-15)


def test_mag_field_elsewhere_is_the_dipole_and_close_to_jmavsim_at_zurich():
    b = dipole_field_ned_gauss(*DEFAULT_HOME[:2])
    j = np.array(JMAVSIM_MAG_NED_GAUSS)
    assert np.linalg.norm(b) == pytest.approx(np.linalg.norm(j), rel=0.05)
    incl = lambda v: math.degrees(math.atan2(v[2], math.hypot(v[0], v[1])))   # noqa: E731
    assert abs(incl(b) - incl(j)) < 3.0
    # at the dipole's north geomagnetic pole region the field points down; on the equator it is horizontal
    assert dipole_field_ned_gauss(80.7, -72.7)[2] > 0.55
    eq = dipole_field_ned_gauss(0.0, 0.0)
    assert abs(eq[2]) < 0.5 * abs(eq[0]) + 0.15
    s = SensorSuite("ideal", rng=np.random.default_rng(0), home=(-33.9, 151.2, 10.0))
    np.testing.assert_allclose(s.mag_ned_gauss, dipole_field_ned_gauss(-33.9, 151.2))
    assert s.mag_ned_gauss[2] < 0          # southern hemisphere: field points up


def test_isa_barometer():
    assert float(isa_pressure_hpa(0.0)) == pytest.approx(1013.25, abs=1e-9)
    assert float(isa_pressure_hpa(1000.0)) == pytest.approx(898.75, abs=0.005)
    assert float(isa_temperature_c(1000.0)) == pytest.approx(8.5, abs=1e-12)
    for h in (-300.0, 0.0, 488.0, 1000.0, 5000.0):
        assert float(isa_altitude_m(isa_pressure_hpa(h))) == pytest.approx(h, abs=1e-8)
    s = SensorSuite("ideal", rng=np.random.default_rng(0), home=(47.0, 8.0, 0.0))
    b = s.imu(0.0, state(z=-1000.0), out())
    assert b.abs_pressure_hpa == pytest.approx(898.75, abs=0.005)
    assert b.pressure_alt_m == pytest.approx(1000.0, abs=1e-9)
    assert b.temperature_c == pytest.approx(8.5, abs=1e-9)
    assert b.diff_pressure_hpa == 0.0
    # 10 m/s forward at sea level: q = 0.5 * 1.225 * 100 Pa = 0.6125 hPa
    q = s.imu(0.0, state(vx=10.0), out()).diff_pressure_hpa
    assert q == pytest.approx(0.6125, abs=1e-4)
    noisy = SensorSuite("jmavsim", rng=np.random.default_rng(3), home=(47.0, 8.0, 0.0))
    alts = np.array([noisy.imu(0.0, state(), out()).pressure_alt_m for _ in range(2000)])
    assert alts.std() == pytest.approx(0.1, rel=0.1)


def test_gps_round_trip_under_1mm_over_1km():
    s = SensorSuite("ideal", rng=np.random.default_rng(0), home=DEFAULT_HOME)
    for n, e, d in [(1000.0, 0.0, 0.0), (0.0, -1000.0, 0.0), (700.0, 700.0, -50.0), (-600.0, 800.0, 20.0)]:
        g = s.gps(0.0, state(x=n, y=e, z=d, vx=1.0, vy=-2.0, vz=0.5))
        back = geodetic_to_ned(g.lat_deg, g.lon_deg, g.alt_m, *DEFAULT_HOME)
        assert np.max(np.abs(back - [n, e, d])) < 1e-3
        np.testing.assert_array_equal(g.v_ned, [1.0, -2.0, 0.5])
        assert (g.fix_type, g.satellites) == (3, 10)
    # cross-check: 1 km north is 1000 / (M + h0) rad of latitude (M the meridian radius of curvature, h0 home alt)
    lat0 = math.radians(DEFAULT_HOME[0])
    m = WGS84_A * (1 - WGS84_E2) / (1 - WGS84_E2 * math.sin(lat0) ** 2) ** 1.5
    g = s.gps(0.0, state(x=1000.0))
    assert math.radians(g.lat_deg - DEFAULT_HOME[0]) * (m + DEFAULT_HOME[2]) == pytest.approx(1000.0, abs=0.01)
    assert g.alt_m == pytest.approx(DEFAULT_HOME[2] + 1000.0 ** 2 / (2 * 6.37e6), abs=0.01)  # earth drops away


def test_gps_error_is_gauss_markov():
    s = SensorSuite("jmavsim", rng=np.random.default_rng(7), home=DEFAULT_HOME)
    p = PROFILES["jmavsim"]
    dt = 0.1
    errs = []
    for k in range(6000):
        g = s.gps(k * dt, state())
        errs.append(geodetic_to_ned(g.lat_deg, g.lon_deg, g.alt_m, *DEFAULT_HOME))
    e = np.array(errs)
    a = math.exp(-dt / p.gps_pos_tau_s)
    # one-step regression coefficient and innovation std of an AR(1) with stationary std sigma
    for axis, sig in ((0, p.gps_pos_std_h_m), (2, p.gps_pos_std_v_m)):
        x0, x1 = e[:-1, axis], e[1:, axis]
        innov = x1 - a * x0
        assert innov.std() == pytest.approx(sig * math.sqrt(1 - a * a), rel=0.05)
        assert float(np.dot(x0, x1) / np.dot(x0, x0)) == pytest.approx(a, abs=0.01)


def test_polhemus_profile_matches_the_paper():
    s = SensorSuite("polhemus", rng=np.random.default_rng(11))
    x = state(x=1.0, y=2.0, z=-0.5, phi=0.1, theta=-0.2, psi=0.3)
    samples = [s.polhemus(k * 0.02, x) for k in range(4000)]
    pos = np.array([p for p, _ in samples])
    eul = np.array([e for _, e in samples])
    np.testing.assert_allclose(pos.std(axis=0), 0.5 * 0.0254, rtol=0.06)     # 0.5 in rms
    np.testing.assert_allclose(np.degrees(eul.std(axis=0)), 2.0, rtol=0.06)  # 2 deg rms
    np.testing.assert_allclose(pos.mean(axis=0), [1.0, 2.0, -0.5], atol=0.002)
    ideal = SensorSuite("jmavsim", rng=np.random.default_rng(11)).polhemus(0.0, x)
    np.testing.assert_array_equal(ideal[0], [1.0, 2.0, -0.5])                # jMAVSim has no tracker noise


def test_same_seed_same_samples_and_different_seed_differs():
    def run(seed):
        s = SensorSuite("jmavsim", rng=np.random.default_rng(seed))
        vals = []
        for k in range(50):
            x = state(x=0.1 * k, phi=0.01 * k)
            i = s.imu(k * 0.004, x, out())
            vals.append(np.concatenate([i.accel_frd, i.gyro_frd, i.mag_frd_gauss, [i.abs_pressure_hpa]]))
            if k % 25 == 0:
                g = s.gps(k * 0.004, x)
                vals.append(np.array([g.lat_deg, g.lon_deg, g.alt_m, *g.v_ned]))
            vals.append(np.concatenate(s.polhemus(k * 0.004, x)))
        return np.concatenate(vals)
    a, b, c = run(5), run(5), run(6)
    np.testing.assert_array_equal(a, b)
    assert np.max(np.abs(a - c)) > 1e-4


def test_latency_shifts_by_exactly_the_configured_samples():
    n_imu, n_gps = 5, 2            # 20 ms at 250 Hz; 200 ms at 10 Hz
    s0 = SensorSuite("jmavsim", rng=np.random.default_rng(9))
    s1 = SensorSuite("jmavsim", rng=np.random.default_rng(9), latency_s=0.02, gps_latency_s=0.2)
    assert s1.delay_samples == {"imu": n_imu, "gps": n_gps, "polhemus": 1}
    imu0, imu1, gps0, gps1 = [], [], [], []
    for k in range(30):
        x = state(x=float(k), theta=0.01 * k)
        imu0.append(s0.imu(k * 0.004, x, out()).gyro_frd)
        imu1.append(s1.imu(k * 0.004, x, out()).gyro_frd)
        gps0.append(s0.gps(k * 0.1, x).lat_deg)
        gps1.append(s1.gps(k * 0.1, x).lat_deg)
        s0.polhemus(k * 0.02, x)
        s1.polhemus(k * 0.02, x)
    imu0, imu1 = np.array(imu0), np.array(imu1)
    np.testing.assert_array_equal(imu1[n_imu:], imu0[:-n_imu])
    np.testing.assert_array_equal(imu1[:n_imu], np.repeat(imu0[:1], n_imu, axis=0))
    assert gps1[n_gps:] == gps0[:-n_gps]
    d = DelayLine(3)
    assert [d.push(v) for v in range(7)] == [0, 0, 0, 0, 1, 2, 3]
    assert [DelayLine(0).push(v) for v in range(3)] == [0, 1, 2]


def test_bias_is_drawn_once_and_saturation_clips():
    prof = NoiseProfile("biased", gyro_bias_std_rad_s=0.02, accel_bias_std_m_s2=0.1)
    s = SensorSuite(prof, rng=np.random.default_rng(4))
    assert np.all(np.abs(s.gyro_bias_frd) > 0)
    for k in range(3):
        i = s.imu(k * 0.004, state(p=0.5), out())
        np.testing.assert_allclose(i.gyro_frd, [0.5, 0, 0] + s.gyro_bias_frd, atol=1e-15)
        np.testing.assert_allclose(i.accel_frd, [0, 0, -G] + s.accel_bias_frd, atol=1e-15)
    s2 = SensorSuite(prof, rng=np.random.default_rng(4))
    np.testing.assert_array_equal(s2.gyro_bias_frd, s.gyro_bias_frd)
    big = SensorSuite("ideal", rng=np.random.default_rng(0)).imu(0.0, state(r=100.0), out((0, 0, -30 * G)))
    assert big.accel_frd[2] == -ACCEL_RANGE_M_S2 == -16 * G0_M_S2
    assert big.gyro_frd[2] == pytest.approx(math.radians(2000.0))


def test_bad_arguments_are_clear_errors():
    with pytest.raises(ValueError, match="unknown profile 'px4'"):
        SensorSuite("px4", rng=np.random.default_rng(0))
    with pytest.raises(ValueError, match="seeded numpy Generator"):
        SensorSuite("ideal")
    with pytest.raises(ValueError, match="latency_s"):
        SensorSuite("ideal", rng=np.random.default_rng(0), latency_s=-0.1)
    with pytest.raises(ValueError, match="imu_rate_hz"):
        SensorSuite("ideal", rng=np.random.default_rng(0), imu_rate_hz=0.0)


def test_compiled_imu_kernel_is_the_interpreted_one_bit_for_bit():
    """SensorSuite.imu runs the compiled _imu_kernel; numba must give CPython's numbers exactly (no FMA
    contraction or reassociation): the same code interpreted (py_func), on random states, saturation included."""
    from heli_sitl.sensors import N_IMU_OUT, _imu_kernel
    rng = np.random.default_rng(7)
    suite = SensorSuite("jmavsim", rng=np.random.default_rng(1))
    cfg = suite._imu_cfg
    a, b = np.empty(N_IMU_OUT), np.empty(N_IMU_OUT)
    for _ in range(3000):
        x = rng.normal(size=N_STATE) * rng.choice([0.1, 3.0, 300.0])
        y = rng.normal(size=N_OUT) * rng.choice([1.0, 30.0, 500.0])     # 500 m/s^2: beyond the 16 g clip
        w = rng.standard_normal(10)
        _imu_kernel(x, y, w, cfg, a)
        _imu_kernel.py_func(x, y, w, cfg, b)
        assert np.array_equal(a, b, equal_nan=True)
