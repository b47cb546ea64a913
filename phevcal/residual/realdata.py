"""The coolant correction on the real hybrid warm-up log (co2mpas demo, WLTP-H, 1 Hz).

The log (tests/data/measured/co2mpas_demo_hybrid_wltp_h.csv) holds vehicle speed, engine speed and
coolant temperature of a real hybrid on WLTC 3b, cold start at 24.75 degC -- no fuel, no engine
torque, no ambient temperature, and it is another car than the paper's. So, stated plainly:

- engine torque is estimated: while the engine runs it supplies the road-load power at the wheels
  (paper_phev road-load and driveline parameters) divided by the gear efficiency, floored at an
  idle load; this is what the physics replay is driven with (phevcal.residual.replay);
- ambient = the coolant temperature at the start (a cold start);
- there is one test, so the split is by WLTC phase, not by whole tests: train = low + medium
  (0-1022 s, the warm-up), validation = high (1022-1477 s), test = extra high (1477-1800 s);
- the thermal parameters of Eq. (10) (thermal mass, convection, exhaust share; the radiator is not
  identifiable from a warm-up below the thermostat and stays nominal) are first calibrated on the
  training phases (phevcal.calibrate.thermal), then the residual models correct that calibrated physics on the
  paper's coolant features (eng_speed_rpm, intake_temp_c, egr_temp_c, oil_temp_c, coolant_dynamic_c),
  free-running from the start of each phase;
- the domain guard (phevcal.residual.model) is chosen per family on the validation phase
  (``guard="auto"``): the extra-high phase sits at the thermostat, above every temperature of the
  warm-up the models were trained on, so a guarded model leaves the physics alone there.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd

PHASES = (("train", 0, 1022), ("validation", 1022, 1477), ("test", 1477, 1801))
FEATURES = ["eng_speed_rpm", "intake_temp_c", "egr_temp_c", "oil_temp_c", "coolant_dynamic_c"]
IDLE_LOAD_KW = 2.0


def load_log(path) -> pd.DataFrame:
    d = pd.read_csv(path)
    f = pd.DataFrame({"time_s": d["times"].to_numpy(float), "veh_speed_mps": d["velocities"].to_numpy(float) / 3.6,
                      "eng_speed_rpm": d["engine_speeds_out"].to_numpy(float),
                      "coolant_temp_c": d["engine_coolant_temperatures"].to_numpy(float)})
    f["ambient_temp_c"] = float(f["coolant_temp_c"].iloc[0])
    return f


def estimate_torque(veh, f: pd.DataFrame) -> np.ndarray:
    v = f["veh_speed_mps"].to_numpy()
    a = np.gradient(v, f["time_s"].to_numpy())
    rd = veh.road
    force = (veh.mass_kg * veh.inertia_mass_factor * a + np.where(v > 0.1, veh.mass_kg * rd.gravity_mps2 * rd.crr, 0.0)
             + 0.5 * rd.air_density_kgpm3 * rd.cd * rd.frontal_area_m2 * v * v)
    p_kw = np.maximum(force * v / 1000.0 / veh.driveline.gear_efficiency_frac, IDLE_LOAD_KW)
    w = f["eng_speed_rpm"].to_numpy() * math.pi / 30.0
    on = f["eng_speed_rpm"].to_numpy() > 400.0
    tq = np.where(on, p_kw * 1000.0 / np.maximum(w, 1.0), 0.0)
    return np.minimum(tq, veh.engine_map.max_torque_nm(f["eng_speed_rpm"].to_numpy()))


def coolant_on_log(path, *, vehicle="paper_phev", families=("svm", "mlp", "rnn", "lstm"), n_history=10,
                   seed=0, hyper=None, history="auto", guard="auto", progress=None) -> dict:
    from phevcal.calibrate.thermal import PATHS, calibrate_thermal
    from phevcal.residual.fit import fit_residuals
    from phevcal.residual.replay import replay
    from phevcal.vehicles import load_vehicle

    say = progress or (lambda m: None)
    veh = load_vehicle(vehicle)
    f = load_log(path)
    f["eng_torque_nm"] = estimate_torque(veh, f)
    f["fuel_rate_gps"] = np.nan
    t = f["time_s"].to_numpy()
    lo, hi = PHASES[0][1], PHASES[0][2]
    train = f[(t >= lo) & (t < hi)].reset_index(drop=True)
    say("calibrating the thermal parameters on the training phases")
    # the radiator is not identifiable from a warm-up that stays below the thermostat: held nominal
    fit_paths = [p for p in PATHS if "radiator" not in p]
    cal = calibrate_thermal(veh, None, ["train"], [], {"train": train}, dt_s=1.0, paths=fit_paths)
    veh_cal = veh.with_updates({p: cal["parameters"][p]["value"] for p in fit_paths})
    start = {"coolant_temp_c": float(f["coolant_temp_c"].iloc[0]), "ambient_temp_c": float(f["ambient_temp_c"].iloc[0])}
    sim = replay(veh_cal, f, dt_s=1.0, start=start)
    sim_nom = replay(veh, f, dt_s=1.0, start=start)
    fr = sim.copy()
    fr["coolant_meas_c"] = f["coolant_temp_c"].to_numpy()
    fr["fuel_meas_gps"] = np.nan
    tests = []
    for name, a, b in PHASES:
        m = (t >= a) & (t < b)
        tests.append({"id": f"co2mpas_wltp_h:{name}", "cycle": "wltc", "split": name,
                      "frame": fr[m].reset_index(drop=True)})
    res = fit_residuals(tests, families=families, targets=["coolant"], features={"coolant": FEATURES},
                        n_history=n_history, seed=seed, hyper=hyper, history=history, progress=say,
                        guard=guard)
    # where the guard switched the correction off: the share of each phase outside the training domain
    rm = res["models"]["coolant"][res["chosen"]["coolant"]]
    outside = {x["split"]: float(1.0 - np.mean(rm.inside(x["frame"][FEATURES].to_numpy(float)))) for x in tests}
    ranges = {x["split"]: [float(x["frame"]["coolant_meas_c"].min()), float(x["frame"]["coolant_meas_c"].max())]
              for x in tests}
    nominal = {}
    for name, a, b in PHASES:
        m = (t >= a) & (t < b)
        nominal[name] = float(np.mean(np.abs(sim_nom["coolant_dynamic_c"].to_numpy()[m] - f["coolant_temp_c"].to_numpy()[m])))
    return {"log": str(Path(path).name), "thermal_calibration": cal, "nominal_physics_mae_c": nominal,
            "comparison": res["comparison"], "chosen": res["chosen"], "info": res["info"],
            "outside_training_domain_frac": outside, "measured_coolant_range_c": ranges, "guard": guard,
            "torque": "estimated from road load (paper_phev parameters), idle floor %.1f kW" % IDLE_LOAD_KW,
            "split": "by WLTC phase: train low+medium, validation high, test extra high"}


def main(argv=None) -> int:
    """``python -m phevcal.residual.realdata [LOG] [--json]``: the figures of the README."""
    import argparse
    import json
    import sys

    ap = argparse.ArgumentParser(description="coolant correction on the real co2mpas hybrid warm-up log")
    ap.add_argument("log", nargs="?", default="tests/data/measured/co2mpas_demo_hybrid_wltp_h.csv")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    import torch
    torch.set_num_threads(1)
    r = coolant_on_log(a.log, progress=lambda m: print(m, file=sys.stderr))
    if a.json:
        print(json.dumps(r, indent=2, default=str))
        return 0
    print(f"{r['log']}: split {r['split']}; {r['torque']}")
    print(f"nominal physics MAE by phase (degC): {r['nominal_physics_mae_c']}")
    for x in r["comparison"]:
        if x["mode"] == "free_run" and x["model"] != "quasi_static" and x["model"] != "average":
            print(f"  {x['model']:8s} {x['split']:10s} free-run MAE {x['mae']:.3f} degC")
    print(f"chosen on validation: {r['chosen']['coolant']} (domain guard "
          f"{'on' if r['info']['coolant'][r['chosen']['coolant']]['guard'] else 'off'})")
    print(f"measured coolant range by phase (degC): {r['measured_coolant_range_c']}")
    print(f"share of steps outside the training inputs' range: {r['outside_training_domain_frac']}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
