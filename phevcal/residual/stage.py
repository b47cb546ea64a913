"""Stage helpers shared by calibrate / select-features / fit-residual (no tracking, no CLI)."""

from __future__ import annotations

import numpy as np
import pandas as pd

from phevcal.errors import PhevcalError

# columns of a prepared frame that are not plant-produced signals (never candidates)
NOT_FEATURES = {"time_s", "coolant_meas_c", "fuel_meas_gps", "dT_c", "dm_gps", "fuel_d_gps", "fuel_q_gps",
                "fuel_a_gps", "fuel_rate_gps", "coolant_temp_c", "eng_on", "mode", "limit_violation",
                "veh_speed_mps", "accel_mps2"}


def base_physics(base_plant: str | None, vehicle: str = "paper_phev", dataset_name: str | None = None,
                 say=None):
    """The physics the residuals correct: a plant artifact's (calibrated) physics, or a vehicle file.

    With ``base_plant=None`` the plant ``<dataset>-calibrated`` is used when it exists (what
    ``phevcal calibrate`` writes), else the nominal vehicle.
    Returns ``(VehicleParams, effects_list_of_dicts, info)``.
    """
    from phevcal import refs
    from phevcal.vehicles import load_vehicle

    say = say or (lambda m: None)
    ref = base_plant
    if ref is None and dataset_name and refs.versions("plants", f"{dataset_name}-calibrated"):
        ref = f"{dataset_name}-calibrated"
    if ref is not None:
        from phevcal.plant.artifact import plant_vehicle, read_plant
        info = read_plant(ref)
        m = info["manifest"]
        say(f"physics from plant {m['name']}@{m['version']}")
        veh = plant_vehicle(info)
        return veh, info["effects"], {"base_plant": f"{m['name']}@{m['version']}",
                                      "base_plant_hash": m.get("content_hash"),
                                      "calibration": info["calibration"]}
    say(f"physics: nominal vehicle '{vehicle}' (no calibrated plant; run 'phevcal calibrate' first to use one)")
    return load_vehicle(vehicle), [], {"base_plant": None, "vehicle": vehicle, "calibration": None}


def candidates(prepared, target: str) -> list[str]:
    """Every plant-produced signal present (finite, in every test) as a candidate feature."""
    cols = None
    for t in prepared:
        fr = t["frame"]
        ok = {c for c in fr.columns if c not in NOT_FEATURES and np.issubdtype(fr[c].dtype, np.number)
              and np.all(np.isfinite(fr[c].to_numpy(float)))}
        cols = ok if cols is None else cols & ok
    cols = sorted(cols or [])
    if target == "fuel":
        cols = cols + ["coolant_temp_c"]  # the (corrected) coolant temperature, Eq. 17
    return cols


def selection_frame(prepared, target: str, split: str = "train") -> tuple[pd.DataFrame, str, list[str]]:
    """Rows of the training tests (engine on for fuel) with candidates and the residual column.

    For the fuel residual the coolant candidate is the measured coolant temperature, standing in
    for the corrected one (which needs the coolant model).
    """
    cand = candidates(prepared, target)
    rows = []
    for t in prepared:
        if t["split"] != split:
            continue
        fr = t["frame"]
        df = pd.DataFrame({c: fr[c] for c in cand if c != "coolant_temp_c"})
        if target == "fuel":
            df["coolant_temp_c"] = fr["coolant_meas_c"].to_numpy(float)
            df["residual"] = fr["dm_gps"].to_numpy(float)
            df = df[fr["eng_on"].to_numpy(bool)]
        else:
            df["residual"] = fr["dT_c"].to_numpy(float)
        rows.append(df)
    if not rows:
        raise PhevcalError(f"the {split} split has no tests in it", channel="split",
                           fix="check the cycles recognised for the tests, or pass --split")
    return pd.concat(rows, ignore_index=True), "residual", cand
