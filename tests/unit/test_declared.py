"""Declared effects as data: hand-computed values, JSON round trip, step == series."""

import json
import math

import numpy as np
import pytest

from phevcal.errors import PhevcalError
from phevcal.physics.declared import DeclaredEffect, Term, basis_series


def _state(**kw):
    s = {"time_s": 0.0, "dt_s": 1.0, "eng_on": 1.0}
    s.update(kw)
    return s


def test_exp_decay_hand_value():
    e = DeclaredEffect("start_enrichment", "fuel_rate_gps",
                       terms=[Term("t_since_engine_start_s", "exp_decay", {"tau_s": 24.0}, coef=0.31)])
    out = e(_state(t_since_engine_start_s=24.0))
    assert out["fuel_rate_gps"] == pytest.approx(0.31 * math.exp(-1.0))
    # fuel effects act only while the engine runs
    assert e(_state(t_since_engine_start_s=24.0, eng_on=0.0))["fuel_rate_gps"] == 0.0


def test_hinge_step_constant_linear_hand_values():
    e = DeclaredEffect("thermostat", "coolant_heat_kw",
                       terms=[Term("coolant_temp_c", "hinge_above", {"knot": 88.0}, coef=-1.8),
                              Term("", "constant", coef=0.5),
                              Term("coolant_temp_c", "hinge_below", {"knot": 80.0}, coef=0.1)])
    assert e(_state(coolant_temp_c=90.0))["coolant_heat_kw"] == pytest.approx(-1.8 * 2 + 0.5)
    assert e(_state(coolant_temp_c=70.0))["coolant_heat_kw"] == pytest.approx(0.5 + 0.1 * 10)
    st = DeclaredEffect("x", "elec_load_kw", terms=[Term("eng_power_kw", "step_above", {"threshold": 30.0}, coef=2.0),
                                                    Term("veh_speed_mps", "linear", coef=0.1)])
    assert st(_state(eng_power_kw=31.0, veh_speed_mps=10.0))["elec_load_kw"] == pytest.approx(3.0)
    assert st(_state(eng_power_kw=30.0, veh_speed_mps=10.0))["elec_load_kw"] == pytest.approx(1.0)


def test_product_is_multiplicative_fuel_change():
    # +12 % fuel above 37 kW engine power
    e = DeclaredEffect("power_enrichment", "fuel_rate_gps", terms=[Term(
        "fuel_rate_gps*eng_power_kw", "product",
        {"factors": [{"signal": "fuel_rate_gps", "form": "linear", "params": {}},
                     {"signal": "eng_power_kw", "form": "step_above", "params": {"threshold": 37.0}}]},
        coef=0.12)])
    assert e(_state(fuel_rate_gps=2.0, eng_power_kw=40.0))["fuel_rate_gps"] == pytest.approx(0.24)
    assert e(_state(fuel_rate_gps=2.0, eng_power_kw=30.0))["fuel_rate_gps"] == 0.0


def test_stateful_forms_by_hand_and_reset():
    e = DeclaredEffect("d", "eng_torque_loss_nm", terms=[Term("x", "rate", coef=1.0)])
    vals = [e(_state(x=v, dt_s=0.5))["eng_torque_loss_nm"] for v in (1.0, 2.0, 4.0)]
    assert vals == pytest.approx([0.0, 2.0, 4.0])
    e.reset()
    assert e(_state(x=10.0))["eng_torque_loss_nm"] == 0.0
    lag = DeclaredEffect("l", "elec_load_kw", terms=[Term("x", "lag", {"tau_s": 4.0}, coef=1.0)])
    got = [float(lag(_state(x=v))["elec_load_kw"]) for v in (0.0, 4.0, 4.0)]
    assert got == pytest.approx([0.0, 1.0, 1.75])  # y += 1/4 (x - y)
    integ = DeclaredEffect("i", "elec_load_kw", terms=[Term("x", "integral", coef=2.0)])
    got = [float(integ(_state(x=v, dt_s=0.1))["elec_load_kw"]) for v in (1.0, 1.0, 3.0)]
    assert got == pytest.approx([0.2, 0.4, 1.0])


def test_batched_arrays():
    e = DeclaredEffect("a", "coolant_heat_kw", terms=[Term("coolant_temp_c", "hinge_above", {"knot": 88.0}, coef=-2.0)])
    out = e(_state(coolant_temp_c=np.array([80.0, 90.0, 100.0])))["coolant_heat_kw"]
    np.testing.assert_allclose(out, [0.0, -4.0, -24.0])


def test_series_equals_stepping():
    rng = np.random.default_rng(0)
    n = 50
    data = {"x": rng.normal(size=n), "y": rng.uniform(50, 100, size=n), "eng_on": (rng.uniform(size=n) > 0.3) * 1.0}
    terms = [Term("x", "lag", {"tau_s": 3.0}, coef=0.7), Term("x", "rate", coef=-0.2),
             Term("y", "integral", coef=0.01), Term("y", "hinge_below", {"knot": 70.0}, coef=0.3),
             Term("x*y", "product", {"factors": [{"signal": "x", "form": "lag", "params": {"tau_s": 2.0}},
                                                  {"signal": "y", "form": "step_above", "params": {"threshold": 75.0}}]},
                  coef=1.5)]
    e = DeclaredEffect("mix", "fuel_rate_gps", terms=terms)
    stepped = [float(e({"x": data["x"][k], "y": data["y"][k], "eng_on": data["eng_on"][k], "dt_s": 0.5})["fuel_rate_gps"])
               for k in range(n)]
    np.testing.assert_allclose(e.series(data, dt_s=0.5), stepped, rtol=1e-12, atol=1e-12)
    assert basis_series({"form": "constant"}, data).shape == (n,)


def test_json_round_trip():
    e = DeclaredEffect("start_enrichment", "fuel_rate_gps", statement="fuel rate +0.31 g/s × exp(-t/24 s)",
                       terms=[Term("t_since_engine_start_s", "exp_decay", {"tau_s": 24.0}, coef=0.31,
                                   ci_low=0.28, ci_high=0.34, unit="g/s")], meta={"run": "abc"})
    text = e.to_json()
    d = json.loads(text)
    assert d["terms"][0]["ci_low"] == 0.28 and d["unit"] == "g/s"
    e2 = DeclaredEffect.from_json(text)
    assert e2.to_dict() == e.to_dict()
    assert e2(_state(t_since_engine_start_s=0.0))["fuel_rate_gps"] == pytest.approx(0.31)
    # NaN CIs serialise as null and come back as NaN
    e3 = DeclaredEffect("c", "elec_load_kw", terms=[Term("", "constant", coef=1.0)])
    assert json.loads(e3.to_json())["terms"][0]["ci_low"] is None
    assert math.isnan(DeclaredEffect.from_json(e3.to_json()).terms[0].ci_low)


@pytest.mark.parametrize("bad", [
    dict(name="a", target="torque_kw", terms=[Term("", "constant")]),
    dict(name="a", target="elec_load_kw", terms=[]),
])
def test_bad_effects(bad):
    with pytest.raises(PhevcalError):
        DeclaredEffect(**bad)


def test_bad_terms():
    with pytest.raises(PhevcalError, match="unknown term form"):
        Term("x", "cubic")
    with pytest.raises(PhevcalError, match="tau_s"):
        Term("t", "exp_decay", {"tau_s": -1.0})
    with pytest.raises(PhevcalError, match="knot"):
        Term("t", "hinge_above", {})
    e = DeclaredEffect("a", "elec_load_kw", terms=[Term("nope", "linear", coef=1.0)])
    with pytest.raises(PhevcalError, match="nope"):
        e(_state())


def test_plugs_into_the_physics_plant_batched():
    from phevcal.physics.plant import PhysicsPlant
    from phevcal.vehicles import load_vehicle
    veh = load_vehicle("paper_phev")
    load = DeclaredEffect("accessory", "elec_load_kw", terms=[Term("", "constant", coef=1.5, unit="kW")])
    heat = DeclaredEffect("thermostat", "coolant_heat_kw",
                          terms=[Term("coolant_temp_c", "hinge_above", {"knot": 80.0}, coef=-2.0)])
    outs = []
    for effects in ([], [DeclaredEffect.from_json(load.to_json()), DeclaredEffect.from_json(heat.to_json())]):
        p = PhysicsPlant(veh, dt_s=1.0, effects=effects, batch=3)
        p.reset(soc_frac=np.full(3, 0.34), coolant_temp_c=np.full(3, 90.0), ambient_temp_c=np.full(3, 25.0))
        outs.append(p.step(np.full(3, 10.0), np.zeros(3), np.full(3, 5.0)))
    dp = np.asarray(outs[1]["bat_power_kw"]) - np.asarray(outs[0]["bat_power_kw"])
    np.testing.assert_allclose(dp, 1.5, atol=0.05)          # the load is drawn from the battery
    cap = veh.engine.thermal.mass_kg * veh.engine.thermal.cp_kj_per_kgk
    dt_c = np.asarray(outs[1]["coolant_temp_c"]) - np.asarray(outs[0]["coolant_temp_c"])
    np.testing.assert_allclose(dt_c, -2.0 * 10.0 / cap, rtol=0.05)   # -20 kW for one second
