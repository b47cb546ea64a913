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

Undeclared effects are plug-ins, loaded by :func:`load_effect` / :func:`load_effects` (the one loader;
``phevcal.synth.plugins`` re-exports it): a spec ``package.module:callable`` or
``path/to/file.py:callable``, or a bare name of an installed ``phevcal.effects`` entry point. It may
name an effect (a callable of the state dict) or a factory (a class, or a callable whose parameters
are all keyword/optional), called with the ``key=value`` arguments given for it (``--effect-arg``,
values read as JSON when they parse). Loaded effects are :class:`NamedEffect`: their exceptions and
malformed outputs become one-line PhevcalErrors naming the plug-in.
"""

from __future__ import annotations

import importlib
import importlib.util
import inspect
import json
import sys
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


_FIX_SPEC = "give --effect as package.module:callable or path/to/file.py:callable"


def parse_effect_args(items: list[str] | None, n_effects: int) -> list[dict]:
    """Parse ``[INDEX:]key=value`` items into one kwargs dict per effect (INDEX is 1-based)."""
    out = [dict() for _ in range(n_effects)]
    for item in items or []:
        head, sep, value = item.partition("=")
        if not sep or not head:
            raise PhevcalError(f"--effect-arg '{item}' is not key=value", channel="--effect-arg",
                               fix="write --effect-arg key=value (or INDEX:key=value with several --effect)")
        idx_s, colon, key = head.rpartition(":")
        if colon:
            try:
                idx = int(idx_s)
            except ValueError:
                raise PhevcalError(f"--effect-arg '{item}': '{idx_s}' is not an effect index",
                                   channel="--effect-arg", fix="INDEX is the 1-based position of the --effect") from None
        else:
            if n_effects != 1:
                raise PhevcalError(f"--effect-arg '{item}' is ambiguous with {n_effects} --effect options",
                                   channel="--effect-arg",
                                   fix="prefix the 1-based effect position: --effect-arg 2:key=value")
            idx, key = 1, head
        if not 1 <= idx <= n_effects:
            raise PhevcalError(f"--effect-arg '{item}': no --effect number {idx} (there are {n_effects})",
                               channel="--effect-arg", fix="use an index between 1 and the number of --effect options")
        try:
            val = json.loads(value)
        except json.JSONDecodeError:
            val = value
        out[idx - 1][key.strip()] = val
    return out


ENTRY_POINT_GROUP = "phevcal.effects"


def _entry_points():
    from importlib.metadata import entry_points
    return entry_points(group=ENTRY_POINT_GROUP)


def _import_target(spec: str):
    mod_name, sep, attr = spec.partition(":")
    if not sep and spec:
        # a bare name: an installed package's entry point in the group "phevcal.effects"
        for ep in _entry_points():
            if ep.name == spec:
                return _import_target(ep.value)
    if not sep or not mod_name or not attr:
        raise PhevcalError(f"effect plug-in '{spec}' lacks ':callable' and is no installed "
                           f"'{ENTRY_POINT_GROUP}' entry point", channel="--effect", fix=_FIX_SPEC)
    if mod_name.endswith(".py") or "/" in mod_name or "\\" in mod_name:
        path = Path(mod_name)
        if not path.is_file():
            raise PhevcalError(f"effect plug-in file not found", file=path, channel="--effect",
                               fix="give an existing .py file, or a module importable from the Python path")
        name = f"phevcal_effect_plugin_{abs(hash(str(path.resolve())))}"
        try:
            sp = importlib.util.spec_from_file_location(name, path)
            module = importlib.util.module_from_spec(sp)
            sp.loader.exec_module(module)
        except Exception as e:  # the plug-in's own import error
            raise PhevcalError(f"effect plug-in '{spec}' failed to import: {type(e).__name__}: {e}",
                               file=path, channel="--effect", fix="fix the plug-in module") from None
    else:
        try:
            module = importlib.import_module(mod_name)
        except ModuleNotFoundError as e:
            if e.name and mod_name.startswith(e.name) and str(Path.cwd()) not in sys.path:
                # A console script does not put the working directory on the path: try it.
                sys.path.insert(0, str(Path.cwd()))
                try:
                    module = importlib.import_module(mod_name)
                except ModuleNotFoundError:
                    module = None
                finally:
                    sys.path.remove(str(Path.cwd()))
            else:
                module = None
            if module is None:
                raise PhevcalError(f"effect plug-in module '{mod_name}' cannot be imported ({e})",
                                   channel="--effect",
                                   fix="install the module, run from the directory that holds it, or give path/to/file.py:callable") from None
        except Exception as e:
            raise PhevcalError(f"effect plug-in '{spec}' failed to import: {type(e).__name__}: {e}",
                               channel="--effect", fix="fix the plug-in module") from None
    obj = module
    for part in attr.split("."):
        if not hasattr(obj, part):
            names = [n for n in dir(module) if not n.startswith("_")]
            raise PhevcalError(f"effect plug-in module '{mod_name}' has no '{attr}'", channel="--effect",
                               fix=f"name one of {names[:12]}")
        obj = getattr(obj, part)
    if not callable(obj):
        raise PhevcalError(f"effect plug-in '{spec}' is not callable", channel="--effect",
                           fix="name a function, a class or a factory")
    return obj


def _is_factory(obj) -> bool:
    if inspect.isclass(obj):
        return True
    try:
        sig = inspect.signature(obj)
    except (TypeError, ValueError):
        return False
    required_pos = [p for p in sig.parameters.values()
                    if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD) and p.default is p.empty]
    return len(required_pos) == 0


class NamedEffect:
    """An effect with the name it was given; turns its exceptions into PhevcalError."""

    def __init__(self, fn, name: str):
        self.fn = fn
        self.name = name

    def reset(self):
        r = getattr(self.fn, "reset", None)
        if callable(r):
            try:
                r()
            except Exception as e:
                raise PhevcalError(f"effect plug-in '{self.name}' raised in reset(): {type(e).__name__}: {e}",
                                   channel="--effect", fix="fix the plug-in") from None

    def __call__(self, s: dict) -> dict:
        try:
            out = self.fn(s)
        except PhevcalError:
            raise
        except Exception as e:
            t = s.get("time_s")
            where = f" at time_s={float(t):.1f}" if t is not None and getattr(t, "ndim", 0) == 0 else ""
            raise PhevcalError(f"effect plug-in '{self.name}' raised{where}: {type(e).__name__}: {e}",
                               channel="--effect", fix="fix the plug-in (it must return a dict of effect keys)") from None
        if out is None:
            return {}
        if not isinstance(out, dict):
            raise PhevcalError(f"effect plug-in '{self.name}' returned {type(out).__name__}, not a dict",
                               channel="--effect", fix=f"return a dict with any of {list(EFFECT_KEYS)}")
        bad = [k for k in out if k not in EFFECT_KEYS]
        if bad:
            raise PhevcalError(f"effect plug-in '{self.name}' returned unknown keys {bad}", channel="--effect",
                               fix=f"return only {list(EFFECT_KEYS)}")
        return out


def load_effect(spec, kwargs: dict | None = None) -> NamedEffect:
    """Resolve a spec (string or callable) into a named, error-wrapped effect."""
    kwargs = dict(kwargs or {})
    if isinstance(spec, NamedEffect):
        return spec
    if isinstance(spec, str):
        obj = _import_target(spec)
        name = spec
    elif callable(spec):
        obj = spec
        name = getattr(spec, "__name__", None) or type(spec).__name__
        if not inspect.isclass(spec) and not kwargs:
            return NamedEffect(spec, name)
    else:
        raise PhevcalError(f"effect {spec!r} is neither a spec string nor a callable", channel="effects",
                           fix=_FIX_SPEC)
    if _is_factory(obj):
        try:
            eff = obj(**kwargs)
        except TypeError as e:
            raise PhevcalError(f"effect factory '{name}' rejected its arguments {kwargs}: {e}",
                               channel="--effect-arg", fix="pass the keyword arguments the factory takes") from None
        except Exception as e:
            raise PhevcalError(f"effect factory '{name}' raised: {type(e).__name__}: {e}", channel="--effect",
                               fix="fix the plug-in factory") from None
        if not callable(eff):
            raise PhevcalError(f"effect factory '{name}' returned {type(eff).__name__}, not a callable",
                               channel="--effect", fix="a factory must return effect(s) -> dict")
        if kwargs:
            name = name + "(" + ", ".join(f"{k}={v}" for k, v in kwargs.items()) + ")"
        return NamedEffect(eff, name)
    if kwargs:
        raise PhevcalError(f"effect '{name}' takes the state dict and no --effect-arg", channel="--effect-arg",
                           fix="drop --effect-arg, or make the plug-in a factory (a class or a function of keywords)")
    return NamedEffect(obj, name)


def load_effects(specs, args: list[str] | None = None) -> list[NamedEffect]:
    specs = list(specs or [])
    per = parse_effect_args(args, len(specs)) if args else [{} for _ in specs]
    return [load_effect(s, k) for s, k in zip(specs, per)]
