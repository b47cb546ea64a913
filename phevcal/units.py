"""The unit vocabulary and conversions.

Every physical quantity in phevcal carries its unit in its name (``power_kw``,
``fuel_rate_gps``, ``soc_frac``). This module is the one place that knows how to convert
between the units a source may use and the canonical ones of ``schema.CHANNELS``.
An unknown unit is an error, never a silent pass-through.
"""

from __future__ import annotations

import math

import numpy as np

from phevcal.errors import PhevcalError

# Physical constants (SI unless the name says otherwise).
GRAVITY_MPS2 = 9.81
AIR_DENSITY_KGPM3 = 1.2
GAS_CONSTANT_AIR_JPKGK = 287.0
KELVIN_OFFSET = 273.15
RPM_PER_RADPS = 60.0 / (2.0 * math.pi)
RADPS_PER_RPM = 2.0 * math.pi / 60.0
# Gasoline: lower heating value and density (EN 228 typical values; stated wherever used).
GASOLINE_LHV_JPG = 42_600.0  # J/g (42.6 MJ/kg)
GASOLINE_DENSITY_GPL = 745.0  # g/L (0.745 kg/L)
STOICH_AFR = 14.7

# canonical unit -> {alias: (scale, offset)} so that canonical = raw * scale + offset.
# Aliases are compared lower-cased with spaces removed.
_LINEAR = {
    "s": {"s": (1, 0), "sec": (1, 0), "second": (1, 0), "seconds": (1, 0), "ms": (1e-3, 0),
          "min": (60, 0), "h": (3600, 0)},
    "m/s": {"m/s": (1, 0), "mps": (1, 0), "km/h": (1 / 3.6, 0), "kph": (1 / 3.6, 0), "kmh": (1 / 3.6, 0),
            "mph": (0.44704, 0), "mi/h": (0.44704, 0)},
    "degc": {"degc": (1, 0), "°c": (1, 0), "c": (1, 0), "celsius": (1, 0), "k": (1, -KELVIN_OFFSET),
             "kelvin": (1, -KELVIN_OFFSET), "degf": (5 / 9, -32 * 5 / 9), "°f": (5 / 9, -32 * 5 / 9),
             "f": (5 / 9, -32 * 5 / 9)},
    "kpa": {"kpa": (1, 0), "bar": (100, 0), "mbar": (0.1, 0), "pa": (1e-3, 0), "psi": (6.894757, 0),
            "hpa": (0.1, 0)},
    "rpm": {"rpm": (1, 0), "1/min": (1, 0), "rad/s": (RPM_PER_RADPS, 0), "radps": (RPM_PER_RADPS, 0)},
    "frac": {"frac": (1, 0), "-": (1, 0), "": (1, 0), "0..1": (1, 0), "%": (0.01, 0), "pct": (0.01, 0),
             "percent": (0.01, 0)},
    "g/s": {"g/s": (1, 0), "gps": (1, 0), "kg/h": (1000 / 3600, 0), "mg/s": (1e-3, 0), "kg/s": (1000, 0)},
    "nm": {"nm": (1, 0), "n·m": (1, 0), "n*m": (1, 0), "n.m": (1, 0), "lbft": (1.355818, 0),
           "lb-ft": (1.355818, 0)},
    "deg": {"deg": (1, 0), "°": (1, 0), "degree": (1, 0), "rad": (180 / math.pi, 0)},
    "v": {"v": (1, 0), "volt": (1, 0), "mv": (1e-3, 0)},
    "a": {"a": (1, 0), "amp": (1, 0), "ma": (1e-3, 0)},
    "kw": {"kw": (1, 0), "w": (1e-3, 0), "mw": (1e3, 0), "hp": (0.7457, 0)},
    "m": {"m": (1, 0), "km": (1000, 0), "mi": (1609.344, 0), "mile": (1609.344, 0)},
    "-": {"-": (1, 0), "": (1, 0), "ratio": (1, 0), "lambda": (1, 0)},
    "0/1": {"0/1": (1, 0), "bool": (1, 0), "-": (1, 0), "": (1, 0)},
}

# More spellings seen in dyno / ECU exports (added for ingest, issue #3; additive only).
_MORE_ALIASES = {
    "m/s": {"km/hr": (1 / 3.6, 0), "kmph": (1 / 3.6, 0), "mi/hr": (0.44704, 0), "ft/s": (0.3048, 0)},
    "degc": {"deg_c": (1, 0), "degreesc": (1, 0), "degreec": (1, 0)},
    "kpa": {"atm": (101.325, 0), "mmhg": (0.1333224, 0), "inhg": (3.386389, 0)},
    "rpm": {"rev/min": (1, 0), "r/min": (1, 0), "min^-1": (1, 0), "rev/s": (60, 0), "rps": (60, 0)},
    "g/s": {"g/h": (1 / 3600, 0), "kg/min": (1000 / 60, 0), "g/min": (1 / 60, 0)},
    "deg": {"degrees": (1, 0), "degca": (1, 0), "°ca": (1, 0), "degcrk": (1, 0)},
    "nm": {"n-m": (1, 0), "lbf-ft": (1.355818, 0), "lbfft": (1.355818, 0), "ft-lb": (1.355818, 0),
           "ftlb": (1.355818, 0)},
}
for _canon, _aliases in _MORE_ALIASES.items():
    for _a, _c in _aliases.items():
        _LINEAR[_canon].setdefault(_a, _c)

# Volumetric fuel flows need a density: canonical g/s = raw * scale * density_gpl.
_FUEL_VOLUME_TO_L_PER_S = {"ccps": 1e-3, "cc/s": 1e-3, "cm^3/s": 1e-3, "cm3/s": 1e-3, "ml/s": 1e-3,
                           "l/h": 1 / 3600, "l/s": 1.0,
                           # added for ingest (issue #3)
                           "cm³/s": 1e-3, "ml/min": 1e-3 / 60, "l/min": 1 / 60, "cc/min": 1e-3 / 60,
                           "gal/h": 3.785411784 / 3600}


def _norm(u: str | None) -> str:
    return (u or "").strip().lower().replace(" ", "")


def conversion(from_unit: str | None, to_unit: str, *, fuel_density_gpl: float = GASOLINE_DENSITY_GPL):
    """Return ``(scale, offset)`` such that ``value_to = value_from * scale + offset``.

    Raises :class:`PhevcalError` for a unit it does not know.
    """
    f, t = _norm(from_unit), _norm(to_unit)
    table = _LINEAR.get(t)
    if table is None:
        raise PhevcalError(f"unknown canonical unit '{to_unit}'", fix="use a unit from phevcal.units")
    if f in table:
        return table[f]
    if t == "g/s" and f in _FUEL_VOLUME_TO_L_PER_S:
        return (_FUEL_VOLUME_TO_L_PER_S[f] * fuel_density_gpl, 0.0)
    known = sorted(set(table) | (set(_FUEL_VOLUME_TO_L_PER_S) if t == "g/s" else set()))
    raise PhevcalError(f"unknown unit '{from_unit}' for a quantity in '{to_unit}'",
                       fix=f"use one of {known} or declare the unit in a --mapping file")


def convert(values, from_unit: str | None, to_unit: str, **kw):
    scale, offset = conversion(from_unit, to_unit, **kw)
    return np.asarray(values, dtype=float) * scale + offset
