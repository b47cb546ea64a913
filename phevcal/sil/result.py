"""The SIL result document (``artifacts/sil/<run_id>/result.json``; schema in docs/CONTRACTS.md)."""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path

import numpy as np

from phevcal.hashing import sha256_file, sha256_json
from phevcal.sil.dbc import DEFAULT_DBC, quantisation

SCHEMA = "phevcal.sil.result/1"
HIST_EDGES_S = [0.0, 1e-4, 2e-4, 5e-4, 1e-3, 2e-3, 5e-3, 1e-2, 2e-2, 5e-2, 0.1, 0.2, 0.5, 1.0, 2.0]
# L/100 km from grams: the density phevcal.units states for gasoline
from phevcal.units import GASOLINE_DENSITY_GPL  # noqa: E402


def latency_stats(lat_s: np.ndarray) -> dict:
    x = lat_s[np.isfinite(lat_s)]
    if x.size == 0:
        return {"n": 0, "median_s": None, "p99_s": None, "max_s": None, "mean_s": None}
    return {"n": int(x.size), "median_s": float(np.median(x)), "p99_s": float(np.percentile(x, 99)),
            "max_s": float(x.max()), "mean_s": float(x.mean())}


def histogram(lat_s: np.ndarray) -> dict:
    x = lat_s[np.isfinite(lat_s)]
    edges = list(HIST_EDGES_S) + ([float(x.max()) * 1.01] if x.size and x.max() > HIST_EDGES_S[-1] else [])
    counts, _ = np.histogram(x, bins=edges)
    return {"edges_s": edges, "counts": counts.tolist()}


def fuel_summary(rec: dict, dt_s: float, distance_km: float, veh=None) -> dict:
    """Fuel, L/100 km, final SOC and -- with the vehicle -- phevcal evaluate's Table-5 score
    (SAE J1711-style SOC-corrected fuel, engine starts, ...) from the same scorer."""
    fuel_g = float(np.sum(rec["fuel_rate_gps"]) * dt_s)
    litres = fuel_g / GASOLINE_DENSITY_GPL
    out = {"fuel_g": fuel_g, "fuel_l_per_100km": (litres / distance_km * 100.0) if distance_km > 0 else None,
           "soc_final_frac": float(rec["soc_frac"][-1]) if rec["soc_frac"].size else None}
    if veh is not None:
        from phevcal.evaluate import metrics as M
        from phevcal.evaluate.compare import scoring_for
        from phevcal.sil.strategies import SOC_TARGET_FRAC

        tr = {k: rec[k] for k in ("fuel_rate_gps", "soc_frac", "eng_on", "bat_power_kw", "eng_power_kw") if k in rec}
        sc = M.score_trace(tr, dt_s=dt_s, distance_km=distance_km, sc=scoring_for(veh, SOC_TARGET_FRAC))
        out["corrected_fuel_l_per_100km"] = sc["corrected_fuel_l_per_100km"]
        out["engine_starts"] = sc["engine_starts"]
        out["score"] = sc
    return out


def difference(sil: dict, ref: dict, dt_s: float, sil_sum=None, ref_sum=None) -> dict:
    fs = float(np.sum(sil["fuel_rate_gps"]) * dt_s)
    fr = float(np.sum(ref["fuel_rate_gps"]) * dt_s)
    corr = None
    if sil_sum and ref_sum and "corrected_fuel_l_per_100km" in sil_sum and ref_sum["corrected_fuel_l_per_100km"]:
        c1, c0 = sil_sum["corrected_fuel_l_per_100km"], ref_sum["corrected_fuel_l_per_100km"]
        corr = abs(c1 - c0) / c0
    has_mode = "mode" in ref and np.all(np.asarray(ref["mode"]) >= 0)
    return {"fuel_g_abs": abs(fs - fr), "fuel_rel": abs(fs - fr) / fr if fr > 0 else (0.0 if fs == 0 else None),
            "corrected_fuel_rel": corr,
            "soc_max_abs": float(np.max(np.abs(sil["soc_frac"] - ref["soc_frac"]))),
            "soc_final_abs": float(abs(sil["soc_frac"][-1] - ref["soc_frac"][-1])),
            "eng_power_kw_max_abs": float(np.max(np.abs(sil["eng_power_kw"] - ref["eng_power_kw"]))),
            "fuel_rate_gps_max_abs": float(np.max(np.abs(sil["fuel_rate_gps"] - ref["fuel_rate_gps"]))),
            "mode_mismatch_steps": int(np.sum(sil["mode"] != ref["mode"])) if has_mode else None,
            "eng_on_mismatch_steps": int(np.sum(np.asarray(sil["eng_on"]) != np.asarray(ref["eng_on"])))
            if "eng_on" in ref else None}


# Tolerance of "SIL equals the offline run" (stated in docs/sil.md): the DBC quantises the state
# the controller sees (SOC 2e-5, speed 1e-3 m/s, power 0.01 kW ...) and the command it sends
# (EquivFactor 1e-4, power requests 0.01 kW). A quantum moves a continuous decision by at most
# its half-step; over a cycle that bounds the SOC drift by n * 0.005 kW * dt / (U_nom * Q)
# (< 1e-4 on a WLTC). A discrete decision (engine on/off, mode, the ECMS grid argmin) may flip
# where the exact state sits within half a quantum of a threshold; such a flip changes a few
# steps and trades fuel against SOC at the equivalence factor, so the check compares SOC-corrected
# fuel (phevcal evaluate's J1711-style score): within 0.5 %, and SOC within 0.002 at every step.
TOLERANCE = {"corrected_fuel_rel": 5e-3, "soc_max_abs": 2e-3}


def within(d: dict) -> bool:
    c = d.get("corrected_fuel_rel")
    c = d["fuel_rel"] if c is None else c
    return bool(c is not None and c <= TOLERANCE["corrected_fuel_rel"] and d["soc_max_abs"] <= TOLERANCE["soc_max_abs"])


def build(res: dict, *, offline_rec=None, quantised_rec=None, run_id=None) -> dict:
    cfg, run, plant, cyc = res["cfg"], res["run"], res["plant"], res["cycle"]
    rec = run["rec"]
    dt = plant.dt_s
    dist_km = float(res["dist"][0] / 1000.0)
    veh = plant.veh
    lat = rec["latency_s"]
    deadline_s = dt / cfg["speedup"] if cfg["realtime"] else cfg["timeout_s"]
    dbc_path = Path(res["dbc_path"] or DEFAULT_DBC)
    out = {
        "schema": SCHEMA,
        "run_id": run_id,
        "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "config": cfg,
        "plant": {"name": plant.name, "fingerprint": plant.fingerprint, "dt_s": dt},
        "strategy": cfg["strategy"],
        "cycle": {"name": cyc.name, "steps": int(res["v"].size), "distance_km": dist_km},
        "bus": {"spec": cfg["bus"], "channel": res["channel"]},
        "dbc": {"path": str(dbc_path), "sha256": sha256_file(dbc_path), "quantisation": quantisation()},
        "timing": {"mode": "realtime" if cfg["realtime"] else "lockstep", "speedup": cfg["speedup"] if cfg["realtime"] else None,
                   "deadline_s": deadline_s, "wall_s": run["wall_s"],
                   "steps_per_s": (res["v"].size / run["wall_s"]) if run["wall_s"] > 0 else None},
        "latency": latency_stats(lat),
        "latency_hist": histogram(lat),
        "controller_compute": latency_stats(np.asarray(run["compute_times_s"], float)),
        "deadline_misses": int(run["misses"]),
        "late_frames": int(run["late_frames"]),
        "bad_frames": int(run["bad_frames"]),
        "plant_overruns": int(run["plant_overruns"]),
        "fallback_steps": int(run["fallback_steps"]),
        "controller_lost_at_step": run["lost_at_step"],
        "controller_killed_at_step": run["killed_at_step"],
        "controller_exit_code": run["controller_exit"],
        "faults_injected": {"drop_frac": cfg["drop_frac"], "delay_frac": cfg["delay_frac"], "delay_s": cfg["delay_s"],
                            "kill_at_step": cfg["kill_at_step"], "seed": cfg["seed"]},
        "faults": run["faults"],
        "saturated_signals": run["saturated"],
        "preview": run.get("preview"),
        "result": fuel_summary(rec, dt, dist_km, veh),
        "reference": {},
        "trajectory": {"time_s": res["t"].tolist(), "speed_mps": res["v"].tolist(),
                       "soc_frac": rec["soc_frac"].tolist(), "fuel_rate_gps": rec["fuel_rate_gps"].tolist(),
                       "eng_power_kw": rec["eng_power_kw"].tolist(), "mode": rec["mode"].tolist(),
                       "cmd_value": rec["cmd_value"].tolist(), "source": rec["source"].tolist(),
                       "latency_s": [None if not np.isfinite(x) else float(x) for x in lat]},
    }
    if offline_rec is not None:
        fs = fuel_summary(offline_rec, dt, dist_km, veh)
        d = difference(rec, offline_rec, dt, out["result"], fs)
        out["reference"]["offline"] = dict(fs, difference=d, tolerance=TOLERANCE,
                                           within_tolerance=within(d))
        out["trajectory"]["soc_offline_frac"] = offline_rec["soc_frac"].tolist()
        out["trajectory"]["fuel_rate_offline_gps"] = offline_rec["fuel_rate_gps"].tolist()
    if quantised_rec is not None:
        d = difference(rec, quantised_rec, dt)
        same = bool(np.array_equal(rec["soc_frac"], quantised_rec["soc_frac"])
                    and np.array_equal(rec["fuel_rate_gps"], quantised_rec["fuel_rate_gps"]))
        out["reference"]["quantised"] = dict(fuel_summary(quantised_rec, dt, dist_km), difference=d, identical=same)
    for r in out["reference"].values():
        r.pop("score", None)
    return out


def run_id_for(cfg: dict) -> str:
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    strat = "".join(c if c.isalnum() or c in "-_." else "_" for c in cfg["strategy"])[:24]
    cyc = "".join(c if c.isalnum() or c in "-_." else "_" for c in Path(str(cfg["cycle"])).stem)
    return f"{stamp}-{strat}-{cyc}-{sha256_json([cfg, time.time_ns()])[:6]}"


def write(doc: dict, root: Path, controller_log: Path | None = None) -> Path:
    """Write ``root/<run_id>/result.json`` (+ controller.log) atomically; never overwrites a run."""
    from phevcal.atomic import atomic_dir

    target = Path(root) / doc["run_id"]
    with atomic_dir(target) as tmp:
        (tmp / "result.json").write_text(_dumps(doc))
        if controller_log is not None and Path(controller_log).exists():
            shutil.copy(controller_log, tmp / "controller.log")
    return target


def _dumps(doc) -> str:
    def clean(o):
        if isinstance(o, float) and not np.isfinite(o):
            return None
        if isinstance(o, dict):
            return {k: clean(x) for k, x in o.items()}
        if isinstance(o, (list, tuple)):
            return [clean(x) for x in o]
        if isinstance(o, np.generic):
            return clean(o.item())
        return o
    return json.dumps(clean(doc), indent=1, allow_nan=False)
