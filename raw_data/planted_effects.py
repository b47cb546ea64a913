"""The undeclared effects planted in the sample dataset's truth vehicle (raw_data/README.md).

Frozen with the sample: changing a value here means regenerating raw_data and saying why in the
README. The diagnosis stage must not import this file; it exists so that the sample can be
regenerated (raw_data/make_sample.py) and the diagnosis checked against it.
"""

from __future__ import annotations

import numpy as np


class PostStartEnrichment:
    """Extra fuel after every engine start, decaying exponentially: A * exp(-t_start / tau)."""

    def __init__(self, amplitude_gps: float = 0.31, tau_s: float = 23.5):
        self.amplitude_gps = float(amplitude_gps)
        self.tau_s = float(tau_s)

    def __call__(self, s):
        on = np.asarray(s["eng_on"], dtype=float) > 0.5
        t = np.maximum(np.asarray(s["t_since_engine_start_s"], dtype=float), 0.0)
        return {"fuel_rate_gps": np.where(on, self.amplitude_gps * np.exp(-t / self.tau_s), 0.0)}


class AccessoryLoad:
    """A constant electrical load the parameter file does not know (e.g. an aftermarket logger, a
    coolant pump running continuously): drawn from the traction battery through the DC/DC."""

    def __init__(self, load_kw: float = 0.43):
        self.load_kw = float(load_kw)

    def __call__(self, s):
        return {"elec_load_kw": np.full(np.shape(s["soc_frac"]), self.load_kw) if np.ndim(s["soc_frac"]) else self.load_kw}
