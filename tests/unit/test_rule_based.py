"""Rule-based CD/CS controller: thresholds, hysteresis, dwell times, CD latch, batch == scalar."""

from __future__ import annotations

import numpy as np
import pytest

from phevcal.control.rule_based import RuleBasedController, load_params
from phevcal.errors import PhevcalError

P = load_params()
ON = P["engine_on"]["cs_demand_on_kw"]
OFF = P["engine_on"]["cs_demand_off_kw"]
MIN_ON = P["timing"]["min_on_s"]


def obs(demand, soc=0.34, v=10.0, cool=90.0):
    return dict(demand_power_kw=demand, veh_speed_mps=v, soc_frac=soc, coolant_temp_c=cool,
                accel_mps2=0.0, eng_on=0)


def run(rb, seq, **kw):
    out = []
    for d in seq:
        p_bat, mode = rb.act(obs(d, **kw))
        assert mode == (None if rb.last["eng_on_cmd"] else 0)   # EV requested when off
        out.append((p_bat, rb.last["eng_on_cmd"]))
    return out


def test_engine_off_below_threshold_battery_supplies_demand():
    rb = RuleBasedController(None, dt_s=1.0).reset(soc_target_frac=0.34)
    p_bat, mode = rb.act(obs(ON - 3.0))
    assert not rb.last["eng_on_cmd"] and mode == 0
    # the request covers EV's need (demand through the gears and the electric path, plus accessories)
    assert p_bat > (ON - 3.0) / 0.97 / 0.88
    p_regen, _ = rb.act(obs(-20.0))
    assert -20.0 < p_regen < 0.0                 # braking: regen request above what EV recuperates


def test_engine_starts_above_threshold_and_hysteresis_keeps_it_on():
    rb = RuleBasedController(None, dt_s=1.0).reset()
    mid = 0.5 * (ON + OFF)
    res = run(rb, [ON + 5.0] + [mid] * 20)
    assert all(on for _, on in res)          # between the thresholds it stays on
    res = run(rb, [OFF - 5.0])
    assert not res[-1][1]                    # below the stop threshold (after min on) it stops
    # and between the thresholds again it does not restart
    res = run(rb, [mid] * 5)
    assert not any(on for _, on in res)


def test_minimum_on_time():
    rb = RuleBasedController(None, dt_s=1.0).reset()
    res = run(rb, [ON + 5.0] + [0.0] * 12)
    on = [o for _, o in res]
    n_on = sum(on)
    assert on[0] and n_on == int(MIN_ON)     # held for min_on_s steps of 1 s, then stopped
    assert not on[-1]


def test_engine_power_includes_charge_power_when_soc_low():
    rb = RuleBasedController(None).reset(soc_target_frac=0.34)
    p_bat, _ = rb.act(obs(ON + 5.0, soc=0.32))
    # engine covers the demand plus charge power: the battery is charged (negative)
    assert p_bat < 0
    assert rb.last["eng_power_req_kw"] > ON + 5.0


def test_charge_depleting_drives_electrically_then_latches_cs():
    rb = RuleBasedController(None).reset(soc_target_frac=0.34)
    p_bat, mode = rb.act(obs(30.0, soc=0.80))
    assert not rb.last["eng_on_cmd"] and not rb.last["cs_mode"] and mode == 0 and p_bat > 30.0
    rb.act(obs(5.0, soc=0.35))               # reaches target + margin: CS from now on
    assert rb.last["cs_mode"]
    rb.act(obs(5.0, soc=0.80))
    assert rb.last["cs_mode"]                # latched


def test_cold_engine_is_held_on_while_moving():
    rb = RuleBasedController(None).reset()
    res = run(rb, [ON + 5.0] + [0.0] * 15, cool=20.0)
    assert all(on for _, on in res)
    res = run(rb, [0.0], cool=20.0, v=0.0)   # standing: it may stop
    assert not res[-1][1]


def test_batch_equals_scalar_loop():
    rng = np.random.default_rng(3)
    demand = rng.uniform(-20, 45, size=(60, 5))
    soc = rng.uniform(0.25, 0.45, size=(60, 5))
    speed = rng.uniform(0, 30, size=(60, 5))
    rb_b = RuleBasedController(None).reset()
    batch = [rb_b.act(dict(demand_power_kw=demand[k], veh_speed_mps=speed[k], soc_frac=soc[k],
                           coolant_temp_c=np.full(5, 60.0))) for k in range(60)]
    for j in range(5):
        rb = RuleBasedController(None).reset()
        sc = [rb.act(dict(demand_power_kw=demand[k, j], veh_speed_mps=speed[k, j], soc_frac=soc[k, j],
                          coolant_temp_c=60.0)) for k in range(60)]
        np.testing.assert_allclose([p for p, _ in sc], [b[0][j] for b in batch])
        assert [-1 if m is None else m for _, m in sc] == [int(b[1][j]) for b in batch]


def test_bad_parameters_are_named():
    with pytest.raises(PhevcalError, match="cs_demand_onn_kw"):
        RuleBasedController(None, params={"engine_on": {"cs_demand_onn_kw": 3.0}})
    with pytest.raises(PhevcalError, match="cs_demand_off_kw"):
        RuleBasedController(None, params={"engine_on": {"cs_demand_off_kw": 99.0}})
    with pytest.raises(PhevcalError, match="soc_frac"):
        RuleBasedController(None).reset().act({"demand_power_kw": 1.0, "veh_speed_mps": 1.0})


def test_closed_loop_on_the_physics_plant_is_charge_sustaining():
    """NEDC at 1 s on the nominal PhysicsPlant, batched: CS from 0.34 holds SOC, CD from 0.60 burns less."""
    from phevcal.cycles import load_cycle
    from phevcal.physics.plant import PhysicsPlant
    from phevcal.physics.road_load import wheel_demand
    from phevcal.vehicles import load_vehicle

    veh = load_vehicle("paper_phev")
    cyc = load_cycle("nedc")
    v, a = cyc.speed_mps, np.gradient(cyc.speed_mps, cyc.time_s)
    dem = wheel_demand(veh, v, a)["power_kw"]
    soc0 = np.array([0.34, 0.60])
    plant = PhysicsPlant(veh, dt_s=1.0, batch=2)
    plant.reset(soc_frac=soc0, coolant_temp_c=90.0, ambient_temp_c=25.0)
    rb = RuleBasedController(veh, dt_s=1.0).reset(soc_target_frac=0.34)
    soc, fuel, unmet = soc0.copy(), np.zeros(2), 0.0
    for k in range(v.size):
        p_bat, mode = rb.act(dict(veh_speed_mps=np.full(2, v[k]), accel_mps2=np.full(2, a[k]),
                                  demand_power_kw=np.full(2, dem[k]), soc_frac=soc, coolant_temp_c=np.full(2, 90.0)))
        out = plant.step(np.full(2, v[k]), np.full(2, a[k]), p_bat, mode)
        soc, fuel = out["soc_frac"], fuel + out["fuel_rate_gps"]
        unmet = max(unmet, float(np.max(out["unmet_power_kw"])))
    l100 = fuel / 745.0 / cyc.distance_km * 100
    assert abs(soc[0] - 0.34) < 0.02                  # charge sustaining
    assert 3.5 < l100[0] < 8.0
    assert soc[1] < 0.60 - 0.02 and l100[1] < 0.5 * l100[0]   # charge depleting drives mostly electric
    assert unmet < 1.0


def test_engine_starts_when_ev_is_torque_limited_even_within_min_off():
    """Low speed, hard acceleration: MG2 alone cannot give the wheel torque -> engine on at once
    (the dwell timer does not hold it off); the same power at a higher speed stays electric."""
    from phevcal.vehicles import load_vehicle
    veh = load_vehicle("paper_phev")
    rb = RuleBasedController(veh, dt_s=1.0).reset(soc_target_frac=0.34)
    r_w = veh.wheel_radius_m
    t_max = float(veh.mot_map.max_torque_nm(3.0 / r_w * veh.mot_ratio * 60 / (2 * np.pi))) * veh.mot_ratio
    demand_kw = 1.2 * t_max * 3.0 / r_w / 1e3          # 20 % above MG2's wheel torque at 3 m/s
    assert demand_kw < OFF                              # far below the power threshold
    rb.act(obs(ON + 5.0, v=3.0))                        # on ...
    for _ in range(int(MIN_ON)):
        rb.act(obs(0.0, v=3.0))                         # ... and off again: the min-off timer runs now
    assert not rb.last["eng_on_cmd"]
    rb.act(obs(demand_kw, v=3.0))
    assert rb.last["eng_on_cmd"]
    rb2 = RuleBasedController(veh, dt_s=1.0).reset(soc_target_frac=0.34)
    rb2.act(obs(demand_kw, v=12.0))   # same power, a quarter of the torque
    assert not rb2.last["eng_on_cmd"]
