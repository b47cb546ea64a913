"""Thermal group of the calibration: thermal mass and heat-transfer coefficients (Eq. 10).

The coolant temperature is simulated with the physics thermal model (``phevcal.physics.thermal``)
driven by each test's logged engine operating point, all training tests at once (batched), and
``least_squares`` fits ``engine.thermal.{mass_kg, radiator_ua_kw_per_k, convection_ua_kw_per_k,
exhaust_heat_frac}`` to the logged coolant temperature. The throttle air flow and lambda command of
the mean-value model come from one replay with the nominal parameters (they do not depend on these
thermal parameters except through the EGR enable threshold, which is ignored here); the fuel's cold
factor (Eq. 2) is evaluated on the simulated coolant at every step, and the coolant is heated by the
waste heat of m^a = (m^d + m^q)/2, as the plant does.

Declared effects (``effects``, e.g. what ``phevcal diagnose`` traced): the replay that provides the
operating point is run *with* them, so their extra fuel (and the fuel of an extra friction torque)
heats the coolant in the simulation and their ``coolant_heat_kw`` adds to the heat balance, as in
the plant. They are evaluated once, along that replay (nominal thermal parameters), and held while
the thermal parameters move -- the same approximation as for the air flow. Without the heat the
model lacks, the thermal mass absorbs it (sample data: 66 kg, truth 90 kg; README of the residual
room has the measurements).

``joint_sensor=True`` fits the coolant sensor lag (``engine.thermal.coolant_sensor_tau_s``) inside
the same least squares, the simulated coolant read through the lag (see :func:`calibrate_sensor`
for why the default is after, not jointly).
"""

from __future__ import annotations


import numpy as np

from phevcal.calibrate.core import _fit_group
from phevcal.physics.thermal import sensor_lag_series

PATHS = ["engine.thermal.mass_kg", "engine.thermal.radiator_ua_kw_per_k", "engine.thermal.convection_ua_kw_per_k",
         "engine.thermal.exhaust_heat_frac"]
BOUNDS = {"engine.thermal.mass_kg": (10.0, 900.0), "engine.thermal.radiator_ua_kw_per_k": (0.01, 19.0),
          "engine.thermal.convection_ua_kw_per_k": (0.0, 1.9), "engine.thermal.exhaust_heat_frac": (0.05, 0.95),
          # optional (``paths``): identifiable only with tests at several ambients / at the thermostat
          "engine.thermal.cabin_heater_kw_per_k": (0.0, 1.0), "engine.thermal.thermostat_open_c": (70.0, 97.0)}


def _inputs(vehicle, ds, tids, frames, dt_s, effects=(), heat_fuel=None):
    from phevcal.physics import engine_mvm as mv
    from phevcal.physics import thermal as tm
    from phevcal.physics.fuel import averaged
    from phevcal.residual.replay import ENG_ON_RPM, replay
    from phevcal.residual.targets import start_conditions

    out = []
    for tid in tids:
        f = frames[tid]
        st = start_conditions(ds, tid, f)
        r = replay(vehicle, f, dt_s=dt_s, start=st, effects=list(effects))
        spd = r["eng_speed_rpm"].to_numpy()
        on = spd > ENG_ON_RPM
        lam = mv.lambda_command(vehicle.engine.mvm, r["eng_torque_nm"].to_numpy(),
                                vehicle.engine_map.max_torque_nm(spd))
        x_fuel = np.zeros(len(r))
        x_heat = np.zeros(len(r))
        if effects:
            # the effects' own fuel: what the replay's m^a holds beyond (m^d + m^q)/2
            m_a = r["fuel_a_gps"].to_numpy(float)
            x_fuel = np.where(on, m_a - np.maximum(averaged(r["fuel_d_gps"].to_numpy(float),
                                                            r["fuel_q_gps"].to_numpy(float)), 0.0), 0.0)
            # the effects' coolant heat: the replay's net heat flow less the balance without it
            t_prev = np.r_[float(st["coolant_temp_c"]), r["coolant_model_c"].to_numpy(float)[:-1]]
            waste = tm.waste_heat_kw(m_a, vehicle.engine.mvm.lhv_kj_per_g, r["eng_power_kw"].to_numpy(float))
            q0 = tm.coolant_heat_flows_kw(vehicle.engine.thermal, waste_kw=waste, coolant_temp_c=t_prev,
                                          ambient_temp_c=r["ambient_temp_c"].to_numpy(float))["q_net_kw"]
            x_heat = r["q_net_kw"].to_numpy(float) - q0
        if heat_fuel is not None and tid in heat_fuel:  # fuel beyond the model's that heats (not reported)
            x_fuel = x_fuel + np.where(on, np.nan_to_num(np.asarray(heat_fuel[tid], float)), 0.0)
        out.append({"m_at": r["throttle_air_gps"].to_numpy(), "lam": lam, "m_q": r["fuel_q_gps"].to_numpy(),
                    "p_kw": r["eng_power_kw"].to_numpy(), "x_fuel": x_fuel, "x_heat": x_heat,
                    "on": on, "amb": r["ambient_temp_c"].to_numpy(),
                    "t0": float(st["coolant_temp_c"]), "meas": f["coolant_temp_c"].to_numpy(float)})
    return out


def _batch(inp):
    B, T = len(inp), max(len(x["meas"]) for x in inp)
    arr = {k: np.zeros((T, B)) for k in ("m_at", "lam", "m_q", "p_kw", "amb", "meas", "x_fuel", "x_heat")}
    on = np.zeros((T, B), bool)
    valid = np.zeros((T, B), bool)
    for b, x in enumerate(inp):
        n = len(x["meas"])
        for k in arr:
            arr[k][:n, b] = x[k]
            arr[k][n:, b] = x[k][-1] if k in ("amb", "lam") else 0.0
        on[:n, b] = x["on"]
        valid[:n, b] = np.isfinite(x["meas"])
    arr["lam"] = np.where(arr["lam"] > 0, arr["lam"], 1.0)
    return arr, on, valid, np.array([x["t0"] for x in inp])


def simulate(vehicle, theta, batch, dt_s, paths=None):
    """The coolant (T, B) with the thermal parameters ``theta`` at ``paths`` (default PATHS)."""
    from phevcal.physics import engine_mvm as mv
    from phevcal.physics import thermal as tm

    arr, on, valid, t0 = batch
    th = vehicle.engine.thermal.model_copy(update={p.split(".")[-1]: float(v) for p, v in zip(paths or PATHS, theta)})
    mvm = vehicle.engine.mvm
    T = arr["m_at"].shape[0]
    t_c = t0.copy()
    out = np.empty_like(arr["m_at"])
    for k in range(T):
        m_d = np.where(on[k], mv.fuel_dynamic_gps(mvm, arr["m_at"][k], arr["lam"][k], t_c), 0.0)
        # the plant heats the coolant with the fuel it reports (Eq. 11, plus the effects' fuel)
        m_a = np.where(on[k], np.maximum(0.5 * (m_d + arr["m_q"][k]), 0.0) + arr["x_fuel"][k], 0.0)
        d = tm.coolant_temp_dot_c_per_s(th, fuel_gps=m_a, lhv_kj_per_g=mvm.lhv_kj_per_g,
                                        eng_power_kw=np.where(on[k], arr["p_kw"][k], 0.0),
                                        coolant_temp_c=t_c, ambient_temp_c=arr["amb"][k],
                                        extra_kw=arr["x_heat"][k])
        t_c = t_c + dt_s * d
        out[k] = t_c
    return out


def calibrate_thermal(vehicle, ds, train, held, frames, *, dt_s=1.0, progress=None, paths=None, effects=(),
                      joint_sensor=False, heat_fuel=None) -> dict:
    """``paths``: the thermal parameters to fit (default all of PATHS); the others stay nominal.

    ``effects``: declared effects of the plant (their fuel and heat enter the simulation, see the
    module doc). ``joint_sensor``: fit the coolant sensor lag in the same least squares (the
    simulated coolant read through it); its record is then among this group's parameters.
    ``heat_fuel``: ``{test id: g/s per step}``, fuel beyond the model's that heats the coolant as
    the model's own does (a hybrid plant's fuel correction, ``phevcal fit-residual --coolant-heat``).
    """
    say = progress or (lambda m: None)
    need = ("coolant_temp_c", "eng_torque_nm", "eng_speed_rpm")
    if any(c not in frames[t] or frames[t][c].isna().all() for t in train for c in need):
        return {"skipped": {"group": "thermal", "reason": "coolant_temp_c / eng_torque_nm missing"}}
    say(f"calibrating thermal on {len(train)} training tests (batched coolant simulation"
        f"{', with ' + str(len(effects)) + ' declared effect(s)' if effects else ''}"
        f"{', sensor lag jointly' if joint_sensor else ''})")
    tr = _batch(_inputs(vehicle, ds, train, frames, dt_s, effects, heat_fuel))
    ho = _batch(_inputs(vehicle, ds, held, frames, dt_s, effects, heat_fuel)) if held else None
    fit_paths = list(paths or PATHS)
    th_now = vehicle.engine.thermal
    all_paths = list(dict.fromkeys(PATHS + [p for p in fit_paths if p != SENSOR_PATH]))
    full0 = {p: float(getattr(th_now, p.split(".")[-1])) for p in all_paths}
    tau0 = float(getattr(th_now, "coolant_sensor_tau_s", 0.0) or 0.0)
    if joint_sensor and SENSOR_PATH not in fit_paths:
        fit_paths.append(SENSOR_PATH)
    theta0 = [full0[p] if p != SENSOR_PATH else (tau0 or 5.0) for p in fit_paths]

    def fun(theta, data):
        full = dict(full0)
        full.update((p, v) for p, v in zip(fit_paths, theta) if p != SENSOR_PATH)
        sim = simulate(vehicle, [full[p] for p in all_paths], data, dt_s, all_paths)
        if SENSOR_PATH in fit_paths:
            sim = sensor_lag_series(sim, float(theta[fit_paths.index(SENSOR_PATH)]), dt_s)
        elif tau0 > 0:  # a vehicle that already has a sensor lag: compare as that sensor reads
            sim = sensor_lag_series(sim, tau0, dt_s)
        arr, _, valid, _ = data
        return (sim - arr["meas"])[valid]

    import phevcal.calibrate.core as core
    saved = dict(core.BOUNDS)
    core.BOUNDS.update(BOUNDS)
    core.BOUNDS[SENSOR_PATH] = SENSOR_BOUNDS
    try:
        res = _fit_group("thermal", fit_paths, fun, theta0, tr, ho, "degC", tol=1e-5)
    finally:
        core.BOUNDS.clear()
        core.BOUNDS.update(saved)
    if SENSOR_PATH in fit_paths:
        res["parameters"][SENSOR_PATH]["nominal"] = tau0
        if tau0 <= 0:  # the start was 5 s (inside the bounds); "before" is the model without a lag
            th_nom = [tau0 if p == SENSOR_PATH else v for p, v in zip(fit_paths, theta0)]
            res["error_before"] = {"train": _err(fun(th_nom, tr)), "held_out": _err(fun(th_nom, ho)) if ho else None}
    if effects:
        res["effects"] = [getattr(e, "name", None) or (e.get("name") if isinstance(e, dict) else repr(e))
                          for e in effects]
    return res


SENSOR_PATH = "engine.thermal.coolant_sensor_tau_s"
SENSOR_BOUNDS = (0.0, 119.0)


def calibrate_sensor(vehicle, ds, train, held, frames, *, dt_s=1.0, progress=None, effects=(),
                     heat_fuel=None) -> dict:
    """The coolant sensor's time constant (``engine.thermal.coolant_sensor_tau_s``), fitted after
    the thermal group with its parameters held: the coolant is simulated once with ``vehicle``'s
    (calibrated) thermal parameters and only the first-order sensor lag is fitted to the logged
    coolant temperature.

    Why after, not jointly: fitted together on the NEDC training tests, the lag trades off against
    the thermal mass (heat the model lacks early in a cold start looks like a slower sensor); on
    the sample data the joint fit gave tau ~20 s (true 8 s) and a worse held-out coolant error than
    the thermal fit alone. Measured and documented in phevcal/residual/README.md.
    """
    say = progress or (lambda m: None)
    need = ("coolant_temp_c", "eng_torque_nm", "eng_speed_rpm")
    if any(c not in frames[t] or frames[t][c].isna().all() for t in train for c in need):
        return {"skipped": {"group": "coolant_sensor", "reason": "coolant_temp_c / eng_torque_nm missing"}}
    say(f"calibrating the coolant sensor lag on {len(train)} training tests")
    th = vehicle.engine.thermal
    theta = [float(getattr(th, p.split(".")[-1])) for p in PATHS]
    sims = {}
    for key, ids in (("train", train), ("held", held)):
        if ids:
            b = _batch(_inputs(vehicle, ds, ids, frames, dt_s, effects, heat_fuel))
            sims[key] = (simulate(vehicle, theta, b, dt_s), b)

    def fun(p, data):
        sim, (arr, _, valid, _) = data
        return (sensor_lag_series(sim, float(p[0]), dt_s) - arr["meas"])[valid]

    import phevcal.calibrate.core as core
    saved = dict(core.BOUNDS)
    core.BOUNDS[SENSOR_PATH] = SENSOR_BOUNDS
    try:
        tau0 = float(getattr(th, "coolant_sensor_tau_s", 0.0)) or 5.0  # a start inside the range (0 = no lag)
        res = _fit_group("coolant_sensor", [SENSOR_PATH], fun, [tau0], sims["train"], sims.get("held"), "degC",
                         tol=1e-6)
    finally:
        core.BOUNDS.clear()
        core.BOUNDS.update(saved)
    rec = res["parameters"][SENSOR_PATH]
    rec["nominal"] = float(getattr(th, "coolant_sensor_tau_s", 0.0))
    # error before = the model without a sensor lag (the nominal 0 s), after = with the fitted lag
    res["error_before"] = {k: _err(fun([rec["nominal"]], sims[k2])) if k2 in sims else None
                           for k, k2 in (("train", "train"), ("held_out", "held"))}
    return res


def _err(r):
    return {"rmse": float(np.sqrt(np.mean(r ** 2))), "mae": float(np.mean(np.abs(r))), "n": int(r.size)}
