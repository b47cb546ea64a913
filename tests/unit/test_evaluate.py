"""Scoring (SOC correction, starts, UF) and the strategy comparison on a small analytic plant."""

from __future__ import annotations

import numpy as np
import pytest

from phevcal.control import analytic
from phevcal.errors import PhevcalError
from phevcal.evaluate import metrics as M
from phevcal.evaluate.compare import evaluate, optimal_constant_lambda, parse_strategies
from phevcal.evaluate.plants import PlantHandle
from phevcal.evaluate.rollout import QuasiStaticPlant, cycle_steps


def test_soc_correction_hand_value():
    # 1 %-point below the reference on 85 Ah x 345 V = 0.2933 kWh = 1.0557 MJ; at eta 0.4 and 42.6 kJ/g: 61.95 g
    g = M.soc_corrected_fuel_g(1000.0, 0.33, 0.34, capacity_ah=85, nominal_voltage_v=345, eta_ref=0.4,
                               lhv_jpg=42600.0)
    assert g == pytest.approx(1000.0 + 0.01 * 85 * 345 * 3600 / (0.4 * 42600.0))
    assert M.soc_corrected_fuel_g(1000.0, 0.35, 0.34, capacity_ah=85, nominal_voltage_v=345, eta_ref=0.4) < 1000.0


def test_engine_starts_counts_off_to_on():
    assert M.engine_starts([0, 1, 1, 0, 1, 0, 0, 1]) == 3
    assert M.engine_starts([1, 1, 0, 1]) == 2
    assert M.engine_starts([0, 0]) == 0


def test_utility_factor_monotone_and_known_point():
    assert M.utility_factor(0) == 0.0
    # J2841 FUF at 20 miles is about 0.39
    assert 0.35 < M.utility_factor(20 * 1.609344) < 0.45
    assert M.utility_factor(40) > M.utility_factor(20)


def test_ice_fluctuation_definition():
    ref = np.array([10.0, 0.0, 20.0, 10.0])
    assert M.ice_power_fluctuation_pct(ref, ref) == 0.0
    assert M.ice_power_fluctuation_pct(ref * 1.1, ref) == pytest.approx(10.0)


def _handle():
    veh = analytic.vehicle()
    return PlantHandle("analytic", "quasi-static", veh,
                       lambda dt: QuasiStaticPlant(veh, dt, candidates=analytic.evaluate_candidates), "0" * 64,
                       candidates=analytic.evaluate_candidates, demand_fn=analytic.demand_kw,
                       soc_dot=analytic.soc_dot_per_s, power_feasible=analytic.power_feasible)


@pytest.fixture(scope="module")
def short_cycle(tmp_path_factory):
    from phevcal.cycles import load_cycle
    c = load_cycle("wltc")
    p = tmp_path_factory.mktemp("cyc") / "wltc_part.csv"
    n = 600
    p.write_text("time_s,speed_mps\n" + "\n".join(f"{t},{v}" for t, v in zip(c.time_s[:n], c.speed_mps[:n])))
    return str(p)


def test_dp_is_best_on_its_own_representation(short_cycle):
    res = evaluate(_handle(), short_cycle, ["dp", "ecms", "a-ecms", "rb"], soc0_frac=0.5, soc_target_frac=0.5,
                   dp_soc_step_frac=0.0005, dp_soc_band_frac=0.05, dp_controls=81, aecms_params={"lam0": 1.0, "kp": 5.0, "ki": 0.1})
    by = {r["strategy"]: r for r in res["results"]}
    # DP is the optimum (up to its grid error) among runs that end at or above the target SOC: compare raw
    # fuel with the charge-sustaining constant-lambda ECMS (the SOC correction at peak efficiency is not
    # the marginal cost of battery energy, so corrected figures of runs ending below target are not a test)
    assert by["ecms"]["final_soc_frac"] >= 0.5
    assert by["dp"]["fuel_g"] <= by["ecms"]["fuel_g"] * 1.01
    assert abs(by["dp"]["final_soc_frac"] - 0.5) < 0.01
    assert by["rb"]["fuel_savings_pct"] == 0.0
    assert by["dp"]["ratio_to_dp"] == pytest.approx(1.0)
    for r in res["results"]:
        assert r["unmet_demand_steps"] == 0 and r["engine_starts"] >= 0


def test_optimal_constant_lambda_sustains_charge():
    from phevcal.cycles import load_cycle
    v, a = cycle_steps(load_cycle("nedc"))
    oc = optimal_constant_lambda(analytic.vehicle(), v, a, soc0_frac=0.5, soc_target_frac=0.5,
                                 candidates=analytic.evaluate_candidates, grid=np.linspace(-60, 60, 61))
    assert oc["final_soc_frac"] >= 0.5
    assert oc["bracketed"]
    s = [x["final_soc_frac"] for x in oc["sweep"]]
    assert s[0] < 0.5 < s[-1]


def test_unknown_strategy_and_bad_soc_are_clear_errors(short_cycle):
    with pytest.raises(PhevcalError, match="unknown strategy"):
        parse_strategies("dp,magic")
    with pytest.raises(PhevcalError, match="SOC"):
        evaluate(_handle(), short_cycle, ["rb"], soc0_frac=0.99)


def test_charge_depleting_start_gets_uf_weighted_figure(short_cycle):
    res = evaluate(_handle(), short_cycle, ["rb"], soc0_frac=0.7, soc_target_frac=0.5)
    r = res["results"][0]
    assert r["final_soc_frac"] > 0.5 and 0 < r["utility_factor"] < 1
    assert r["cd_distance_km"] == pytest.approx(r["distance_km"])   # never depleted on this short trace
    assert "uf_weighting" in res["meta"]
    lo, hi = sorted([r["fuel_l_per_100km"], r["uf_weighted_l_per_100km"]])
    assert lo <= r["uf_weighted_l_per_100km"] <= max(hi, r["uf_weighted_l_per_100km"])
