"""Test plug-ins for `phevcal synth --effect` (see phevcal/synth/plugins.py for the signature)."""

from __future__ import annotations

import numpy as np


def big_post_start_enrichment(s):
    """A plain effect: +0.5 g/s decaying with 30 s after each engine start (large, to be seen)."""
    on = np.asarray(s["eng_on"], dtype=float) > 0.5
    t = np.maximum(np.asarray(s["t_since_engine_start_s"], dtype=float), 0.0)
    return {"fuel_rate_gps": np.where(on, 0.5 * np.exp(-t / 30.0), 0.0)}


def cold_fuel_factor(threshold_c: float = 60.0, frac: float = 0.2):
    """A factory: +frac of the fuel rate while the coolant is below threshold_c."""

    def effect(s):
        cold = np.asarray(s["coolant_temp_c"], dtype=float) < threshold_c
        return {"fuel_rate_gps": np.where(cold, frac * np.asarray(s["fuel_rate_gps"], dtype=float), 0.0)}

    return effect


class ElectricLoad:
    """A class factory with state: a constant electrical load, counting its calls (reset() clears)."""

    def __init__(self, load_kw: float = 1.0):
        self.load_kw = float(load_kw)
        self.calls = 0

    def reset(self):
        self.calls = 0

    def __call__(self, s):
        self.calls += 1
        return {"elec_load_kw": self.load_kw}


def raising_effect(s):
    """Raises after 5 s of driving (a plug-in bug)."""
    if float(np.max(s["time_s"])) > 5.0:
        raise ValueError("boom")
    return {}


def wrong_key_effect(s):
    return {"fuel_gps": 1.0}


NOT_CALLABLE = 3
