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


@dataclass
class DynoTest:
    """One drive of a batch: its cycle, start conditions, noise seed and undeclared effects."""

    cycle: object
    seed: int = 0
    cold_start: bool = False
    coolant_temp_c: float | None = None
    ambient_temp_c: float = 25.0
    soc_frac: float = 0.34
    effects: list = field(default_factory=list)   # NamedEffect (already loaded)


def _start(t: DynoTest):
    if not -40.0 <= float(t.ambient_temp_c) <= 50.0:
        raise PhevcalError(f"ambient temperature {t.ambient_temp_c} degC out of range", channel="--ambient-temp-c",
                           fix="give a test-cell temperature between -40 and 50 degC")
    if not 0.0 < float(t.soc_frac) < 1.0:
        raise PhevcalError(f"initial SOC {t.soc_frac} out of range", channel="--soc",
                           fix="give the SOC as a fraction between 0 and 1, e.g. 0.34")
    if t.cold_start and t.coolant_temp_c is not None and abs(t.coolant_temp_c - t.ambient_temp_c) > 1e-9:
        raise PhevcalError("--cold-start and --coolant-temp-c disagree", channel="--coolant-temp-c",
                           fix="a cold start begins at ambient: drop one of the two options")
    amb = float(t.ambient_temp_c)
    tc = amb if t.cold_start else float(WARM_COOLANT_C if t.coolant_temp_c is None else t.coolant_temp_c)
    if not -40.0 <= tc <= 120.0:
        raise PhevcalError(f"initial coolant temperature {tc} degC out of range", channel="--coolant-temp-c",
                           fix="give a temperature between -40 and 120 degC")
    to = tc if (t.cold_start or tc <= amb + 1.0) else max(tc - 4.0, amb)
    return tc, to


class _Masked:
    """An effect that acts only on some members of a batch (others get zeros)."""

    def __init__(self, eff, mask):
        self.eff, self.mask = eff, np.asarray(mask, bool)
        self.name = getattr(eff, "name", "effect")

    def reset(self):
        r = getattr(self.eff, "reset", None)
        if callable(r):
            r()

    def __call__(self, s):
        out = self.eff(s) or {}
        return {k: np.where(self.mask, np.asarray(v, float), 0.0) for k, v in out.items()}


def drive(cycle, *, effects=(), effect_args=None, seed: int = 0, truth_seed: int | None = None,
          cold_start: bool = False, coolant_temp_c: float | None = None, ambient_temp_c: float = 25.0,
          soc_frac: float = 0.34, soc_target_frac: float | None = None, vehicle="paper_phev", truth=None,
          sensors=True, controller_params=None, dt_s: float = LOG_DT_S, baseline: bool = False,
          progress=None):
    """Drive ``cycle`` on the virtual dyno and return the log (a :class:`SynthResult`).

    Parameters
    ----------
    cycle: a cycle name (``wltc``, ``nedc``, ...), a CSV path (``time_s,speed_mps``) or a Cycle.
    effects: undeclared effects: callables ``effect(s) -> dict`` (docs/CONTRACTS.md; ``s`` holds
        arrays of shape (B,) -- the virtual dyno steps its plant batched), factories, or spec
        strings ``package.module:callable`` / ``file.py:callable``.
    effect_args: for spec strings, ``[INDEX:]key=value`` items (as ``--effect-arg``), or a list of
        kwargs dicts, one per effect.
    seed: seeds the driver's and the sensors' noise (same seed, same noise whatever the effects).
    truth_seed: seeds the true unit (parameter deviations and structure draws); default ``seed``.
        Tests of one vehicle share it.
    cold_start: start with coolant and oil at ambient; else ``coolant_temp_c`` (default 90 degC).
    truth: None/'default' (phevcal/synth/truth.toml), 'nominal' (no deviation, no structure), a path
        or a dict of the same layout.
    sensors: True (phevcal/synth/sensors.toml), False (exact signals) or a TOML path.
    baseline: also drive the same test without the undeclared effects (same seeds, same true
        unit, in the same batch) and return ``(with_effects, without)``.
    """
    if isinstance(effect_args, (list, tuple)) and effect_args and isinstance(effect_args[0], dict):
        user = [load_effect(e, k) for e, k in zip(effects, effect_args)]
    else:
        user = load_effects(effects, effect_args)
    test = DynoTest(cycle, seed, cold_start, coolant_temp_c, ambient_temp_c, soc_frac, user)
    tests = [test, DynoTest(cycle, seed, cold_start, coolant_temp_c, ambient_temp_c, soc_frac, [])] if baseline else [test]
    res = drive_batch(tests, truth_seed=seed if truth_seed is None else truth_seed, vehicle=vehicle, truth=truth,
                      sensors=sensors, controller_params=controller_params, soc_target_frac=soc_target_frac,
                      dt_s=dt_s, progress=progress)
    return (res[0], res[1]) if baseline else res[0]


def drive_batch(tests: list[DynoTest], *, truth_seed: int = 0, vehicle="paper_phev", truth=None, sensors=True,
                controller_params=None, soc_target_frac: float | None = None, dt_s: float = LOG_DT_S,
                progress=None) -> list[SynthResult]:
    """Drive several tests of ONE true unit at once (a batched plant); one result per test."""
    from phevcal.control.rule_based import RuleBasedController
    from phevcal.physics.plant import PhysicsPlant
    from phevcal.vehicles import VehicleParams

    B = len(tests)
    cycles = [_load_cycle(t.cycle) for t in tests]
    veh_nom = _load_vehicle(vehicle)
    starts = [_start(t) for t in tests]
    t_cool0 = np.array([s[0] for s in starts])
    t_oil0 = np.array([s[1] for s in starts])
    amb = np.array([float(t.ambient_temp_c) for t in tests])
    soc0 = np.array([float(t.soc_frac) for t in tests])

    # ---- the true unit: deviations + built-in structure (seeded by truth_seed)
    truth_ss, struct_ss = np.random.SeedSequence([int(truth_seed), 1]).spawn(2)
    rng_truth, rng_struct = np.random.default_rng(truth_ss), np.random.default_rng(struct_ss)
    cfg, truth_src = load_truth_config(truth)
    veh_dict, drawn = deviate_params(veh_nom.to_dict(), cfg, rng_truth, truth_src)
    try:
        veh_true = VehicleParams.from_dict(veh_dict)
    except PhevcalError as e:
        raise PhevcalError(f"truth deviations give invalid vehicle parameters: {e.message}", file=truth_src,
                           channel=e.channel, fix="reduce the deviation's sd or bound it with min/max") from None
    structure, structure_rec = build_structure(cfg, rng_struct, truth_src)

    # ---- effects: structure for all, each undeclared effect for the tests that carry it
    eff_list = [NamedEffect(e, f"builtin:{e.name}") for e in structure]
    seen, wrapped = [], {}
    for t in tests:
        for e in t.effects:
            if not any(e is x for x in seen):
                seen.append(e)
                wrapped[id(e)] = load_effect(e)   # specs/callables -> NamedEffect (errors named)
    for e in seen:
        mask = [any(e is x for x in t.effects) for t in tests]
        w = wrapped[id(e)]
        eff_list.append(w if all(mask) else _Masked(w, mask))
    for e in eff_list:
        e.reset()

    # ---- per-test noise streams
    drv_rngs, sen_rngs = [], []
    for t in tests:
        d_ss, s_ss = np.random.SeedSequence([int(t.seed), 2]).spawn(2)
        drv_rngs.append(np.random.default_rng(d_ss))
        sen_rngs.append(np.random.default_rng(s_ss))

    # ---- references, padded to the longest test with standstill
    refs = [c.resample(dt_s) for c in cycles]
    lens = [r.time_s.size for r in refs]
    n = max(lens)
    v_ref = np.zeros((n, B))
    a_ref = np.zeros((n, B))
    for j, r in enumerate(refs):
        v_ref[: lens[j], j] = r.speed_mps
        if lens[j] > 1:
            a_ref[: lens[j], j] = np.gradient(r.speed_mps, r.time_s)

    plant = PhysicsPlant(veh_true, dt_s=dt_s, effects=eff_list, batch=B)
    plant.reset(soc_frac=soc0, coolant_temp_c=t_cool0, ambient_temp_c=amb, oil_temp_c=t_oil0)
    rb = RuleBasedController(veh_nom, params=controller_params, dt_s=dt_s)
    rb.reset(soc_target_frac=soc_target_frac)
    drv = Driver(veh_nom, veh_true, drv_rngs)
    m_eff = drv.m_true
    road = drv.road_true

    rec: dict[str, list] = {}
    soc, cool = soc0.copy(), t_cool0.copy()
    for k in range(n):
        v, a = drv.step(v_ref[k], a_ref[k], dt_s)
        demand_kw = (m_eff * a + np.where(v > road.v_stand, road.f0, 0.0) + road.c2 * v * v) * v / 1000.0
        obs = {"veh_speed_mps": v, "accel_mps2": a, "demand_power_kw": demand_kw, "soc_frac": soc,
               "coolant_temp_c": cool, "dt_s": dt_s}
        p_bat_req, mode_req = rb.act(obs)
        out = plant.step(v, a, p_bat_req, mode_req)
        soc, cool = out["soc_frac"], out["coolant_temp_c"]
        out["ref_speed_mps"] = v_ref[k]
        out["eng_on_cmd"] = rb.last["eng_on_cmd"]
        for key, val in out.items():
            arr = np.asarray(val)
            if arr.shape == (B,) and arr.dtype.kind in "biuf":
                rec.setdefault(key, []).append(arr)
        if progress is not None and k % 1000 == 0:
            progress(k, n)
    stacked = {key: np.asarray(vals, dtype=float) for key, vals in rec.items() if len(vals) == n}

    results = []
    scfg = None if sensors is False else load_sensor_config(None if sensors is True else sensors)
    sensor_src = "none" if sensors is False else ("default" if sensors is True else str(sensors))
    for j, t in enumerate(tests):
        nj = lens[j]
        cols = {key: arr[:nj, j].copy() for key, arr in stacked.items()}
        cols["time_s"] = refs[j].time_s.astype(float)
        if "mode" in cols and ("clutch_s1" not in cols or "clutch_s2" not in cols):
            m = cols["mode"].astype(int)
            cols["clutch_s1"] = np.array([DRUM.get(x, (0, 0))[0] for x in m], dtype=float)
            cols["clutch_s2"] = np.array([DRUM.get(x, (0, 0))[1] for x in m], dtype=float)
        missing = [c for c in CHANNELS if c not in cols]
        canon = {c: cols.get(c, np.full(nj, np.nan)) for c in CHANNELS}
        if scfg is None:
            measured = {c: v.copy() for c, v in canon.items()}
        else:
            measured = apply_sensors(canon, dt_s, sen_rngs[j], scfg)
        for c, ch in CHANNELS.items():
            if c != "time_s":
                measured[c] = np.clip(measured[c], ch.lo, ch.hi)
        frame = pd.DataFrame({c: measured[c] for c in CHANNELS})
        truth_df = pd.DataFrame(cols)
        meta = {
            "generator": "phevcal synth",
            "cycle": cycles[j].name,
            "seed": int(t.seed),
            "truth_seed": int(truth_seed),
            "dt_s": dt_s,
            "vehicle": getattr(getattr(veh_nom, "spec", None), "name", str(vehicle)),
            "start": {"cold_start": bool(t.cold_start), "coolant_temp_c": float(t_cool0[j]),
                      "oil_temp_c": float(t_oil0[j]), "ambient_temp_c": float(amb[j]), "soc_frac": float(soc0[j])},
            "soc_target_frac": rb.soc_target_frac,
            "controller": {"name": "rule_based", "params": rb.params},
            "effects": [wrapped[id(e)].name for e in t.effects],
            "truth": {"source": truth_src, "deviations": drawn, "structure": structure_rec},
            "sensors": sensor_src,
            "channels_not_modelled": missing,
        }
        results.append(SynthResult(frame=frame, truth=truth_df, meta=meta,
                                   summary=summarize(frame, truth_df, veh_nom, meta)))
    return results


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
