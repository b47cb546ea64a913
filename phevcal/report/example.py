"""An example tracking store with one record of every kind the report reads, made of synthetic
numbers (seeded), to check the report's layout and its rendering in a browser without running
the stages. Nothing here is a result: every figure it yields is labelled "example data".

    python -m phevcal.report.example /tmp/example    # -> /tmp/example/phevcal.db + report/
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from phevcal.hashing import sha256_json


def _step(store, root: Path, stage: str, step: str, result: dict, pipeline_run: int, *, lineage=(),
          outputs=None, metrics=None, stepped=None) -> int:
    rid = store.start_run(f"pipeline:{stage}", {"pipeline": "example", "step": step}, ["example"],
                          input_hash=sha256_json([stage, step]))
    rdir = root / "pipeline" / "results" / f"{step}"
    rdir.mkdir(parents=True, exist_ok=True)
    (rdir / "result.json").write_text(json.dumps(result))
    for kind, path, sha in lineage:
        store.add_lineage(rid, artifact_sha256=sha, path=path, kind=kind)
    for k, v in (metrics or {}).items():
        store.log_metric(rid, k, v)
    for k, series in (stepped or {}).items():
        for i, v in enumerate(series):
            store.log_metric(rid, k, v, step=i)
    store.log_params(rid, {"result_path": str(rdir / "result.json"), "outputs": outputs or {}})
    store.finish_run(rid, "finished")
    return rid


def make_example_store(root) -> tuple[object, int]:
    """Write an example store under ``root``; return (Store, pipeline run id)."""
    from phevcal.tracking import Store
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)
    st = Store(root / "phevcal.db")
    prid = st.start_run("pipeline", {"pipeline": "example"}, ["example"])
    ds = ("dataset", str(root / "datasets" / "example" / "v1"), "d" * 64)
    pl = ("plant", str(root / "plants" / "example" / "v2"), "p" * 64)
    steps = {}
    tests = [{"id": f"{c}_{t}", "cycle": c, "repetitions": 1, "duration_s": d, "distance_km": km,
              "fuel_l": km * f / 100, "fuel_l_per_100km": f, "warnings": []}
             for c, t, d, km, f in (("nedc", "cold", 1180, 11.0, 5.6), ("udds", "warm", 1369, 12.0, 4.9),
                                    ("wltc", "cold", 1800, 23.3, 5.2))]
    steps["ingest"] = ("ingest", _step(st, root, "ingest", "ingest",
                                       {"name": "example", "version": 1, "hash": "d" * 64, "rate_hz": 10.0,
                                        "tests": tests}, prid,
                                       outputs={"dataset": {"kind": "dataset", "ref": "example@v1", "path": ds[1],
                                                            "sha256": ds[2]}}))
    chans = ["cyl_air_gps", "throttle_deg", "coolant_temp_c", "egr_flow_gps", "eng_speed_rpm", "intake_press_kpa"]
    for target in ("coolant", "fuel"):
        imp = np.sort(rng.dirichlet(np.ones(len(chans))))[::-1]
        a = rng.normal(size=(200, len(chans)))
        a[:, 5] = a[:, 0] * 0.95 + 0.05 * a[:, 5]
        corr = np.corrcoef(a.T).round(3).tolist()
        sel = [c for c in chans if c != "intake_press_kpa"]
        steps[f"features-{target}"] = ("select-features", _step(
            st, root, "select-features", f"features-{target}",
            {"target": target, "importance_type": "gain", "corr_threshold": 0.9,
             "table": [{"channel": c, "weight": float(w), "gain": float(w), "cover": float(w)} for c, w in zip(chans, imp)],
             "corr_before": {"channels": chans, "matrix": corr},
             "corr_after": {"channels": sel, "matrix": np.corrcoef(a[:, :5].T).round(3).tolist()},
             "dropped_correlated": [{"channel": "intake_press_kpa", "because_of": "cyl_air_gps", "rho": 0.95}],
             "selected": sel, "paper": sel[:4]}, prid, lineage=[ds]))
    comp = []
    for target, unit in (("coolant", "degC"), ("fuel", "g/s")):
        for model in ("dynamic", "quasi_static", "average", "svm", "mlp", "rnn", "lstm"):
            for mode in ("one_step", "free_run"):
                mae = float(rng.uniform(0.05, 0.3))
                comp.append({"target": target, "model": model, "mode": mode, "split": "test", "mae": mae,
                             "mse": mae ** 2 * 1.4, "mre": mae / 2, "unit": unit})
    steps["fit-residual"] = ("fit-residual", _step(
        st, root, "fit-residual", "fit-residual", {"comparison": comp, "plant": {"name": "example", "version": 1}},
        prid, lineage=[ds], outputs={"plant": {"kind": "plant", "ref": "example@v1", "path": pl[1], "sha256": "q" * 64}}))
    steps["diagnose"] = ("diagnose", _step(
        st, root, "diagnose", "diagnose",
        {"effects": [{"target": "fuel", "name": "post_start_enrichment", "statement": "fuel rate +0.30 g/s x exp(-t/24 s)",
                      "terms": [{"signal": "t_since_engine_start_s", "form": "exp_decay", "coef": 0.30, "ci_low": 0.27,
                                 "ci_high": 0.33, "unit": "g/s"}]}],
         "errors": [{"target": "fuel", "test": t, "stage": s, "model": "physics", "mae": m, "mse": m * m,
                     "mre": m / 3, "unit": "g/s"} for t in ("wltc_cold", "wltc_warm") for s, m in (("before", 0.2), ("after", 0.08))]},
        prid, lineage=[ds, ("plant", pl[1].replace("v2", "v1"), "q" * 64)],
        outputs={"plant": {"kind": "plant", "ref": "example@v2", "path": pl[1], "sha256": pl[2]}}))
    curves = {f"episode_return[seed={s}]": list(-300 + 250 * (1 - np.exp(-np.arange(60) / 15)) + rng.normal(0, 8, 60))
              for s in range(3)}
    steps["train-rl-ecms"] = ("train-agent", _step(st, root, "train-agent", "train-rl-ecms", {"agents": []}, prid,
                                                   lineage=[pl], stepped=curves))
    t = np.arange(0, 600.0)
    v = np.clip(15 * np.sin(t / 60) ** 2 + rng.normal(0, 0.3, t.size), 0, None)
    recs, trajs = [], []
    for i, s in enumerate(("dp", "rl-ecms", "a-ecms", "rb")):
        for seed in ((0, 1, 2) if s == "rl-ecms" else (None,)):
            cf = 4.6 + 0.15 * i + (0 if seed is None else 0.03 * seed)
            recs.append({"strategy": s, "cycle": "wltc", "seed": seed, "final_soc_frac": 0.34 - 0.002 * i,
                         "fuel_l": cf * 0.233, "fuel_l_per_100km": cf, "corrected_fuel_l_per_100km": cf,
                         "engine_starts": 10 + 3 * i, "tau": 3.0 if s == "rl-ecms" else None})
            if seed not in (None, 0):
                continue
            on = (v > 8 + i).astype(float)
            p_eng = on * (5 + 1.5 * v)
            ch = {"time_s": t.tolist(), "veh_speed_mps": v.tolist(),
                  "soc_frac": (0.34 + 0.02 * np.sin(t / (90 + 10 * i))).tolist(),
                  "coolant_temp_c": (90 - 20 * np.exp(-t / 200) + 0.5 * i).tolist(),
                  "eng_speed_rpm": (on * (1500 + 100 * v + rng.normal(0, 50, t.size))).tolist(),
                  "eng_torque_nm": (on * (60 + 5 * v + rng.normal(0, 5, t.size))).tolist(),
                  "fuel_rate_gps": (on * (0.5 + 0.05 * v)).tolist(), "eng_power_kw": p_eng.tolist(),
                  "bat_power_kw": (1.2 * v - p_eng).tolist(), "mot_power_kw": (1.3 * v).tolist(),
                  "gen_power_kw": (-0.4 * p_eng).tolist()}
            if s in ("rl-ecms", "a-ecms"):
                ch["lambda"] = (1.1 + 0.1 * np.sin(t / 120 + i)).tolist()
            trajs.append({"strategy": s, "cycle": "wltc", "seed": seed, "tau": 3.0 if s == "rl-ecms" else None,
                          "disturbance_pct": None, "dt_s": 1.0, "n_steps": t.size, "channels": ch})
    steps["evaluate"] = ("evaluate", _step(st, root, "evaluate", "evaluate", {"results": recs, "trajectories": trajs},
                                           prid, lineage=[pl]))
    sweep = [{"strategy": "rl-ecms", "cycle": "wltc", "seed": 0, "tau": tau, "final_soc_frac": 0.27 + 0.025 * k,
              "fuel_l": 0.6 + 0.15 * k, "corrected_fuel_l_per_100km": 4.93 + 0.03 * (k - 3) ** 2}
             for k, tau in enumerate(np.arange(1.5, 4.51, 0.5))]
    steps["evaluate-tau-sweep"] = ("evaluate", _step(st, root, "evaluate", "evaluate-tau-sweep", {"results": sweep},
                                                     prid, lineage=[pl]))
    dist = [{"strategy": s, "cycle": "wltc", "seed": 0, "disturbance_pct": d, "final_soc_frac": 0.34,
             "fuel_l": 1.1, "fuel_change_pct": d * (0.24 if s == "rl-ecms" else 0.33),
             "ice_power_fluctuation_pct": d * (0.5 if s == "rl-ecms" else 1.1)}
            for s in ("rl-ecms", "rl") for d in (0, 5, 10, 15, 20)]
    steps["disturbance"] = ("evaluate", _step(st, root, "evaluate", "disturbance", {"results": dist}, prid, lineage=[pl]))
    srid = st.start_run("sil", {"strategy": "rb", "cycle": "wltc"}, ["example"])
    st.log_metrics(srid, {"latency_median_ms": 0.8, "latency_p99_ms": 2.1, "latency_max_ms": 3.0, "deadline_misses": 0})
    st.finish_run(srid, "finished")
    st.log_params(prid, {"steps": {n: {"stage": s, "status": "finished", "run_id": r} for n, (s, r) in steps.items()}})
    st.finish_run(prid, "finished")
    return st, prid


if __name__ == "__main__":  # pragma: no cover
    from phevcal.report.build import build_report
    out = Path(sys.argv[1] if len(sys.argv) > 1 else "example-report")
    store, prid = make_example_store(out)
    print(build_report(store, pipeline_run=prid, out_dir=out / "report")["html"])
