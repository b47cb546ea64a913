"""In-process reference runs that a SIL run is checked against.

``offline``: phevcal's offline evaluation of the same strategy on the same plant and trace --
``phevcal.evaluate.rollout.rollout`` with the control room's controllers (``RuleBasedAdapter``,
``ECMSController``, ``AECMSController`` over the route's ``CycleCandidates``) and, for agents,
``phevcal.evaluate.compare.run_agent`` (the training environment). No DBC, no bus, none of the SIL
adapters: it is what ``phevcal evaluate`` computes.

``quantised``: the SIL's own loop and adapters with the controller called in-process through the
DBC's encode/decode (``InProcessTransport``): what the SIL must reproduce *exactly* when no frame is
lost, since the bus adds nothing but the DBC quantisation.
"""

from __future__ import annotations

import numpy as np

from phevcal.sil.bench import InProcessTransport, run_loop
from phevcal.sil.dbc import Codec
from phevcal.sil.strategies import SOC_TARGET_FRAC, make_strategy

KEYS = ("soc_frac", "fuel_rate_gps", "eng_power_kw", "bat_power_kw", "coolant_temp_c", "mode", "eng_on")


def _controller(spec: str, plant):
    name, _, rest = spec.partition(":")
    veh, dt, cc = plant.veh, plant.dt_s, plant.cc
    if name in ("rule-based", "rule_based", "rb"):
        from phevcal.control.strategies import RuleBasedAdapter

        return RuleBasedAdapter(veh, dt_s=dt, soc_target_frac=SOC_TARGET_FRAC)
    if name == "ecms":
        from phevcal.control.strategies import ECMSController

        return ECMSController(veh, float(rest) if rest else 1.0, dt_s=dt, candidates=plant.candidates,
                              p_bat_grid_kw=cc.grid, cycle_candidates=cc)
    if name in ("a-ecms", "aecms"):
        from phevcal.control.aecms import AECMSController

        vals = [float(x) for x in rest.split(",")] if rest else []
        return AECMSController(veh, *vals, soc_ref_frac=SOC_TARGET_FRAC, dt_s=dt, candidates=plant.candidates,
                               p_bat_grid_kw=cc.grid, cycle_candidates=cc)
    return None


def offline(plant, strategy_spec: str, t, v, a, rem) -> dict | None:
    """phevcal's offline evaluation of the strategy (see module doc); None if it has no offline form."""
    from phevcal.evaluate.rollout import rollout

    plant.prepare(v, a)
    name, _, rest = strategy_spec.partition(":")
    demand = plant.demand_kw(v, a)
    if name in ("rl-ecms", "rl", "agent"):
        from phevcal.evaluate.compare import run_agent
        from phevcal.sil.agents import load_policy

        pol, _ = load_policy(rest, plant.handle)
        tr = run_agent(pol, plant.handle, v, a, demand, soc0_frac=plant.soc0, soc_target_frac=SOC_TARGET_FRAC,
                       coolant0_c=plant.coolant0, ambient_c=plant.ambient, dt_s=plant.dt_s)
    else:
        ctrl = _controller(strategy_spec, plant)
        if ctrl is None:
            return None
        tr = rollout(plant.handle.make(plant.dt_s), ctrl, v, a, soc0_frac=plant.soc0, coolant0_c=plant.coolant0,
                     ambient_c=plant.ambient, demand_kw=demand)
    out = {}
    for k in KEYS:
        if k in tr:
            out[k] = np.asarray(tr[k]).reshape(-1).astype(bool if k == "eng_on" else (int if k == "mode" else float))
    out.setdefault("eng_power_kw", np.zeros(v.size))
    out.setdefault("mode", np.full(v.size, -1))
    return out


def quantised(plant, strategy_spec: str, t, v, a, rem, codec: Codec, plant_spec: str) -> dict:
    strategy = make_strategy(strategy_spec, plant.veh, plant_spec).reset()
    tr = InProcessTransport(strategy, codec)
    run = run_loop(plant, t, v, a, rem, tr, codec, preview=tr.preview)
    return run["rec"]
