"""In-process reference runs that a SIL run is checked against.

``offline``: the strategy as the control room offers it (``RuleBasedController.act``,
``ecms_split`` with a constant lambda, ``AECMSController.act``), called directly on the plant's
exact state -- no DBC, no bus, none of the SIL adapters. This is a minimal rollout loop kept in
this room (no evaluation rollout is shared yet); it uses the same plant, cycle and initial state.

``quantised``: the SIL's own loop and adapters with the controller called in-process through
the DBC's encode/decode (``InProcessTransport``): what the SIL must reproduce *exactly* when no
frame is lost, because the bus adds nothing but the DBC quantisation.
"""

from __future__ import annotations

import numpy as np

from phevcal.sil.bench import InProcessTransport, run_loop
from phevcal.sil.dbc import Codec
from phevcal.sil.strategies import make_strategy


def _f(x):
    return float(np.asarray(x, float).reshape(-1)[0])


def offline_controller(spec: str, veh, plant):
    """The control room's controller for a strategy spec: obs -> (p_bat_req_kw, mode_req)."""
    name, _, rest = spec.partition(":")
    if name in ("rule-based", "rule_based", "rb"):
        from phevcal.control.rule_based import RuleBasedController

        c = RuleBasedController(veh).reset()
        return lambda obs: c.act(obs)
    if name == "ecms":
        from phevcal.control.ecms import ecms_split

        lam = float(rest) if rest else 1.0

        def act(obs):
            o = ecms_split(veh, obs["veh_speed_mps"], obs["accel_mps2"], obs["soc_frac"], lam, dt_s=plant.dt_s,
                           candidates=plant.candidates)
            return o["p_bat_kw"], o["mode"]
        return act
    if name in ("a-ecms", "aecms"):
        from phevcal.control.aecms import AECMSController

        vals = [float(x) for x in rest.split(",")] if rest else []
        c = AECMSController(veh, *vals, dt_s=plant.dt_s, candidates=plant.candidates).reset()
        return lambda obs: c.act(obs)
    return None


def offline(plant, strategy_spec: str, t, v, a, dist) -> dict | None:
    """Unquantised in-process rollout; None when the strategy has no offline form here."""
    act = offline_controller(strategy_spec, plant.veh, plant)
    if act is None:
        return None
    plant.reset()
    soc = float(getattr(plant, "soc0", 0.34))
    coolant = float(getattr(plant, "coolant0", 90.0))
    n = v.size
    rec = {k: np.zeros(n) for k in ("soc_frac", "fuel_rate_gps", "eng_power_kw", "bat_power_kw", "coolant_temp_c")}
    rec["mode"] = np.zeros(n, dtype=int)
    eng_on = False
    for k in range(n):
        obs = {"veh_speed_mps": v[k], "speed_mps": v[k], "accel_mps2": a[k], "soc_frac": soc,
               "demand_power_kw": plant.demand_power_kw(v[k], a[k]), "coolant_temp_c": coolant,
               "eng_on": eng_on, "time_s": t[k], "remaining_distance_m": max(0.0, dist[-1] - dist[k])}
        p_bat, mode = act(obs)
        out = plant.step(v[k], a[k], _f(p_bat), None if mode is None else int(_f(mode)))
        soc = float(out["soc_frac"])
        coolant = float(out.get("coolant_temp_c", coolant))
        eng_on = bool(out.get("eng_on", False))
        rec["soc_frac"][k] = soc
        rec["fuel_rate_gps"][k] = float(out["fuel_rate_gps"])
        rec["eng_power_kw"][k] = float(out.get("eng_power_kw", 0.0))
        rec["bat_power_kw"][k] = float(out.get("bat_power_kw", np.nan))
        rec["coolant_temp_c"][k] = coolant
        rec["mode"][k] = int(out.get("mode", 0))
    return rec


def quantised(plant, strategy_spec: str, t, v, a, dist, codec: Codec, *, preview_n=30, preview_dt_s=1.0) -> dict:
    strategy = make_strategy(strategy_spec, plant.veh).reset()
    run = run_loop(plant, t, v, a, dist, InProcessTransport(strategy, codec), codec, preview_n=preview_n,
                   preview_dt_s=preview_dt_s)
    return run["rec"]
