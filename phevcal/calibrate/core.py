"""Least-squares calibration of the parameters the logs identify (scipy.optimize.least_squares).

Each group is a residual function of a few vehicle parameters (dotted paths into
``VehicleParams.to_dict()``), evaluated on the logged channels of the training tests at the
plant step, so that every group is identified from data the logs really hold:

``manifold`` (Eq. 7)  ``p_int = (c1 m_at + c3 w)/(c2 w)`` on logged intake pressure, throttle
                      air flow and engine speed; c2 is held (only c1/c2 and c3/c2 are identifiable).
``vol_eff`` (Eq. 9)   ``eta_vol = s1 + s2 w + s3 w^3 + s4 p_int`` on logged volumetric efficiency.
``fuel_coolant`` (Eq. 2)  mu, xi of the cold-enrichment term on measured fuel rate against
                      ``m_at/(lambda L_th) [1 + mu ((T* - T)/(T* - T0))^xi]`` (logged air, lambda, coolant).
``road``              crr, cd from the traction power balance ``(sum of machine and engine shaft
                      power) * gear efficiency = (m k a + crr m g + 0.5 rho cd A v^2) v`` on steps
                      with positive traction above 3 m/s (no friction braking).
``fuel_map_scale``    one factor k with ``m_meas = k m^q(logged speed, torque)`` on warm, running
                      steps, written into the plant as ``engine.fuel_map_scale`` (the nominal
                      parameter file holds 1.0: the data-sheet map unscaled).
``thermal`` (Eq. 10)  thermal mass and heat-transfer coefficients by simulating the coolant
                      with the physics thermal model driven by the logged engine -- only when
                      the physics room offers a replay (phevcal.residual.targets).

Uncertainty: ``cov = s^2 (J^T J)^-1`` with ``s^2 = RSS / (n - p)`` at the optimum; the standard
error of each parameter is reported with its value. Error before/after: RMSE and MAE of each
group's residual with the nominal and the fitted parameters, on the training tests and on the
held-out (validation + test) tests.
"""

from __future__ import annotations

import copy
import math

import numpy as np
from scipy.optimize import least_squares

from phevcal.errors import PhevcalError

RADPS_PER_RPM = 2 * math.pi / 60


def get_path(d: dict, path: str):
    cur = d
    for k in path.split("."):
        cur = cur[k]
    return cur


def set_path(d: dict, path: str, value):
    keys = path.split(".")
    cur = d
    for k in keys[:-1]:
        cur = cur[k]
    cur[keys[-1]] = value


def apply_calibration(vdict: dict, cal: dict) -> dict:
    """A copy of the vehicle dict with the calibrated (applied) parameters set.

    ``vdict`` is ``VehicleParams.to_dict()`` (parameters under ``"spec"``) or the spec itself.
    """
    out = copy.deepcopy(vdict)
    spec = out["spec"] if "spec" in out else out
    for path, rec in (cal.get("parameters") or {}).items():
        if rec.get("applied", True):
            set_path(spec, path, float(rec["value"]))
    return out


# ---------------------------------------------------------------------------------------------
# groups: name -> (parameter paths, channels needed, residual builder)
# a builder returns (fun(theta, frame) -> residual vector, row-mask(frame), unit)
# ---------------------------------------------------------------------------------------------

def _manifold(vd):
    c2 = float(get_path(vd, "engine.mvm.c2"))

    def fun(th, f):
        c1, c3 = th
        w = f["eng_speed_rpm"] * RADPS_PER_RPM
        return (c1 * f["throttle_air_gps"] + c3 * w) / (c2 * w) - f["intake_press_kpa"]

    def mask(f):
        return (f["eng_speed_rpm"] > 800) & np.isfinite(f["intake_press_kpa"])

    return fun, mask, "kPa"


def _vol_eff(vd):
    def fun(th, f):
        s1, s2, s3, s4 = th
        w = f["eng_speed_rpm"] * RADPS_PER_RPM
        return s1 + s2 * w + s3 * w ** 3 + s4 * f["intake_press_kpa"] - f["vol_eff_frac"]

    return fun, (lambda f: f["eng_speed_rpm"] > 800), "-"


def _fuel_coolant(vd):
    mvm = vd["engine"]["mvm"]
    ts, t0, lth = float(mvm["coolant_target_c"]), float(mvm["coolant_cold_ref_c"]), float(mvm["stoich_afr"])

    def fun(th, f):
        mu, xi = th
        x = np.clip((ts - f["coolant_temp_c"]) / (ts - t0), 0.0, None)
        base = f["throttle_air_gps"] / (np.maximum(f["lambda_ratio"], 0.5) * lth)
        return base * (1.0 + mu * x ** max(xi, 1e-3)) - f["fuel_rate_gps"]

    def mask(f):
        return (f["eng_speed_rpm"] > 800) & (f["fuel_rate_gps"] > 0.05)

    return fun, mask, "g/s"


def _road(vd):
    m = float(vd["vehicle"]["mass_kg"]) * float(vd["vehicle"].get("inertia_mass_factor", 1.0))
    mass = float(vd["vehicle"]["mass_kg"])
    rho = float(vd["road"].get("air_density_kgpm3", 1.2))
    g = float(vd["road"].get("gravity_mps2", 9.81))
    area = float(vd["road"]["frontal_area_m2"])
    eff = float(vd["driveline"].get("gear_efficiency_frac", 1.0))

    def shaft_kw(f):
        p = f["eng_torque_nm"] * f["eng_speed_rpm"] * RADPS_PER_RPM
        p = p + f["gen_torque_nm"] * f["gen_speed_rpm"] * RADPS_PER_RPM
        p = p + f["mot_torque_nm"] * f["mot_speed_rpm"] * RADPS_PER_RPM
        return p / 1000.0

    def fun(th, f):
        crr, cd = th
        v = f["veh_speed_mps"]
        force = m * f["accel_mps2"] + crr * mass * g + 0.5 * rho * cd * area * v * v
        return force * v / 1000.0 - shaft_kw(f) * eff

    def mask(f):
        return (f["veh_speed_mps"] > 3.0) & (shaft_kw(f) > 2.0)

    return fun, mask, "kW"


def _fuel_map(vd, engine_map):
    k0 = float(vd["engine"].get("fuel_map_scale", 1.0))  # the scale already inside engine_map

    def fun(th, f):
        (k,) = th
        return (k / k0) * engine_map.fuel_rate_gps(f["eng_speed_rpm"], f["eng_torque_nm"]) - f["fuel_rate_gps"]

    def mask(f):
        return (f["eng_speed_rpm"] > 800) & (f["coolant_temp_c"] > 75) & (f["fuel_rate_gps"] > 0.05)

    return fun, mask, "g/s"


GROUPS = {
    "manifold": (["engine.mvm.c1", "engine.mvm.c3"],
                 ["eng_speed_rpm", "throttle_air_gps", "intake_press_kpa"], _manifold),
    "vol_eff": (["engine.mvm.s1", "engine.mvm.s2", "engine.mvm.s3", "engine.mvm.s4"],
                ["eng_speed_rpm", "intake_press_kpa", "vol_eff_frac"], _vol_eff),
    "fuel_coolant": (["engine.mvm.mu", "engine.mvm.xi"],
                     ["eng_speed_rpm", "throttle_air_gps", "lambda_ratio", "coolant_temp_c", "fuel_rate_gps"],
                     _fuel_coolant),
    "road": (["road.crr", "road.cd"],
             ["veh_speed_mps", "eng_torque_nm", "eng_speed_rpm", "gen_torque_nm", "gen_speed_rpm",
              "mot_torque_nm", "mot_speed_rpm"], _road),
    "fuel_map_scale": (["engine.fuel_map_scale"], ["eng_speed_rpm", "eng_torque_nm", "coolant_temp_c", "fuel_rate_gps"],
                       None),
}
NOT_APPLIED: set = set()  # groups/paths fitted but only reported (none since the map scale became a field)
BOUNDS = {"engine.mvm.mu": (0.0, 2.0), "engine.mvm.xi": (0.05, 5.0), "road.crr": (0.0, 0.05),
          "road.cd": (0.05, 1.0), "engine.mvm.c1": (1e-3, np.inf), "engine.mvm.c3": (0.0, 50.0),
          "engine.fuel_map_scale": (0.31, 2.99)}


def _stack(frames, cols, mask_fn):
    parts = {c: [] for c in cols}
    for f in frames:
        sub = {c: f[c].to_numpy(float) for c in cols}
        if "veh_speed_mps" in cols:
            t = f["time_s"].to_numpy(float) if "time_s" in f else np.arange(len(f), dtype=float)
            sub["accel_mps2"] = np.gradient(sub["veh_speed_mps"], t) if len(t) > 1 else np.zeros(len(t))
        m = np.asarray(mask_fn(sub), bool)
        m &= np.all(np.isfinite(np.stack([sub[c] for c in cols])), axis=0)
        for c in sub:
            parts.setdefault(c, []).append(sub[c][m])
    return {c: np.concatenate(v) if v else np.zeros(0) for c, v in parts.items()}


def _fit_group(name, paths, fun, theta0, train, held, unit, tol=1e-8):
    lo = [BOUNDS.get(p, (-np.inf, np.inf))[0] for p in paths]
    hi = [BOUNDS.get(p, (-np.inf, np.inf))[1] for p in paths]
    th0 = np.clip(np.asarray(theta0, float), np.asarray(lo) + 1e-12, np.asarray(hi) - 1e-12)
    scale = np.where(np.abs(th0) > 0, np.abs(th0), 1.0)

    def f(z):
        return fun(z * scale, train)

    sol = least_squares(f, th0 / scale, bounds=(np.asarray(lo) / scale, np.asarray(hi) / scale),
                        method="trf", x_scale="jac", ftol=tol, xtol=tol, gtol=tol)
    theta = sol.x * scale
    n, p = sol.fun.size, len(paths)
    rss = float(np.sum(sol.fun ** 2))
    J = sol.jac / scale[None, :]
    try:
        cov = (rss / max(n - p, 1)) * np.linalg.inv(J.T @ J)
        se = np.sqrt(np.clip(np.diag(cov), 0, None))
        corr = cov / np.outer(se, se) if np.all(se > 0) else None
    except np.linalg.LinAlgError:
        se, corr = np.full(p, np.nan), None

    def err(th, data):
        if data is None or (isinstance(data, dict) and not len(next(iter(data.values())))):
            return None
        r = fun(np.asarray(th, float), data)
        if r.size == 0:
            return None
        return {"rmse": float(np.sqrt(np.mean(r ** 2))), "mae": float(np.mean(np.abs(r))), "n": int(r.size)}

    return {"group": name, "unit": unit, "n_rows": int(n), "converged": bool(sol.success),
            "parameters": {pth: {"value": float(v), "std_err": float(s), "nominal": float(v0),
                                 "applied": pth not in NOT_APPLIED and name not in NOT_APPLIED}
                           for pth, v, s, v0 in zip(paths, theta, se, theta0)},
            "param_corr": None if corr is None else np.round(corr, 4).tolist(),
            "error_before": {"train": err(theta0, train), "held_out": err(theta0, held)},
            "error_after": {"train": err(theta, train), "held_out": err(theta, held)}}


def calibrate(vdict: dict, train_frames, held_frames=(), *, groups=None, engine_map=None,
              min_rows: int = 20, progress=None) -> dict:
    """Fit every group whose channels the logs carry; return the calibration record.

    ``vdict``: the nominal ``VehicleParams.to_dict()``. Frames: per-test DataFrames at the plant
    step (canonical channels). Groups whose channels are missing are listed as skipped with the
    reason; nothing is invented.
    """
    say = progress or (lambda m: None)
    if not train_frames:
        raise PhevcalError("no training tests to calibrate on", channel="split",
                           fix="check the split (NEDC-like tests train by default) or pass --split")
    chosen = list(groups or GROUPS)
    unknown = [g for g in chosen if g not in GROUPS]
    if unknown:
        raise PhevcalError(f"unknown calibration group(s) {unknown}", fix=f"use {', '.join(GROUPS)}")
    results, skipped, params = [], [], {}
    for g in chosen:
        paths, cols, builder = GROUPS[g]
        miss = sorted({c for c in cols for f in train_frames if c not in f.columns})
        if miss:
            skipped.append({"group": g, "reason": f"channels missing from the logs: {miss}"})
            continue
        if g == "fuel_map_scale":
            if engine_map is None:
                skipped.append({"group": g, "reason": "no engine map given"})
                continue
            fun, mask, unit = _fuel_map(vdict, engine_map)
            theta0 = [float(vdict["engine"].get("fuel_map_scale", 1.0))]
        else:
            fun, mask, unit = builder(vdict)
            theta0 = [float(get_path(vdict, p)) for p in paths]
        train = _stack(train_frames, cols, mask)
        if len(train[cols[0]]) < max(min_rows, 3 * len(paths)):
            skipped.append({"group": g, "reason": f"only {len(train[cols[0]])} usable rows in the training tests"})
            continue
        held = _stack(held_frames, cols, mask) if held_frames and not any(
            c not in f.columns for c in cols for f in held_frames) else None
        say(f"calibrating {g} on {len(train[cols[0]])} rows")
        r = _fit_group(g, paths, fun, theta0, train, held, unit)
        results.append(r)
        params.update(r["parameters"])
    return {"groups": results, "skipped": skipped, "parameters": params}
