"""Run a supervisory controller over a cycle on a plant and collect the trace.

Step convention (the same for every strategy): the cycle is resampled to the plant step ``dt_s``;
step k goes from sample k to k+1 with speed ``(v_k + v_{k+1})/2`` and acceleration
``(v_{k+1} - v_k)/dt``, so the distance driven equals the trace's trapezoidal distance.

Controllers follow one small protocol::

    ctrl.reset(soc0_frac=..., batch=...)        # optional keywords
    p_bat_req_kw, mode_req = ctrl.act(obs)      # obs: dict, see ``observation``

Plants follow the PhysicsPlant contract (docs/CONTRACTS.md): ``reset(soc_frac=, coolant_temp_c=,
ambient_temp_c=)`` and ``step(speed_mps, accel_mps2, p_bat_req_kw, mode_req)`` returning a dict of
channels. ``QuasiStaticPlant`` is the same interface over the quasi-static kernel (coolant warm,
no dynamics): DP's representation, used for fast batched tuning.
"""

from __future__ import annotations

import numpy as np

TRACE_KEYS = ("fuel_rate_gps", "soc_frac", "eng_on", "bat_power_kw", "eng_power_kw", "unmet_power_kw",
              "limit_violation", "mode", "coolant_temp_c", "eng_speed_rpm", "eng_torque_nm", "demand_power_kw",
              "mot_power_kw", "gen_power_kw")


def cycle_steps(cycle, dt_s: float = 1.0):
    """(speed_mps, accel_mps2) per plant step; see the module docstring."""
    c = cycle.resample(dt_s) if abs(float(np.median(np.diff(cycle.time_s))) - dt_s) > 1e-9 else cycle
    v = np.asarray(c.speed_mps, float)
    return 0.5 * (v[1:] + v[:-1]), np.diff(v) / dt_s


def default_demand_fn(veh):
    from phevcal.physics import road_load

    def f(speed_mps, accel_mps2):
        return np.asarray(road_load.wheel_demand(veh, speed_mps, accel_mps2)["power_kw"], float)
    return f


class QuasiStaticPlant:
    """The plant interface over ``evaluate_candidates`` (warm coolant, map fuel; batched by shape)."""

    def __init__(self, veh, dt_s: float = 1.0, candidates=None, soc_bounds=None):
        if candidates is None:
            from phevcal.physics.quasi_static import evaluate_candidates as candidates
        self.veh, self.dt_s, self.candidates = veh, float(dt_s), candidates
        self.soc = None

    def reset(self, soc_frac=0.34, coolant_temp_c=90.0, ambient_temp_c=25.0, **_):
        self.soc = np.asarray(soc_frac, float).copy()
        self.coolant = coolant_temp_c
        return self

    def step(self, speed_mps, accel_mps2, p_bat_req_kw, mode_req=None):
        c = self.candidates(self.veh, speed_mps, accel_mps2, np.asarray(p_bat_req_kw, float), self.soc)
        self.soc = self.soc + np.asarray(c["soc_dot_per_s"]) * self.dt_s
        eng_on = np.asarray(c["fuel_rate_gps"]) > 0
        return {"fuel_rate_gps": c["fuel_rate_gps"], "soc_frac": self.soc.copy(), "eng_on": eng_on,
                "bat_power_kw": c["p_bat_kw"], "eng_power_kw": c["eng_power_kw"],
                "unmet_power_kw": np.zeros_like(self.soc), "limit_violation": ~np.asarray(c["feasible"], bool),
                "mode": c["mode"], "coolant_temp_c": np.full_like(self.soc, 90.0),
                "eng_speed_rpm": c.get("eng_speed_rpm"), "eng_torque_nm": c.get("eng_torque_nm")}


def observation(k, speed, accel, demand, prev, soc0, dt_s, n_steps, dist_rem_m):
    return {"t_index": k, "n_steps": n_steps, "dt_s": dt_s, "veh_speed_mps": speed[k], "accel_mps2": accel[k],
            "demand_power_kw": demand[k], "soc_frac": prev.get("soc_frac", soc0),
            "coolant_temp_c": prev.get("coolant_temp_c", 90.0), "eng_on": prev.get("eng_on", False),
            "eng_power_kw": prev.get("eng_power_kw", 0.0), "dist_rem_m": dist_rem_m[k]}


def rollout(plant, controller, speed_mps, accel_mps2, *, soc0_frac=0.34, coolant0_c=90.0, ambient_c=25.0,
            demand_kw=None, batch=None, keep=TRACE_KEYS, on_step=None):
    """Drive the per-step trace with ``controller`` on ``plant``; return a dict of arrays (T, [B])."""
    speed = np.asarray(speed_mps, float)
    accel = np.asarray(accel_mps2, float)
    n = speed.size
    dt = float(plant.dt_s)
    if demand_kw is None:
        demand_kw = default_demand_fn(plant.veh)(speed, accel)
    soc0 = soc0_frac if batch is None else np.full(batch, soc0_frac, float)
    plant.reset(soc_frac=soc0, coolant_temp_c=coolant0_c, ambient_temp_c=ambient_c)
    if hasattr(controller, "reset"):
        controller.reset(soc0_frac=soc0_frac, batch=batch)
    dist_rem = np.cumsum((speed * dt)[::-1])[::-1]
    prev: dict = {}
    rec = {k: [] for k in keep}
    extra = {"lambda": []}
    for k in range(n):
        obs = observation(k, speed, accel, demand_kw, prev, soc0, dt, n, dist_rem)
        if batch is not None:
            for key in ("veh_speed_mps", "accel_mps2", "demand_power_kw"):
                obs[key] = np.full(batch, obs[key])
        p_req, mode_req = controller.act(obs)
        if batch is None:
            p_req = float(np.asarray(p_req).reshape(-1)[0])
            mode_req = None if mode_req is None else int(np.asarray(mode_req).reshape(-1)[0])
        out = plant.step(obs["veh_speed_mps"], obs["accel_mps2"], p_req, mode_req)
        out.setdefault("demand_power_kw", obs["demand_power_kw"])
        for key in keep:
            val = out.get(key)
            if val is None:
                val = np.nan
            elif batch is None:
                val = np.asarray(val).reshape(-1)[0]
            rec[key].append(np.asarray(val))
        last = getattr(controller, "last", None) or {}
        if "lambda" in last:
            extra["lambda"].append(np.asarray(last["lambda"]))
        prev = out
        if on_step is not None:
            on_step(k, obs, out)
    res = {k: np.asarray(v) for k, v in rec.items()}
    if extra["lambda"]:
        res["lambda"] = np.asarray(extra["lambda"])
    res["soc_start_frac"] = soc0_frac
    return res
