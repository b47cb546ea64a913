"""synth.drive / drive_batch on short traces: start conditions, seeding, the truth vehicle, masked
plug-ins in a batch, and that each kind of planted effect shows where it should."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from phevcal import synth
from phevcal.cycles import Cycle
from phevcal.errors import PhevcalError
from phevcal.synth.drive import DynoTest, drive_batch

PLUG = Path(__file__).resolve().parents[1] / "plugins" / "effects.py"


def _cyc(n=80, top=14.0):
    t = np.arange(n + 1, dtype=float)
    v = np.clip(np.minimum(t - 3, n - 5 - t) * 0.9, 0, top)
    return Cycle("short", t, np.maximum(v, 0.0))


CYC = _cyc()


def test_start_conditions_and_channels():
    cold = synth.drive(CYC, cold_start=True, ambient_temp_c=5.0, seed=1, truth="nominal", sensors=False)
    warm = synth.drive(CYC, seed=1, truth="nominal", sensors=False)
    assert cold.frame["coolant_temp_c"].iloc[0] == pytest.approx(5.0, abs=0.5)
    assert warm.frame["coolant_temp_c"].iloc[0] == pytest.approx(90.0, abs=0.5)
    assert cold.meta["start"]["cold_start"] and not warm.meta["start"]["cold_start"]
    assert cold.meta["channels_not_modelled"] == []
    assert len(cold.frame) == 801 and cold.summary["distance_km"] == pytest.approx(CYC.distance_km, rel=0.03)
    with pytest.raises(PhevcalError, match="disagree"):
        synth.drive(CYC, cold_start=True, coolant_temp_c=60.0, ambient_temp_c=20.0)
    with pytest.raises(PhevcalError, match="SOC"):
        synth.drive(CYC, soc_frac=1.5)


def test_truth_vehicle_is_seeded_and_deviates():
    tiny = _cyc(20, 5.0)
    a = synth.drive(tiny, seed=3, truth_seed=7)
    b = synth.drive(tiny, seed=4, truth_seed=7)
    c = synth.drive(tiny, seed=3, truth_seed=8)
    assert a.meta["truth"]["deviations"] == b.meta["truth"]["deviations"]
    assert a.meta["truth"]["deviations"] != c.meta["truth"]["deviations"]
    assert {"road.crr", "engine.thermal.mass_kg"} <= set(a.meta["truth"]["deviations"])
    assert set(a.meta["truth"]["structure"]) == {"fuel_film", "oil_friction", "map_deviation"}
    n = synth.drive(tiny, seed=3, truth="nominal")
    assert n.meta["truth"]["deviations"] == {} and n.meta["truth"]["structure"] == {}


def test_plugins_in_a_batch_act_only_on_their_tests():
    eff = synth.load_effect(f"{PLUG}:ElectricLoad", {"load_kw": 3.0})
    both = drive_batch([DynoTest(CYC, seed=2, effects=[eff]), DynoTest(CYC, seed=2)], truth="nominal", sensors=False)
    alone = synth.drive(CYC, seed=2, effects=[f"{PLUG}:ElectricLoad"], effect_args=["load_kw=3.0"],
                        truth="nominal", sensors=False)
    np.testing.assert_allclose(both[0].frame["soc_frac"], alone.frame["soc_frac"], rtol=0, atol=1e-12)
    # 3 kW for 80 s from an 85 Ah / ~340 V pack lowers SOC by ~0.0023 more than without
    d = both[1].summary["soc_final_frac"] - both[0].summary["soc_final_frac"]
    assert d == pytest.approx(3.0 * 80 / 3600 / (85 * 0.340), rel=0.35)
    assert both[0].meta["effects"] and not both[1].meta["effects"]


def test_fuel_plugin_only_while_engine_runs_and_baseline_pair():
    with_e, base = synth.drive(CYC, seed=5, cold_start=True, effects=[f"{PLUG}:big_post_start_enrichment"],
                               truth="nominal", sensors=False, baseline=True, soc_frac=0.28)
    on = with_e.truth["eng_on"].to_numpy() > 0.5
    assert on.any()
    diff = with_e.truth["fuel_rate_gps"].to_numpy() - base.truth["fuel_rate_gps"].to_numpy()
    assert np.all(np.abs(diff[~on & (base.truth["eng_on"].to_numpy() < 0.5)]) < 1e-12)
    first = int(np.argmax(on))
    assert diff[first] == pytest.approx(0.5, abs=0.05)


def test_sensors_seeded_noise_and_coolant_lag():
    a = synth.drive(CYC, seed=6, truth="nominal", cold_start=True)
    b = synth.drive(CYC, seed=6, truth="nominal", cold_start=True)
    assert a.frame.equals(b.frame)
    true_c = a.truth["coolant_temp_c"].to_numpy()
    meas_c = a.frame["coolant_temp_c"].to_numpy()
    # the lagged sensor reads below a warming coolant
    rising = np.gradient(true_c) > 0.002
    assert rising.sum() > 50 and np.mean(true_c[rising] - meas_c[rising]) > 0.05
