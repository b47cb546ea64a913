"""Scoring a rollout: SOC-corrected fuel (SAE J1711 style), engine starts, electric energy,
unmet demand, limit violations, and the SAE J2841-style utility factor.

All functions take plain numpy traces (one value per plant step) so that every strategy is
scored by the same code on the same plant output.

SOC correction (stated once, used everywhere)
---------------------------------------------
The battery energy left in (or taken from) the pack relative to the reference SOC is converted to
fuel at the engine's best point::

    dE_bat_J  = (soc_ref - soc_end) * Q_Ah * U_nom_V * 3600          (J; > 0: the pack was drawn down)
    fuel_corr_g = fuel_g + dE_bat_J / (eta_ref * LHV_Jpg)

with ``Q_Ah`` the rated capacity, ``U_nom_V`` the nominal pack voltage, ``eta_ref`` the engine's
peak brake efficiency (the same eta_ref as in the ECMS Hamiltonian) and ``LHV_Jpg`` the fuel's
lower heating value (phevcal.units.GASOLINE_LHV_JPG). This is the SAE J1711 "net energy change"
correction in its simplest form: the energy deficit is refilled by the engine at its best
efficiency. (Check against the paper's Table 4: 7.14 %-points of SOC on an 85 A·h / 345 V pack
corrected by ~0.58 L, i.e. an implied efficiency of ~0.41, of the order of a peak brake efficiency.)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from phevcal.units import GASOLINE_DENSITY_GPL, GASOLINE_LHV_JPG

# SAE J2841 (2010) fleet utility factor: UF(d) = 1 - exp(-sum_i c_i (d/ND)^i), ND = 399.9 mi.
J2841_FUF_COEFFS = (10.52, -7.282, -26.37, 79.08, -77.36, 26.07)
J2841_NORM_DIST_MI = 399.9
KM_PER_MI = 1.609344


def utility_factor(cd_distance_km: float) -> float:
    """SAE J2841 fleet utility factor for a charge-depleting range of ``cd_distance_km``."""
    x = max(float(cd_distance_km), 0.0) / KM_PER_MI / J2841_NORM_DIST_MI
    s = sum(c * x ** (i + 1) for i, c in enumerate(J2841_FUF_COEFFS))
    return float(1.0 - np.exp(-s))


def engine_starts(eng_on) -> int:
    """Number of off->on transitions of ``eng_on``; an engine on at the first sample counts as a start
    (the trace begins with the engine off before key-on)."""
    on = np.asarray(eng_on, dtype=bool).ravel()
    if on.size == 0:
        return 0
    return int(on[0]) + int(np.count_nonzero(on[1:] & ~on[:-1]))


def soc_corrected_fuel_g(fuel_g: float, soc_end_frac: float, soc_ref_frac: float, *, capacity_ah: float,
                         nominal_voltage_v: float, eta_ref: float, lhv_jpg: float = GASOLINE_LHV_JPG) -> float:
    """SAE J1711-style corrected fuel (g): see the module docstring for the formula."""
    if not 0.0 < eta_ref < 1.0:
        raise ValueError(f"eta_ref must be in (0, 1), got {eta_ref}")
    de_j = (soc_ref_frac - soc_end_frac) * capacity_ah * nominal_voltage_v * 3600.0
    return float(fuel_g + de_j / (eta_ref * lhv_jpg))


@dataclass(frozen=True)
class Scoring:
    """What the scorer needs to know about the vehicle (taken from its parameter file)."""

    capacity_ah: float
    nominal_voltage_v: float
    eta_ref: float
    soc_ref_frac: float
    lhv_jpg: float = GASOLINE_LHV_JPG
    density_gpl: float = GASOLINE_DENSITY_GPL
    unmet_tol_kw: float = 0.5


def score_trace(trace: dict, *, dt_s: float, distance_km: float, sc: Scoring) -> dict:
    """Table-5 metrics of one rollout.

    ``trace`` holds arrays per step: ``fuel_rate_gps``, ``soc_frac`` (after each step), ``eng_on``,
    ``bat_power_kw``; optional ``unmet_power_kw``, ``limit_violation``, ``eng_power_kw``, and the
    scalar ``soc_start_frac``.
    """
    fuel_g = float(np.sum(np.asarray(trace["fuel_rate_gps"], float)) * dt_s)
    soc = np.asarray(trace["soc_frac"], float)
    soc_end = float(soc[-1])
    fuel_corr_g = soc_corrected_fuel_g(fuel_g, soc_end, sc.soc_ref_frac, capacity_ah=sc.capacity_ah,
                                       nominal_voltage_v=sc.nominal_voltage_v, eta_ref=sc.eta_ref,
                                       lhv_jpg=sc.lhv_jpg)
    fuel_l = fuel_g / sc.density_gpl
    per100 = 100.0 / distance_km if distance_km > 0 else float("nan")
    bat_kwh = float(np.sum(np.asarray(trace["bat_power_kw"], float)) * dt_s / 3600.0)
    unmet = np.asarray(trace.get("unmet_power_kw", np.zeros_like(soc)), float)
    viol = np.asarray(trace.get("limit_violation", np.zeros(soc.shape, bool)), bool)
    out = {
        "final_soc_frac": soc_end,
        "fuel_g": fuel_g,
        "fuel_l": fuel_l,
        "fuel_l_per_100km": fuel_l * per100,
        "corrected_fuel_l": fuel_corr_g / sc.density_gpl,
        "corrected_fuel_l_per_100km": fuel_corr_g / sc.density_gpl * per100,
        "engine_starts": engine_starts(trace["eng_on"]),
        "electric_energy_kwh": bat_kwh,
        "electric_energy_kwh_per_100km": bat_kwh * per100,
        "unmet_demand_kwh": float(np.sum(np.clip(unmet, 0, None)) * dt_s / 3600.0),
        "unmet_demand_steps": int(np.count_nonzero(unmet > sc.unmet_tol_kw)),
        "limit_violation_steps": int(np.count_nonzero(viol)),
        "distance_km": float(distance_km),
    }
    if "eng_power_kw" in trace:
        out["mean_eng_power_kw"] = float(np.mean(np.asarray(trace["eng_power_kw"], float)))
    return out


def savings_vs(results: list[dict], baseline: str = "rb", key: str = "corrected_fuel_l_per_100km") -> None:
    """Add ``fuel_savings_pct`` (vs the baseline strategy on the same cycle) to every record, in place."""
    base = {}
    for r in results:
        if r.get("strategy") == baseline and r.get("disturbance_pct") in (None, 0):
            base.setdefault(r["cycle"], r[key])
    for r in results:
        b = base.get(r["cycle"])
        r["fuel_savings_pct"] = None if (b is None or r.get(key) is None) else 100.0 * (b - r[key]) / b


def ice_power_fluctuation_pct(p_eng_kw, p_eng_ref_kw) -> float:
    """Mean absolute change of engine power against the undisturbed run, in % of the undisturbed run's
    mean absolute engine power: 100 * mean|P - P_ref| / mean|P_ref| (Table 6)."""
    p = np.asarray(p_eng_kw, float)
    r = np.asarray(p_eng_ref_kw, float)
    n = min(p.size, r.size)
    den = float(np.mean(np.abs(r[:n])))
    return float(100.0 * np.mean(np.abs(p[:n] - r[:n])) / den) if den > 0 else 0.0
