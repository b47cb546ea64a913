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


def fuel_summary(rec: dict, dt_s: float, distance_km: float) -> dict:
    fuel_g = float(np.sum(rec["fuel_rate_gps"]) * dt_s)
    litres = fuel_g / GASOLINE_DENSITY_GPL
    return {"fuel_g": fuel_g, "fuel_l_per_100km": (litres / distance_km * 100.0) if distance_km > 0 else None,
            "soc_final_frac": float(rec["soc_frac"][-1]) if rec["soc_frac"].size else None}


def difference(sil: dict, ref: dict, dt_s: float) -> dict:
    fs = float(np.sum(sil["fuel_rate_gps"]) * dt_s)
    fr = float(np.sum(ref["fuel_rate_gps"]) * dt_s)
    return {"fuel_g_abs": abs(fs - fr), "fuel_rel": abs(fs - fr) / fr if fr > 0 else (0.0 if fs == 0 else None),
            "soc_max_abs": float(np.max(np.abs(sil["soc_frac"] - ref["soc_frac"]))),
            "soc_final_abs": float(abs(sil["soc_frac"][-1] - ref["soc_frac"][-1])),
            "eng_power_kw_max_abs": float(np.max(np.abs(sil["eng_power_kw"] - ref["eng_power_kw"]))),
            "fuel_rate_gps_max_abs": float(np.max(np.abs(sil["fuel_rate_gps"] - ref["fuel_rate_gps"]))),
            "mode_mismatch_steps": int(np.sum(sil["mode"] != ref["mode"]))}


# Tolerance of "SIL equals the offline run" (stated in docs/sil.md): the DBC quantises the state
# the controller sees (SOC 2e-5, speed 1e-3 m/s, power 0.01 kW ...) and the command it sends
# (EquivFactor 1e-4, power requests 0.01 kW). A quantum moves a continuous decision by at most
# its half-step; over a cycle that bounds the SOC drift by n * 0.005 kW * dt / (U_nom * Q)
# (< 1e-4 on a WLTC). A discrete decision (engine on/off, mode, the ECMS grid argmin) may flip
# where the exact state sits within half a quantum of a threshold; such a flip changes a few
# steps. The tolerance below allows that: fuel within 0.5 %, SOC within 0.002 at every step.
TOLERANCE = {"fuel_rel": 5e-3, "soc_max_abs": 2e-3}


def build(res: dict, *, offline_rec=None, quantised_rec=None, run_id=None) -> dict:
    cfg, run, plant, cyc = res["cfg"], res["run"], res["plant"], res["cycle"]
    rec = run["rec"]
    dt = plant.dt_s
    dist_km = float(res["dist"][-1] / 1000.0)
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
        "result": fuel_summary(rec, dt, dist_km),
        "reference": {},
        "trajectory": {"time_s": res["t"].tolist(), "speed_mps": res["v"].tolist(),
                       "soc_frac": rec["soc_frac"].tolist(), "fuel_rate_gps": rec["fuel_rate_gps"].tolist(),
                       "eng_power_kw": rec["eng_power_kw"].tolist(), "mode": rec["mode"].tolist(),
                       "cmd_value": rec["cmd_value"].tolist(), "source": rec["source"].tolist(),
                       "latency_s": [None if not np.isfinite(x) else float(x) for x in lat]},
    }
    if offline_rec is not None:
        d = difference(rec, offline_rec, dt)
        out["reference"]["offline"] = dict(fuel_summary(offline_rec, dt, dist_km), difference=d, tolerance=TOLERANCE,
                                           within_tolerance=bool(d["fuel_rel"] is not None
                                                                 and d["fuel_rel"] <= TOLERANCE["fuel_rel"]
                                                                 and d["soc_max_abs"] <= TOLERANCE["soc_max_abs"]))
        out["trajectory"]["soc_offline_frac"] = offline_rec["soc_frac"].tolist()
        out["trajectory"]["fuel_rate_offline_gps"] = offline_rec["fuel_rate_gps"].tolist()
    if quantised_rec is not None:
        d = difference(rec, quantised_rec, dt)
        same = bool(np.array_equal(rec["soc_frac"], quantised_rec["soc_frac"])
                    and np.array_equal(rec["fuel_rate_gps"], quantised_rec["fuel_rate_gps"]))
        out["reference"]["quantised"] = dict(fuel_summary(quantised_rec, dt, dist_km), difference=d, identical=same)
    return out


def run_id_for(cfg: dict) -> str:
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    strat = "".join(c if c.isalnum() or c in "-_." else "_" for c in cfg["strategy"])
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
