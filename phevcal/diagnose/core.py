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

from phevcal.diagnose.residuals import TARGETS, TargetData, error_metrics, smooth, structure
from phevcal.diagnose.search import SearchConfig, _get, _param_paths, _bounds_for, fit_terms, profile_ci, search
from phevcal.diagnose.statement import coef_unit, name_for, statement_for
from phevcal.physics.declared import DeclaredEffect, Term


@dataclass(frozen=True)
class DiagnoseConfig:
    search: SearchConfig = field(default_factory=SearchConfig)
    max_effects: int = 6
    targets: tuple = ("fuel", "coolant", "electrical")


def _with_residual(td: TargetData, extra: list[DeclaredEffect]) -> TargetData:
    """A copy of ``td`` whose residual has the contributions of ``extra`` added back."""
    frames = {}
    for t, f in td.frames.items():
        g = f.copy()
        if extra:
            data = {c: g[c].to_numpy(dtype=float) for c in g.columns if g[c].dtype.kind in "fiub"}
            add = smooth(sum(e.series(data, td.dt_s) for e in extra), td.smooth_w)
            g["residual"] = g["residual"].to_numpy(dtype=float) + add
        frames[t] = g
    return TargetData(td.target, frames, td.dt_s, td.exclude, td.error_unit, list(td.fit_tests),
                      list(td.heldout_tests), td.model_outputs, td.no_rate, td.smooth_w)


def _subtract(td: TargetData, specs: list[dict], coefs: np.ndarray) -> TargetData:
    """A copy of ``td`` with Σ coef·basis of ``specs`` removed from the residual (ungated: the
    engine-on gating of fuel effects is the fit mask already)."""
    out = _with_residual(td, [])
    for t, g in out.frames.items():
        data = {c: g[c].to_numpy(dtype=float) for c in g.columns if g[c].dtype.kind in "fiub"}
        ser = smooth(sum((float(c) * _series(s, data, td.dt_s, len(g)) for s, c in zip(specs, coefs)),
                         np.zeros(len(g))), td.smooth_w)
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


def diagnose(evaluate, effects0=(), cfg: DiagnoseConfig = DiagnoseConfig(), progress=None) -> dict:
    """Run the loop; returns effects (DeclaredEffect, new ones only), summaries, errors, history."""
    say = progress or (lambda m: None)
    base = list(effects0)
    found: dict[str, list] = {t: [] for t in TARGETS}     # target -> [(spec, effect)]
    tds = {k: v for k, v in evaluate(base).items() if k in cfg.targets}
    before = tds
    summaries, history, exhausted = {}, [], set()
    for it in range(cfg.max_effects):
        cands = {}
        for target, td in tds.items():
            if target in exhausted:
                continue
            res = search(td, cfg.search)
            if it == 0:
                summaries[target] = structure(td, res["drivers"])
                summaries[target]["library_size"] = res["library_size"]
                summaries[target]["leading_signals"] = res["leading_signals"]
                summaries[target]["top_candidates"] = res["ranking"][:8]
            b = res["best"]
            say(f"[diagnose] iteration {it + 1} {target}: best {b.label if b else None} "
                f"gain {b.gain if b else 0:.3f} (structured share {res['drivers']['structured_share']:.3f})")
            if b is not None and b.gain >= cfg.search.min_gain and b.improved_folds >= res["need_folds"]:
                cands[target] = (b, res)
            else:
                exhausted.add(target)
        if not cands:
            break
        target = max(cands, key=lambda k: cands[k][0].gain)
        cand, res = cands[target]
        td = tds[target]
        ekey = TARGETS[target]["effect_key"]
        prev = [e for _, e in found[target]]
        td0 = _with_residual(td, prev)               # residual before any effect found for this target
        specs = [s for s, _ in found[target]] + [cand.spec]
        fit = fit_terms(specs, td0)
        j = len(specs) - 1
        if fit["ci_low"][j] <= 0 <= fit["ci_high"][j]:
            say(f"[diagnose] {target}: {cand.label} rejected, its coefficient's interval includes zero")
            exhausted.add(target)
            continue
        # profile intervals of nonlinear parameters, other terms held at their fit
        new_effects = []
        sigma2_eff = fit["sigma2"] * fit["inflation"]
        for i, s in enumerate(specs):
            others = [k for k in range(len(specs)) if k != i]
            td_i = _subtract(td0, [specs[k] for k in others], fit["coef"][others])
            pcis, edges = {}, []
            lib = res["library"] if i == j else None
            for p in _param_paths(s):
                bnd = cand.param_bounds.get(p) if i == j else None
                if bnd is None:
                    v = _get(s, p)
                    bnd = (v * 0.5, v * 1.5) if lib is None else _bounds_for(s, p, lib)
                lo, hi, edge = profile_ci(s, p, td_i, bnd, sigma2_eff)
                pname = ".".join(str(x) for x in p)
                pcis[pname] = [lo, hi]
                if edge:
                    edges.append(pname)
            gain = cand.gain if i == j else found[target][i][1].meta.get("heldout_gain", 0.0)
            flags = _flags(fit, i, gain, cfg.search, len(td.fit_tests), edges)
            term = Term(s["signal"], s["form"], copy.deepcopy(s["params"]), coef=float(fit["coef"][i]),
                        ci_low=float(fit["ci_low"][i]), ci_high=float(fit["ci_high"][i]),
                        unit=coef_unit(TARGETS[target]["unit"], s))
            eff = DeclaredEffect(name_for(ekey, s), ekey, statement=statement_for(ekey, term, flags, pcis),
                                 terms=[term], meta={"diagnosis_target": target, "heldout_gain": float(gain),
                                                     "param_ci": pcis, "weak_evidence": flags,
                                                     "grid_start": cand.grid_spec if i == j else
                                                     found[target][i][1].meta.get("grid_start"),
                                                     "autocorr_inflation": float(fit["inflation"])})
            new_effects.append((s, eff))
        found[target] = new_effects
        say(f"[diagnose] added: {new_effects[-1][1].statement}")
        effects = base + [e for t in TARGETS for _, e in found[t]]
        tds = {k: v for k, v in evaluate(effects).items() if k in cfg.targets}
        history.append({"iteration": it + 1, "target": target, "added": new_effects[-1][1].name,
                        "heldout_gain": cand.gain, "errors": _errors(tds, f"after_{it + 1}")})
    added = [e for t in TARGETS for _, e in found[t]]
    errors = _errors(before, "before") + _errors(tds, "after")
    return {"effects": added, "summaries": summaries, "errors": errors, "history": history,
            "residual_after": {t: structure(td) for t, td in tds.items()}, "tds_before": before, "tds_after": tds}
