"""Benchmark of the residual stage: fit time per model family, and plant stepping speed.

    python benchmarks/bench_residual.py [--dataset sample] [--steps 600] [--json]

1. Fit time of each family (svm, mlp, rnn, lstm) on the coolant and fuel residuals of the
   dataset (default ``sample``; skipped with a note if it is not ingested), with the CLI's default
   hyperparameters and feature selection, single thread.
2. Plant stepping speed over WLTC (plant-steps per wall second): the physics-only PhysicsPlant and
   the hybrid plant with LSTM corrections of coolant and fuel inside (M = 10, hidden 32, the CLI
   defaults), single (B = 1) and batched (B = 64), measured in the same run -- both the streaming LSTM
   (one recurrent step per plant step; the CLI default) and the windowed one (M recurrent steps per
   plant step, Eq. 15 literally). The LSTM weights for
   the speed test are fitted here on random data (speed does not depend on the weights). Goal:
   batched LSTM plant >= 1/3 of the physics-only plant's speed.
3. ``--plant NAME``: the same measurement for a plant artifact as written (e.g. ``hybrid`` from
   ``phevcal fit-residual --model lstm``: its own models, sensor lag and domain guard) against the
   physics-only plant of its own vehicle, same run.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402


def _lstm_plant(veh, batch, stream=True):
    from phevcal.physics.plant import PhysicsPlant
    from phevcal.plant.hybrid import HybridPlant
    from phevcal.residual.estimators import make_estimator
    from phevcal.residual.model import ResidualModel

    rng = np.random.default_rng(0)
    feats = {"coolant": ["eng_speed_rpm", "intake_temp_c", "egr_temp_c", "oil_temp_c", "coolant_dynamic_c"],
             "fuel": ["cyl_air_gps", "throttle_deg", "coolant_temp_c", "egr_flow_gps", "egr_valve_frac",
                      "eng_speed_rpm"]}
    models = {}
    for t, f in feats.items():
        W = rng.normal(size=(256, 10, len(f) + 1))
        est = make_estimator("lstm", hidden_size=32, max_epochs=1, stream=stream).fit(W, rng.normal(size=256))
        models[t] = ResidualModel(est, f, 10, t, gated=(t == "fuel"))
    kw = {} if batch is None else {"batch": batch}
    return HybridPlant(PhysicsPlant(veh, dt_s=1.0, **kw), models, batch=batch)


def _run(plant, v, a, B):
    if B is None:
        plant.reset(soc_frac=0.34, coolant_temp_c=25.0, ambient_temp_c=25.0)
    else:
        plant.reset(soc_frac=np.full(B, 0.34), coolant_temp_c=np.full(B, 25.0), ambient_temp_c=np.full(B, 25.0))
    n = len(v)
    t0 = time.perf_counter()
    for k in range(n):
        if B is None:
            plant.step(float(v[k]), float(a[k]), 5.0)
        else:
            plant.step(np.full(B, v[k]), np.full(B, a[k]), np.full(B, 5.0))
    dt = time.perf_counter() - t0
    return n * (1 if B is None else B) / dt


def stepping(steps: int) -> dict:
    import torch

    from phevcal.cycles import load_cycle
    from phevcal.physics.plant import PhysicsPlant
    from phevcal.vehicles import load_vehicle

    torch.set_num_threads(1)
    veh = load_vehicle("paper_phev")
    cyc = load_cycle("wltc")
    v = cyc.speed_mps[:steps]
    a = np.gradient(v)
    out = {}
    _run(PhysicsPlant(veh, dt_s=1.0), v[:20], a[:20], None)  # warm-up (numba compile) outside the timing
    _run(PhysicsPlant(veh, dt_s=1.0, batch=64), v[:20], a[:20], 64)
    _run(_lstm_plant(veh, None), v[:20], a[:20], None)  # and the residual kernel's compile
    _run(_lstm_plant(veh, 64), v[:20], a[:20], 64)
    for B in (None, 64):
        label = "single" if B is None else "batch64"
        kw = {} if B is None else {"batch": B}
        phys = _run(PhysicsPlant(veh, dt_s=1.0, **kw), v, a, B)
        stream = _run(_lstm_plant(veh, B, stream=True), v, a, B)
        window = _run(_lstm_plant(veh, B, stream=False), v, a, B)
        out[label] = {"physics_steps_per_s": round(phys, 1),
                      "lstm_stream_plant_steps_per_s": round(stream, 1),
                      "lstm_window_plant_steps_per_s": round(window, 1),
                      "ratio_stream_vs_physics": round(stream / phys, 3),
                      "ratio_window_vs_physics": round(window / phys, 3)}
    out["goal"] = "batch64 LSTM plant >= 1/3 of physics-only"
    out["goal_met_stream"] = out["batch64"]["ratio_stream_vs_physics"] >= 1 / 3
    out["goal_met_window"] = out["batch64"]["ratio_window_vs_physics"] >= 1 / 3
    return out


def artifact_stepping(ref: str, steps: int) -> dict:
    from phevcal.cycles import load_cycle
    from phevcal.physics.plant import PhysicsPlant
    from phevcal.plant import load_plant

    cyc = load_cycle("wltc")
    v = cyc.speed_mps[:steps]
    a = np.gradient(v)
    out = {}
    for B in (None, 64):
        hyb = load_plant(ref, batch=B)
        phys = PhysicsPlant(hyb.physics.veh, dt_s=hyb.dt_s, **({} if B is None else {"batch": B}))
        _run(hyb, v[:20], a[:20], B)
        _run(phys, v[:20], a[:20], B)
        p_s, h_s = _run(phys, v, a, B), _run(hyb, v, a, B)
        out["single" if B is None else "batch64"] = {"physics_steps_per_s": round(p_s, 1),
                                                     "plant_steps_per_s": round(h_s, 1),
                                                     "ratio_vs_physics": round(h_s / p_s, 3)}
    out["plant"] = hyb.ref
    out["residuals"] = {t: m.spec()["family"] for t, m in hyb.residuals.items()}
    return out


def fit_times(dataset: str) -> dict:
    from phevcal.errors import PhevcalError
    from phevcal.features import select_features
    from phevcal.ingest.dataset import load_dataset
    from phevcal.residual.fit import fit_residuals
    from phevcal.residual.stage import base_physics, selection_frame
    from phevcal.residual.targets import prepare

    try:
        ds = load_dataset(dataset)
    except PhevcalError as e:
        return {"skipped": str(e)}
    veh, eff, _ = base_physics(None, "paper_phev", ds.name)
    t0 = time.perf_counter()
    prepared = [t for t in prepare(ds, veh, effects=eff) if t["split"]]
    prep_s = time.perf_counter() - t0
    feats = {}
    for tgt in ("coolant", "fuel"):
        fr, y, cand = selection_frame(prepared, tgt)
        feats[tgt] = select_features(fr, y, cand, target=tgt).selected
    res = fit_residuals(prepared, features=feats, history="on")  # one variant per family: the paper's inputs
    n_train = {t: int(sum(len(p["frame"]) for p in prepared if p["split"] == "train")) for t in ("coolant",)}
    return {"dataset": ds.ref, "prepare_s": round(prep_s, 2), "train_steps": n_train["coolant"],
            "fit_s": {t: {f: round(s, 2) for f, s in d.items()} for t, d in res["fit_s"].items()},
            "svr_samples": {t: res["info"][t]["svm"]["n_train_samples"] for t in res["info"]}}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--dataset", default="sample")
    ap.add_argument("--steps", type=int, default=600, help="WLTC steps per stepping measurement")
    ap.add_argument("--skip-fit", action="store_true")
    ap.add_argument("--plant", default=None, help="also measure this plant artifact (NAME[@vN])")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    res = {"stepping": stepping(a.steps)}
    if a.plant:
        res["artifact"] = artifact_stepping(a.plant, a.steps)
    if not a.skip_fit:
        res["fit"] = fit_times(a.dataset)
    if a.json:
        print(json.dumps(res, indent=2))
    else:
        for k, r in res["stepping"].items():
            print(f"stepping {k}: {r}")
        if "artifact" in res:
            print(f"plant {res['artifact']['plant']}: {json.dumps(res['artifact'])}")
        print(f"fit: {json.dumps(res.get('fit'))}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
