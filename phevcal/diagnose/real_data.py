"""Run the diagnosis on the vendored real logs (docs/diagnose_real_data.md reports what it found).

    python -m phevcal.diagnose.real_data camry DATASET_REF      # D3 2018 Camry, ingested with phevcal ingest
    python -m phevcal.diagnose.real_data co2mpas [LOG.csv]      # the co2mpas hybrid's WLTC warm-up (coolant)

The Camry files hold one UDDS, two back-to-back HWFETs and two back-to-back US06s; each repeated
cycle is split at the standstill nearest its middle, so the diagnosis cross-validates over five
tests. The physics is the conventional-vehicle model of :mod:`phevcal.diagnose.conventional`
(road load + Willans line, its two engine parameters fitted on the fit tests only). The held-out
test is the second US06 (the hardest cycle, not seen in the fit).

The co2mpas hybrid log (tests/data/measured/co2mpas_demo_hybrid_wltp_h.csv: one WLTC 3b from a
cold start, 1 Hz, speed, engine speed and coolant temperature; no torque, fuel or ambient) is
diagnosed on the coolant heat flow with the paper_phev physics, the engine torque estimated as the
residual room does it (``phevcal.residual.realdata.estimate_torque``: the road-load power while the
engine runs, floored at an idle load), ambient = the start temperature. One log gives no whole
tests, so its four WLTC phases are the tests (each replayed from its own measured start): fit on
low, medium and high, held out extra high. ``--calibrated`` first calibrates the thermal
parameters on the fit phases as the residual room does (``phevcal.calibrate.thermal``, radiator
nominal), so what is left is what a calibration cannot absorb.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from phevcal.errors import PhevcalError


class FrameDataset:
    """The minimal dataset interface build_evaluator needs, over in-memory frames."""

    def __init__(self, ref: str, frames: dict, cycles: dict, hash_: str = ""):
        self.ref, self._frames, self._cycles, self.hash, self.path = ref, frames, cycles, hash_, ref

    @property
    def tests(self):
        return list(self._frames)

    def frame(self, tid):
        return self._frames[tid].copy()

    def test(self, tid):
        return {"id": tid, "cycle": self._cycles.get(tid), "file": tid}


def split_repeats(ds) -> FrameDataset:
    frames, cycles = {}, {}
    for tid in ds.tests:
        rec = ds.test(tid)
        f = ds.frame(tid)
        reps = int(rec.get("repetitions") or 1)
        cyc = rec.get("cycle")
        cyc = (cyc.get("cycle") or cyc.get("name")) if isinstance(cyc, dict) else cyc
        short = (str(cyc) if cyc else tid).lower()
        if reps == 2:
            t = f["time_s"].to_numpy(float)
            v = f["veh_speed_mps"].to_numpy(float)
            mid = t[0] + (t[-1] - t[0]) / 2
            stand = np.where(v < 0.1)[0]
            k = int(stand[np.argmin(np.abs(t[stand] - mid))]) if stand.size else int(np.searchsorted(t, mid))
            for j, part in enumerate((f.iloc[:k + 1], f.iloc[k:])):
                p = part.reset_index(drop=True).copy()
                p["time_s"] = p["time_s"] - p["time_s"].iloc[0]
                frames[f"{short}_{j + 1}"] = p
                cycles[f"{short}_{j + 1}"] = short
        else:
            frames[short] = f
            cycles[short] = short
    return FrameDataset(f"{ds.ref} (repeats split)", frames, cycles, getattr(ds, "hash", ""))


def camry(dataset_ref: str, progress=None) -> dict:
    from phevcal.diagnose import conventional
    from phevcal.diagnose.core import DiagnoseConfig, diagnose
    from phevcal.diagnose.physics_eval import _to_step, build_evaluator, signals_of
    from phevcal.diagnose.stage import effect_record
    from phevcal.ingest.dataset import load_dataset

    ds = split_repeats(load_dataset(dataset_ref))
    heldout = [t for t in ds.tests if t.startswith("us06")][-1:]
    if not heldout:
        raise PhevcalError("no US06 test in the dataset", fix="ingest the three D3 Camry files")
    model = conventional.load("camry_2018")
    fit_pairs = []
    for tid in ds.tests:
        if tid in heldout:
            continue
        lg = _to_step(ds.frame(tid), 1.0)
        fit_pairs.append((lg, signals_of(lg, 1.0)))
    cal = conventional.calibrate(model, fit_pairs)
    evaluate, info = build_evaluator(None, ds, dt_s=1.0, targets=("fuel",), heldout=heldout, fuel_model=model,
                                     progress=progress)
    res = diagnose(evaluate, (), DiagnoseConfig(targets=("fuel",)), progress=progress)
    return {"dataset": ds.ref, "tests": ds.tests, "heldout": heldout, "model": model.params(), "calibration": cal,
            "residual": res["summaries"], "effects": [effect_record(e) for e in res["effects"]],
            "errors": [{k: v for k, v in e.items()} for e in res["errors"]],
            "history": [{k: v for k, v in h.items() if k != "errors"} for h in res["history"]]}


CO2MPAS_LOG = "tests/data/measured/co2mpas_demo_hybrid_wltp_h.csv"
WLTC_PHASES = (("low", 0, 589), ("medium", 589, 1022), ("high", 1022, 1477), ("extra_high", 1477, 1801))


def co2mpas_phases(path=CO2MPAS_LOG, veh=None) -> FrameDataset:
    """The co2mpas warm-up log as four tests (its WLTC phases), with the estimated engine torque."""
    from phevcal.residual.realdata import estimate_torque, load_log
    from phevcal.vehicles import load_vehicle

    veh = veh or load_vehicle("paper_phev")
    f = load_log(path)
    f["eng_torque_nm"] = estimate_torque(veh, f)
    t = f["time_s"].to_numpy()
    frames, cycles = {}, {}
    for name, a, b in WLTC_PHASES:
        part = f[(t >= a) & (t < b)].reset_index(drop=True).copy()
        if len(part) < 60:
            raise PhevcalError(f"the log has only {len(part)} rows in the WLTC {name} phase ({a}-{b} s)",
                               file=path, channel="times", fix="give the full 1800 s WLTC 3b log")
        part["time_s"] = part["time_s"] - part["time_s"].iloc[0]
        frames[name], cycles[name] = part, "wltc_phase"
    return FrameDataset(f"co2mpas:{Path(path).name}", frames, cycles)


def co2mpas(path=CO2MPAS_LOG, *, calibrated: bool = False, progress=None) -> dict:
    from phevcal.diagnose.core import DiagnoseConfig, diagnose
    from phevcal.diagnose.physics_eval import build_evaluator
    from phevcal.diagnose.stage import effect_record
    from phevcal.vehicles import load_vehicle

    veh = load_vehicle("paper_phev")
    ds = co2mpas_phases(path, veh)
    heldout = ["extra_high"]
    cal = None
    if calibrated:
        from phevcal.calibrate.thermal import PATHS, calibrate_thermal
        fit_paths = [p for p in PATHS if "radiator" not in p]
        fit_ids = [t for t in ds.tests if t not in heldout]
        cal = calibrate_thermal(veh, None, fit_ids, [], {t: ds.frame(t) for t in fit_ids}, dt_s=1.0, paths=fit_paths)
        veh = veh.with_updates({p: cal["parameters"][p]["value"] for p in fit_paths})
    evaluate, info = build_evaluator(veh, ds, dt_s=1.0, targets=("coolant",), heldout=heldout, progress=progress)
    res = diagnose(evaluate, (), DiagnoseConfig(targets=("coolant",)), progress=progress)
    return {"log": str(path), "tests": ds.tests, "heldout": heldout,
            "physics": "paper_phev" + (" with the thermal parameters calibrated on the fit phases" if calibrated else ""),
            "thermal_calibration": None if cal is None else {k: v for k, v in cal.items() if k in ("parameters",)},
            "torque": "estimated from road load (phevcal.residual.realdata.estimate_torque)",
            "residual": res["summaries"], "residual_after": res["residual_after"],
            "effects": [effect_record(e) for e in res["effects"]],
            "errors": [{k: v for k, v in e.items()} for e in res["errors"]],
            "history": [{k: v for k, v in h.items() if k != "errors"} for h in res["history"]]}


def main(argv=None):  # pragma: no cover - a script for the doc page
    argv = list(sys.argv[1:] if argv is None else argv)
    say = lambda m: sys.stderr.write(m + "\n")  # noqa: E731
    if argv[:1] == ["co2mpas"]:
        rest = [a for a in argv[1:] if a != "--calibrated"]
        out = co2mpas(rest[0] if rest else CO2MPAS_LOG, calibrated="--calibrated" in argv, progress=say)
        sys.stdout.write(json.dumps(out, indent=2, default=lambda o: o.tolist() if hasattr(o, "tolist") else str(o)) + "\n")
        return 0
    if len(argv) != 2 or argv[0] != "camry":
        sys.stderr.write(__doc__)
        return 2
    out = camry(argv[1], progress=say)
    sys.stdout.write(json.dumps(out, indent=2, default=lambda o: o.tolist() if hasattr(o, "tolist") else str(o)) + "\n")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
