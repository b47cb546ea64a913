"""Run the diagnosis on the vendored real logs (docs/diagnose_real_data.md reports what it found).

    python -m phevcal.diagnose.real_data camry DATASET_REF      # D3 2018 Camry, ingested with phevcal ingest

The Camry files hold one UDDS, two back-to-back HWFETs and two back-to-back US06s; each repeated
cycle is split at the standstill nearest its middle, so the diagnosis cross-validates over five
tests. The physics is the conventional-vehicle model of :mod:`phevcal.diagnose.conventional`
(road load + Willans line, its two engine parameters fitted on the fit tests only). The held-out
test is the second US06 (the hardest cycle, not seen in the fit).
"""

from __future__ import annotations

import json
import sys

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


def main(argv=None):  # pragma: no cover - a script for the doc page
    argv = list(sys.argv[1:] if argv is None else argv)
    if len(argv) != 2 or argv[0] != "camry":
        sys.stderr.write(__doc__)
        return 2
    out = camry(argv[1], progress=lambda m: sys.stderr.write(m + "\n"))
    sys.stdout.write(json.dumps(out, indent=2, default=lambda o: o.tolist() if hasattr(o, "tolist") else str(o)) + "\n")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
