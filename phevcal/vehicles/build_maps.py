"""Derive a vehicle's component maps from the vendored ADVISOR files (ADVISOR-style scaling).

    python -m phevcal.vehicles.build_maps [paper_phev]     # rewrites phevcal/vehicles/<maps_dir>/*.csv

Scaling (the way ADVISOR scales a component with ``*_spd_scale`` / ``*_trq_scale``):

* Engine (FC_PRIUS_JPN, 1.5 L, 43 kW, 4000 rpm): speed axis x (max_speed_rpm / 4000 rpm), torque axis
  x (max_torque_nm / max source WOT torque), fuel rate x (speed scale * torque scale) -- so the brake
  specific fuel consumption (the efficiency) at corresponding points is the source's. The WOT curve is
  the scaled source curve capped at the rated power (scaled, the source curve would give 148 kW).
* Machines (MC_PRIUS_JPN 30 kW, GC_PRIUS_JPN 15 kW): speed axis x (max_speed_rpm / source max speed),
  torque normalised by the torque envelope at that speed (a point at x % of the target's envelope
  takes the efficiency the source has at x % of its own envelope), efficiency kept. Loss power = (1/eta - 1)*|T w|, as
  ADVISOR builds its loss maps (MC: the zero-speed row repeats the first speed row's loss, as in
  MC_PRIUS_JPN.m). The torque envelope is the rating envelope min(max_torque, max_power / w) up to
  max_speed_rpm (the scaled source envelopes would not reach the rated powers of Table 1).
* Battery (ESS_NIMH6, 6-cell module, 6 A*h): OCV(SOC) shape scaled so OCV(0.5) = nominal_voltage_v;
  resistance x (voltage scale / capacity scale) as ADVISOR's ess_res_scale_fun (modules in series /
  capacity scale).

The output CSVs are package data with golden-value tests (tests/unit/test_vehicles.py); re-running
this script on unchanged inputs reproduces them byte for byte.
"""

from __future__ import annotations

import sys
import tomllib
from pathlib import Path

import numpy as np

from phevcal.physics.interp import bilinear_nonuniform
from phevcal.units import RADPS_PER_RPM, RPM_PER_RADPS
from phevcal.vehicles.advisor_m import read_advisor_m

HERE = Path(__file__).resolve().parent
ADVISOR = HERE / "advisor"


def _fmt(x: float) -> str:
    return f"{x:.6g}"


def _write_csv(path: Path, header: list[str], cols: list[np.ndarray]) -> None:
    rows = [",".join(header)]
    for vals in zip(*cols):
        rows.append(",".join(_fmt(float(v)) for v in vals))
    path.write_text("\n".join(rows) + "\n")


def engine_tables(eng: dict) -> dict:
    d = read_advisor_m(ADVISOR / "FC_PRIUS_JPN.m", ["fc_map_spd", "fc_map_trq", "fc_fuel_map", "fc_max_trq",
                                                     "fc_ct_trq"])
    src_spd_rpm = d["fc_map_spd"] * RPM_PER_RADPS
    spd_scale = eng["max_speed_rpm"] / src_spd_rpm.max()
    trq_scale = eng["max_torque_nm"] / d["fc_max_trq"].max()
    spd = src_spd_rpm * spd_scale
    trq = d["fc_map_trq"] * trq_scale
    fuel = d["fc_fuel_map"] * spd_scale * trq_scale  # rows: speed, cols: torque
    # WOT curve on a fine speed grid, capped at the rated power
    fine = np.arange(spd[0], spd[-1] + 1e-9, 25.0)
    wot = np.interp(fine, spd, d["fc_max_trq"] * trq_scale)
    wot = np.minimum(wot, eng["max_power_kw"] * 1000.0 / (fine * RADPS_PER_RPM))
    ct = np.interp(fine, spd, d["fc_ct_trq"] * trq_scale)
    return {"spd_scale": spd_scale, "trq_scale": trq_scale, "speed_rpm": spd, "torque_nm": trq,
            "fuel_gps": fuel, "wot_speed_rpm": fine, "wot_nm": wot, "ct_nm": ct}


def _src_envelope(kind: str, spd_rpm: np.ndarray) -> np.ndarray:
    """The source machine's own torque envelope (N*m) at |speed| (rpm)."""
    if kind == "mg2":  # MC_PRIUS_JPN.m: mc_max_trq_data over mc_spd_data
        d = read_advisor_m(ADVISOR / "MC_PRIUS_JPN.m", ["mc_max_trq_data", "mc_spd_data"])
        return np.interp(np.abs(spd_rpm), d["mc_spd_data"] * RPM_PER_RADPS, d["mc_max_trq_data"])
    d = read_advisor_m(ADVISOR / "GC_PRIUS_JPN.m", ["gc_max_trq", "gc_map_spd"])
    s = d["gc_map_spd"] * RPM_PER_RADPS
    return np.interp(np.abs(spd_rpm), s[s >= 0], d["gc_max_trq"][s >= 0])


def machine_tables(kind: str, rating: dict) -> dict:
    if kind == "mg2":
        d = read_advisor_m(ADVISOR / "MC_PRIUS_JPN.m", ["mc_map_spd", "mc_map_trq", "mc_eff_map"])
        spd_src, trq_src, eff_src = d["mc_map_spd"] * RPM_PER_RADPS, d["mc_map_trq"], d["mc_eff_map"]
    else:
        d = read_advisor_m(ADVISOR / "GC_PRIUS_JPN.m", ["gc_map_spd", "gc_map_trq", "gc_eff_map"])
        spd_src, trq_src, eff_src = d["gc_map_spd"] * RPM_PER_RADPS, d["gc_map_trq"], d["gc_eff_map"]
    spd_scale = rating["max_speed_rpm"] / np.abs(spd_src).max()
    spd = spd_src * spd_scale                                   # target speed nodes (rpm)
    frac = trq_src / np.abs(trq_src).max()                      # torque nodes as fractions of peak
    trq = frac * rating["max_torque_nm"]                        # target torque nodes (N*m)
    w = spd * RADPS_PER_RPM
    with np.errstate(divide="ignore"):
        env_tgt = np.minimum(rating["max_torque_nm"], rating["max_power_kw"] * 1000.0 / np.abs(w))
    env_src = _src_envelope(kind, spd_src)
    # envelope-normalised lookup: a target point at x % of the target envelope reads the source map
    # at the same speed fraction and x % of the source envelope (plain torque scaling would put the
    # target's high-speed/high-torque corner into the source's unused, extrapolated corner).
    t_query = trq[None, :] * (env_src / env_tgt)[:, None]
    s_query = np.broadcast_to(spd_src[:, None], t_query.shape)
    eff = bilinear_nonuniform(spd_src, trq_src, eff_src, s_query, t_query)
    loss_kw = (1.0 / eff - 1.0) * np.abs(trq[None, :] * w[:, None]) / 1000.0
    if kind == "mg2":  # MC_PRIUS_JPN.m: mc_losspwr_map=[mc_losspwr_map(1,:);mc_losspwr_map] (stall loss)
        zero = np.flatnonzero(spd == 0)
        if zero.size:
            loss_kw[zero[0]] = loss_kw[zero[0] + 1]
    fine = np.arange(0.0, rating["max_speed_rpm"] + 1e-9, 100.0)
    with np.errstate(divide="ignore"):
        env = np.minimum(rating["max_torque_nm"], rating["max_power_kw"] * 1000.0 / (fine * RADPS_PER_RPM))
    return {"spd_scale": spd_scale, "speed_rpm": spd, "torque_nm": trq,
            "eff": eff, "loss_kw": loss_kw, "env_speed_rpm": fine, "env_nm": env}


def battery_table(bat: dict) -> dict:
    d = read_advisor_m(ADVISOR / "ESS_NIMH6.m", ["ess_soc", "ess_voc", "ess_r_dis", "ess_r_chg", "ess_max_ah_cap"])
    soc = d["ess_soc"]
    voc, rdis, rchg = d["ess_voc"][-1], d["ess_r_dis"][-1], d["ess_r_chg"][-1]  # the 25 degC row
    v_scale = bat["nominal_voltage_v"] / np.interp(0.5, soc, voc)
    cap_scale = bat["capacity_ah"] / float(np.ravel(d["ess_max_ah_cap"])[-1])
    return {"v_scale": v_scale, "cap_scale": cap_scale, "soc": soc, "ocv_v": voc * v_scale,
            "r_dis_ohm": rdis * v_scale / cap_scale, "r_chg_ohm": rchg * v_scale / cap_scale}


def build(toml_path: Path) -> Path:
    spec = tomllib.loads(toml_path.read_text())
    out = toml_path.parent / spec["maps_dir"]
    out.mkdir(parents=True, exist_ok=True)
    e = engine_tables(spec["engine"])
    S, T = np.meshgrid(e["speed_rpm"], e["torque_nm"], indexing="ij")
    _write_csv(out / "engine_fuel_map.csv", ["speed_rpm", "torque_nm", "fuel_rate_gps"],
               [S.ravel(), T.ravel(), e["fuel_gps"].ravel()])
    _write_csv(out / "engine_torque_curve.csv", ["speed_rpm", "max_torque_nm", "closed_throttle_torque_nm"],
               [e["wot_speed_rpm"], e["wot_nm"], e["ct_nm"]])
    for kind in ("mg1", "mg2"):
        m = machine_tables(kind, spec[kind])
        S, T = np.meshgrid(m["speed_rpm"], m["torque_nm"], indexing="ij")
        _write_csv(out / f"{kind}_loss_map.csv", ["speed_rpm", "torque_nm", "efficiency_frac", "loss_kw"],
                   [S.ravel(), T.ravel(), m["eff"].ravel(), m["loss_kw"].ravel()])
        _write_csv(out / f"{kind}_torque_curve.csv", ["speed_rpm", "max_torque_nm"],
                   [m["env_speed_rpm"], m["env_nm"]])
    b = battery_table(spec["battery"])
    _write_csv(out / "battery_ocv_r.csv", ["soc_frac", "ocv_v", "r_dis_ohm", "r_chg_ohm"],
               [b["soc"], b["ocv_v"], b["r_dis_ohm"], b["r_chg_ohm"]])
    return out


def main(argv: list[str]) -> int:
    name = argv[0] if argv else "paper_phev"
    p = Path(name) if name.endswith(".toml") else HERE / f"{name}.toml"
    out = build(p)
    print(f"wrote maps to {out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
