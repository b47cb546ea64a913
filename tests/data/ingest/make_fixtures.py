"""Regenerate the small ingest fixtures in this directory (deterministic; run from anywhere).

    python tests/data/ingest/make_fixtures.py

- canonical_udds_10hz.parquet: a phevcal-style log (canonical names, 10 Hz, Parquet), the first
  300 s of the UDDS schedule with made-up but physical engine/battery channels (seed 0)
- mdf_three_rates.mf4: MDF4 with VehSpd [km/h] at 100 Hz, EngN [rpm] at 10 Hz, TCool [degC] at 1 Hz,
  and a mapping for it, mdf_mapping.toml
- co2mpas_mapping.toml: mapping for tests/data/measured/co2mpas_demo_hybrid_wltp_h.csv
- bad/: one file per kind of bad input (see the names)
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
MEASURED = HERE.parent / "measured"


def canonical_parquet():
    import pyarrow as pa
    import pyarrow.parquet as pq

    cyc = np.loadtxt(HERE.parents[2] / "phevcal" / "cycles" / "data" / "udds.csv", delimiter=",", skiprows=1)
    t = np.arange(0, 300.0 + 1e-9, 0.1)
    v = np.interp(t, cyc[:, 0], cyc[:, 1])
    rng = np.random.default_rng(0)
    eng_on = v > 5
    cols = {
        "time_s": t,
        "veh_speed_mps": v,
        "eng_speed_rpm": np.where(eng_on, 1200 + 80 * v, 0.0),
        "eng_torque_nm": np.where(eng_on, 40 + 2 * v, 0.0),
        "coolant_temp_c": 25 + 60 * (1 - np.exp(-t / 400)),
        "fuel_rate_gps": np.where(eng_on, 0.3 + 0.05 * v, 0.0) + rng.normal(0, 0.005, t.size).clip(0),
        "soc_frac": 0.6 - 1e-4 * t,
        "ambient_temp_c": np.full(t.size, 23.0),
        "clutch_s1": (v > 15).astype(float),
    }
    pq.write_table(pa.table(cols), HERE / "canonical_udds_10hz.parquet", compression="zstd")


def mdf_three_rates(path, with_speed=True):
    from asammdf import MDF, Signal

    t100, t10, t1 = np.arange(0, 60, 0.01), np.arange(0, 60, 0.1), np.arange(0, 61, 1.0)
    m = MDF(version="4.10")
    if with_speed:
        m.append([Signal(np.round(36 * np.abs(np.sin(t100 / 20)), 3), t100, name="VehSpd", unit="km/h")])
    m.append([Signal(np.round(1500 + 100 * np.sin(t10), 3), t10, name="EngN", unit="rpm")])
    m.append([Signal(20 + t1 * 0.5, t1, name="TCool", unit="degC")])
    m.save(str(path), overwrite=True)


def bad_files():
    bad = HERE / "bad"
    bad.mkdir(exist_ok=True)
    udds = (MEASURED / "d3_2018_camry_udds_61811012.txt").read_text().splitlines()
    # truncated: cut in the middle of a line
    (bad / "truncated_udds.txt").write_text("\n".join(udds[:200]) + "\n" + udds[200][:5])
    # random bytes with a .csv name
    (bad / "random_bytes.csv").write_bytes(np.random.default_rng(1).integers(0, 256, 4096, dtype=np.uint8).tobytes())
    # D3 with a unit nobody knows
    (bad / "d3_unknown_unit.txt").write_text("\n".join([udds[0].replace("[mph]", "[furlong/fortnight]")] + udds[1:120]) + "\n")
    # time going backwards at data rows 50-51
    rows = [f"{i:.1f},0.5,{20 + (i % 7)}" for i in range(100)]
    rows[51] = "49.5,0.5,20"
    (bad / "time_backwards.txt").write_text("Time[s],Eng_FuelFlow_Direct_DI[ccps],Dyno_Spd[mph]\n" + "\n".join(rows) + "\n")
    # an all-NaN channel
    rows = [f"{i:.1f},NaN,{20 + (i % 7)}" for i in range(100)]
    (bad / "all_nan_fuel.txt").write_text("Time[s],Eng_FuelFlow_Direct_DI[ccps],Dyno_Spd[mph]\n" + "\n".join(rows) + "\n")
    # MDF4 without the vehicle speed (a required channel)
    mdf_three_rates(bad / "mdf_no_speed.mf4", with_speed=False)
    # empty
    (bad / "empty.txt").write_bytes(b"")


if __name__ == "__main__":
    os.chdir(HERE)
    canonical_parquet()
    mdf_three_rates(HERE / "mdf_three_rates.mf4")
    bad_files()
