"""Effect plumbing (docs/CONTRACTS.md): one mechanism for declared and undeclared effects.

An effect is a callable ``effect(s: dict) -> dict`` called once per plant step with the plant's
state and signals (scalars, or arrays of shape (B,) for a batched plant):

    time_s, dt_s, veh_speed_mps, accel_mps2, eng_speed_rpm, eng_torque_nm, eng_power_kw, eng_on,
    coolant_temp_c, oil_temp_c, ambient_temp_c, intake_temp_c, soc_frac, bat_current_a, bat_power_kw,
    fuel_rate_gps (before effects), t_since_engine_start_s, t_since_engine_stop_s,
    t_since_mode_change_s, mode

It returns a dict with any of these keys (missing = 0):

    fuel_rate_gps       g/s added to the engine fuel rate, only while the engine runs
    coolant_heat_kw     kW added to the net heat flow into the coolant (negative cools)
    elec_load_kw        kW of extra electrical load drawn from the battery
    eng_torque_loss_nm  N*m of extra friction the engine must overcome

A callable may be an object holding its own state; its optional ``reset()`` is called at plant reset.
The values the plant passes describe the step being computed: the operating point (speeds, torques,
powers, mode, clocks) of this step, and the slow states (temperatures, SOC, battery current) at its
start. ``eng_torque_loss_nm`` and ``elec_load_kw`` act in the same step.

Declared effects (what ``phevcal diagnose`` fits) are data, see ``phevcal.physics.declared``; they are
callables of the same kind.
"""

from __future__ import annotations

import importlib
import importlib.util
from pathlib import Path

import numpy as np

from phevcal.errors import PhevcalError

EFFECT_KEYS = ("fuel_rate_gps", "coolant_heat_kw", "elec_load_kw", "eng_torque_loss_nm")
STATE_KEYS = ("time_s", "dt_s", "veh_speed_mps", "accel_mps2", "eng_speed_rpm", "eng_torque_nm", "eng_power_kw",
              "eng_on", "coolant_temp_c", "oil_temp_c", "ambient_temp_c", "intake_temp_c", "soc_frac",
              "bat_current_a", "bat_power_kw", "fuel_rate_gps", "t_since_engine_start_s", "t_since_engine_stop_s",
              "t_since_mode_change_s", "mode")


def effect_name(e) -> str:
    return getattr(e, "name", None) or getattr(e, "__qualname__", None) or type(e).__name__


class EffectSet:
    """Calls every effect once per step and sums their contributions per key."""

    def __init__(self, effects=()):
        self.effects = list(effects or ())
        for e in self.effects:
            if not callable(e):
                raise PhevcalError(f"effect {e!r} is not callable", channel="effects",
                                   fix="an effect is a callable effect(state: dict) -> dict")

    def __bool__(self):
        return bool(self.effects)

    def reset(self):
        for e in self.effects:
            r = getattr(e, "reset", None)
            if callable(r):
                r()

    def __call__(self, state: dict, shape=()) -> dict:
        tot = {k: 0.0 for k in EFFECT_KEYS}
        for e in self.effects:
            try:
                out = e(state)
            except PhevcalError:
                raise
            except Exception as ex:  # a plug-in's bug: name it, do not hide it
                raise PhevcalError(f"effect raised {type(ex).__name__}: {ex}", channel=effect_name(e),
                                   fix="fix the effect's code (it is called with the state dict of "
                                       "phevcal.physics.effects)") from ex
            if not out:
                continue
            if not isinstance(out, dict):
                raise PhevcalError(f"effect returned {type(out).__name__}, not a dict", channel=effect_name(e),
                                   fix=f"return a dict with keys from {EFFECT_KEYS}")
            for k, v in out.items():
                if k not in tot:
                    raise PhevcalError(f"effect returned unknown key '{k}'", channel=effect_name(e),
                                       fix=f"use keys from {EFFECT_KEYS}")
                v = np.asarray(v, dtype=float)
                if not np.all(np.isfinite(v)):
                    raise PhevcalError(f"effect returned a non-finite '{k}'", channel=effect_name(e),
                                       fix="return finite numbers")
                tot[k] = tot[k] + (v if v.ndim else float(v))
        return tot


def load_effect(spec: str):
    """Import ``package.module:callable`` (or ``path/to/file.py:callable``); a class is instantiated."""
    if ":" not in spec:
        raise PhevcalError(f"effect '{spec}' is not of the form module:callable", channel="--effect",
                           fix="write e.g. mypkg.effects:accessory_load")
    mod_name, attr = spec.rsplit(":", 1)
    try:
        if mod_name.endswith(".py"):
            p = Path(mod_name)
            if not p.exists():
                raise FileNotFoundError(mod_name)
            sp = importlib.util.spec_from_file_location(p.stem, p)
            mod = importlib.util.module_from_spec(sp)
            sp.loader.exec_module(mod)
        else:
            mod = importlib.import_module(mod_name)
    except Exception as ex:
        raise PhevcalError(f"cannot import effect module '{mod_name}' ({type(ex).__name__}: {ex})",
                           channel="--effect", fix="check the module path and that it imports cleanly") from None
    obj = getattr(mod, attr, None)
    if obj is None:
        raise PhevcalError(f"module '{mod_name}' has no '{attr}'", channel="--effect",
                           fix="name a callable defined in that module")
    if isinstance(obj, type):
        obj = obj()
    if not callable(obj):
        raise PhevcalError(f"'{spec}' is not callable", channel="--effect",
                           fix="an effect is a callable effect(state: dict) -> dict")
    return obj
