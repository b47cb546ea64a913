"""Least-squares calibration recovers known parameters from synthetic logs, with uncertainty."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from phevcal.calibrate import apply_calibration, calibrate
from phevcal.errors import PhevcalError

TRUE = {"c1": 760.0, "c3": 9.5, "s": (0.5, 1.2e-3, -2.5e-9, 7e-4), "mu": 0.4, "xi": 1.2, "crr": 0.011, "cd": 0.30}
VD = {"vehicle": {"mass_kg": 1830.0, "inertia_mass_factor": 1.03},
      "road": {"crr": 0.013, "cd": 0.325, "frontal_area_m2": 2.3, "air_density_kgpm3": 1.2, "gravity_mps2": 9.81},
      "driveline": {"gear_efficiency_frac": 0.97},
      "engine": {"mvm": {"c1": 800.0, "c2": 1.0, "c3": 8.0, "s1": 0.55, "s2": 1.1e-3, "s3": -2.74e-9, "s4": 6e-4,
                         "mu": 0.25, "xi": 1.5, "coolant_target_c": 90.0, "coolant_cold_ref_c": 20.0,
                         "stoich_afr": 14.7}}}


def _frame(seed, n=400):
    rng = np.random.default_rng(seed)
    rpm = rng.uniform(1200, 4500, n)
    w = rpm * 2 * math.pi / 60
    mat = rng.uniform(5, 60, n)
    p = (TRUE["c1"] * mat + TRUE["c3"] * w) / w + rng.normal(0, 0.5, n)
    s1, s2, s3, s4 = TRUE["s"]
    ve = s1 + s2 * w + s3 * w ** 3 + s4 * p + rng.normal(0, 0.005, n)
    lam = rng.uniform(0.95, 1.05, n)
    cool = np.linspace(20, 95, n)
    x = np.clip((90 - cool) / 70, 0, None)
    fuel = mat / (lam * 14.7) * (1 + TRUE["mu"] * x ** TRUE["xi"]) + rng.normal(0, 0.01, n)
    t = np.arange(n, dtype=float)
    v = 10 + 8 * np.sin(t / 30) ** 2
    a = np.gradient(v, t)
    force = 1830 * 1.03 * a + TRUE["crr"] * 1830 * 9.81 + 0.5 * 1.2 * TRUE["cd"] * 2.3 * v * v
    p_shaft_w = force * v / 0.97 + rng.normal(0, 50, n)
    mot_rpm = v * 100
    mot_tq = p_shaft_w / (mot_rpm * 2 * math.pi / 60)
    return pd.DataFrame({"time_s": t, "eng_speed_rpm": rpm, "throttle_air_gps": mat, "intake_press_kpa": p,
                         "vol_eff_frac": ve, "lambda_ratio": lam, "coolant_temp_c": cool, "fuel_rate_gps": fuel,
                         "veh_speed_mps": v, "eng_torque_nm": 0.0 * v, "gen_torque_nm": 0.0 * v,
                         "gen_speed_rpm": 0.0 * v, "mot_torque_nm": mot_tq, "mot_speed_rpm": mot_rpm})


def test_recovers_parameters_and_reduces_error():
    cal = calibrate(VD, [_frame(1), _frame(2)], [_frame(3)], groups=["manifold", "vol_eff", "fuel_coolant", "road"])
    P = cal["parameters"]
    for path, true in [("engine.mvm.c1", TRUE["c1"]), ("engine.mvm.c3", TRUE["c3"]), ("engine.mvm.mu", TRUE["mu"]),
                       ("engine.mvm.xi", TRUE["xi"]), ("road.crr", TRUE["crr"]), ("road.cd", TRUE["cd"]),
                       ("engine.mvm.s1", TRUE["s"][0])]:
        rec = P[path]
        assert abs(rec["value"] - true) < max(5 * rec["std_err"], 0.02 * abs(true)), path
        assert rec["std_err"] > 0
    for g in cal["groups"]:
        assert g["error_after"]["held_out"]["rmse"] < g["error_before"]["held_out"]["rmse"], g["group"]
    vd2 = apply_calibration(VD, cal)
    assert vd2["engine"]["mvm"]["c1"] == pytest.approx(P["engine.mvm.c1"]["value"])
    assert VD["engine"]["mvm"]["c1"] == 800.0  # nominal untouched


def test_missing_channels_are_skipped_with_reason_and_no_train_is_an_error():
    f = _frame(1).drop(columns=["vol_eff_frac"])
    cal = calibrate(VD, [f], groups=["vol_eff", "manifold"])
    assert cal["skipped"][0]["group"] == "vol_eff" and "vol_eff_frac" in cal["skipped"][0]["reason"]
    assert [g["group"] for g in cal["groups"]] == ["manifold"]
    with pytest.raises(PhevcalError, match="no training tests"):
        calibrate(VD, [])
