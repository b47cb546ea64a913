"""The true vehicle: nominal parameters deviated as a real unit deviates from its data sheet.

``truth.toml`` holds the configuration (data, with reasoning):

* ``[deviations]`` — dotted paths into ``VehicleParams.to_dict()`` (``spec.`` may be omitted;
  ``maps.<table>.<column>`` scales a whole map column) with a relative (``rel_sd``)
  or absolute (``abs_sd``) standard deviation; each draw is a seeded normal clipped at
  ``clip_sd`` standard deviations. A path that the vehicle does not have is an error naming it.
* ``[structure.<name>]`` — the built-in structure the nominal model lacks
  (:mod:`phevcal.synth.structure`), with its parameters; ``enabled = false`` turns one off.
  ``MapDeviation``'s coefficients are drawn from ``[structure.map_deviation]``'s ``*_sd`` keys.

``truth="nominal"`` gives the nominal vehicle with no structure: the model's own view.
"""

from __future__ import annotations

import copy
import tomllib
from pathlib import Path

import numpy as np

from phevcal.errors import PhevcalError
from phevcal.synth.structure import STRUCTURES

TRUTH_FILE = Path(__file__).with_name("truth.toml")


def load_truth_config(truth=None) -> tuple[dict, str]:
    """Return (config dict, source) for ``truth``: None/'default', 'nominal', a path or a dict."""
    if truth is None or truth == "default":
        path = TRUTH_FILE
        with open(path, "rb") as f:
            return tomllib.load(f), "default (phevcal/synth/truth.toml)"
    elif truth == "nominal":
        return {"deviations": {}, "structure": {}, "clip_sd": 2.5}, "nominal"
    elif isinstance(truth, dict):
        return copy.deepcopy(truth), "dict"
    else:
        path = Path(truth)
    try:
        with open(path, "rb") as f:
            cfg = tomllib.load(f)
    except FileNotFoundError:
        raise PhevcalError("truth-vehicle configuration not found", file=path,
                           fix="give an existing TOML (see phevcal/synth/truth.toml)") from None
    except tomllib.TOMLDecodeError as e:
        raise PhevcalError(f"not valid TOML: {e}", file=path, fix="correct the TOML syntax") from None
    return cfg, str(path)


def _get_path(d: dict, path: str):
    cur = d
    for part in path.split("."):
        if isinstance(cur, dict) and part in cur:
            cur = cur[part]
        else:
            return None, False
    return cur, True


def _set_path(d: dict, path: str, value):
    parts = path.split(".")
    cur = d
    for part in parts[:-1]:
        cur = cur[part]
    cur[parts[-1]] = value


def deviate_params(veh_dict: dict, cfg: dict, rng: np.random.Generator, source: str = "truth") -> tuple[dict, dict]:
    """Apply ``cfg['deviations']`` to a copy of ``veh_dict``; returns (new dict, drawn record)."""
    out = copy.deepcopy(veh_dict)
    drawn = {}
    clip = float(cfg.get("clip_sd", 2.5))
    for path in sorted(cfg.get("deviations", {})):
        spec = cfg["deviations"][path]
        val, ok = _get_path(out, path)
        if not ok and "spec" in out:  # VehicleParams.to_dict() = {"spec": ..., "maps": ...}
            val, ok = _get_path(out, "spec." + path)
            if ok:
                path_full = "spec." + path
        else:
            path_full = path
        if not ok:
            raise PhevcalError(f"truth deviation names '{path}', which the vehicle parameters do not have",
                               file=source, channel=path,
                               fix="use a dotted path of VehicleParams.to_dict() (e.g. road.crr)")
        z = float(np.clip(rng.standard_normal(), -clip, clip))
        arr = np.asarray(val, dtype=float)
        if "rel_sd" in spec:
            new = arr * (1.0 + float(spec["rel_sd"]) * z)
        elif "abs_sd" in spec:
            new = arr + float(spec["abs_sd"]) * z
        else:
            raise PhevcalError(f"truth deviation '{path}' needs rel_sd or abs_sd", file=source, channel=path,
                               fix="write e.g. {rel_sd = 0.03}")
        if "min" in spec:
            new = np.maximum(new, float(spec["min"]))
        if "max" in spec:
            new = np.minimum(new, float(spec["max"]))
        new_val = new.tolist() if isinstance(val, (list, tuple)) else float(new)
        _set_path(out, path_full, new_val)
        drawn[path] = {"nominal": val if not isinstance(val, (list, tuple)) else "array",
                       "true": new_val if not isinstance(val, (list, tuple)) else f"x(1{z * float(spec.get('rel_sd', 0)):+.4f})",
                       "z": z}
    return out, drawn


def build_structure(cfg: dict, rng: np.random.Generator, source: str = "truth") -> tuple[list, dict]:
    """Instantiate the built-in structure effects; returns (effects, their parameters)."""
    effects, record = [], {}
    for name in sorted(cfg.get("structure", {})):
        spec = dict(cfg["structure"][name])
        if name not in STRUCTURES:
            raise PhevcalError(f"unknown built-in structure '{name}'", file=source, channel=f"structure.{name}",
                               fix=f"use one of {sorted(STRUCTURES)}")
        if not spec.pop("enabled", True):
            continue
        kwargs = {}
        for k, v in spec.items():
            if k.endswith("_sd"):
                kwargs[k[:-3]] = float(v) * float(np.clip(rng.standard_normal(), -2.5, 2.5))
            else:
                kwargs[k] = v
        try:
            eff = STRUCTURES[name](**kwargs)
        except TypeError as e:
            raise PhevcalError(f"bad parameters for structure '{name}': {e}", file=source,
                               channel=f"structure.{name}", fix="see phevcal/synth/structure.py for its parameters") from None
        effects.append(eff)
        record[name] = kwargs
    return effects, record
