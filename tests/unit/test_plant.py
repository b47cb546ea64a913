"""PhysicsPlant: backends agree, batch = scalar, thermal/SOC physics, effects plumbing, mode requests, errors."""

import math

import numpy as np
import pytest

from phevcal.cycles import load_cycle
from phevcal.errors import PhevcalError
from phevcal.physics.effects import STATE_KEYS, EffectSet, load_effect
from phevcal.physics.plant import PhysicsPlant
from phevcal.physics.road_load import wheel_demand
from phevcal.schema import CHANNELS
from phevcal.vehicles import load_vehicle


@pytest.fixture(scope="module")
def veh():
    return load_vehicle()


def cs_controller(veh, v, a, soc, target=0.34):
    """A plain charge-sustaining rule for the tests: EV at low demand, engine with a SOC P-term otherwise."""
    dem = float(wheel_demand(veh, v, a)["power_kw"])
    if (dem > 15.0 or v > 20.0 or soc < target - 0.03) and v > 0.5:
        return float(np.clip(-400.0 * (target - soc), -25.0, 25.0)), None
    return max(dem, 0.0) / 0.85 + veh.aux_load_kw, 0


def drive(plant, veh, cyc, n=None, soc0=0.34):
    v, a = cyc.speed_mps, cyc.accel_mps2()
    n = v.size if n is None else n
    outs, soc = [], soc0
    for k in range(n):
        p, m = cs_controller(veh, v[k], a[k], soc)
        o = plant.step(v[k], a[k], p, m)
        soc = o["soc_frac"]
        outs.append(o)
    return outs


def _all_effects(s):
    on = float(s["eng_on"])
    return {"fuel_rate_gps": 0.05 * on, "coolant_heat_kw": -0.5, "elec_load_kw": 0.3,
            "eng_torque_loss_nm": 4.0 * on * (s["oil_temp_c"] < 80)}


@pytest.mark.parametrize("tc0,effects", [(25.0, None), (85.0, [_all_effects])])
def test_numba_and_numpy_backends_agree(veh, tc0, effects):
    from phevcal.physics import _kernel
    if not _kernel.HAVE_NUMBA:
        pytest.skip("numba not importable here")
    cyc = load_cycle("wltc")
    pa = PhysicsPlant(veh, backend="numpy", effects=effects)
    pb = PhysicsPlant(veh, backend="numba", effects=effects)
    assert pb.backend == "numba"
    for p in (pa, pb):
        p.reset(soc_frac=0.34, coolant_temp_c=tc0, ambient_temp_c=25.0, oil_temp_c=tc0 - 10)
    oa, ob = drive(pa, veh, cyc, 400), drive(pb, veh, cyc, 400)
    assert any(o["egr_valve_frac"] > 0 for o in oa) or tc0 < 60
    for k in oa[0]:
        x = np.array([o[k] for o in oa], float)
        y = np.array([o[k] for o in ob], float)
        np.testing.assert_allclose(x, y, rtol=1e-9, atol=1e-9, err_msg=k)


def test_batch_equals_scalar(veh):
    v = np.array([0.0, 12.0, 27.0])
    a = np.array([0.8, 0.3, -0.5])
    p = np.array([5.0, -10.0, 0.0])
    pb = PhysicsPlant(veh, batch=3)
    pb.reset(soc_frac=np.array([0.3, 0.34, 0.5]), coolant_temp_c=np.array([20.0, 60.0, 90.0]), ambient_temp_c=20.0)
    ob = [pb.step(v, a, p) for _ in range(3)]
    for i, (soc, tc) in enumerate(((0.3, 20.0), (0.34, 60.0), (0.5, 90.0))):
        ps = PhysicsPlant(veh)
        ps.reset(soc_frac=soc, coolant_temp_c=tc, ambient_temp_c=20.0)
        for s in range(3):
            o = ps.step(v[i], a[i], p[i])
            for k in ("fuel_rate_gps", "soc_frac", "coolant_temp_c", "mode", "eng_speed_rpm", "throttle_deg"):
                assert o[k] == pytest.approx(float(ob[s][k][i]), rel=1e-12, abs=1e-12), k


def test_outputs_cover_canonical_channels(veh):
    p = PhysicsPlant(veh)
    o = p.step(10.0, 0.5, 0.0)
    missing = [c for c in CHANNELS if c not in o]
    assert missing == []
    for k in ("fuel_rate_q_gps", "fuel_rate_d_gps", "fuel_rate_a_gps", "eng_power_kw", "mot_power_kw", "gen_power_kw",
              "bat_power_kw", "demand_power_kw", "unmet_power_kw", "mode", "eng_on", "limit_violation"):
        assert k in o
    assert o["fuel_rate_gps"] == pytest.approx((o["fuel_rate_q_gps"] + o["fuel_rate_d_gps"]) / 2)  # Eq. 11


def test_wltc_cold_start_cs_physics(veh):
    cyc = load_cycle("wltc")
    p = PhysicsPlant(veh)
    p.reset(soc_frac=0.34, coolant_temp_c=20.0, ambient_temp_c=20.0)
    outs = drive(p, veh, cyc)
    tc = np.array([o["coolant_temp_c"] for o in outs])
    to = np.array([o["oil_temp_c"] for o in outs])
    fuel_g = sum(o["fuel_rate_gps"] for o in outs)
    l100 = fuel_g / 745.0 / cyc.distance_km * 100
    soc_end = outs[-1]["soc_frac"]
    assert 4.0 < l100 < 9.0, l100
    assert abs(soc_end - 0.34) < 0.03
    # coolant warms from ambient to the thermostat's range and is held there
    assert tc[0] < 25 and 85 < tc[-600:].mean() < 95 and tc.max() < 100
    assert to[300] < tc[300]  # oil lags the coolant on warm-up
    # the engine ran in more than one mode; no demand unmet on WLTC
    modes = {o["mode"] for o in outs}
    pos_kws = sum(max(o["demand_power_kw"], 0.0) for o in outs)
    assert {0, 3} <= modes and sum(o["unmet_power_kw"] for o in outs) < 1e-3 * pos_kws
    # SOC integrates the current (Eq. 21)
    charge_ah = sum(o["bat_current_a"] for o in outs) / 3600
    assert soc_end == pytest.approx(0.34 - charge_ah / 85, abs=1e-9)
    # a warm start burns less than the cold start over the first 600 s (same controller)
    cold600 = sum(o["fuel_rate_gps"] for o in outs[:600])
    p.reset(soc_frac=0.34, coolant_temp_c=90.0, ambient_temp_c=20.0)
    warm600 = sum(o["fuel_rate_gps"] for o in drive(p, veh, cyc, 600))
    assert warm600 < cold600


def test_time_step_is_a_parameter(veh):
    from phevcal.cycles import Cycle
    u = load_cycle("udds")
    cyc = Cycle("udds_head", u.time_s[:500], u.speed_mps[:500])
    res = {}
    for dt in (1.0, 0.5):
        c = cyc.resample(dt)
        p = PhysicsPlant(veh, dt_s=dt)
        p.reset(soc_frac=0.34, coolant_temp_c=90.0, ambient_temp_c=25.0)
        outs = drive(p, veh, c)
        res[dt] = (sum(o["fuel_rate_gps"] for o in outs) * dt, outs[-1]["coolant_temp_c"])
        assert p.state.time_s[0] == pytest.approx(c.time_s[-1] + dt)
    assert res[0.5][0] == pytest.approx(res[1.0][0], rel=0.08)
    assert res[0.5][1] == pytest.approx(res[1.0][1], abs=3.0)


class Counter:
    def __init__(self):
        self.n, self.resets, self.seen = 0, 0, None

    def reset(self):
        self.resets += 1
        self.n = 0

    def __call__(self, s):
        self.n += 1
        self.seen = s
        return {"fuel_rate_gps": 0.1}


def test_effects_fuel_and_state(veh):
    c = Counter()
    p = PhysicsPlant(veh, effects=[c])
    assert c.resets == 1
    p.reset(soc_frac=0.34, coolant_temp_c=90.0, ambient_temp_c=25.0)
    assert c.resets == 2
    o1 = p.step(15.0, 0.5, -5.0, None)   # engine on
    o0 = p.step(5.0, 0.0, 10.0, 0)      # EV
    assert o1["eng_on"] and not o0["eng_on"]
    assert o1["fuel_rate_gps"] - o1["fuel_rate_a_gps"] == pytest.approx(0.1)
    assert o0["fuel_rate_gps"] == 0.0
    assert set(STATE_KEYS) <= set(c.seen) and isinstance(c.seen["coolant_temp_c"], float)
    assert c.seen["eng_on"] is False and c.seen["mode"] == 0 and c.n == 2
    assert o1["t_since_engine_start_s"] == 0.0 and o0["t_since_engine_stop_s"] == 0.0


def test_effects_elec_heat_torque(veh):
    base = PhysicsPlant(veh)
    elec = PhysicsPlant(veh, effects=[lambda s: {"elec_load_kw": 2.0}])
    heat = PhysicsPlant(veh, effects=[lambda s: {"coolant_heat_kw": -5.0}])
    fric = PhysicsPlant(veh, effects=[lambda s: {"eng_torque_loss_nm": 10.0}])
    outs = {}
    for name, p in (("base", base), ("elec", elec), ("heat", heat), ("fric", fric)):
        p.reset(soc_frac=0.34, coolant_temp_c=70.0, ambient_temp_c=25.0)
        outs[name] = p.step(15.0, 0.3, -5.0, None)
    b = outs["base"]
    assert outs["elec"]["bat_power_kw"] - b["bat_power_kw"] == pytest.approx(2.0)
    assert outs["elec"]["soc_frac"] < b["soc_frac"]
    dT = -5.0 / (90 * 0.68)
    assert outs["heat"]["coolant_temp_c"] - b["coolant_temp_c"] == pytest.approx(dT, rel=1e-9)
    em = veh.engine_map
    assert outs["fric"]["fuel_rate_q_gps"] == pytest.approx(float(em.fuel_rate_gps(b["eng_speed_rpm"], b["eng_torque_nm"] + 10)))
    assert outs["fric"]["fuel_rate_q_gps"] > b["fuel_rate_q_gps"]


def test_effect_errors(veh, tmp_path):
    def boom(s):
        raise ValueError("bad")
    p = PhysicsPlant(veh, effects=[boom])
    with pytest.raises(PhevcalError, match="effect raised ValueError"):
        p.step(10.0, 0.0, 0.0)
    p = PhysicsPlant(veh, effects=[lambda s: {"fuel_gps": 1.0}])
    with pytest.raises(PhevcalError, match="unknown key"):
        p.step(10.0, 0.0, 0.0)
    with pytest.raises(PhevcalError, match="not callable"):
        EffectSet([42])
    with pytest.raises(PhevcalError, match="cannot be imported"):  # the one loader (synth re-exports it)
        load_effect("no_such_pkg_xyz.mod:f")
    f = tmp_path / "eff.py"
    f.write_text("def acc(s):\n    return {'elec_load_kw': 0.5}\nclass Obj:\n    def __call__(self, s):\n        return {}\n")
    assert load_effect(f"{f}:acc")({}) == {"elec_load_kw": 0.5}
    assert callable(load_effect(f"{f}:Obj"))
    with pytest.raises(PhevcalError, match="has no"):
        load_effect(f"{f}:nope")


def test_mode_requests_and_limits(veh):
    p = PhysicsPlant(veh)
    o = p.step(25.0, 0.0, 0.0, "parallel")
    assert o["mode"] == 2 and not o["mode_req_denied"]
    assert o["eng_speed_rpm"] == pytest.approx(veh.eng_par_ratio * 25.0 / 0.34 * 30 / math.pi)
    o = p.step(2.0, 0.0, 0.0, 2)  # parallel below the engine's map floor
    assert o["mode_req_denied"] and o["mode"] != 2
    o = p.step(20.0, 6.0, 0.0, None)  # far beyond the powertrain
    assert o["unmet_power_kw"] > 10 and o["limit_violation"]
    assert o["clutch_s1"] in (0.0, 1.0)
    with pytest.raises(PhevcalError, match="unknown mode"):
        p.step(10.0, 0.0, 0.0, "turbo")


def test_effects_see_restored_state(veh):
    seen = []
    p = PhysicsPlant(veh, effects=[lambda s: seen.append(s["bat_current_a"]) or {}])
    p.reset(soc_frac=0.4)
    p.step(12.0, 0.4, 10.0)
    snap = p.state.copy()
    p.step(14.0, 0.2, -8.0)
    p.state = snap
    p.step(14.0, 0.2, -8.0)
    assert seen[0] == 0.0 and seen[1] == seen[2] != 0.0
    p.reset(soc_frac=0.4)
    p.step(12.0, 0.4, 10.0)
    assert seen[3] == 0.0


def test_bad_inputs_and_state_restore(veh):
    with pytest.raises(PhevcalError):
        PhysicsPlant(veh, dt_s=0)
    pb = PhysicsPlant(veh, batch=4)
    with pytest.raises(PhevcalError, match="batch of 4"):
        pb.step(np.zeros(3), np.zeros(3), np.zeros(3))
    p = PhysicsPlant(veh)
    with pytest.raises(PhevcalError, match="non-finite"):
        p.step(float("nan"), 0.0, 0.0)
    p.reset(soc_frac=0.4, coolant_temp_c=30.0, ambient_temp_c=10.0)
    p.step(12.0, 0.4, -8.0)
    snap = p.state.copy()
    a = p.step(14.0, 0.2, -8.0)
    p.state = snap
    b = p.step(14.0, 0.2, -8.0)
    assert a == b
    # a plant pickles (e.g. for subprocess environments) and carries on identically
    import pickle
    q = pickle.loads(pickle.dumps(p))
    assert q.step(9.0, -0.3, 2.0) == p.step(9.0, -0.3, 2.0)


@pytest.mark.parametrize("name,n", [("wltc", 600), ("us06", 150)])
def test_power_balance_every_step(veh, name, n):
    """Shaft: P_dem = P_ICE + P_MG1,mech + P_MG2,mech + unmet - brake/eta; bus: P_bat = P_MG1,el + P_MG2,el + aux."""
    cyc = load_cycle(name)
    p = PhysicsPlant(veh)
    p.reset(soc_frac=0.34, coolant_temp_c=90.0, ambient_temp_c=25.0)
    eta = veh.driveline.gear_efficiency_frac
    k = math.pi / 30 / 1000
    starts = 0
    for o in drive(p, veh, cyc, n):
        d = o["demand_power_kw"]
        shaft = d / eta if d > 0 else d * eta
        mech = (o["eng_power_kw"] + o["gen_torque_nm"] * o["gen_speed_rpm"] * k
                + o["mot_torque_nm"] * o["mot_speed_rpm"] * k + o["unmet_power_kw"] - o["brake_power_kw"] / eta)
        assert mech == pytest.approx(shaft, abs=1e-6)
        start_kw = veh.engine.start_energy_kj if o["t_since_engine_start_s"] == 0 else 0.0
        starts += start_kw > 0
        assert o["bat_power_kw"] == pytest.approx(o["mot_power_kw"] + o["gen_power_kw"] + veh.aux_load_kw + start_kw,
                                                  abs=1e-9)
        assert o["mot_power_kw"] >= o["mot_torque_nm"] * o["mot_speed_rpm"] * k - 1e-9  # losses >= 0
    assert starts > 0


def test_plant_coolant_follows_eq10(veh):
    from phevcal.physics import thermal
    cyc = load_cycle("nedc")
    p = PhysicsPlant(veh)
    p.reset(soc_frac=0.34, coolant_temp_c=15.0, ambient_temp_c=15.0)
    outs = drive(p, veh, cyc, 400)
    th = veh.engine.thermal
    prev = 15.0
    for o in outs:
        dot = thermal.coolant_temp_dot_c_per_s(th, fuel_gps=o["fuel_rate_gps"], lhv_kj_per_g=veh.engine.mvm.lhv_kj_per_g,
                                               eng_power_kw=o["eng_power_kw"], coolant_temp_c=prev, ambient_temp_c=15.0)
        assert o["coolant_temp_c"] - prev == pytest.approx(float(dot) * 1.0, abs=1e-9)
        prev = o["coolant_temp_c"]
    assert prev > 15.0 and any(o["eng_on"] for o in outs)  # (urban NEDC is mostly EV: a slow warm-up)


def test_outputs_do_not_alias_the_state(veh):
    runs = []
    for mutate in (False, True):
        p = PhysicsPlant(veh, batch=2)
        p.reset(soc_frac=0.4, coolant_temp_c=50.0, ambient_temp_c=10.0)
        outs = []
        for k in range(5):
            o = p.step(np.array([10.0, 20.0]), np.array([0.5, 0.0]), np.array([-5.0, 5.0]))
            outs.append(o["soc_frac"].copy())
            if mutate:
                for v in o.values():
                    if v.flags.writeable:
                        v[...] = 0  # a careless caller
        runs.append(np.array(outs))
    np.testing.assert_array_equal(runs[0], runs[1])
