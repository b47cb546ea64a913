"""Adapter: the few vehicle quantities the controllers and scorers need, read from VehicleParams.

Kept in one place so that a renamed field in ``phevcal.vehicles`` is fixed here only.
"""

from __future__ import annotations


def _get(obj, *names, default=None):
    for n in names:
        cur = obj
        ok = True
        for part in n.split("."):
            if hasattr(cur, part):
                cur = getattr(cur, part)
            elif isinstance(cur, dict) and part in cur:
                cur = cur[part]
            else:
                ok = False
                break
        if ok and cur is not None:
            return cur
    if default is not None:
        return default
    raise AttributeError(f"vehicle parameters have none of {names}")


def eta_ref(veh) -> float:
    """Engine peak brake efficiency (fraction): eta_ref of the ECMS Hamiltonian and of SOC correction."""
    e = _get(veh, "engine_map.peak_efficiency", "eta_ref")
    return float(e() if callable(e) else e)


def capacity_ah(veh) -> float:
    return float(_get(veh, "battery.capacity_ah"))


def nominal_voltage_v(veh) -> float:
    return float(_get(veh, "battery.nominal_voltage_v"))


def soc_limits(veh) -> tuple[float, float]:
    lo = float(_get(veh, "battery.soc_min_frac", "battery.soc_min", default=0.2))
    hi = float(_get(veh, "battery.soc_max_frac", "battery.soc_max", default=0.9))
    return lo, hi


def soc_target(veh) -> float:
    return float(_get(veh, "battery.soc_target_frac", "control.soc_target_frac", default=0.34))


def p_bat_limits_kw(veh) -> tuple[float, float]:
    """(charge limit < 0, discharge limit > 0) in kW."""
    pmax = _get(veh, "battery.max_discharge_kw", "battery.p_discharge_max_kw", "battery.p_max_kw",
                default=0.0)
    pmin = _get(veh, "battery.max_charge_kw", "battery.p_charge_max_kw", "battery.p_min_kw", default=0.0)
    if not pmax:
        # machine-limited: MG2 motoring plus MG1 motoring
        pmax = float(_get(veh, "mot.max_power_kw", "mot_map.max_power_kw", default=70.0)) + \
            float(_get(veh, "gen.max_power_kw", "gen_map.max_power_kw", default=50.0))
    pmin = -abs(float(pmin)) if pmin else -float(pmax)
    return float(pmin), float(pmax)
