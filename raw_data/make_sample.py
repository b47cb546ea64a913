"""Make the embedded sample dataset (raw_data/*.parquet) with the virtual test vehicle.

    python raw_data/make_sample.py            # writes raw_data/<test>.parquet + raw_data/manifest.json
    python raw_data/make_sample.py --check    # regenerate in a temp dir and compare with the shipped files
    python raw_data/make_sample.py --only nedc_cold_25c --out /tmp/x

The configuration below is FROZEN since the first commit of the sample (see README.md): later
stages fit to this data and must not change it to make their targets pass. If it must change,
say why in README.md ("Changes").

One vehicle: every test drives the same true unit (``TRUTH_SEED``) with the same planted effects;
the driver's and sensors' noise differ per test (``seed``), as on a real dyno.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
PLANTED = HERE / "planted_effects.py"
# The VCU calibration the sample was driven with, pinned (a copy of phevcal/control/rule_based.toml at
# the sample's commit), so that tuning the rule-based baseline later does not change the sample.
CONTROLLER = HERE / "rule_based_sample.toml"

TRUTH_SEED = 2026
# The planted undeclared effects (raw_data/planted_effects.py); values documented in README.md.
EFFECTS = [("PostStartEnrichment", {"amplitude_gps": 0.31, "tau_s": 23.5}),
           ("AccessoryLoad", {"load_kw": 0.43})]
AMBIENTS_C = (25.0, -7.0)

# (test id, cycle, cold start, ambient degC, initial SOC, split, seed)
TESTS = [
    # train: NEDC-like
    ("nedc_cold_25c", "nedc", True, 25.0, 0.34, "train", 11),
    ("nedc_warm_25c", "nedc", False, 25.0, 0.34, "train", 12),
    ("nedc_cold_m7c", "nedc", True, -7.0, 0.34, "train", 13),
    ("nedc_warm_m7c", "nedc", False, -7.0, 0.36, "train", 14),
    ("nedc_warm_25c_soc30", "nedc", False, 25.0, 0.30, "train", 15),
    # validate: UDDS/HWFET(/US06)-like
    ("udds_cold_25c", "udds", True, 25.0, 0.34, "validate", 21),
    ("udds_warm_m7c", "udds", False, -7.0, 0.34, "validate", 22),
    ("hwfet_warm_25c", "hwfet", False, 25.0, 0.34, "validate", 23),
    ("hwfet_cold_m7c", "hwfet", True, -7.0, 0.34, "validate", 24),
    ("us06_warm_25c", "us06", False, 25.0, 0.34, "validate", 25),
    # test: WLTC-like (nothing is tuned on these)
    ("wltc_cold_25c", "wltc", True, 25.0, 0.34, "test", 31),
    ("wltc_warm_25c", "wltc", False, 25.0, 0.34, "test", 32),
    ("wltc_cold_m7c", "wltc", True, -7.0, 0.34, "test", 33),
    ("wltc_warm_m7c", "wltc", False, -7.0, 0.34, "test", 34),
]


def _sha256(p: Path) -> str:
    h = hashlib.sha256()
    with open(p, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def make(out_dir: Path, only: list[str] | None = None, overwrite: bool = False) -> dict:
    import importlib.util

    from phevcal import synth
    from phevcal.atomic import write_text_atomic

    spec = importlib.util.spec_from_file_location("raw_data_planted_effects", PLANTED)
    planted = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(planted)

    from phevcal.synth.drive import DynoTest, drive_batch
    from phevcal.synth.plugins import load_effect

    out_dir.mkdir(parents=True, exist_ok=True)
    effects = [load_effect(getattr(planted, name), kw) for name, kw in EFFECTS]
    chosen = [row for row in TESTS if not only or row[0] in only]
    batch = [DynoTest(cycle, seed=seed, cold_start=cold, ambient_temp_c=amb, soc_frac=soc, effects=effects)
             for tid, cycle, cold, amb, soc, split, seed in chosen]
    t0 = time.perf_counter()
    # one true unit, all tests stepped together (a batched plant)
    results = drive_batch(batch, truth_seed=TRUTH_SEED, controller_params=CONTROLLER,
                          progress=lambda k, n: print(f"  step {k}/{n}", file=sys.stderr))
    print(f"drove {len(batch)} tests in {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    records = []
    for (tid, cycle, cold, amb, soc, split, seed), res in zip(chosen, results):
        res.meta["test_id"] = tid
        res.meta["split"] = split
        path = synth.write(res, out_dir / f"{tid}.parquet", overwrite=overwrite, float32=True)
        s = res.summary
        rec = {"test_id": tid, "file": path.name, "cycle": cycle, "split": split, "seed": seed,
               "truth_seed": TRUTH_SEED, "cold_start": cold, "ambient_temp_c": amb, "soc_start_frac": soc,
               "coolant_start_c": res.meta["start"]["coolant_temp_c"],
               "distance_km": round(s["distance_km"], 4), "fuel_l": round(s["fuel_l"], 4),
               "fuel_l_per_100km": round(s["fuel_l_per_100km"], 3) if s["fuel_l_per_100km"] else None,
               "soc_final_frac": round(s["soc_final_frac"], 4), "coolant_end_c": round(s["coolant_end_c"], 2),
               "engine_starts": s["engine_starts"], "rows": s["rows"], "sha256": _sha256(path),
               "bytes": path.stat().st_size}
        records.append(rec)
        print(f"{tid}: {rec['distance_km']:.2f} km, {rec['fuel_l_per_100km']} L/100 km, SOC {soc:.2f} -> "
              f"{rec['soc_final_frac']:.3f}, coolant {rec['coolant_start_c']:.0f} -> {rec['coolant_end_c']:.1f} degC, "
              f"{rec['engine_starts']} starts, {rec['bytes'] / 1e6:.2f} MB", file=sys.stderr)
    truth_meta = results[0].meta["truth"] if results else {}
    manifest = {"name": "sample", "generator": "raw_data/make_sample.py (phevcal synth)",
                "truth_seed": TRUTH_SEED, "effects": [{"name": n, **kw} for n, kw in EFFECTS],
                "default_split": {"train": "nedc", "validate": "udds, hwfet, us06", "test": "wltc"},
                "truth": truth_meta,
                "tests": records}
    if not only:
        write_text_atomic(out_dir / "manifest.json", json.dumps(manifest, indent=2) + "\n", overwrite=True)
    return manifest


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=HERE)
    ap.add_argument("--only", nargs="*")
    ap.add_argument("--overwrite", action="store_true", help="replace existing files")
    ap.add_argument("--check", action="store_true", help="regenerate in a temp dir and compare hashes")
    a = ap.parse_args(argv)
    if a.check:
        shipped = json.loads((HERE / "manifest.json").read_text())
        with tempfile.TemporaryDirectory() as td:
            m = make(Path(td), a.only)
        want = {r["test_id"]: r["sha256"] for r in shipped["tests"]}
        bad = [r["test_id"] for r in m["tests"] if want.get(r["test_id"]) != r["sha256"]]
        print("identical" if not bad else f"differs: {bad}")
        return 1 if bad else 0
    make(a.out, a.only, a.overwrite)
    return 0


if __name__ == "__main__":
    sys.exit(main())
