"""Thermal group of the calibration: thermal mass and heat-transfer coefficients (Eq. 10).

The coolant temperature is simulated with the physics thermal model (``phevcal.physics.thermal``)
driven by each test's logged engine operating point, all training tests at once (batched), and
``least_squares`` fits ``engine.thermal.{mass_kg, radiator_ua_kw_per_k, convection_ua_kw_per_k,
exhaust_heat_frac}`` to the logged coolant temperature. The throttle air flow and lambda command of
the mean-value model come from one replay with the nominal parameters (they do not depend on these
thermal parameters except through the EGR enable threshold, which is ignored here); the fuel's cold
factor (Eq. 2) is evaluated on the simulated coolant at every step, and the coolant is heated by the
waste heat of m^a = (m^d + m^q)/2, as the plant does.
"""

from __future__ import annotations


import numpy as np

from phevcal.calibrate.core import _fit_group

PATHS = ["engine.thermal.mass_kg", "engine.thermal.radiator_ua_kw_per_k", "engine.thermal.convection_ua_kw_per_k",
         "engine.thermal.exhaust_heat_frac"]
BOUNDS = {"engine.thermal.mass_kg": (10.0, 900.0), "engine.thermal.radiator_ua_kw_per_k": (0.01, 19.0),
          "engine.thermal.convection_ua_kw_per_k": (0.0, 1.9), "engine.thermal.exhaust_heat_frac": (0.05, 0.95)}


def _inputs(vehicle, ds, tids, frames, dt_s):
    from phevcal.physics import engine_mvm as mv
    from phevcal.residual.replay import ENG_ON_RPM, replay
    from phevcal.residual.targets import start_conditions

    out = []
    for tid in tids:
        f = frames[tid]
        st = start_conditions(ds, tid, f)
        r = replay(vehicle, f, dt_s=dt_s, start=st)
        spd = r["eng_speed_rpm"].to_numpy()
        lam = mv.lambda_command(vehicle.engine.mvm, r["eng_torque_nm"].to_numpy(),
                                vehicle.engine_map.max_torque_nm(spd))
        out.append({"m_at": r["throttle_air_gps"].to_numpy(), "lam": lam, "m_q": r["fuel_q_gps"].to_numpy(), "p_kw": r["eng_power_kw"].to_numpy(),
                    "on": spd > ENG_ON_RPM, "amb": r["ambient_temp_c"].to_numpy(),
                    "t0": float(st["coolant_temp_c"]), "meas": f["coolant_temp_c"].to_numpy(float)})
    return out


def _batch(inp):
    B, T = len(inp), max(len(x["meas"]) for x in inp)
    arr = {k: np.zeros((T, B)) for k in ("m_at", "lam", "m_q", "p_kw", "amb", "meas")}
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


def simulate(vehicle, theta, batch, dt_s):
    from phevcal.physics import engine_mvm as mv
    from phevcal.physics import thermal as tm

    arr, on, valid, t0 = batch
    th = vehicle.engine.thermal.model_copy(update={p.split(".")[-1]: float(v) for p, v in zip(PATHS, theta)})
    mvm = vehicle.engine.mvm
    T = arr["m_at"].shape[0]
    t_c = t0.copy()
    out = np.empty_like(arr["m_at"])
    for k in range(T):
        m_d = np.where(on[k], mv.fuel_dynamic_gps(mvm, arr["m_at"][k], arr["lam"][k], t_c), 0.0)
        m_a = 0.5 * (m_d + arr["m_q"][k])  # the plant heats the coolant with the fuel it reports (Eq. 11)
        d = tm.coolant_temp_dot_c_per_s(th, fuel_gps=m_a, lhv_kj_per_g=mvm.lhv_kj_per_g,
                                        eng_power_kw=np.where(on[k], arr["p_kw"][k], 0.0),
                                        coolant_temp_c=t_c, ambient_temp_c=arr["amb"][k])
        t_c = t_c + dt_s * d
        out[k] = t_c
    return out


def calibrate_thermal(vehicle, ds, train, held, frames, *, dt_s=1.0, progress=None, paths=None) -> dict:
    """``paths``: the thermal parameters to fit (default all of PATHS); the others stay nominal."""
    say = progress or (lambda m: None)
    need = ("coolant_temp_c", "eng_torque_nm", "eng_speed_rpm")
    if any(c not in frames[t] or frames[t][c].isna().all() for t in train for c in need):
        return {"skipped": {"group": "thermal", "reason": "coolant_temp_c / eng_torque_nm missing"}}
    say(f"calibrating thermal on {len(train)} training tests (batched coolant simulation)")
    tr = _batch(_inputs(vehicle, ds, train, frames, dt_s))
    ho = _batch(_inputs(vehicle, ds, held, frames, dt_s)) if held else None
    fit_paths = list(paths or PATHS)
    full0 = {p: float(getattr(vehicle.engine.thermal, p.split(".")[-1])) for p in PATHS}
    theta0 = [full0[p] for p in fit_paths]

    def fun(theta, data):
        full = dict(full0)
        full.update(zip(fit_paths, theta))
        sim = simulate(vehicle, [full[p] for p in PATHS], data, dt_s)
        arr, _, valid, _ = data
        return (sim - arr["meas"])[valid]

    import phevcal.calibrate.core as core
    saved = dict(core.BOUNDS)
    core.BOUNDS.update(BOUNDS)
    try:
        res = _fit_group("thermal", fit_paths, fun, theta0, tr, ho, "degC", tol=1e-5)
    finally:
        core.BOUNDS.clear()
        core.BOUNDS.update(saved)
    return res


SENSOR_PATH = "engine.thermal.coolant_sensor_tau_s"


def _lag(sim, tau, dt_s):
    """The simulated coolant (T, B) through a first-order sensor of time constant tau (s)."""
    if tau <= 0:
        return sim
    a = 1.0 - np.exp(-dt_s / tau)
    out = np.empty_like(sim)
    s = sim[0].copy()
    for k in range(sim.shape[0]):
        s = s + a * (sim[k] - s)
        out[k] = s
    return out


def calibrate_sensor(vehicle, ds, train, held, frames, *, dt_s=1.0, progress=None) -> dict:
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
            b = _batch(_inputs(vehicle, ds, ids, frames, dt_s))
            sims[key] = (simulate(vehicle, theta, b, dt_s), b)

    def fun(p, data):
        sim, (arr, _, valid, _) = data
        return (_lag(sim, float(p[0]), dt_s) - arr["meas"])[valid]

    import phevcal.calibrate.core as core
    saved = dict(core.BOUNDS)
    core.BOUNDS[SENSOR_PATH] = (0.0, 119.0)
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
