"""The conventional-vehicle fuel model (speed-only logs) and the repeat splitter of the real-data runner."""

import numpy as np
import pandas as pd
import pytest

from phevcal.diagnose import conventional
from phevcal.diagnose.physics_eval import signals_of
from phevcal.diagnose.real_data import split_repeats
from phevcal.units import GASOLINE_LHV_JPG


def _frame(n=300, seed=0):
    rng = np.random.default_rng(seed)
    v = np.clip(np.convolve(rng.normal(12, 8, n), np.ones(15) / 15, "same"), 0, 30)
    return pd.DataFrame({"time_s": np.arange(n, dtype=float), "veh_speed_mps": v, "fuel_rate_gps": np.full(n, 0.5)})


def test_willans_line_by_hand_and_calibration_recovers_it():
    m = conventional.load("camry_2018")
    m.idle_gps, m.willans_eff = 0.2, 0.4
    f = _frame()
    sig = signals_of(f, 1.0)
    p = np.maximum(m.wheel_power_kw(sig), 0.0)
    fuel = m(f, sig)
    on = sig["eng_on"].to_numpy() > 0
    k = int(np.argmax(p * on))
    assert fuel[k] == pytest.approx(0.2 + p[k] / (0.9 * 0.4 * GASOLINE_LHV_JPG / 1000.0))
    f2 = f.copy()
    f2["fuel_rate_gps"] = fuel
    m2 = conventional.load("camry_2018")
    cal = conventional.calibrate(m2, [(f2, sig)])
    assert cal["idle_gps"] == pytest.approx(0.2, rel=1e-6) and cal["willans_eff"] == pytest.approx(0.4, rel=1e-6)


def test_split_repeats_cuts_at_a_standstill():
    class DS:
        ref, hash = "x", "h"
        tests = ["a"]

        def test(self, tid):
            return {"cycle": "hwfet", "repetitions": 2}

        def frame(self, tid):
            v = np.r_[np.linspace(0, 20, 50), np.linspace(20, 0, 50), np.zeros(5), np.linspace(0, 20, 45)]
            return pd.DataFrame({"time_s": np.arange(150.0), "veh_speed_mps": v, "fuel_rate_gps": np.ones(150)})

    ds = split_repeats(DS())
    assert ds.tests == ["hwfet_1", "hwfet_2"]
    f1, f2 = ds.frame("hwfet_1"), ds.frame("hwfet_2")
    assert f1["veh_speed_mps"].iloc[-1] < 0.1 and f2["time_s"].iloc[0] == 0.0
    assert len(f1) + len(f2) == 151  # the cut row starts the second part too
