"""Undeclared effects planted by the diagnosis tests through synth's plug-in interface.

The diagnosis never imports this file: it sees only the logs. Values sit between the grid points
of the candidate library (time constants 5/15/40/100/300 s; knots spread over each channel's range).
"""

import numpy as np


class PostStartEnrichment:
    """fuel +amp g/s × exp(−t_since_engine_start / tau) while the engine runs."""

    def __init__(self, amp_gps=0.28, tau_s=27.0):
        self.amp_gps, self.tau_s = float(amp_gps), float(tau_s)

    def __call__(self, s):
        t = np.maximum(np.asarray(s["t_since_engine_start_s"], float), 0.0)
        return {"fuel_rate_gps": self.amp_gps * np.exp(-t / self.tau_s) * np.asarray(s["eng_on"], float)}


class Thermostat:
    """An extra cooling path above a temperature: coolant heat −k kW/°C × max(T − knot, 0)."""

    def __init__(self, k_kw_per_c=-0.9, knot_c=83.0):
        self.k, self.knot = float(k_kw_per_c), float(knot_c)

    def __call__(self, s):
        return {"coolant_heat_kw": self.k * np.maximum(np.asarray(s["coolant_temp_c"], float) - self.knot, 0.0)}


class AccessoryLoad:
    """A constant electrical load the vehicle file does not declare."""

    def __init__(self, load_kw=0.47):
        self.load_kw = float(load_kw)

    def __call__(self, s):
        return {"elec_load_kw": self.load_kw + 0.0 * np.asarray(s["soc_frac"], float)}


class PowerEnrichment:
    """A multiplicative fuel change: +frac × fuel above an engine power (full-load enrichment)."""

    def __init__(self, frac=0.12, power_kw=27.0):
        self.frac, self.power_kw = float(frac), float(power_kw)

    def __call__(self, s):
        p = np.asarray(s["eng_power_kw"], float)
        return {"fuel_rate_gps": self.frac * np.asarray(s["fuel_rate_gps"], float) * (p > self.power_kw)}


class HotIntakeEnrichment:
    """A multiplicative fuel change with a temperature: +frac × fuel while the intake air is hotter
    than a threshold (knock-limited spark retard costs efficiency)."""

    def __init__(self, frac=0.1, intake_c=29.0):
        self.frac, self.intake_c = float(frac), float(intake_c)

    def __call__(self, s):
        hot = np.asarray(s["intake_temp_c"], float) > self.intake_c
        return {"fuel_rate_gps": self.frac * np.asarray(s["fuel_rate_gps"], float) * hot}
