"""Fit the residual models of both targets and build the Table 2 comparison.

Input: prepared tests at the plant's step (see :mod:`phevcal.residual.targets`), each a dict
``{"id", "cycle", "split", "frame"}`` whose frame holds, per step,

- the measured values ``coolant_meas_c`` and ``fuel_meas_gps``;
- the physics driven by the same logged inputs: ``coolant_dynamic_c`` (T^cd), ``fuel_d_gps``
  (m^d), ``fuel_q_gps`` (m^q), ``fuel_a_gps`` (m^a, Eq. 11), ``eng_on``;
- the plant-produced signals that may be features (canonical names, e.g. ``eng_speed_rpm``).

Order (Eq. 15-18): the coolant model is fitted on dT = T_meas - T^cd; the fuel model on
dm = m_meas - m^a with ``coolant_temp_c`` = the corrected coolant temperature among its
candidate inputs -- in training and free-running the coolant model's own free-running
correction (what the plant gives it), in one-step mode the one-step correction.

Residual history (``history``): ``auto`` fits each family with and without the measured residual
history among its inputs and keeps, for the plant and the free_run rows, the variant with the lower
free-running validation MAE; the one_step rows (the paper's mode) come from the with-history
variant. Both validation errors are recorded in ``info``.

Split by whole tests: ``train`` fits, ``validation`` early-stops and chooses the family written
into the plant (lowest free-running validation MAE), ``test`` is only reported.

Baselines per target: fuel -- dynamic m^d, quasi_static m^q, average m^a. Coolant -- dynamic
T^cd; quasi_static is the warm-engine assumption of the quasi-static plant (the thermostat target
temperature throughout); average is their mean (as Eq. 11 averages the two fuel models). Physics
baselines have no history, so their one_step and free_run records are the same numbers.
"""

from __future__ import annotations

import time

import numpy as np

from phevcal.errors import PhevcalError
from phevcal.residual.estimators import FAMILIES, make_estimator
from phevcal.residual.metrics import all_metrics
from phevcal.residual.model import ResidualModel

SPLITS = ("train", "validation", "test")
UNITS = {"coolant": "degC", "fuel": "g/s"}

# default hyperparameters of each family (CLI / tests may override; recorded in the run)
DEFAULT_HYPER = {
    "svm": dict(C=3.0, epsilon=0.05, gamma="scale", max_samples=3000),
    "mlp": dict(hidden_layer_sizes=(64, 32), alpha=1e-4, max_epochs=80, patience=8),
    # streaming (stateful) recurrent nets: one recurrent step per plant step (see estimators.py);
    # the windowed form of Eq. (15) is stream=False (M recurrent steps per plant step)
    # (tbptt 128 steps, up to 150 epochs, patience 20: chosen on the free-running validation MAE of the
    # sample's coolant model -- with 5 training tests an epoch is only ~10 updates and the free-running
    # validation error is noisy, so the old 30 epochs / patience 6 stopped long before convergence)
    "rnn": dict(hidden_size=32, learning_rate=3e-3, max_epochs=150, patience=20, stream=True, tbptt_steps=128),
    "lstm": dict(hidden_size=32, learning_rate=3e-3, max_epochs=150, patience=20, stream=True, tbptt_steps=128),
}
HISTORY = ("auto", "on", "off")
GUARD = ("auto", "on", "off")


def _split(tests, name):
    return [t for t in tests if t["split"] == name]


def _check_inputs(tests, features, targets):
    for name in ("train", "validation"):
        if not _split(tests, name):
            raise PhevcalError(f"the {name} split has no tests in it", channel="split",
                               fix="check the cycle recognised for each test, or pass --split "
                                   "to assign tests by cycle (e.g. validation=udds,hwfet)")
    for tgt in targets:
        need = [f for f in features[tgt] if not (tgt == "fuel" and f == "coolant_temp_c")]
        for t in tests:
            miss = [f for f in need if f not in t["frame"].columns]
            if miss:
                raise PhevcalError(f"selected feature(s) {miss} missing from test '{t['id']}'",
                                   channel=miss[0], file=t.get("file"),
                                   fix="ingest logs that carry them, or re-run 'phevcal select-features'")
        col = "coolant_meas_c" if tgt == "coolant" else "fuel_meas_gps"
        y = np.concatenate([t["frame"][col].to_numpy(float) for t in _split(tests, "train")])
        if np.nanstd(y) < 1e-9:
            raise PhevcalError(f"the measured {tgt} channel is constant over the training tests",
                               channel="coolant_temp_c" if tgt == "coolant" else "fuel_rate_gps",
                               fix="check the sensor / logging of that channel")


def _X(frame, features, coolant_corr=None):
    cols = []
    for f in features:
        if f == "coolant_temp_c" and coolant_corr is not None:
            cols.append(np.asarray(coolant_corr, float))
        else:
            cols.append(frame[f].to_numpy(float))
    return np.stack(cols, axis=1)


def _records(target, model, mode, split, meas, pred):
    m = all_metrics(meas, pred)
    return {"target": target, "model": model, "mode": mode, "split": split, **m, "unit": UNITS[target]}


def fit_residuals(tests, *, families=FAMILIES, targets=("coolant", "fuel"), features: dict,
                  n_history: int = 10, seed: int = 0, hyper: dict | None = None,
                  coolant_target_c: float = 90.0, history: str = "auto", progress=None,
                  per_target: dict | None = None, guard: str = "off") -> dict:
    """Fit every family for every target; return models, comparison records and traces.

    ``history``: whether the model sees the residual history (Eq. 15/17). ``on``: yes (the
    paper); ``off``: features only; ``auto``: fit both and keep, per family and target, the one
    with the lower free-running validation MAE (a residual history learned teacher-forced can
    drift when the model runs on its own outputs; validation decides, the test split never does).

    ``per_target`` (optional): ``{target: {"families": [...], "history": ..., "n_history": M,
    "hyper": {family: {...}}}}`` overrides those settings for one target (any key may be left
    out). ``phevcal diagnose`` uses it to refit each target's chosen model exactly as it was;
    ``"guard"`` may be given there too.

    ``guard``: the domain guard of the residual models (phevcal.residual.model): ``off`` (default:
    the correction everywhere), ``on``, or ``auto`` -- per family, on where it lowers the model's
    free-running validation MAE (the fit itself is the same either way).
    """
    if guard not in GUARD:
        raise PhevcalError(f"unknown --guard '{guard}'", channel="--guard", fix="use auto, on or off")
    if history not in HISTORY:
        raise PhevcalError(f"unknown --history '{history}'", channel="--history", fix="use auto, on or off")
    families = list(families)
    for f in families:
        if f not in FAMILIES:
            raise PhevcalError(f"unknown model '{f}'", channel="--model",
                               fix=f"use one of {', '.join(FAMILIES)} or all")
    targets = list(targets)
    if "fuel" in targets and "coolant" not in targets and "coolant_temp_c" in features.get("fuel", []):
        pass  # fuel without a coolant model: the fuel model sees the physics coolant (documented)
    _check_inputs(tests, features, targets)
    per_target = per_target or {}
    all_fams = list(dict.fromkeys(families + [f for o in per_target.values() for f in o.get("families", [])]))
    for f in all_fams:
        if f not in FAMILIES:
            raise PhevcalError(f"unknown model '{f}'", channel="--model",
                               fix=f"use one of {', '.join(FAMILIES)} or all")
    hyper = {f: {**DEFAULT_HYPER[f], **((hyper or {}).get(f, {}))} for f in all_fams}

    def opts(tgt):  # (families, hyper, n_history, history) of one target
        o = per_target.get(tgt, {})
        fams = list(o.get("families", families))
        hy = {f: {**hyper[f], **(o.get("hyper", {}).get(f, {}))} for f in fams}
        hist = o.get("history", history)
        if hist not in HISTORY:
            raise PhevcalError(f"unknown --history '{hist}'", channel="--history", fix="use auto, on or off")
        return fams, hy, int(o.get("n_history", n_history)), hist, o.get("guard", guard)
    say = progress or (lambda m: None)
    recs, models, chosen, fit_s, traces, info = [], {}, {}, {}, {}, {}

    # -- coolant ---------------------------------------------------------------------------
    cool_one = {t["id"]: t["frame"]["coolant_dynamic_c"].to_numpy(float) for t in tests}
    cool_free = dict(cool_one)
    if "coolant" in targets:
        meas = {t["id"]: t["frame"]["coolant_meas_c"].to_numpy(float) for t in tests}
        dyn = cool_one
        data = {t["id"]: (_X(t["frame"], features["coolant"]), meas[t["id"]] - dyn[t["id"]], None)
                for t in tests}
        base = {"dynamic": dyn, "quasi_static": {k: np.full_like(v, coolant_target_c) for k, v in dyn.items()}}
        base["average"] = {k: 0.5 * (dyn[k] + base["quasi_static"][k]) for k in dyn}
        fams_t, hyper_t, m_t, hist_t, guard_t = opts("coolant")
        res = _fit_target("coolant", tests, data, meas, dyn, base, fams_t, hyper_t, features["coolant"],
                          m_t, seed, say, history=hist_t, guard=guard_t)
        recs += res["records"]
        models["coolant"], chosen["coolant"], fit_s["coolant"] = res["models"], res["chosen"], res["fit_s"]
        traces["coolant"], info["coolant"] = res["traces"], res["info"]
        best = res["traces"]
        cool_one = best["one_step"][res["chosen"]]
        cool_free = best["free_run"][res["chosen"]]

    # -- fuel ------------------------------------------------------------------------------
    if "fuel" in targets:
        meas = {t["id"]: t["frame"]["fuel_meas_gps"].to_numpy(float) for t in tests}
        m_a = {t["id"]: t["frame"]["fuel_a_gps"].to_numpy(float) for t in tests}
        gate = {t["id"]: t["frame"]["eng_on"].to_numpy(bool) for t in tests}
        # inputs for training and free-running: the coolant model's free-running correction
        data = {t["id"]: (_X(t["frame"], features["fuel"], cool_free[t["id"]]), meas[t["id"]] - m_a[t["id"]],
                          gate[t["id"]]) for t in tests}
        data_one = {t["id"]: (_X(t["frame"], features["fuel"], cool_one[t["id"]]),) + data[t["id"]][1:]
                    for t in tests}
        base = {"dynamic": {t["id"]: t["frame"]["fuel_d_gps"].to_numpy(float) for t in tests},
                "quasi_static": {t["id"]: t["frame"]["fuel_q_gps"].to_numpy(float) for t in tests},
                "average": m_a}
        fams_t, hyper_t, m_t, hist_t, guard_t = opts("fuel")
        res = _fit_target("fuel", tests, data, meas, m_a, base, fams_t, hyper_t, features["fuel"],
                          m_t, seed, say, data_one=data_one, gated=True, history=hist_t, guard=guard_t)
        recs += res["records"]
        models["fuel"], chosen["fuel"], fit_s["fuel"] = res["models"], res["chosen"], res["fit_s"]
        traces["fuel"], info["fuel"] = res["traces"], res["info"]
    return {"comparison": recs, "models": models, "chosen": chosen, "fit_s": fit_s, "traces": traces,
            "info": info, "hyper": hyper, "n_history": n_history, "seed": seed, "features": features,
            "history": history, "guard": guard}


def _fit_target(target, tests, data, meas, phys, base, families, hyper, feats, M, seed, say,
                data_one=None, gated=False, history="auto", guard="off"):
    data_one = data_one or data
    split_ids = {s: [t["id"] for t in _split(tests, s)] for s in SPLITS}
    recs = []
    # physics baselines
    for name, pred in base.items():
        for s, ids in split_ids.items():
            if not ids:
                continue
            mm = np.concatenate([meas[i] for i in ids])
            pp = np.concatenate([pred[i] for i in ids])
            for mode in ("one_step", "free_run"):
                recs.append(_records(target, name, mode, s, mm, pp))
    models, fit_s, info = {}, {}, {}
    traces = {"one_step": {}, "free_run": {}, "measured": meas, "physics": phys,
              "baselines": base, "split_ids": split_ids}
    clip = (lambda v: np.maximum(v, 0.0)) if gated else (lambda v: v)
    all_ids = [t["id"] for t in tests]
    val_ids = split_ids["validation"]

    def val_mae(rm):  # free-running validation MAE of the corrected target
        fr_val = rm.free_run_many([data[i][0] for i in val_ids], [data[i][2] for i in val_ids] if gated else None)
        pv = np.concatenate([clip(phys[i] + f) if not gated else
                             np.where(data[i][2], clip(phys[i] + f), phys[i]) for i, f in zip(val_ids, fr_val)])
        v = float(np.mean(np.abs(pv - np.concatenate([meas[i] for i in val_ids]))))
        return v if np.isfinite(v) else float("inf")

    for fam in families:
        variants = {"auto": [True, False], "on": [True], "off": [False]}[history]
        tried = {}
        for use_hist in variants:
            say(f"fitting {target} residual: {fam} ({'with' if use_hist else 'without'} residual history)")
            rm = ResidualModel(make_estimator(fam, seed=seed, **hyper[fam]), feats, M, target, gated=gated,
                               unit=UNITS[target], use_history=use_hist)
            t0 = time.perf_counter()
            rm.fit([data[i] for i in split_ids["train"]], [data[i] for i in val_ids])
            dt = time.perf_counter() - t0
            rm.guard = guard == "on"
            tried[use_hist] = (val_mae(rm), rm, dt)
        use_hist = min(tried, key=lambda k: tried[k][0])
        _, rm, _ = tried[use_hist]
        guard_mae = {}
        if guard == "auto":  # same fit; the guard only changes where the correction is applied
            for g_on in (False, True):
                rm.guard = g_on
                guard_mae["on" if g_on else "off"] = val_mae(rm) if g_on else tried[use_hist][0]
            rm.guard = guard_mae["on"] < guard_mae["off"]
        fit_s[fam] = float(sum(v[2] for v in tried.values()))
        models[fam] = rm
        # one_step rows: the with-history variant when it was fitted (the paper's mode: measured
        # residual history); free_run rows: the variant chosen for the plant
        rm_one = tried[True][1] if True in tried else rm
        one, free = {}, {}
        fr = rm.free_run_many([data[i][0] for i in all_ids], [data[i][2] for i in all_ids] if gated else None)
        for i, f in zip(all_ids, fr):
            X1, y, g = data_one[i]
            one[i] = clip(phys[i] + rm_one.one_step(X1, y, g))
            free[i] = clip(phys[i] + f)
            if gated:
                one[i] = np.where(g, one[i], phys[i])
                free[i] = np.where(g, free[i], phys[i])
        traces["one_step"][fam], traces["free_run"][fam] = one, free
        for s, ids in split_ids.items():
            if not ids:
                continue
            mm = np.concatenate([meas[i] for i in ids])
            recs.append(_records(target, fam, "one_step", s, mm, np.concatenate([one[i] for i in ids])))
            recs.append(_records(target, fam, "free_run", s, mm, np.concatenate([free[i] for i in ids])))
        est = rm.estimator
        info[fam] = {"fit_s": fit_s[fam], "n_epochs": getattr(est, "n_epochs_", None),
                     "use_history": bool(use_hist), "streaming": rm.streaming,
                     "validation_free_run_mae_by_history": {("on" if k else "off"): tried[k][0] for k in tried},
                     "guard": bool(rm.guard), "validation_free_run_mae_by_guard": guard_mae or None,
                     "fit_s_chosen": tried[use_hist][2],
                     "n_train_samples": getattr(est, "n_train_samples_", None),
                     "n_available_samples": getattr(est, "n_available_samples_", None)}
    val = {r["model"]: r["mae"] for r in recs if r["split"] == "validation" and r["mode"] == "free_run"
           and r["model"] in families}
    chosen = min(val, key=val.get)
    return {"records": recs, "models": models, "chosen": chosen, "fit_s": fit_s, "traces": traces,
            "info": info}


def table(records, mode=None, split="test") -> list[dict]:
    return [r for r in records if r["split"] == split and (mode is None or r["mode"] == mode)]
