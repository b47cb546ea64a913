"""Sensor model: first-order lag, bias, white noise and quantisation per channel, seeded.

Parameters are data (``sensors.toml``); see that file for the values and their reasoning.
"""

from __future__ import annotations

import copy
import tomllib
from pathlib import Path

import numpy as np

from phevcal.errors import PhevcalError

SENSORS_FILE = Path(__file__).with_name("sensors.toml")
_KEYS = {"tau_s", "noise", "quant", "bias"}
# Channels that are exact by construction (states, not measurements).
EXACT = {"time_s", "clutch_s1", "clutch_s2"}
DEFAULT_QUANT = 1e-4


def load_sensor_config(path: str | Path | None = None) -> dict:
    p = Path(path) if path is not None else SENSORS_FILE
    try:
        with open(p, "rb") as f:
            cfg = tomllib.load(f)
    except FileNotFoundError:
        raise PhevcalError("sensor configuration not found", file=p, fix="give an existing TOML") from None
    except tomllib.TOMLDecodeError as e:
        raise PhevcalError(f"not valid TOML: {e}", file=p, fix="correct the TOML syntax") from None
    ch = cfg.get("channels", {})
    for name, spec in ch.items():
        bad = set(spec) - _KEYS
        if bad:
            raise PhevcalError(f"unknown sensor key(s) {sorted(bad)}", file=p, channel=name,
                               fix=f"use only {sorted(_KEYS)}")
        for k, v in spec.items():
            if not isinstance(v, (int, float)) or v < 0 and k != "bias":
                raise PhevcalError(f"sensor '{k}' must be a non-negative number, got {v!r}", file=p,
                                   channel=name, fix="give a number >= 0")
    return copy.deepcopy(ch)


def first_order_lag(x: np.ndarray, tau_s: float, dt_s: float) -> np.ndarray:
    """Exact discretisation of dy/dt = (x - y)/tau for piecewise-constant x, y(0) = x(0)."""
    x = np.asarray(x, dtype=float)
    if tau_s <= 0 or x.size == 0:
        return x.copy()
    a = float(np.exp(-dt_s / tau_s))
    b = 1.0 - a
    # a plain loop: importing scipy.signal costs seconds, the loop costs ~10 ms per 20k samples
    y = np.empty_like(x)
    acc = float(x[0])
    for i, xi in enumerate(x.tolist()):
        acc = a * acc + b * xi
        y[i] = acc
    return y


def apply_sensors(frame: dict, dt_s: float, rng: np.random.Generator, config: dict | None = None) -> dict:
    """Return measured channels from true ones (a dict of equal-length arrays).

    Each channel draws its noise from its own generator spawned from ``rng`` in a fixed order
    (sorted names), so adding a channel does not change the others' noise.
    """
    cfg = load_sensor_config() if config is None else config
    names = sorted(frame)
    seeds = rng.bit_generator.seed_seq.spawn(len(names)) if hasattr(rng.bit_generator, "seed_seq") else None
    out = {}
    for i, name in enumerate(names):
        x = np.asarray(frame[name], dtype=float)
        if name in EXACT:
            out[name] = x.copy()
            continue
        spec = cfg.get(name, {})
        y = first_order_lag(x, float(spec.get("tau_s", 0.0)), dt_s)
        y = y + float(spec.get("bias", 0.0))
        sd = float(spec.get("noise", 0.0))
        if sd > 0:
            g = np.random.default_rng(seeds[i]) if seeds is not None else rng
            y = y + g.normal(0.0, sd, size=y.shape)
        q = float(spec.get("quant", DEFAULT_QUANT))
        if q > 0:
            y = np.round(y / q) * q
        out[name] = y
    return out
