"""The closed loop: residual -> candidate cause -> declared effect -> re-evaluate -> repeat.

:func:`diagnose` takes an *evaluator*: a callable ``evaluate(effects) -> {target: TargetData}``
that runs the physics with the given declared effects on every test (driven by the logged
inputs) and returns the residual frames (:mod:`phevcal.diagnose.residuals`). It knows nothing of
how the physics is computed, so it runs the same on a PhysicsPlant (phevcal.diagnose.physics_eval)
and on a test's hand-built frames.

Each iteration searches every target (:func:`phevcal.diagnose.search.search`), takes the
candidate that removes the largest share of the remaining held-out residual energy, refits all
terms found for that target jointly (coefficients with 95 % CIs), adds it as a declared effect,
and evaluates again. It stops when no candidate removes more than ``min_gain`` of what is left
(or its coefficient's interval includes zero).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field

import numpy as np

from phevcal.diagnose.residuals import TARGETS, TargetData, error_metrics, structure
from phevcal.diagnose.search import (SearchConfig, _get, _param_paths, complexity, fit_terms, is_interaction,
                                     profile_ci, search)
from phevcal.diagnose.statement import coef_unit, name_for, statement_for
from phevcal.physics.declared import DeclaredEffect, Term


@dataclass(frozen=True)
class DiagnoseConfig:
    search: SearchConfig = field(default_factory=SearchConfig)
    max_effects: int = 6
    targets: tuple = ("fuel", "coolant", "electrical")
    swap_passes: int = 2
    # targets whose residual is the rate of a state (the coolant heat flow): a term is kept only if
    # the free-running error of that state (measured vs predicted, pooled over the fit tests) falls
    free_run_guard: tuple = ("coolant",)


def _with_residual(td: TargetData, extra: list[DeclaredEffect]) -> TargetData:
    """A copy of ``td`` whose residual has the contributions of ``extra`` added back."""
    frames = {}
    for t, f in td.frames.items():
        g = f.copy()
        if extra:
            data = {c: g[c].to_numpy(dtype=float) for c in g.columns if g[c].dtype.kind in "fiub"}
            add = td.filt(sum(e.series(data, td.dt_s) for e in extra))
            g["residual"] = g["residual"].to_numpy(dtype=float) + add
        frames[t] = g
    return TargetData(td.target, frames, td.dt_s, td.exclude, td.error_unit, list(td.fit_tests),
                      list(td.heldout_tests), td.model_outputs, td.no_rate, td.smooth_w, td.sensor_tau_s)


def _subtract(td: TargetData, specs: list[dict], coefs: np.ndarray) -> TargetData:
    """A copy of ``td`` with Σ coef·basis of ``specs`` removed from the residual (ungated: the
    engine-on gating of fuel effects is the fit mask already)."""
    out = _with_residual(td, [])
    for t, g in out.frames.items():
        data = {c: g[c].to_numpy(dtype=float) for c in g.columns if g[c].dtype.kind in "fiub"}
        ser = td.filt(sum((float(c) * _series(s, data, td.dt_s, len(g)) for s, c in zip(specs, coefs)),
                          np.zeros(len(g))))
        g["residual"] = g["residual"].to_numpy(dtype=float) - ser
    return out


def _series(spec, data, dt_s, n):
    from phevcal.physics.declared import basis_series
    return basis_series(spec, data, dt_s, n)


def _flags(fit: dict, j: int, gain: float, cfg: SearchConfig, n_tests: int, param_edge: list[str]) -> list[str]:
    flags = []
    lo, hi, c = fit["ci_low"][j], fit["ci_high"][j], fit["coef"][j]
    if lo <= 0 <= hi:
        flags.append("the coefficient's 95 % interval includes zero")
    if gain < 2 * cfg.min_gain:
        flags.append(f"explains only {gain * 100:.1f} % of the held-out residual")
    if len(fit["loto"]):
        lc = fit["loto"][:, j]
        if np.any(np.sign(lc) != np.sign(c)):
            flags.append("the sign changes when one test is left out")
        elif abs(c) > 0 and (lc.max() - lc.min()) / abs(c) > 0.5:
            flags.append(f"leave-one-test-out coefficients range {lc.min():.3g} … {lc.max():.3g}")
    if n_tests < 3:
        flags.append(f"only {n_tests} fit tests")
    if fit["active_share"][j] < 0.05:
        flags.append(f"the term is active on only {fit['active_share'][j] * 100:.1f} % of the rows")
    for p in param_edge:
        flags.append(f"{p} is poorly determined (its interval reaches the search bound)")
    return flags


def _errors(tds: dict, stage: str) -> list[dict]:
    out = []
    for target, td in tds.items():
        for t, f in td.frames.items():
            if "measured" not in f.columns or "predicted" not in f.columns:
                continue
            m = error_metrics(f["measured"].to_numpy(dtype=float), f["predicted"].to_numpy(dtype=float))
            out.append({"target": target, "test": t, "split": "held_out" if t in td.heldout_tests else "fit",
                        "stage": stage, "model": "physics", "unit": td.error_unit, **m})
    return out


def _fit_mae(td: TargetData) -> float:
    """Free-running error (measured vs predicted, in the error unit) pooled over the fit tests."""
    parts = []
    for t in td.fit_tests:
        f = td.frames[t]
        if "measured" in f.columns and "predicted" in f.columns:
            e = np.abs(f["measured"].to_numpy(dtype=float) - f["predicted"].to_numpy(dtype=float))
            parts.append(e[np.isfinite(e)])
    return float(np.mean(np.concatenate(parts))) if parts and sum(len(p) for p in parts) else float("nan")


def _guard_ok(target: str, td_old: TargetData, td_new: TargetData, cfg: DiagnoseConfig) -> tuple[bool, str]:
    if target not in cfg.free_run_guard:
        return True, ""
    a, b = _fit_mae(td_old), _fit_mae(td_new)
    if not (np.isfinite(a) and np.isfinite(b)) or b < a:
        return True, ""
    return False, f"free-running {target} MAE on the fit tests would rise {a:.4g} -> {b:.4g} {td_old.error_unit}"


def _fit_target(target: str, items: list[dict], td0: TargetData, cfg: DiagnoseConfig, n_fit: int):
    """Joint fit of a target's terms on ``td0`` (its residual before any of them); effects or None
    when the last term's coefficient interval includes zero."""
    ekey = TARGETS[target]["effect_key"]
    specs = [it["spec"] for it in items]
    fit = fit_terms(specs, td0)
    j = len(specs) - 1
    if fit["ci_low"][j] <= 0 <= fit["ci_high"][j]:
        return None
    sigma2_eff = fit["sigma2"] * fit["inflation"]
    out = []
    for i, (it, s) in enumerate(zip(items, specs)):
        others = [k for k in range(len(specs)) if k != i]
        td_i = _subtract(td0, [specs[k] for k in others], fit["coef"][others])
        pcis, edges = {}, []
        for p in _param_paths(s):
            bnd = it.get("bounds", {}).get(p)
            if bnd is None:
                v = _get(s, p)
                bnd = (v * 0.5, v * 1.5)
            lo, hi, edge = profile_ci(s, p, td_i, bnd, sigma2_eff)
            pname = ".".join(str(x) for x in p)
            pcis[pname] = [lo, hi]
            if edge:
                edges.append(pname)
        flags = _flags(fit, i, it["gain"], cfg.search, n_fit, edges)
        term = Term(s["signal"], s["form"], copy.deepcopy(s["params"]), coef=float(fit["coef"][i]),
                    ci_low=float(fit["ci_low"][i]), ci_high=float(fit["ci_high"][i]),
                    unit=coef_unit(TARGETS[target]["unit"], s))
        it = dict(it)
        it["effect"] = DeclaredEffect(name_for(ekey, s), ekey, statement=statement_for(ekey, term, flags, pcis),
                                      terms=[term], meta={"diagnosis_target": target, "heldout_gain": float(it["gain"]),
                                                          "param_ci": pcis, "weak_evidence": flags,
                                                          "grid_start": it.get("grid_spec"),
                                                          "autocorr_inflation": float(fit["inflation"])})
        out.append(it)
    return out


def _loto_gain(spec: dict, td: TargetData) -> float:
    from phevcal.diagnose.search import _design, loto_single
    if len(td.fit_tests) < 2:
        return 0.0
    m, ys = _design(td, [spec], td.fit_tests)
    return float(loto_single(m, ys)[0][0])


def _look_ahead(cand, res, td: TargetData, cfg: DiagnoseConfig, say):
    """When a product beat the best single term, look one step ahead: pair each with the best
    term found on what it leaves, and keep the one whose pair explains more (the simpler on a tie).
    Two effects acting together (e.g. at engine starts) can make a product look best alone."""
    single = res.get("best_single")
    if not is_interaction(cand.spec, res.get("relative_to", ())) or single is None:
        return cand
    from phevcal.diagnose.search import loto_set
    joint = {}
    for c in (cand, single):
        coef = fit_terms([c.spec], td)["coef"]
        r2 = search(_subtract(td, [c.spec], coef), cfg.search)
        partner = r2["best"]
        joint[id(c)] = loto_set([c.spec] + ([partner.spec] if partner is not None else []), td)
        say(f"[diagnose] look-ahead {c.label} + {partner.label if partner else None}: joint gain {joint[id(c)]:.3f}")
    m = max(cfg.search.product_margin_abs, cfg.search.product_margin * (1.0 - joint[id(single)]))
    return single if joint[id(single)] >= joint[id(cand)] - m else cand


def _twin(cand, res, td: TargetData):
    """The other parametrisation of a candidate: a relative variant's absolute basis, or an
    absolute constant/hinge/step/decay's relative variant -- refined and scored on ``td``."""
    from phevcal.diagnose.library import RELATIVE_FORMS, relative, relative_base
    from phevcal.diagnose.search import Candidate, _design, loto_single, refine

    rel = tuple(res.get("relative_to", ()))
    if not rel:
        return None
    base = relative_base(cand.spec, rel)
    if base is not None:
        spec = copy.deepcopy(base)
    elif cand.spec["form"] in RELATIVE_FORMS and cand.spec.get("signal") not in rel:
        spec = relative(cand.spec, rel[0])
    else:
        return None
    spec, bounds = refine(spec, td, res["library"])
    m, ys = _design(td, [spec], td.fit_tests)
    g, i = loto_single(m, ys)
    from phevcal.physics.declared import spec_key
    return Candidate(spec, float(g[0]), int(i[0]), len(td.fit_tests), label=spec_key(spec["signal"], spec["form"],
                     spec["params"]), param_bounds=bounds, grid_spec=cand.grid_spec)


def _joint_with_partner(c, td: TargetData, cfg: DiagnoseConfig):
    """Held-out gain of ``c`` together with the best term found on what ``c`` leaves."""
    from phevcal.diagnose.search import loto_set
    coef = fit_terms([c.spec], td)["coef"]
    partner = search(_subtract(td, [c.spec], coef), cfg.search)["best"]
    return loto_set([c.spec] + ([partner.spec] if partner is not None else []), td), partner


def _choose_form(cand, res, td: TargetData, cfg: DiagnoseConfig, say):
    """Absolute or relative (a change by an amount or by a fraction of the modelled value): the
    same number of parameters, so held-out evidence alone decides -- with a one-step look-ahead,
    as another effect acting at the same time can favour the wrong form of the first term."""
    twin = _twin(cand, res, td)
    if twin is None or twin.improved_folds < res["need_folds"] or twin.gain <= 0:
        return cand
    ja, pa = _joint_with_partner(cand, td, cfg)
    jb, pb = _joint_with_partner(twin, td, cfg)
    say(f"[diagnose] form: {cand.label} (+ {pa.label if pa else None}) joint {ja:.4f} vs "
        f"{twin.label} (+ {pb.label if pb else None}) joint {jb:.4f}")
    return twin if jb > ja else cand


def _item(c) -> dict:
    return {"spec": c.spec, "gain": c.gain, "bounds": dict(c.param_bounds), "grid_spec": c.grid_spec, "label": c.label}


def diagnose(evaluate, effects0=(), cfg: DiagnoseConfig = DiagnoseConfig(), progress=None) -> dict:
    """Run the loop; returns effects (DeclaredEffect, new ones only), summaries, errors, history.

    After the forward loop, a swap pass revisits every target with two or more terms: each term in
    turn is taken out and the library searched again on what the others leave; a different
    candidate replaces it when it explains clearly more, or as much with fewer parameters (the
    forward step can take two effects acting together for one product term)."""
    say = progress or (lambda m: None)
    base = list(effects0)
    found: dict[str, list] = {t: [] for t in TARGETS}     # target -> [item dict with spec, effect, gain, ...]
    tds = {k: v for k, v in evaluate(base).items() if k in cfg.targets}
    before = tds
    summaries, history, exhausted = {}, [], set()

    def current_effects():
        return base + [it["effect"] for t in TARGETS for it in found[t]]

    def try_items(target, items):
        """Put ``items`` in place of the target's effects and re-evaluate; the free-running guard
        decides: kept -> (True, "", the new target data), refused -> the old effects are restored."""
        prev = found[target]
        found[target] = items
        new = {k: v for k, v in evaluate(current_effects()).items() if k in cfg.targets}
        ok, why = _guard_ok(target, tds[target], new[target], cfg)
        if not ok:
            found[target] = prev
        return ok, why, new

    for it_no in range(cfg.max_effects):
        cands = {}
        for target, td in tds.items():
            if target in exhausted:
                continue
            res = search(td, cfg.search, cv=it_no == 0)
            if it_no == 0:
                summaries[target] = structure(td, res["drivers"])
                summaries[target]["library_size"] = res["library_size"]
                summaries[target]["leading_signals"] = res["leading_signals"]
                summaries[target]["top_candidates"] = res["ranking"][:8]
            b = res["best"]
            say(f"[diagnose] iteration {it_no + 1} {target}: best {b.label if b else None} "
                f"gain {b.gain if b else 0:.3f}" + (f" (structured share {res['drivers']['structured_share']:.3f})"
                                                     if res["drivers"]["structured_share"] is not None else ""))
            if b is not None and b.gain >= cfg.search.min_gain and b.improved_folds >= res["need_folds"]:
                cands[target] = (b, res)
            else:
                exhausted.add(target)
        if not cands:
            break
        target = max(cands, key=lambda k: cands[k][0].gain)
        cand, res = cands[target]
        td = tds[target]
        cand = _look_ahead(cand, res, td, cfg, say)
        cand = _choose_form(cand, res, td, cfg, say)
        td0 = _with_residual(td, [x["effect"] for x in found[target]])
        items = _fit_target(target, found[target] + [_item(cand)], td0, cfg, len(td.fit_tests))
        if items is None:
            say(f"[diagnose] {target}: {cand.label} rejected, its coefficient's interval includes zero")
            exhausted.add(target)
            continue
        ok, why, tds_new = try_items(target, items)
        if not ok:
            say(f"[diagnose] {target}: {cand.label} rejected, {why}")
            history.append({"iteration": it_no + 1, "target": target, "rejected": items[-1]["effect"].name,
                            "heldout_gain": cand.gain, "why": why})
            exhausted.add(target)
            continue
        tds = tds_new
        say(f"[diagnose] added: {items[-1]['effect'].statement}")
        history.append({"iteration": it_no + 1, "target": target, "added": items[-1]["effect"].name,
                        "heldout_gain": cand.gain, "errors": _errors(tds, f"after_{it_no + 1}")})
    # swap pass
    m_abs, m_rel = cfg.search.product_margin_abs, cfg.search.product_margin
    for target in list(tds):
        for _pass in range(cfg.swap_passes):
            changed = False
            for i in range(len(found[target])):
                if len(found[target]) < 2:
                    break
                td = tds[target]
                old = found[target][i]
                td_i = _with_residual(td, [old["effect"]])
                old_gain = _loto_gain(old["spec"], td_i)
                res = search(td_i, cfg.search)
                new = res["best"]
                if new is None or new.label == old.get("label") or new.improved_folds < res["need_folds"]:
                    continue
                clearly = new.gain > old_gain + max(m_abs, m_rel * (1.0 - old_gain))
                rel = res.get("relative_to", ())
                simpler = (complexity(new.spec, rel) < complexity(old["spec"], rel)
                           and new.gain >= old_gain - max(m_abs, m_rel * (1.0 - new.gain)))
                if not (clearly or simpler):
                    continue
                trial = [x for k, x in enumerate(found[target]) if k != i] + [_item(new)]
                td0 = _with_residual(td, [x["effect"] for x in found[target]])
                items = _fit_target(target, trial, td0, cfg, len(td.fit_tests))
                if items is None:
                    continue
                ok, why, tds_new = try_items(target, items)
                if not ok:
                    say(f"[diagnose] swap {target}: {new.label} not taken, {why}")
                    continue
                say(f"[diagnose] swap {target}: {old['effect'].name} -> {items[-1]['effect'].statement}")
                history.append({"iteration": len(history) + 1, "target": target, "swapped_out": old["effect"].name,
                                "added": items[-1]["effect"].name, "heldout_gain": new.gain})
                tds = tds_new
                history[-1]["errors"] = _errors(tds, f"after_{len(history)}")
                changed = True
            if not changed:
                break
    added = [it["effect"] for t in TARGETS for it in found[t]]
    errors = _errors(before, "before") + _errors(tds, "after")
    # what is left for a learned correction: the structure of the residual after the effects
    from phevcal.diagnose.library import available_signals
    from phevcal.diagnose.search import drivers
    after = {}
    for t, td in tds.items():
        sigs = available_signals({k: td.frames[k] for k in td.fit_tests}, exclude=set(td.exclude))
        after[t] = structure(td, drivers(td, sigs, cfg.search))
        b = summaries.get(t, {})
        after[t]["energy_left_share"] = (after[t]["rms"] ** 2 / b["rms"] ** 2) if b.get("rms") else None
    return {"effects": added, "summaries": summaries, "errors": errors, "history": history,
            "residual_after": after, "tds_before": before, "tds_after": tds}
