"""Physics components against hand-computed values (road load, Eq. 1, maps, battery Eq. 21, MVM, thermal)."""

import math

import numpy as np
import pytest

from phevcal.physics import battery, engine_mvm, fuel, powertrain, thermal
from phevcal.physics.interp import UniformGrid1D, UniformGrid2D, bilinear_nonuniform
from phevcal.physics.quasi_static import evaluate_candidates
from phevcal.physics.road_load import road_load_power_kw, wheel_demand
from phevcal.vehicles import load_vehicle

RPM = 30 / math.pi


@pytest.fixture(scope="module")
def veh():
    return load_vehicle()


def test_interp_uniform_matches_nonuniform():
    xs, ys = np.array([0.0, 1.0, 3.0]), np.array([0.0, 2.0, 4.0])
    z = np.array([[0, 1, 5], [2, 2, 2], [7, 1, 0]], float)
    g = UniformGrid2D.resample(xs, ys, z, 0.5, 0.5)
    x, y = np.array([0.3, 2.2, -1, 9]), np.array([1.7, 3.9, 0.5, 9])
    np.testing.assert_allclose(g(x, y), bilinear_nonuniform(xs, ys, z, x, y), atol=1e-12)
    assert g(0.5, 1.0) == pytest.approx(0.5 * (0.5 * 0 + 0.5 * 1) + 0.5 * (0.5 * 2 + 0.5 * 2))
    h = UniformGrid1D.resample([0, 2, 4], [0, 4, 0], 1.0)
    np.testing.assert_allclose(h([-1, 1, 3, 5]), [0, 2, 2, 0])


def test_road_load_hand(veh):
    # 20 m/s, 0.5 m/s^2: m k a + m g crr + 0.5 rho cd A v^2
    f = 1830 * 1.03 * 0.5 + 1830 * 9.81 * 0.013 + 0.5 * 1.2 * 0.325 * 2.3 * 400
    d = wheel_demand(veh, 20.0, 0.5)
    assert d["force_n"] == pytest.approx(f)
    assert d["power_kw"] == pytest.approx(f * 20 / 1000)
    assert d["torque_nm"] == pytest.approx(f * 0.34)
    assert d["wheel_speed_radps"] == pytest.approx(20 / 0.34)
    # standing still: no rolling resistance, no power
    d0 = wheel_demand(veh, 0.0, 0.0)
    assert d0["force_n"] == 0 and d0["power_kw"] == 0
    # grade adds m g sin
    dg = wheel_demand(veh, 20.0, 0.0, grade_rad=0.05)
    assert dg["force_n"] - wheel_demand(veh, 20.0, 0.0)["force_n"] == pytest.approx(
        1830 * 9.81 * (0.013 * (math.cos(0.05) - 1) + math.sin(0.05)))
    assert road_load_power_kw(1830, 0.013, 0.325, 2.3, 20.0, 0.5, inertia_mass_factor=1.03) == pytest.approx(f * 20 / 1000)


def test_eq1_kinematics_and_power_balance(veh):
    d = veh.driveline
    ww, tw = 25.0, 400.0
    rho = d.r_pg
    ge = d.r_f * d.r_p * rho / (1 + rho)
    r = powertrain.resolve(veh, ww, tw, 30.0, np.arange(4))
    t_sh = tw / d.gear_efficiency_frac
    # EV: r_f r_e T_mot = T_dem, engine and MG1 still
    assert r["mot_torque_nm"][0] == pytest.approx(t_sh / (d.r_f * d.r_e))
    assert r["eng_speed_rpm"][0] == 0 and r["gen_speed_rpm"][0] == 0 and r["fuel_rate_gps"][0] == 0
    # series: w_ICE = w_gen, T_gen = -T_ICE, motor alone on the wheels
    assert r["gen_speed_rpm"][1] == pytest.approx(r["eng_speed_rpm"][1])
    assert r["gen_torque_nm"][1] == pytest.approx(-r["eng_torque_nm"][1])
    assert r["mot_torque_nm"][1] == pytest.approx(t_sh / (d.r_f * d.r_e))
    assert r["eng_power_kw"][1] == pytest.approx(30.0, rel=1e-6)
    # parallel: (1 + r_pg) r_e w_ICE = r_p r_pg w_mot, G_e T_ICE + r_f r_e T_mot = T_dem
    w_e, w_m = r["eng_speed_rpm"][2] / RPM, r["mot_speed_rpm"][2] / RPM
    assert (1 + rho) * d.r_e * w_e == pytest.approx(d.r_p * rho * w_m)
    assert ge * r["eng_torque_nm"][2] + d.r_f * d.r_e * r["mot_torque_nm"][2] == pytest.approx(t_sh)
    # power-split: (1 + r_pg) w_ICE = (r_p r_pg / r_e) w_mot + w_gen ; engine power = ring + MG1 mechanical
    w_e, w_m, w_g = (r[k][3] / RPM for k in ("eng_speed_rpm", "mot_speed_rpm", "gen_speed_rpm"))
    assert (1 + rho) * w_e == pytest.approx(d.r_p * rho / d.r_e * w_m + w_g)
    t_e, t_g = r["eng_torque_nm"][3], r["gen_torque_nm"][3]
    p_ring = ge * t_e * ww
    assert t_e * w_e == pytest.approx(p_ring - t_g * w_g, rel=1e-9)
    assert ge * t_e + d.r_f * d.r_e * r["mot_torque_nm"][3] == pytest.approx(t_sh)
    # drum states
    assert [powertrain.DRUM_STATES[m] for m in range(4)] == [(0, 0), (0, 1), (1, 1), (1, 0)]


def test_limits_and_unmet(veh):
    # 3 m/s, 2000 N*m at the wheel: beyond MG2 in EV -> unmet, not feasible
    r = powertrain.resolve(veh, 3 / 0.34, 2000.0, 0.0, 0)
    assert not r["feasible"] and r["unmet_power_kw"] > 0
    # parallel at 2 m/s: engine below its map floor -> not feasible
    r = powertrain.resolve(veh, 2 / 0.34, 100.0, 20.0, 2)
    assert not r["eng_ok"]
    # strong braking: MG2 limited, the rest is friction brake
    r = powertrain.resolve(veh, 20 / 0.34, -3000.0, 0.0, 0)
    assert r["mot_torque_nm"] >= -150 - 1e-9 and r["brake_power_kw"] > 0 and r["unmet_power_kw"] == 0


def test_engine_map_ool(veh):
    em = veh.engine_map
    assert em.fuel_rate_gps(0, 100) == 0 and em.fuel_rate_gps(2000, -10) == 0
    for p in (10.0, 30.0, 60.0):
        s, t = em.ool(p)
        assert t * s / RPM / 1000 == pytest.approx(p, rel=1e-6)
        f_ool = em.fuel_rate_gps(s, t)
        ss = np.arange(em.min_speed_rpm, em.max_speed_rpm, 50.0)
        tt = p * 1000 / (ss / RPM)
        ok = tt <= em.max_torque_nm(ss)
        f_all = em.fuel_rate_gps(ss[ok], tt[ok])
        assert f_ool <= f_all.min() * 1.02  # OOL is (close to) the cheapest speed for that power
        assert em.ool_fuel_rate_gps(p) == pytest.approx(f_ool, rel=0.02)
    assert em.ool(0)[0] == em.idle_speed_rpm
    s = em.ool(np.linspace(0, 120, 50))[0]
    assert np.all(np.diff(s) >= 0)


def test_machines_both_quadrants(veh):
    for m in (veh.mot_map, veh.gen_map):
        mech = 40 * 3000 / RPM / 1000
        pm = m.elec_power_kw(3000, 40)
        pg = m.elec_power_kw(3000, -40)
        assert pm > mech and -mech < pg < 0
        assert 0.6 < m.efficiency(3000, 40) < 1 and 0.6 < m.efficiency(3000, -40) < 1


def test_battery_eq21_hand(veh):
    b = veh.battery
    u, r = 345.0, float(battery.r_ohm(b, 0.5, 30.0))
    i = (u - math.sqrt(u * u - 4 * r * 30e3)) / (2 * r)
    assert battery.ocv_v(b, 0.5) == pytest.approx(345.0)
    assert battery.current_a(b, 30.0, 0.5) == pytest.approx(i)
    assert battery.soc_dot_per_s(b, 30.0, 0.5) == pytest.approx(-i / (3600 * 85))
    # charging uses the charge resistance and gives a negative current
    assert battery.current_a(b, -30.0, 0.5) < 0
    assert float(battery.r_ohm(b, 0.5, -30.0)) < float(battery.r_ohm(b, 0.5, 30.0))
    assert battery.terminal_voltage_v(b, i, 0.5) == pytest.approx(345 - i * r)
    assert not battery.power_feasible(b, 1000.0, 0.5)


def test_mvm_throttle_roundtrip_and_equations(veh):
    mvm = veh.engine.mvm
    for th in (10.0, 25.0, 60.0):
        m = engine_mvm.throttle_flow_gps(mvm, th, 60.0, 20.0)
        assert engine_mvm.throttle_angle_deg(mvm, m, 60.0, 20.0) == pytest.approx(th, rel=1e-6)
    # Eq. 3 by hand at 30 deg, p_int 50 kPa, 25 degC
    a = math.pi / 4 * 0.05 ** 2 * (1 - math.cos(math.radians(30 - mvm.throttle_closed_deg)))
    psi = math.sqrt(2 * 1.4 / 0.4 * (1 - (50 / 101.325) ** (0.4 / 1.4)))
    m = 0.85 * math.sqrt(1.4) / math.sqrt(287 * 298.15) * a * 50e3 * psi * 1000
    assert engine_mvm.throttle_flow_gps(mvm, 30.0, 50.0, 25.0) == pytest.approx(m)
    # Eq. 7 and its inverse
    p = engine_mvm.manifold_press_kpa(mvm, 20.0, 200.0)
    assert p == pytest.approx((800 * 20 + 8 * 200) / 200)
    assert engine_mvm.cylinder_charge_gps(mvm, p, 200.0) == pytest.approx(20.0)
    assert engine_mvm.exhaust_press_kpa(mvm, 80.0) == pytest.approx(80 * 1.15)
    w = 3500 / RPM
    assert engine_mvm.volumetric_efficiency(mvm, w, 100) == pytest.approx(0.55 + 1.1e-3 * w - 2.74e-9 * w ** 3 + 0.06)
    # Eq. 2 cold term: 1+mu at T_c0, 1 once warm
    assert engine_mvm.cold_factor(mvm, 20.0) == pytest.approx(1.25)
    assert engine_mvm.cold_factor(mvm, 95.0) == 1.0
    assert engine_mvm.cold_factor(mvm, 55.0) == pytest.approx(1 + 0.25 * 0.5 ** 1.5)
    assert engine_mvm.fuel_dynamic_gps(mvm, 14.7, 1.0, 90.0) == pytest.approx(1.0)


def test_mvm_step_steady_and_transient(veh):
    mvm = veh.engine.mvm
    kw = dict(speed_rpm=np.array([2000.0]), torque_nm=np.array([80.0]), max_torque_nm=np.array([240.0]),
              fuel_q_gps=np.array([1.2]), eng_on=np.array([True]), coolant_temp_c=np.array([90.0]),
              ambient_temp_c=np.array([25.0]), intake_temp_c=np.array([33.0]), dt_s=1.0)
    p_ss = engine_mvm.mvm_step(mvm, p_int_prev_kpa=np.array([60.0]), **kw)["intake_press_kpa"]
    s = engine_mvm.mvm_step(mvm, p_int_prev_kpa=p_ss, **kw)
    # steady and warm: throttle air = fresh air the map needs, ṁ^d = ṁ^q, lambda = 1
    # (the manifold approaches its steady pressure as exp(-dt/tau), tau ~ 0.1 s: steady to ~1e-4)
    assert s["throttle_air_gps"][0] == pytest.approx(1.2 * 14.7, rel=1e-4)
    assert s["fuel_rate_d_gps"][0] == pytest.approx(1.2, rel=1e-4)
    assert s["lambda_ratio"][0] == pytest.approx(1.0, rel=1e-4)
    # tip-in from a low manifold pressure: the manifold fills, throttle air and ṁ^d exceed steady
    t = engine_mvm.mvm_step(mvm, p_int_prev_kpa=p_ss - 30, **kw)
    assert t["throttle_air_gps"][0] > s["throttle_air_gps"][0] and t["fuel_rate_d_gps"][0] > 1.2
    # cold engine: enrichment, rich lambda
    kc = {**kw, "coolant_temp_c": np.array([20.0])}  # (no EGR on a cold engine: its own steady pressure)
    c = engine_mvm.mvm_step(mvm, p_int_prev_kpa=engine_mvm.mvm_step(mvm, p_int_prev_kpa=p_ss, **kc)["intake_press_kpa"], **kc)
    assert c["fuel_rate_d_gps"][0] == pytest.approx(1.2 * 1.25, rel=1e-4) and c["lambda_ratio"][0] < 0.85
    assert fuel.averaged(c["fuel_rate_d_gps"], 1.2)[0] == pytest.approx((1.5 + 1.2) / 2, rel=1e-4)
    assert fuel.averaged(2.0, 1.0) == 1.5


def test_thermal_hand(veh):
    th = veh.engine.thermal
    assert thermal.thermostat_opening(th, 80) == 0 and thermal.thermostat_opening(th, 93) == pytest.approx(0.5)
    assert thermal.radiator_heat_kw(th, 93, 25) == pytest.approx(1.0 * 0.5 * 68)
    assert thermal.cabin_heat_kw(th, 90, 25) == 0  # warm day: no heater demand
    assert thermal.cabin_heat_kw(th, 45, -7) == pytest.approx(min(0.15 * 28, 5.0) * 0.5)
    # Eq. 10 by hand: 2 g/s, 25 kW brake, coolant 60 degC, ambient 20 degC
    waste = 2 * 42.6 - 25
    cabin = 0.15 * (21 - 20) * 1.0  # heater demand at 20 degC ambient, valve fully open at 60 degC
    net = waste - 0.55 * waste - 0 - cabin - 0.02 * 40
    d = thermal.coolant_temp_dot_c_per_s(th, fuel_gps=2.0, lhv_kj_per_g=42.6, eng_power_kw=25.0, coolant_temp_c=60.0,
                                         ambient_temp_c=20.0)
    assert d == pytest.approx(net / (90 * 0.68))
    assert fuel.litres_per_100km(745.0, 10.0, 745.0) == pytest.approx(10.0)


def test_quasi_static_broadcast_and_choice(veh):
    v = np.array([0.0, 10.0, 25.0])[:, None]
    a = np.array([0.0, 0.3, 0.0])[:, None]
    p = np.linspace(-30, 60, 10)[None, :]
    r = evaluate_candidates(veh, v, a, p, 0.5)
    for k in ("fuel_rate_gps", "mode", "eng_speed_rpm", "eng_torque_nm", "eng_power_kw", "p_bat_kw", "feasible",
              "soc_dot_per_s"):
        assert r[k].shape == (3, 10), k
    # a large discharge request covers the demand: EV, no fuel
    assert np.all(r["mode"][:, -1] == 0) and np.all(r["fuel_rate_gps"][:, -1] == 0)
    # at speed, less battery power means more engine fuel
    f = r["fuel_rate_gps"][2]
    assert np.all(np.diff(f[r["feasible"][2]]) <= 1e-9)
    # soc_dot has the sign of -p_bat
    assert np.all(np.sign(r["soc_dot_per_s"]) == -np.sign(r["p_bat_kw"]))
    # charging 200 kW is beyond every limit
    assert not evaluate_candidates(veh, 20.0, 0.0, -200.0, 0.5)["feasible"]
    # restricting the modes
    r2 = evaluate_candidates(veh, 25.0, 0.0, 0.0, 0.5, modes=[1])
    assert r2["mode"] == 1


def test_quasi_static_kernel_equals_numpy(veh):
    from phevcal.physics import _kernel
    if not _kernel.HAVE_NUMBA:
        pytest.skip("numba not importable here")
    rng = np.random.default_rng(3)
    v = rng.uniform(0, 40, (120, 1))
    a = rng.normal(0, 1, (120, 1))
    soc = rng.uniform(0.15, 0.9, (120, 1))
    grid = np.linspace(-60, 90, 31)[None, :]
    fast = evaluate_candidates(veh, v, a, grid, soc)
    ref = evaluate_candidates(veh, v, a, grid, soc, backend="numpy")
    assert set(fast) == set(ref)
    for k in ref:
        np.testing.assert_allclose(np.asarray(fast[k], float), np.asarray(ref[k], float), rtol=1e-9, atol=1e-9,
                                   err_msg=k)
    assert ref["feasible"].any() and (~ref["feasible"]).any() and len(np.unique(ref["mode"])) == 4
