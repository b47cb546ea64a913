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
                              ("egr_flow_gps", "egr_flow_gps", 1e-6), ("intake_press_kpa", "intake_press_kpa", 1e-6),
                              ("q_net_kw", "q_net_kw", 1e-6), ("coolant_model_c", "coolant_temp_c", 1e-6)]:
        np.testing.assert_allclose(r[ours].to_numpy(), log[theirs].to_numpy(), rtol=tol, atol=tol, err_msg=ours)
    # the effect is really in there: without it the fuel differs after starts
    r0 = replay(veh, frame, start={"coolant_temp_c": 22.0, "oil_temp_c": 22.0, "ambient_temp_c": 20.0})
    assert np.max(np.abs(r0["fuel_a_gps"] - log["fuel_rate_gps"])) > 0.1


def test_coolant_sensor_lag_in_replay_hybrid_plant_and_calibration(tmp_path, monkeypatch):
    """With a coolant sensor lag the replay's T^cd is the lagged coolant, equal to the hybrid plant's
    coolant_sensor_c; calibrate_sensor recovers the lag of a log that has one."""
    from phevcal.calibrate.thermal import calibrate_sensor
    from phevcal.plant import load_plant, save_plant
    from phevcal.residual.replay import replay
    from phevcal.vehicles import load_vehicle

    monkeypatch.setenv("PHEVCAL_HOME", str(tmp_path / "art"))
    veh = load_vehicle("paper_phev").with_updates({"engine.thermal.coolant_sensor_tau_s": 8.0})
    plant = load_plant(save_plant("lagged", veh)["path"])
    log = _drive(veh, [], n=400)  # the physics plant itself: the true coolant
    frame = log[["time_s", "veh_speed_mps", "eng_speed_rpm", "eng_torque_nm", "ambient_temp_c"]].copy()
    frame.loc[~log["eng_on"].to_numpy(bool), "eng_speed_rpm"] = 0.0
    start = {"coolant_temp_c": 22.0, "oil_temp_c": 22.0, "ambient_temp_c": 20.0}
    r = replay(veh, frame, start=start)
    np.testing.assert_allclose(r["coolant_model_c"], log["coolant_temp_c"], atol=1e-6)
    lag_gap = r["coolant_model_c"] - r["coolant_dynamic_c"]
    assert lag_gap.max() > 0.3  # warming up: the sensor reads low
    # the hybrid plant (physics only) reports the same sensor reading, driven by the same commands
    from phevcal.control.rule_based import RuleBasedController
    from phevcal.cycles import load_cycle
    from phevcal.physics import road_load
    plant.reset(soc_frac=0.30, coolant_temp_c=22.0, ambient_temp_c=20.0, oil_temp_c=22.0)
    rb = RuleBasedController(veh, dt_s=1.0)
    rb.reset()
    v = load_cycle("wltc").speed_mps[200:600]
    a = np.gradient(v)
    out, sens = {}, []
    for k in range(400):
        dem = road_load.wheel_demand(veh, v[k], a[k])
        obs = {"veh_speed_mps": v[k], "accel_mps2": a[k], "demand_power_kw": float(dem["power_kw"]),
               "soc_frac": float(out.get("soc_frac", 0.30)), "eng_on": float(out.get("eng_on", 0.0)),
               "coolant_temp_c": float(out.get("coolant_temp_c", 22.0)), "dt_s": 1.0}
        out = plant.step(v[k], a[k], *rb.act(obs))
        sens.append(out["coolant_sensor_c"])
    np.testing.assert_allclose(sens, r["coolant_dynamic_c"], atol=1e-6)

    # calibration: a log whose coolant is read through a 8 s sensor; the model (no lag) is fitted
    class _DS:
        def test(self, tid):
            return {"start": start}

    logged = frame.copy()
    logged["coolant_temp_c"] = r["coolant_dynamic_c"].to_numpy()
    nolag = load_vehicle("paper_phev")
    res = calibrate_sensor(nolag, _DS(), ["a"], [], {"a": logged})
    rec = res["parameters"]["engine.thermal.coolant_sensor_tau_s"]
    assert abs(rec["value"] - 8.0) < 0.3 and rec["std_err"] < 0.3
    assert res["error_after"]["train"]["rmse"] < 0.2 * res["error_before"]["train"]["rmse"]
