"""The physics replay on logged engine speed/torque reproduces the PhysicsPlant's own signals."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

pytest.importorskip("phevcal.physics.plant")


def _drive(veh, effects, n=400, t_cool0=22.0):
    from phevcal.control.rule_based import RuleBasedController
    from phevcal.cycles import load_cycle
    from phevcal.physics import road_load
    from phevcal.physics.plant import PhysicsPlant

    plant = PhysicsPlant(veh, dt_s=1.0, effects=effects)
    plant.reset(soc_frac=0.30, coolant_temp_c=t_cool0, ambient_temp_c=20.0, oil_temp_c=t_cool0)
    rb = RuleBasedController(veh, dt_s=1.0)
    rb.reset()
    cyc = load_cycle("wltc")
    v = cyc.speed_mps[200:200 + n]
    a = np.gradient(v)
    rows, out = [], {}
    for k in range(n):
        dem = road_load.wheel_demand(veh, v[k], a[k])
        obs = {"veh_speed_mps": v[k], "accel_mps2": a[k], "demand_power_kw": float(dem["power_kw"]),
               "soc_frac": float(out.get("soc_frac", 0.30)), "eng_on": float(out.get("eng_on", 0.0)),
               "coolant_temp_c": float(out.get("coolant_temp_c", t_cool0)), "dt_s": 1.0}
        p, m = rb.act(obs)
        out = plant.step(v[k], a[k], p, m)
        rows.append(out)
    return pd.DataFrame(rows)


def test_replay_matches_plant_with_a_declared_effect():
    from phevcal.physics.declared import DeclaredEffect, Term
    from phevcal.residual.replay import replay
    from phevcal.vehicles import load_vehicle

    veh = load_vehicle("paper_phev")
    eff = DeclaredEffect("post_start", "fuel_rate_gps",
                         terms=[Term("t_since_engine_start_s", "exp_decay", {"tau_s": 20.0}, coef=0.3)])
    log = _drive(veh, [eff])
    on = log["eng_on"].to_numpy(bool)
    assert on.sum() > 50 and (~on).sum() > 10  # the stretch has both engine states
    frame = log[["time_s", "veh_speed_mps", "eng_speed_rpm", "eng_torque_nm", "ambient_temp_c", "soc_frac",
                 "bat_current_a", "bat_voltage_v"]].copy()
    frame.loc[~on, "eng_speed_rpm"] = 0.0  # a stopped engine logs 0 rpm
    r = replay(veh, frame, start={"coolant_temp_c": 22.0, "oil_temp_c": 22.0, "ambient_temp_c": 20.0},
               effects=[eff.to_dict()])
    np.testing.assert_array_equal(r["eng_on"].to_numpy(), on)
    for ours, theirs, tol in [("fuel_q_gps", "fuel_rate_q_gps", 1e-9), ("fuel_d_gps", "fuel_rate_d_gps", 1e-6),
                              ("fuel_a_gps", "fuel_rate_gps", 1e-6), ("coolant_dynamic_c", "coolant_temp_c", 1e-6),
                              ("oil_temp_c", "oil_temp_c", 1e-6), ("exhaust_temp_c", "exhaust_temp_c", 1e-6),
                              ("egr_temp_c", "egr_temp_c", 1e-6), ("intake_temp_c", "intake_temp_c", 1e-6),
                              ("throttle_deg", "throttle_deg", 1e-6), ("cyl_air_gps", "cyl_air_gps", 1e-6),
                              ("egr_flow_gps", "egr_flow_gps", 1e-6), ("intake_press_kpa", "intake_press_kpa", 1e-6)]:
        np.testing.assert_allclose(r[ours].to_numpy(), log[theirs].to_numpy(), rtol=tol, atol=tol, err_msg=ours)
    # the effect is really in there: without it the fuel differs after starts
    r0 = replay(veh, frame, start={"coolant_temp_c": 22.0, "oil_temp_c": 22.0, "ambient_temp_c": 20.0})
    assert np.max(np.abs(r0["fuel_a_gps"] - log["fuel_rate_gps"])) > 0.1
