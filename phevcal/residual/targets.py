"""Residual targets from a dataset and the physics model driven by the same logged inputs.

For each test: resample the 10 Hz log to the plant step (box average, phevcal.ingest.resample),
drive the physics with the logged engine operating point (engine speed and torque, plus the
logged vehicle speed, ambient temperature and start temperatures) -- ``replay`` below -- and
keep, per step:

- ``coolant_meas_c`` (logged), ``coolant_dynamic_c`` (T^cd of Eq. 10),
  ``dT = coolant_meas_c - coolant_dynamic_c`` (Eq. 15);
- ``fuel_meas_gps`` (logged), ``fuel_d_gps`` (m^d, Eq. 2), ``fuel_q_gps`` (m^q, the map),
  ``fuel_a_gps`` (m^a, Eq. 11), ``dm = fuel_meas_gps - fuel_a_gps`` (Eq. 17);
- ``eng_on`` and every signal the plant itself produces (the candidate features), named as the
  plant names them (canonical channel names).

Features are the *simulated* signals, not the logged ones: the residual models run inside the
plant in closed loop and may only see what the plant produces (docs/ARCHITECTURE.md).

Split by whole tests and cycle (default: NEDC train; UDDS, HWFET, US06 validation; WLTC test).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from phevcal.errors import PhevcalError

DEFAULT_SPLIT = {"nedc": "train", "udds": "validation", "hwfet": "validation", "us06": "validation",
                 "wltc": "test", "wltc3b": "test", "wltc_class3b": "test", "ftp75": "validation"}
SPLIT_NAMES = ("train", "validation", "test")


def parse_split(spec: str | None) -> dict:
    """``"train=nedc;validation=udds,hwfet,us06;test=wltc"`` -> {cycle: split}."""
    if not spec:
        return dict(DEFAULT_SPLIT)
    out = {}
    for part in spec.replace(" ", "").split(";"):
        if not part:
            continue
        name, _, cycles = part.partition("=")
        if name not in SPLIT_NAMES or not cycles:
            raise PhevcalError(f"bad --split part '{part}'", channel="--split",
                               fix="write e.g. 'train=nedc;validation=udds,hwfet;test=wltc'")
        for c in cycles.split(","):
            out[c.lower()] = name
    return out


def cycle_of(ds, tid: str) -> str | None:
    rec = ds.test(tid)
    c = rec.get("cycle")
    if isinstance(c, dict):
        c = c.get("cycle") or c.get("name")
    if c:
        return str(c).lower()
    low = tid.lower()
    for name in ("nedc", "udds", "hwfet", "us06", "wltc", "ftp75"):
        if name in low:
            return name
    return None


def to_step(frame: pd.DataFrame, dt_s: float) -> pd.DataFrame:
    """Resample a log to the plant step (box average when the log is faster)."""
    from phevcal.ingest.resample import resample

    cols = {c: frame[c].to_numpy(float) for c in frame.columns}
    out, _ = resample(cols, 1.0 / float(dt_s))
    return pd.DataFrame(out)


def start_conditions(ds, tid, frame) -> dict:
    rec = ds.test(tid) if ds is not None else {}
    st = dict(rec.get("start") or rec.get("start_conditions") or {})
    first = frame.iloc[0]
    st.setdefault("coolant_temp_c", float(first.get("coolant_temp_c", 20.0)))
    st.setdefault("ambient_temp_c", float(first.get("ambient_temp_c", 25.0)) if "ambient_temp_c" in frame else 25.0)
    st.setdefault("oil_temp_c", float(first["oil_temp_c"]) if "oil_temp_c" in frame else st["coolant_temp_c"])
    st.setdefault("soc_frac", float(first["soc_frac"]) if "soc_frac" in frame else 0.34)
    return st


REQUIRED = ("time_s", "veh_speed_mps", "eng_speed_rpm", "eng_torque_nm", "coolant_temp_c", "fuel_rate_gps")


def stepped_log(ds, tid, dt_s: float, *, need_fuel: bool = True):
    """A test's log at the plant step and its start conditions, after checking it carries the
    channels a replay needs: ``(frame, start)``."""
    raw = ds.frame(tid)
    req = [c for c in REQUIRED if need_fuel or c != "fuel_rate_gps"]
    miss = [c for c in req if c not in raw.columns or raw[c].isna().all()]
    if miss:
        raise PhevcalError(f"test '{tid}' lacks channel(s) {miss} needed for the residual targets",
                           file=ds.path / ds.test(tid).get("file", tid), channel=miss[0],
                           fix="ingest logs that carry them")
    f = to_step(raw, dt_s)
    return f, start_conditions(ds, tid, f)


def prepare(ds, vehicle, *, dt_s: float = 1.0, split_map: dict | None = None, tests=None,
            need_fuel: bool = True, progress=None, effects=(), heat_fuel: dict | None = None,
            heat_fuel_total: dict | None = None) -> list[dict]:
    """Prepared tests: ``[{"id", "cycle", "split", "frame", "file", "start"}]`` (see module doc).

    ``heat_fuel`` / ``heat_fuel_total``: ``{test id: ...}``, passed to ``replay`` (fuel beyond the
    model's that heats the coolant / the fuel that heats it in place of the model's)."""
    from phevcal.residual.replay import replay

    split_map = split_map or dict(DEFAULT_SPLIT)
    say = progress or (lambda m: None)
    out = []
    for tid in (tests or ds.tests):
        f, st = stepped_log(ds, tid, dt_s, need_fuel=need_fuel)
        cyc = cycle_of(ds, tid)
        split = split_map.get(cyc or "", None)
        say(f"replaying physics on {tid} ({cyc or 'unknown cycle'} -> {split or 'unused'})")
        sim = replay(vehicle, f, dt_s=dt_s, start=st, effects=effects,
                     heat_fuel=(heat_fuel or {}).get(tid), heat_fuel_total=(heat_fuel_total or {}).get(tid))
        fr = sim.copy()
        fr["time_s"] = f["time_s"].to_numpy()
        fr["coolant_meas_c"] = f["coolant_temp_c"].to_numpy(float)
        fr["fuel_meas_gps"] = f["fuel_rate_gps"].to_numpy(float) if "fuel_rate_gps" in f else np.nan
        fr["dT_c"] = fr["coolant_meas_c"] - fr["coolant_dynamic_c"]
        fr["dm_gps"] = fr["fuel_meas_gps"] - fr["fuel_a_gps"]
        out.append({"id": tid, "cycle": cyc, "split": split, "frame": fr, "logged": f,
                    "file": str(ds.path / ds.test(tid).get("file", tid)), "start": st})
    return out
