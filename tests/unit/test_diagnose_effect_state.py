"""A declared fuel effect sees the same fuel signal in the plant, the residual replay and the
diagnosis: ``fuel_rate_gps`` of the effect-state dict is the quasi-static map fuel m^q at the
step's operating point, before effects (docs/CONTRACTS.md, phevcal/physics/declared.py).

A multiplicative (percentage) fuel change -- +10 % of the fuel above 20 kW of engine power -- is
stepped through a PhysicsPlant; the replay of the plant's own engine operating point and the
diagnosis' evaluator must then give the plant's fuel rate, with the effect, step for step.
"""

from __future__ import annotations

import numpy as np
import pytest

FRAC, P_KW = 0.10, 20.0


def _effect():
    from phevcal.physics.declared import DeclaredEffect, Term
    return DeclaredEffect("load_enrichment", "fuel_rate_gps", terms=[Term(
        "fuel_rate_gps*eng_power_kw", "product", {"factors": [
            {"signal": "fuel_rate_gps", "form": "linear", "params": {}},
            {"signal": "eng_power_kw", "form": "step_above", "params": {"threshold": P_KW}}]}, coef=FRAC)])


@pytest.fixture(scope="module")
def drive():
    import pandas as pd

    from phevcal.control.rule_based import RuleBasedController
    from phevcal.cycles import load_cycle
    from phevcal.physics import road_load
    from phevcal.physics.plant import PhysicsPlant
    from phevcal.vehicles import load_vehicle

    veh = load_vehicle("paper_phev")
    plant = PhysicsPlant(veh, dt_s=1.0, effects=[_effect()])
    plant.reset(soc_frac=0.30, coolant_temp_c=60.0, ambient_temp_c=20.0, oil_temp_c=60.0)
    rb = RuleBasedController(veh, dt_s=1.0)
    rb.reset()
    v = load_cycle("wltc").speed_mps[1000:1500]
    a = np.gradient(v)
    rows, out = [], {}
    for k in range(len(v)):
        dem = road_load.wheel_demand(veh, v[k], a[k])
        obs = {"veh_speed_mps": v[k], "accel_mps2": a[k], "demand_power_kw": float(dem["power_kw"]),
               "soc_frac": float(out.get("soc_frac", 0.30)), "coolant_temp_c": float(out.get("coolant_temp_c", 60.0)),
               "dt_s": 1.0}
        out = plant.step(v[k], a[k], *rb.act(obs))
        rows.append(out)
    log = pd.DataFrame(rows)
    log.loc[~log["eng_on"].astype(bool), "eng_speed_rpm"] = 0.0   # a stopped engine logs 0 rpm
    return veh, log


def test_the_plant_hands_effects_the_quasi_static_fuel(drive):
    _veh, log = drive
    on = log["eng_on"].to_numpy(bool)
    hi = on & (log["eng_power_kw"].to_numpy() > P_KW)
    assert hi.sum() > 20 and (on & ~hi).sum() > 20     # both sides of the threshold are driven
    added = log["fuel_rate_gps"].to_numpy() - log["fuel_rate_a_gps"].to_numpy()
    np.testing.assert_allclose(added, FRAC * log["fuel_rate_q_gps"].to_numpy() * hi, atol=1e-9)
    # and m^q is not m^a here (else the test could not tell them apart)
    assert np.max(np.abs(log["fuel_rate_q_gps"] - log["fuel_rate_a_gps"])[hi]) > 0.02


def test_replay_and_diagnosis_agree_with_the_plant(drive):
    from phevcal.diagnose.physics_eval import build_evaluator
    from phevcal.diagnose.real_data import FrameDataset
    from phevcal.residual.replay import replay

    veh, log = drive
    frame = log[["time_s", "veh_speed_mps", "eng_speed_rpm", "eng_torque_nm", "ambient_temp_c", "soc_frac",
                 "bat_current_a", "bat_voltage_v", "coolant_temp_c", "fuel_rate_gps"]].copy()
    start = {"coolant_temp_c": 60.0, "oil_temp_c": 60.0, "ambient_temp_c": 20.0}
    r = replay(veh, frame, start=start, effects=[_effect().to_dict()])
    np.testing.assert_allclose(r["fuel_a_gps"].to_numpy(), log["fuel_rate_gps"].to_numpy(), atol=1e-6)
    # the diagnosis' evaluator (the physics driven by the logged operating point, effects added as the
    # plant adds them) predicts the plant's fuel with the effect
    frame["coolant_temp_c"] = 60.0   # the evaluator starts its replay from the first logged temperature
    ds = FrameDataset("plant-log", {f"t{i}": frame for i in range(3)}, {})
    evaluate, _ = build_evaluator(veh, ds, dt_s=1.0, targets=("fuel",), heldout=["t2"])
    pred = evaluate([_effect()])["fuel"].frames["t0"]["predicted"].to_numpy()
    base = evaluate([])["fuel"].frames["t0"]["predicted"].to_numpy()
    plant_added = log["fuel_rate_gps"].to_numpy() - log["fuel_rate_a_gps"].to_numpy()
    assert np.max(plant_added) > 0.05                  # the effect is really in the comparison
    # the effect's own contribution is the plant's, step for step (same m^q, same gating) ...
    from phevcal.physics.fuel import averaged
    m_a = averaged(r["fuel_d_gps"].to_numpy(), r["fuel_q_gps"].to_numpy()) * r["eng_on"].to_numpy()
    np.testing.assert_allclose(pred - m_a, plant_added, atol=1e-9)
    # ... and the total is the plant's: the evaluator replays the physics with the effect, whose
    # extra heat warms the coolant and so changes m^d (the base, without the effect, differs)
    np.testing.assert_allclose(pred, log["fuel_rate_gps"].to_numpy(), atol=1e-6)
    assert np.max(np.abs(base - m_a)) > 1e-4
