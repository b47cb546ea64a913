"""The virtual chassis dyno: driver + rule-based VCU + true vehicle (PhysicsPlant) + sensors.

``drive(cycle, effects=[...], seed=0, ...)`` runs one test at the log rate (0.1 s) and returns a
:class:`SynthResult` with the measured log (every channel of docs/CHANNELS.md), the true
signals, the metadata and a summary. Nothing here writes files; see :func:`write`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from phevcal import units
from phevcal.errors import PhevcalError
from phevcal.schema import CHANNELS
from phevcal.synth.driver import Driver
from phevcal.synth.plugins import NamedEffect, load_effect, load_effects
from phevcal.synth.sensors import apply_sensors, load_sensor_config
from phevcal.synth.truth import build_structure, deviate_params, load_truth_config

LOG_DT_S = 0.1
WARM_COOLANT_C = 90.0  # the paper's HIL start (Section 4): warm engine at 90 degC
DRUM = {0: (0, 0), 1: (0, 1), 2: (1, 1), 3: (1, 0)}  # mode -> (S1, S2), Eq. (1)
MODE_NAMES = {"ev": 0, "series": 1, "parallel": 2, "power_split": 3}


@dataclass
class SynthResult:
    frame: pd.DataFrame          # measured log (canonical channels, 10 Hz)
    truth: pd.DataFrame          # true signals before the sensor model (plus plant extras)
    meta: dict = field(default_factory=dict)
    summary: dict = field(default_factory=dict)


def _load_cycle(cycle):
    from phevcal.cycles import Cycle, load_cycle
    if isinstance(cycle, Cycle):
        return cycle
    return load_cycle(cycle)


def _load_vehicle(vehicle):
    from phevcal.vehicles import VehicleParams, load_vehicle
    if isinstance(vehicle, VehicleParams):
        return vehicle
    return load_vehicle(vehicle)


def _seeds(seed: int, truth_seed: int):
    truth_ss, struct_ss = np.random.SeedSequence([int(truth_seed), 1]).spawn(2)
    driver_ss, sensor_ss = np.random.SeedSequence([int(seed), 2]).spawn(2)
    return (np.random.default_rng(truth_ss), np.random.default_rng(struct_ss),
            np.random.default_rng(driver_ss), np.random.default_rng(sensor_ss))


def _mode_int(m):
    if m is None:
        return -1
    if isinstance(m, str):
        return MODE_NAMES.get(m, -1)
    try:
        return int(m)
    except (TypeError, ValueError):
        return -1


def drive(cycle, *, effects=(), effect_args=None, seed: int = 0, truth_seed: int | None = None, cold_start: bool = False,
          coolant_temp_c: float | None = None, ambient_temp_c: float = 25.0, soc_frac: float = 0.34,
          soc_target_frac: float | None = None, vehicle="paper_phev", truth=None, sensors=True,
          controller_params=None, dt_s: float = LOG_DT_S, progress=None) -> SynthResult:
    """Drive ``cycle`` on the virtual dyno and return the log.

    Parameters
    ----------
    cycle: a cycle name (``wltc``, ``nedc``, ...), a CSV path (``time_s,speed_mps``) or a Cycle.
    effects: undeclared effects: callables ``effect(s) -> dict`` (docs/CONTRACTS.md), factories,
        or spec strings ``package.module:callable`` / ``file.py:callable``.
    effect_args: for spec strings, ``[INDEX:]key=value`` items (as ``--effect-arg``), or a list of
        kwargs dicts, one per effect.
    seed: seeds the driver's and the sensors' noise (each its own stream: same seed, same noise
        whatever the effects).
    truth_seed: seeds the true unit (parameter deviations and structure draws); default ``seed``.
        Tests of one vehicle share it.
    cold_start: start with coolant and oil at ambient; else ``coolant_temp_c`` (default 90 degC).
    truth: None/'default' (phevcal/synth/truth.toml), 'nominal' (no deviation, no structure), a path
        or a dict of the same layout.
    sensors: True (phevcal/synth/sensors.toml), False (exact signals) or a TOML path.
    """
    cyc = _load_cycle(cycle)
    veh_nom = _load_vehicle(vehicle)
    truth_seed = int(seed if truth_seed is None else truth_seed)
    rng_truth, rng_struct, rng_driver, rng_sensor = _seeds(seed, truth_seed)

    # ---- start conditions
    if not -40.0 <= float(ambient_temp_c) <= 50.0:
        raise PhevcalError(f"ambient temperature {ambient_temp_c} degC out of range", channel="--ambient-temp-c",
                           fix="give a test-cell temperature between -40 and 50 degC")
    if not 0.0 < float(soc_frac) < 1.0:
        raise PhevcalError(f"initial SOC {soc_frac} out of range", channel="--soc",
                           fix="give the SOC as a fraction between 0 and 1, e.g. 0.34")
    if cold_start and coolant_temp_c is not None and abs(coolant_temp_c - ambient_temp_c) > 1e-9:
        raise PhevcalError("--cold-start and --coolant-temp-c disagree", channel="--coolant-temp-c",
                           fix="a cold start begins at ambient: drop one of the two options")
    t_cool0 = float(ambient_temp_c) if cold_start else float(WARM_COOLANT_C if coolant_temp_c is None else coolant_temp_c)
    if not -40.0 <= t_cool0 <= 120.0:
        raise PhevcalError(f"initial coolant temperature {t_cool0} degC out of range", channel="--coolant-temp-c",
                           fix="give a temperature between -40 and 120 degC")
    t_oil0 = t_cool0 if cold_start or t_cool0 <= ambient_temp_c + 1 else max(t_cool0 - 4.0, ambient_temp_c)

    # ---- effects: built-in structure, then user plug-ins
    cfg, truth_src = load_truth_config(truth)
    veh_dict, drawn = deviate_params(veh_nom.to_dict(), cfg, rng_truth, truth_src)
    from phevcal.vehicles import VehicleParams
    try:
        veh_true = VehicleParams.from_dict(veh_dict)
    except PhevcalError as e:
        raise PhevcalError(f"truth deviations give invalid vehicle parameters: {e.message}", file=truth_src,
                           channel=e.channel, fix="reduce the deviation's sd or bound it with min/max") from None
    structure, structure_rec = build_structure(cfg, rng_struct, truth_src)
    if isinstance(effect_args, (list, tuple)) and effect_args and isinstance(effect_args[0], dict):
        user = [load_effect(e, k) for e, k in zip(effects, effect_args)]
    else:
        user = load_effects(effects, effect_args)
    all_effects = [NamedEffect(e, f"builtin:{e.name}") for e in structure] + user
    for e in all_effects:
        e.reset()

    # ---- plant, controller, driver
    from phevcal.control.rule_based import RuleBasedController
    from phevcal.physics import road_load
    from phevcal.physics.plant import PhysicsPlant

    plant = PhysicsPlant(veh_true, dt_s=dt_s, effects=all_effects)
    plant.reset(soc_frac=float(soc_frac), coolant_temp_c=t_cool0, ambient_temp_c=float(ambient_temp_c),
                oil_temp_c=t_oil0)
    rb = RuleBasedController(veh_nom, params=controller_params, dt_s=dt_s)
    rb.reset(soc_target_frac=soc_target_frac)
    drv = Driver(veh_nom, veh_true, rng_driver)

    ref = cyc.resample(dt_s)
    t = ref.time_s
    v_ref = ref.speed_mps
    a_ref = np.gradient(v_ref, t) if t.size > 1 else np.zeros_like(v_ref)
    n = t.size

    rec: dict[str, list] = {}
    eng_on = 0.0
    out = {}
    for k in range(n):
        v, a = drv.step(float(v_ref[k]), float(a_ref[k]), dt_s)
        dem = road_load.wheel_demand(veh_true, v, a)
        obs = {"veh_speed_mps": v, "accel_mps2": a, "demand_power_kw": float(dem["power_kw"]),
               "soc_frac": float(out.get("soc_frac", soc_frac)), "eng_on": eng_on,
               "coolant_temp_c": float(out.get("coolant_temp_c", t_cool0)), "dt_s": dt_s}
        p_bat_req, mode_req = rb.act(obs)
        out = plant.step(v, a, p_bat_req, mode_req)
        eng_on = float(out.get("eng_on", 0.0))
        out = dict(out)
        out["veh_speed_mps"] = v
        out["accel_mps2"] = a
        out["ref_speed_mps"] = float(v_ref[k])
        out["p_bat_req_kw"] = p_bat_req
        out["eng_on_cmd"] = float(rb.last["eng_on_cmd"])
        for key, val in out.items():
            if isinstance(val, (bool, int, float, np.number, np.bool_)) or (np.ndim(val) == 0 and val is not None):
                try:
                    rec.setdefault(key, []).append(float(val))
                except (TypeError, ValueError):
                    continue
        if progress is not None and k % 1000 == 0:
            progress(k, n)

    truth_cols = {kk: np.asarray(vv, dtype=float) for kk, vv in rec.items() if len(vv) == n}
    truth_cols["time_s"] = t.astype(float)
    truth_cols["ambient_temp_c"] = truth_cols.get("ambient_temp_c", np.full(n, float(ambient_temp_c)))
    if "mode" in truth_cols and ("clutch_s1" not in truth_cols or "clutch_s2" not in truth_cols):
        m = truth_cols["mode"].astype(int)
        truth_cols["clutch_s1"] = np.array([DRUM.get(x, (0, 0))[0] for x in m], dtype=float)
        truth_cols["clutch_s2"] = np.array([DRUM.get(x, (0, 0))[1] for x in m], dtype=float)
    missing = [c for c in CHANNELS if c not in truth_cols]
    canon = {c: truth_cols.get(c, np.full(n, np.nan)) for c in CHANNELS}

    # ---- sensors
    if sensors is False:
        measured = {c: v.copy() for c, v in canon.items()}
        sensor_src = "none"
    else:
        scfg = load_sensor_config(None if sensors is True else sensors)
        measured = apply_sensors(canon, dt_s, rng_sensor, scfg)
        sensor_src = "default" if sensors is True else str(sensors)
    for c, ch in CHANNELS.items():
        if c != "time_s":
            measured[c] = np.clip(measured[c], ch.lo, ch.hi)
    frame = pd.DataFrame({c: measured[c] for c in CHANNELS})
    truth_df = pd.DataFrame(truth_cols)

    meta = {
        "generator": "phevcal synth",
        "cycle": cyc.name,
        "seed": int(seed),
        "truth_seed": truth_seed,
        "dt_s": dt_s,
        "vehicle": getattr(veh_nom, "name", str(vehicle)),
        "start": {"cold_start": bool(cold_start), "coolant_temp_c": t_cool0, "oil_temp_c": t_oil0,
                  "ambient_temp_c": float(ambient_temp_c), "soc_frac": float(soc_frac)},
        "soc_target_frac": rb.soc_target_frac,
        "effects": [e.name for e in user],
        "truth": {"source": truth_src, "deviations": drawn, "structure": structure_rec},
        "sensors": sensor_src,
        "channels_not_modelled": missing,
    }
    summary = summarize(frame, truth_df, veh_nom, meta)
    return SynthResult(frame=frame, truth=truth_df, meta=meta, summary=summary)


def summarize(frame: pd.DataFrame, truth: pd.DataFrame, veh, meta: dict) -> dict:
    t = frame["time_s"].to_numpy()
    dist_km = float(np.trapezoid(truth["veh_speed_mps"].to_numpy(), t) / 1000.0)
    density = units.GASOLINE_DENSITY_GPL
    try:
        density = float(veh.to_dict()["engine"]["mvm"]["fuel_density_gpl"])
    except (KeyError, TypeError, AttributeError):
        pass
    fuel_meas_g = float(np.trapezoid(np.maximum(frame["fuel_rate_gps"].to_numpy(), 0.0), t))
    fuel_true_g = float(np.trapezoid(truth["fuel_rate_gps"].to_numpy(), t)) if "fuel_rate_gps" in truth else float("nan")
    fuel_l = fuel_meas_g / density
    starts = 0
    if "eng_on" in truth:
        on = truth["eng_on"].to_numpy() > 0.5
        starts = int(np.sum(on[1:] & ~on[:-1]) + (1 if on[0] else 0))
    cool = frame["coolant_temp_c"].to_numpy()
    soc = truth["soc_frac"].to_numpy() if "soc_frac" in truth else frame["soc_frac"].to_numpy()
    return {
        "cycle": meta["cycle"],
        "seed": meta["seed"],
        "truth_seed": meta["truth_seed"],
        "rows": int(len(frame)),
        "duration_s": float(t[-1] - t[0]) if len(t) else 0.0,
        "distance_km": dist_km,
        "fuel_g": fuel_meas_g,
        "fuel_true_g": fuel_true_g,
        "fuel_l": fuel_l,
        "fuel_l_per_100km": fuel_l / dist_km * 100.0 if dist_km > 0 else None,
        "soc_start_frac": float(soc[0]),
        "soc_final_frac": float(soc[-1]),
        "coolant_start_c": float(cool[0]),
        "coolant_end_c": float(cool[-1]),
        "coolant_max_c": float(np.nanmax(cool)),
        "engine_starts": starts,
        "max_speed_error_mps": float(np.max(np.abs(truth["veh_speed_mps"] - truth["ref_speed_mps"]))),
        "effects": meta["effects"],
        "start": meta["start"],
        "channels_not_modelled": meta["channels_not_modelled"],
    }


def write(result: SynthResult, out, *, fmt: str | None = None, overwrite: bool = False,
          float32: bool = False) -> Path:
    """Write the measured log atomically (CSV, Parquet or MDF4 by suffix or ``fmt``)."""
    from phevcal.synth.writers import write_log
    return write_log(result.frame, out, fmt=fmt, meta=result.meta, overwrite=overwrite, float32=float32)
