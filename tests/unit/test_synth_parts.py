"""Parts of the virtual test vehicle that do not need the plant: plug-in loading, sensor model,
built-in structure effects, truth deviations, writers."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from phevcal.errors import PhevcalError
from phevcal.synth.plugins import load_effect, load_effects, parse_effect_args
from phevcal.synth.sensors import apply_sensors, first_order_lag
from phevcal.synth.structure import FuelFilm, MapDeviation, OilFriction
from phevcal.synth.truth import deviate_params
from phevcal.synth.writers import read_meta, write_log

PLUG = Path(__file__).resolve().parents[1] / "plugins"
EFF = str(PLUG / "effects.py")


def state(**kw):
    s = dict(time_s=10.0, dt_s=0.1, veh_speed_mps=10.0, accel_mps2=0.0, eng_speed_rpm=2000.0,
             eng_torque_nm=80.0, eng_power_kw=16.8, eng_on=1.0, coolant_temp_c=90.0, oil_temp_c=85.0,
             ambient_temp_c=25.0, intake_temp_c=30.0, soc_frac=0.34, bat_current_a=0.0, bat_power_kw=0.0,
             fuel_rate_gps=1.0, t_since_engine_start_s=0.0, t_since_engine_stop_s=0.0,
             t_since_mode_change_s=0.0, mode=1)
    s.update(kw)
    return s


# ---------------------------------------------------------------- plug-ins
def test_plain_effect_from_file_and_its_values():
    e = load_effect(f"{EFF}:big_post_start_enrichment")
    assert e(state(t_since_engine_start_s=0.0))["fuel_rate_gps"] == pytest.approx(0.5)
    assert e(state(t_since_engine_start_s=30.0))["fuel_rate_gps"] == pytest.approx(0.5 / np.e)
    assert e(state(eng_on=0.0))["fuel_rate_gps"] == 0.0


def test_factory_gets_effect_args_and_class_reset():
    (e,) = load_effects([f"{EFF}:cold_fuel_factor"], ["threshold_c=50", "frac=0.5"])
    assert e(state(coolant_temp_c=40.0))["fuel_rate_gps"] == pytest.approx(0.5)
    assert e(state(coolant_temp_c=55.0))["fuel_rate_gps"] == 0.0
    assert "threshold_c=50" in e.name
    c = load_effect(f"{EFF}:ElectricLoad", {"load_kw": 2.5})
    assert c(state()) == {"elec_load_kw": 2.5} and c.fn.calls == 1
    c.reset()
    assert c.fn.calls == 0


def test_module_spec_from_working_directory(monkeypatch):
    monkeypatch.chdir(PLUG.parents[1])
    e = load_effect("tests.plugins.effects:big_post_start_enrichment")
    assert e(state())["fuel_rate_gps"] == pytest.approx(0.5)


def test_entry_point_name(monkeypatch):
    from importlib.metadata import EntryPoint

    import phevcal.physics.effects as pl  # the loader synth re-exports
    eps = [EntryPoint(name="bigstart", value=f"{EFF}:big_post_start_enrichment", group=pl.ENTRY_POINT_GROUP)]
    monkeypatch.setattr(pl, "_entry_points", lambda: eps)
    assert load_effect("bigstart")(state())["fuel_rate_gps"] == pytest.approx(0.5)
    with pytest.raises(PhevcalError, match="entry point"):
        load_effect("smallstart")


@pytest.mark.parametrize("spec,match", [
    ("no_colon_here", "lacks ':callable'"),
    ("phevcal_no_such_module_xyz:f", "cannot be imported"),
    (f"{PLUG / 'broken_import.py'}:f", "failed to import"),
    (f"{EFF}:missing_name", "has no 'missing_name'"),
    (f"{EFF}:NOT_CALLABLE", "not callable"),
    ("/nonexistent/dir/eff.py:f", "not found"),
])
def test_bad_plugin_specs_are_one_line_errors(spec, match):
    with pytest.raises(PhevcalError, match=match) as ei:
        load_effect(spec)
    assert "\n" not in str(ei.value) and "fix:" in str(ei.value)


def test_raising_or_malformed_effect_is_named():
    e = load_effect(f"{EFF}:raising_effect")
    assert e(state(time_s=1.0)) == {}
    with pytest.raises(PhevcalError, match="raising_effect.*time_s=6.0.*boom"):
        e(state(time_s=6.0))
    with pytest.raises(PhevcalError, match="unknown keys"):
        load_effect(f"{EFF}:wrong_key_effect")(state())
    with pytest.raises(PhevcalError, match="rejected its arguments"):
        load_effect(f"{EFF}:cold_fuel_factor", {"nope": 1})
    with pytest.raises(PhevcalError, match="no --effect-arg"):
        load_effect(f"{EFF}:big_post_start_enrichment", {"a": 1})


def test_effect_arg_parsing():
    assert parse_effect_args(["2:tau_s=3.5", "1:name=x", "1:on=true"], 2) == [{"name": "x", "on": True},
                                                                              {"tau_s": 3.5}]
    with pytest.raises(PhevcalError, match="ambiguous"):
        parse_effect_args(["a=1"], 2)
    with pytest.raises(PhevcalError, match="no --effect number 3"):
        parse_effect_args(["3:a=1"], 2)
    with pytest.raises(PhevcalError, match="not key=value"):
        parse_effect_args(["a"], 1)


# ---------------------------------------------------------------- sensors
def test_first_order_lag_step_response():
    x = np.r_[np.zeros(1), np.ones(200)]
    y = first_order_lag(x, tau_s=8.0, dt_s=0.1)
    # after one time constant (80 steps) the lag has covered 1 - 1/e of the step
    assert y[80] == pytest.approx(1 - np.exp(-1), abs=1e-9)
    assert np.array_equal(first_order_lag(x, 0.0, 0.1), x)


def test_sensor_model_seeded_noise_quantisation():
    n = 5000
    truth = {"coolant_temp_c": np.full(n, 50.0), "fuel_rate_gps": np.full(n, 1.0), "clutch_s1": np.ones(n)}
    cfg = {"coolant_temp_c": {"noise": 0.5, "quant": 0.1}, "fuel_rate_gps": {"bias": 0.2}}
    a = apply_sensors(truth, 0.1, np.random.default_rng(1), cfg)
    b = apply_sensors(truth, 0.1, np.random.default_rng(1), cfg)
    c = apply_sensors(truth, 0.1, np.random.default_rng(2), cfg)
    assert np.array_equal(a["coolant_temp_c"], b["coolant_temp_c"])
    assert not np.array_equal(a["coolant_temp_c"], c["coolant_temp_c"])
    assert np.std(a["coolant_temp_c"]) == pytest.approx(0.5, rel=0.05)
    assert np.allclose(np.round(a["coolant_temp_c"] / 0.1), a["coolant_temp_c"] / 0.1)
    assert np.allclose(a["fuel_rate_gps"], 1.2)
    assert np.array_equal(a["clutch_s1"], truth["clutch_s1"])  # exact channel


# ---------------------------------------------------------------- structure
def test_fuel_film_conserves_fuel_in_steady_state_and_overshoots_on_tip_in():
    ff = FuelFilm()
    add = [float(ff(state(fuel_rate_gps=1.0, coolant_temp_c=90.0))["fuel_rate_gps"]) for _ in range(200)]
    # first steps after start build the film: more injected than demanded; then steady: no extra
    assert add[0] > 0.1 and abs(add[-1]) < 1e-6
    tip = float(ff(state(fuel_rate_gps=2.0))["fuel_rate_gps"])
    assert tip > 0.0
    for _ in range(200):
        ff(state(fuel_rate_gps=2.0))
    out = float(ff(state(fuel_rate_gps=0.5))["fuel_rate_gps"])
    assert out < 0.0                          # tip-out: the film feeds the cylinder
    # a cold wall holds more film: more extra fuel after a cold start than after a warm one
    cold, warm = FuelFilm(), FuelFilm()
    e_cold = sum(float(cold(state(coolant_temp_c=20.0))["fuel_rate_gps"]) for _ in range(100))
    e_warm = sum(float(warm(state(coolant_temp_c=90.0))["fuel_rate_gps"]) for _ in range(100))
    assert e_cold > 3 * e_warm > 0


def test_oil_friction_hand_values():
    of = OilFriction(c0_nm=1.6, t_ref_c=90.0, t_scale_k=38.0, max_nm=22.0)
    r = of(state(oil_temp_c=20.0, eng_speed_rpm=3000.0))["eng_torque_loss_nm"]
    assert float(r) == pytest.approx(1.6 * (np.exp(70 / 38) - 1))
    assert float(of(state(oil_temp_c=95.0))["eng_torque_loss_nm"]) == 0.0
    assert float(of(state(oil_temp_c=20.0, eng_on=0.0))["eng_torque_loss_nm"]) == 0.0


def test_map_deviation_hand_value_and_vectorised():
    md = MapDeviation(a0=0.02, a_speed=0.01, a_torque=-0.01)
    r = md(state(eng_speed_rpm=np.array([2500.0, 4500.0]), eng_torque_nm=np.array([100.0, 200.0]),
                 fuel_rate_gps=np.array([1.0, 3.0]), eng_on=np.array([1.0, 1.0])))["fuel_rate_gps"]
    np.testing.assert_allclose(r, [0.02, 3.0 * (0.02 + 0.01 - 0.01)])


# ---------------------------------------------------------------- truth deviations
def test_deviate_params_seeded_and_named():
    d = {"road": {"crr": 0.013, "cd": 0.3}, "vehicle": {"mass_kg": 1830.0}}
    cfg = {"deviations": {"road.crr": {"rel_sd": 0.05}, "vehicle.mass_kg": {"abs_sd": 10.0, "max": 1835.0}}}
    a, rec_a = deviate_params(d, cfg, np.random.default_rng(5))
    b, _ = deviate_params(d, cfg, np.random.default_rng(5))
    assert a == b and d["road"]["crr"] == 0.013            # input not mutated
    assert a["road"]["crr"] != 0.013 and abs(a["road"]["crr"] / 0.013 - 1) <= 2.5 * 0.05
    assert a["vehicle"]["mass_kg"] <= 1835.0
    assert set(rec_a) == {"road.crr", "vehicle.mass_kg"}
    with pytest.raises(PhevcalError, match="road.crx"):
        deviate_params(d, {"deviations": {"road.crx": {"rel_sd": 0.1}}}, np.random.default_rng(0), "t.toml")


# ---------------------------------------------------------------- writers
@pytest.mark.parametrize("suffix", [".csv", ".parquet", ".mf4"])
def test_writers_round_trip_and_no_overwrite(tmp_path, suffix):
    df = pd.DataFrame({"time_s": np.arange(50) * 0.1, "veh_speed_mps": np.linspace(0, 5, 50),
                       "coolant_temp_c": np.linspace(20, 30, 50)})
    p = write_log(df, tmp_path / f"log{suffix}", meta={"seed": 7})
    if suffix == ".csv":
        back = pd.read_csv(p)
    elif suffix == ".parquet":
        back = pd.read_parquet(p)
        assert read_meta(p)["seed"] == 7
    else:
        from asammdf import MDF
        with MDF(p) as m:
            back = pd.DataFrame({"veh_speed_mps": m.get("veh_speed_mps").samples})
        assert read_meta(p)["seed"] == 7
    np.testing.assert_allclose(back["veh_speed_mps"], df["veh_speed_mps"], rtol=1e-5)
    with pytest.raises(PhevcalError, match="overwritten"):
        write_log(df, p)
    assert sorted(x.name for x in tmp_path.iterdir()) == [f"log{suffix}"]   # no temp left


def test_writer_rejects_unknown_suffix(tmp_path):
    with pytest.raises(PhevcalError, match="suffix"):
        write_log(pd.DataFrame({"time_s": [0.0]}), tmp_path / "x.xlsx")
    assert not list(tmp_path.iterdir())
