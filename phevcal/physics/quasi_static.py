"""The vectorised quasi-static kernel ECMS and DP use (docs/CONTRACTS.md).

``evaluate_candidates(veh, speed_mps, accel_mps2, p_bat_kw, soc_frac)``: inputs broadcast (for
example speed (N,1) against a battery-power grid (1,K)); for every candidate the four modes of
Eq. (1) are solved (phevcal.physics.powertrain.solve_for_battery_power) and the feasible one with the
least fuel is kept. Coolant is taken warm (fuel = quasi-static map ṁ^q), as DP represents it.
"""

from __future__ import annotations

import numpy as np

from phevcal.physics import battery as _bat
from phevcal.physics.powertrain import ALL_MODES, S1, S2, best_mode, pick, solve_for_battery_power
from phevcal.physics.road_load import wheel_demand

KEYS = ("fuel_rate_gps", "mode", "eng_speed_rpm", "eng_torque_nm", "eng_power_kw", "p_bat_kw", "feasible",
        "soc_dot_per_s", "gen_speed_rpm", "gen_torque_nm", "gen_power_kw", "mot_speed_rpm", "mot_torque_nm",
        "mot_power_kw", "unmet_power_kw", "brake_power_kw", "eng_on", "clutch_s1", "clutch_s2")


def evaluate_candidates(veh, speed_mps, accel_mps2, p_bat_kw, soc_frac, *, grade_rad=0.0, modes=None,
                        aux_kw=None, eng_torque_loss_nm=0.0, backend="auto") -> dict:
    """Best feasible mode per candidate battery power; returns a dict of arrays of the broadcast shape.

    ``modes``: optional subset of mode numbers to consider (default all four). A candidate with no
    feasible mode has ``feasible = False`` (and fuel/operating point of the least-violating mode).
    ``backend``: "auto" uses the compiled twin of the mode solve (phevcal.physics._kernel, the same
    arithmetic; tests check both agree) when numba is there and no ``modes`` subset or engine
    torque loss is asked for; "numpy" forces the reference path.
    """
    v, a, p, soc = np.broadcast_arrays(*(np.asarray(x, float) for x in (speed_mps, accel_mps2, p_bat_kw, soc_frac)))
    dem = wheel_demand(veh, v, a, grade_rad)
    use_kernel = backend != "numpy" and modes is None and not np.any(eng_torque_loss_nm)
    if use_kernel:
        from phevcal.physics import _kernel
        use_kernel = _kernel.HAVE_NUMBA
    if use_kernel:
        return _evaluate_kernel(veh, v, p, soc, dem, aux_kw)
    m = ALL_MODES if modes is None else np.asarray(sorted(modes))
    ex = (...,) + (None,)
    r = solve_for_battery_power(veh, dem["wheel_speed_radps"][ex], dem["torque_nm"][ex], p[ex], m,
                                aux_kw=aux_kw, soc_frac=soc[ex], eng_torque_loss_nm=eng_torque_loss_nm)
    k = best_mode(r)
    sel = pick({kk: r[kk] for kk in r if kk not in ("limit_flags", "limits_ok", "eng_ok", "eng_power_req_kw")}, k, m.size)
    mode = m[k]
    sel["mode"] = mode
    sel["clutch_s1"], sel["clutch_s2"] = S1[mode], S2[mode]
    sel["soc_dot_per_s"] = _bat.soc_dot_per_s(veh.battery, sel["p_bat_kw"], soc)
    sel["demand_power_kw"] = dem["power_kw"]
    return sel


_KCOLS = ("eng_speed_rpm", "eng_torque_nm", "eng_power_kw", "gen_speed_rpm", "gen_torque_nm", "gen_power_kw",
          "mot_speed_rpm", "mot_torque_nm", "mot_power_kw", "p_bat_kw", "unmet_power_kw", "brake_power_kw",
          "fuel_rate_gps")


def _evaluate_kernel(veh, v, p, soc, dem, aux_kw):
    from phevcal.physics import _kernel
    cache = veh.__dict__.setdefault("_qs_kernel_tabs", {})
    key = None if aux_kw is None else float(aux_kw)
    if key not in cache:
        cache[key] = _kernel.pack(veh, aux_kw=aux_kw)
    shape = v.shape
    n = v.size
    eta = veh.driveline.gear_efficiency_frac
    tw = dem["torque_nm"].reshape(-1)
    t_sh = np.where(tw > 0, tw / eta, tw * eta)
    of, ob, oi = np.empty((13, n)), np.empty((6, n), bool), np.empty(n, np.int64)
    _kernel.solve_modes(np.ascontiguousarray(dem["wheel_speed_radps"].reshape(-1)), t_sh,
                        np.ascontiguousarray(p.reshape(-1)), np.ascontiguousarray(soc.reshape(-1)),
                        np.full(n, -1, np.int64), *cache[key], of, ob, oi)
    sel = {name: of[i].reshape(shape) for i, name in enumerate(_KCOLS)}
    mode = oi.reshape(shape)
    sel["feasible"] = ob[0].reshape(shape)
    sel["mode"] = mode
    sel["eng_on"] = mode != 0
    sel["clutch_s1"], sel["clutch_s2"] = S1[mode], S2[mode]
    sel["soc_dot_per_s"] = _bat.soc_dot_per_s(veh.battery, sel["p_bat_kw"], soc)
    sel["demand_power_kw"] = dem["power_kw"]
    return sel
