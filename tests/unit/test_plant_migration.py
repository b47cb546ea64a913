"""Plant artifacts written before a vehicle-schema field existed still load (migration recorded),
and the calibrated fuel-map scale is a vehicle field that reaches the plant."""

from __future__ import annotations

import copy
import math

import numpy as np
import pandas as pd
import pytest

from phevcal.calibrate import apply_calibration, calibrate
from phevcal.errors import PhevcalError
from phevcal.plant import load_plant, read_plant, save_plant
from phevcal.plant.artifact import VEHICLE_MIGRATIONS, plant_vehicle
from phevcal.vehicles import VehicleParams, load_vehicle


@pytest.fixture(autouse=True)
def _home(tmp_path, monkeypatch):
    monkeypatch.setenv("PHEVCAL_HOME", str(tmp_path / "art"))


def _old_vehicle_dict():
    """paper_phev as a plant written before exhaust_cooldown_tau_s / fuel_map_scale / coolant_sensor_tau_s."""
    d = load_vehicle("paper_phev").to_dict()
    old = copy.deepcopy(d)
    del old["spec"]["engine"]["thermal"]["exhaust_cooldown_tau_s"]
    del old["spec"]["engine"]["fuel_map_scale"]
    del old["spec"]["engine"]["thermal"]["coolant_sensor_tau_s"]
    return d, old


def _drive(plant, n=120):
    plant.reset(soc_frac=0.34, coolant_temp_c=40.0, ambient_temp_c=20.0)
    out = []
    for k in range(n):
        v = 12.0 + 6.0 * math.sin(k / 9.0)
        r = plant.step(v, 0.5 * math.cos(k / 9.0), -15.0 if (k // 20) % 2 else 5.0)
        out.append((r["coolant_temp_c"], r["exhaust_temp_c"], r["fuel_rate_gps"]))
    return np.array(out)


def test_old_plant_loads_with_migration_recorded_and_steps_as_before():
    current, old = _old_vehicle_dict()
    # the old behaviour: the exhaust cooled with exhaust_temp_tau_s while the engine was off
    th = current["spec"]["engine"]["thermal"]
    as_before = copy.deepcopy(current)
    as_before["spec"]["engine"]["thermal"]["exhaust_cooldown_tau_s"] = th["exhaust_temp_tau_s"]
    p_old = save_plant("old", old)
    p_ref = save_plant("ref", as_before)
    info = read_plant("old@" + p_old["version"])
    fields = {m["field"]: m["value"] for m in info["migrations"]}
    assert fields == {"engine.thermal.exhaust_cooldown_tau_s": th["exhaust_temp_tau_s"],
                      "engine.fuel_map_scale": 1.0, "engine.thermal.coolant_sensor_tau_s": 0.0}
    assert all(m["reason"] for m in info["migrations"])
    assert read_plant("ref")["migrations"] == []
    a, b = _drive(load_plant("old")), _drive(load_plant("ref"))
    assert np.array_equal(a, b)
    # the cooldown constant matters here: the migrated plant differs from one with the new default
    c = _drive(load_plant(save_plant("new", current)["path"]))
    assert not np.allclose(a[:, 1], c[:, 1])


def test_missing_field_without_migration_is_still_a_clean_error():
    _, old = _old_vehicle_dict()
    del old["spec"]["engine"]["thermal"]["mass_kg"]
    assert "engine.thermal.mass_kg" not in {m[0] for m in VEHICLE_MIGRATIONS}
    save_plant("broken", old)
    with pytest.raises(PhevcalError) as e:
        plant_vehicle(read_plant("broken"))
    assert "mass_kg" in str(e.value) and "re-create" in str(e.value)


def test_calibrated_fuel_map_scale_is_applied_to_the_plant():
    veh = load_vehicle("paper_phev")
    rng = np.random.default_rng(3)
    frames = []
    for _ in range(2):
        n = 300
        rpm, tq = rng.uniform(1400, 4000, n), rng.uniform(30, 200, n)
        fuel = 0.93 * veh.engine_map.fuel_rate_gps(rpm, tq) + rng.normal(0, 0.005, n)
        frames.append(pd.DataFrame({"eng_speed_rpm": rpm, "eng_torque_nm": tq, "coolant_temp_c": 90.0,
                                    "fuel_rate_gps": fuel}))
    vd = veh.to_dict()
    cal = calibrate(vd["spec"], frames, groups=["fuel_map_scale"], engine_map=veh.engine_map)
    rec = cal["parameters"]["engine.fuel_map_scale"]
    assert rec["applied"] and abs(rec["value"] - 0.93) < 0.003 and rec["std_err"] > 0
    cal_veh = VehicleParams.from_dict(apply_calibration(vd, cal))
    ratio = cal_veh.engine_map.fuel_rate_gps(2500.0, 100.0) / veh.engine_map.fuel_rate_gps(2500.0, 100.0)
    assert ratio == pytest.approx(rec["value"], rel=1e-9)
    # the fit is relative to the scale a vehicle already has: calibrating the scaled vehicle again gives ~1 x 0.93
    cal2 = calibrate(cal_veh.to_dict()["spec"], frames, groups=["fuel_map_scale"], engine_map=cal_veh.engine_map)
    assert cal2["parameters"]["engine.fuel_map_scale"]["value"] == pytest.approx(rec["value"], rel=1e-3)
