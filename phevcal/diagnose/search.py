"""Trace a residual to a cause: driving signals, sparse selection over the library, refinement.

1. :func:`drivers` — XGBoost on the residual from the raw signals, cross-validated by whole tests
   (leave one test out): its held-out R² is the *structured share* of the residual; the mean
   |SHAP| contribution (xgboost ``pred_contribs``) ranks the driving signals.
2. :func:`search` — the library is built over the leading driving signals (plus the constant);
   every candidate is scored by the share of the *held-out* residual energy it removes when its
   coefficient is fitted on the other tests (leave-one-test-out, from per-test Gram matrices); the
   leading candidates are multiplied pairwise and scored the same way. A candidate must improve
   the held-out error on most tests, so a term that fits one test only is rejected.
3. :func:`refine` — nonlinear parameters (time constants, knots, thresholds) of the winner are
   refined by least squares with the linear coefficient projected out (variable projection):
   a dense 1-D search between the neighbouring grid points, then ``scipy.optimize.least_squares``
   for the smooth forms.
4. :func:`fit_terms` — joint least squares of the chosen terms with 95 % confidence intervals:
   OLS covariance inflated by (1+ρ)/(1−ρ) for the lag-1 autocorrelation ρ of the fit residual;
   profile-likelihood intervals for nonlinear parameters.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field

import numpy as np

from phevcal.diagnose.library import (EVENT_CLOCKS, Library, LibraryConfig, available_signals,
                                      build_library, design_matrix, products, relative_base)
from phevcal.diagnose.residuals import TargetData, lag1_autocorr
from phevcal.physics.declared import basis_series, spec_key

Z95 = 1.959963984540054
CHI2_1_95 = 3.841458820694124


@dataclass(frozen=True)
class SearchConfig:
    min_gain: float = 0.03          # share of remaining held-out residual energy a new term must remove
    top_signals: int = 5            # driving signals the library is built over
    min_signal_share: float = 0.02  # ... each with at least this SHAP share
    product_margin: float = 0.1     # a product must remove this share of what the best single leaves
    product_margin_abs: float = 0.02  # ... and this share of the residual energy
    refine_top: int = 3             # leading single candidates refined before the final choice
    refine_top_products: int = 3    # ... and leading products
    xgb_trees: int = 80
    xgb_depth: int = 3
    xgb_max_rows: int = 20000
    shap_rows: int = 5000           # rows the mean |SHAP| ranking is computed on
    xgb_folds: int = 4              # groups of whole tests for the structured-share estimate
    seed: int = 0
    library: LibraryConfig = field(default_factory=LibraryConfig)


# ------------------------------------------------------------------------------ helpers
def _fit_rows(td: TargetData, tests) -> dict:
    return {t: td.masked(t) for t in tests}


def drivers(td: TargetData, signals: list[str], cfg: SearchConfig = SearchConfig(), cv: bool = True) -> dict:
    """Structured share (held-out R² of XGBoost, by whole tests) and SHAP ranking of signals.
    ``cv=False``: the ranking only (one XGBoost fit instead of one per fold plus one);
    ``structured_share`` is then None."""
    import xgboost as xgb

    tests = td.fit_tests
    if not signals:
        return {"structured_share": 0.0, "ranking": []}
    rows = _fit_rows(td, tests)
    Xs = {t: np.column_stack([td.frames[t][c].to_numpy(dtype=float) for c in signals])[rows[t]] for t in tests}
    ys = {t: td.frames[t]["residual"].to_numpy(dtype=float)[rows[t]] for t in tests}
    rng = np.random.default_rng(cfg.seed)

    def model():
        return xgb.XGBRegressor(n_estimators=cfg.xgb_trees, max_depth=cfg.xgb_depth, learning_rate=0.1,
                                subsample=1.0, n_jobs=1, random_state=cfg.seed, base_score=0.0)

    def cap(X, y):
        if len(y) > cfg.xgb_max_rows:
            idx = np.sort(rng.choice(len(y), cfg.xgb_max_rows, replace=False))
            return X[idx], y[idx]
        return X, y

    sse = tot = 0.0
    if cv and len(tests) >= 2:
        # whole tests held out together, at most xgb_folds groups (round robin over the tests)
        k = min(len(tests), cfg.xgb_folds)
        groups = [tests[i::k] for i in range(k)]
        for hold in groups:
            X = np.concatenate([Xs[t] for t in tests if t not in hold])
            y = np.concatenate([ys[t] for t in tests if t not in hold])
            if len(y) < 10:
                continue
            m = model().fit(*cap(X, y))
            for h in hold:
                if len(ys[h]) == 0:
                    continue
                e = ys[h] - m.predict(Xs[h])
                sse += float(e @ e)
                tot += float(ys[h] @ ys[h])
    share = (max(0.0, 1.0 - sse / tot) if tot > 0 else 0.0) if cv else None
    X = np.concatenate([Xs[t] for t in tests])
    y = np.concatenate([ys[t] for t in tests])
    m = model().fit(*cap(X, y))
    # mean |SHAP| over at most shap_rows rows (a seeded subsample; the mean converges long before)
    Xs_ = X if len(X) <= cfg.shap_rows else X[np.sort(np.random.default_rng(cfg.seed + 1).choice(
        len(X), cfg.shap_rows, replace=False))]
    contrib = m.get_booster().predict(xgb.DMatrix(Xs_), pred_contribs=True)[:, :-1]
    imp = np.mean(np.abs(contrib), axis=0)
    tot_imp = float(imp.sum())
    ranking = sorted(({"signal": s, "shap_share": float(v / tot_imp) if tot_imp > 0 else 0.0}
                      for s, v in zip(signals, imp)), key=lambda d: -d["shap_share"])
    return {"structured_share": None if share is None else float(share), "ranking": ranking}


def _grams(mats: dict, ys: dict) -> tuple[dict, dict, dict]:
    G = {t: mats[t].T @ mats[t] for t in mats}
    c = {t: mats[t].T @ ys[t] for t in mats}
    yy = {t: float(ys[t] @ ys[t]) for t in mats}
    return G, c, yy


def loto_set(specs: list[dict], td: TargetData) -> float:
    """Leave-one-test-out gain of several terms fitted jointly."""
    tests = td.fit_tests
    if len(tests) < 2:
        return 0.0
    mats, ys = _design(td, specs, tests)
    G, c, yy = _grams(mats, ys)
    gs, cs = sum(G.values()), sum(c.values())
    sse = tot = 0.0
    for h in tests:
        beta = np.linalg.lstsq(gs - G[h], cs - c[h], rcond=None)[0]
        sse += yy[h] - 2 * beta @ c[h] + beta @ G[h] @ beta
        tot += yy[h]
    return float(1.0 - sse / tot) if tot > 0 else 0.0


def loto_single(mats: dict, ys: dict) -> tuple[np.ndarray, np.ndarray]:
    """Leave-one-test-out gain of each single column: (gain (p,), folds improved (p,))."""
    tests = list(mats)
    G, c, yy = _grams(mats, ys)
    gdiag = {t: np.diag(G[t]) for t in tests}
    gsum = sum(gdiag.values())
    csum = sum(c.values())
    sse = np.zeros_like(gsum)
    tot = 0.0
    improved = np.zeros_like(gsum)
    for h in tests:
        g = gsum - gdiag[h]
        cc = csum - c[h]
        with np.errstate(divide="ignore", invalid="ignore"):
            beta = np.where(g > 1e-12, cc / g, 0.0)
        s_h = yy[h] - 2 * beta * c[h] + beta ** 2 * gdiag[h]
        sse += s_h
        tot += yy[h]
        improved += (s_h < yy[h] * (1 - 1e-9)).astype(float)
    gain = 1.0 - sse / tot if tot > 0 else np.zeros_like(sse)
    return gain, improved


def _design(td: TargetData, specs: list[dict], tests) -> tuple[dict, dict]:
    frames = {t: td.frames[t] for t in tests}
    full = design_matrix(specs, frames, td.dt_s)
    if td.smooth_w > 1 or td.sensor_tau_s > 0:
        full = {t: td.filt(x) for t, x in full.items()}
    rows = _fit_rows(td, tests)
    mats = {t: full[t][rows[t]] for t in tests}
    ys = {t: td.frames[t]["residual"].to_numpy(dtype=float)[rows[t]] for t in tests}
    return mats, ys


# --------------------------------------------------------------------------- refinement
def _param_paths(spec: dict, prefix=()) -> list[tuple]:
    out = []
    if spec["form"] == "product":
        for i, f in enumerate(spec["params"]["factors"]):
            out += _param_paths(f, prefix + ("factors", i))
    else:
        for name in ("tau_s", "knot", "threshold"):
            if name in spec.get("params", {}):
                out.append(prefix + (name,))
    return out


def _sub(spec: dict, path: tuple) -> dict:
    s = spec
    for p in path[:-1]:
        s = s["params"][p] if p == "factors" else s[p]
    return s


def _get(spec, path):
    return float(_sub(spec, path)["params"][path[-1]])


def _set(spec, path, value):
    s = copy.deepcopy(spec)
    _sub(s, path)["params"][path[-1]] = float(value)
    return s


def is_interaction(spec: dict, relative_to=()) -> bool:
    """A product of two signals' terms (a relative variant is a single term, not an interaction)."""
    return spec["form"] == "product" and relative_base(spec, relative_to) is None


def _bounds_for(spec, path, lib: Library):
    sub = _sub(spec, path)
    b = lib.bounds.get(spec_key(sub["signal"], sub["form"], sub["params"]), {})
    v = _get(spec, path)
    lo, hi = b.get(path[-1], (v * 0.5, v * 1.5))
    return float(lo), float(hi)


_DATA_CACHE: dict = {}


def _data(td: TargetData, t: str):
    """Numeric columns of one test as arrays, its fit mask and residual (cached per frame)."""
    f = td.frames[t]
    key = (id(f), t)
    hit = _DATA_CACHE.get(key)
    if hit is None or hit[0] is not f:
        data = {c: f[c].to_numpy(dtype=float) for c in f.columns if f[c].dtype.kind in "fiub"}
        m = td.masked(t)
        hit = (f, data, m, f["residual"].to_numpy(dtype=float)[m])
        if len(_DATA_CACHE) > 256:
            _DATA_CACHE.clear()
        _DATA_CACHE[key] = hit
    return hit[1], hit[2], hit[3]


def _vp_sse(spec, td: TargetData, tests):
    """SSE of the residual after projecting out the basis (variable projection)."""
    bs, ys = [], []
    for t in tests:
        data, m, y = _data(td, t)
        bs.append(td.filt(basis_series(spec, data, td.dt_s, len(m)))[m])
        ys.append(y)
    b = np.concatenate(bs)
    y = np.concatenate(ys)
    bb = float(b @ b)
    coef = float(b @ y) / bb if bb > 1e-300 else 0.0
    e = y - coef * b
    return float(e @ e), np.array([coef]), e


def refine(spec: dict, td: TargetData, lib: Library, tests=None, rounds: int = 2, n_grid: int = 41) -> tuple[dict, dict]:
    """Refine the nonlinear parameters of ``spec`` on ``tests``; returns (spec, {path: (lo, hi)} bounds used)."""
    tests = tests or td.fit_tests
    paths = _param_paths(spec)
    if not paths:
        return spec, {}
    bounds = {p: _bounds_for(spec, p, lib) for p in paths}
    # knots and thresholds stay inside the data (beyond it a hinge is only a line)
    data_lim = {}
    for p in paths:
        if p[-1] in ("knot", "threshold"):
            sig = _sub(spec, p)["signal"]
            vals = np.concatenate([_data(td, t)[0][sig][_data(td, t)[1]] for t in tests])
            lo_d, hi_d = np.quantile(vals, [0.01, 0.99]) if vals.size else (-np.inf, np.inf)
            data_lim[p] = (float(lo_d), float(hi_d))
            bounds[p] = (max(bounds[p][0], float(lo_d)), min(bounds[p][1], float(hi_d)))
            if not bounds[p][1] > bounds[p][0]:
                bounds[p] = (float(lo_d), float(hi_d))
    for _ in range(rounds):
        for p in paths:
            for _expand in range(3):
                lo, hi = bounds[p]
                grid = np.linspace(lo, hi, n_grid)
                if _sub(spec, p)["form"] in ("exp_decay", "lag"):
                    grid = np.geomspace(max(lo, 1e-3), hi, n_grid)
                sses = [_vp_sse(_set(spec, p, g), td, tests)[0] for g in grid]
                k = int(np.argmin(sses))
                # a second, finer pass around the best point
                glo, ghi = grid[max(k - 1, 0)], grid[min(k + 1, n_grid - 1)]
                fine = np.linspace(glo, ghi, 21)
                fs = [_vp_sse(_set(spec, p, g), td, tests)[0] for g in fine]
                spec = _set(spec, p, fine[int(np.argmin(fs))])
                # the optimum sits on an edge: widen that side by half the width and search again
                is_log = _sub(spec, p)["form"] in ("exp_decay", "lag")
                w = hi - lo
                lim = data_lim.get(p, (-np.inf, np.inf))
                if k == 0 and lo > lim[0]:
                    bounds[p] = (lo / 2 if is_log else max(lo - w / 2, lim[0]), hi)
                    continue
                if k == n_grid - 1 and hi < lim[1]:
                    bounds[p] = (lo, hi * 2 if is_log else min(hi + w / 2, lim[1]))
                    continue
                break
    smooth = [p for p in paths if _sub(spec, p)["form"] in ("exp_decay", "lag", "hinge_above", "hinge_below")]
    if smooth and len(smooth) == len(paths):
        from scipy.optimize import least_squares

        x0 = np.array([_get(spec, p) for p in paths])
        lo = np.array([bounds[p][0] for p in paths])
        hi = np.array([bounds[p][1] for p in paths])
        x0 = np.clip(x0, lo + 1e-9 * (hi - lo), hi - 1e-9 * (hi - lo))

        def fun(x):
            s = spec
            for p, v in zip(paths, x):
                s = _set(s, p, v)
            return _vp_sse(s, td, tests)[2]

        try:
            res = least_squares(fun, x0, bounds=(lo, hi), diff_step=1e-3, max_nfev=60)
            s_new = spec
            for p, v in zip(paths, res.x):
                s_new = _set(s_new, p, v)
            if _vp_sse(s_new, td, tests)[0] <= _vp_sse(spec, td, tests)[0]:
                spec = s_new
        except (ValueError, np.linalg.LinAlgError):  # pragma: no cover - keep the grid optimum
            pass
    return spec, bounds


def profile_ci(spec: dict, path: tuple, td: TargetData, bounds: tuple, sigma2_eff: float, tests=None,
               n_grid: int = 81) -> tuple[float, float, bool]:
    """Profile-likelihood 95 % interval of one nonlinear parameter; flag True if it reaches a bound."""
    tests = tests or td.fit_tests
    lo, hi = bounds
    v = _get(spec, path)
    lo, hi = min(lo, v), max(hi, v)
    grid = (np.geomspace(max(lo, 1e-3), hi, n_grid) if _sub(spec, path)["form"] in ("exp_decay", "lag")
            else np.linspace(lo, hi, n_grid))
    sse = np.array([_vp_sse(_set(spec, path, g), td, tests)[0] for g in grid])
    best = min(float(sse.min()), _vp_sse(spec, td, tests)[0])
    inside = grid[sse <= best + CHI2_1_95 * sigma2_eff]
    if inside.size == 0:
        return v, v, False
    return float(min(inside.min(), v)), float(max(inside.max(), v)), bool(inside.min() <= grid[0] or inside.max() >= grid[-1])


def fit_terms(specs: list[dict], td: TargetData, tests=None) -> dict:
    """Joint OLS of the specs on the residual: coefs, 95 % CIs (autocorrelation-inflated), ρ."""
    tests = tests or td.fit_tests
    mats, ys = _design(td, specs, tests)
    X = np.concatenate([mats[t] for t in tests])
    y = np.concatenate([ys[t] for t in tests])
    coef, *_ = np.linalg.lstsq(X, y, rcond=None)
    parts = [ys[t] - mats[t] @ coef for t in tests]
    e = np.concatenate(parts)
    n, p = X.shape
    sigma2 = float(e @ e) / max(n - p, 1)
    rho = float(np.clip(lag1_autocorr(parts), 0.0, 0.99))
    infl = (1 + rho) / (1 - rho)
    try:
        cov = sigma2 * infl * np.linalg.pinv(X.T @ X)
    except np.linalg.LinAlgError:  # pragma: no cover
        cov = np.full((p, p), np.nan)
    se = np.sqrt(np.maximum(np.diag(cov), 0.0))
    # per-test (leave one test out) coefficients: does every subset agree?
    loto = []
    if len(tests) >= 3:
        for h in tests:
            Xh = np.concatenate([mats[t] for t in tests if t != h])
            yh = np.concatenate([ys[t] for t in tests if t != h])
            loto.append(np.linalg.lstsq(Xh, yh, rcond=None)[0])
    active = np.mean(np.abs(X) > 1e-12, axis=0)
    return {"coef": coef, "ci_low": coef - Z95 * se, "ci_high": coef + Z95 * se, "se": se,
            "sigma2": sigma2, "rho": rho, "inflation": infl, "n": n, "loto": np.array(loto),
            "active_share": active, "energy": float(y @ y), "sse": float(e @ e)}


# ------------------------------------------------------------------------------- search
def complexity(spec: dict, relative_to=()) -> int:
    """Simplest first: constant 0; a line 1; one nonlinear parameter or a rate/integral 2; products add.
    A relative variant (the target's modelled value × a basis, :mod:`phevcal.diagnose.library`)
    counts as its basis: a change by a fraction is as simple as a change by an amount."""
    base = relative_base(spec, relative_to)
    if base is not None:
        return complexity(base)
    f = spec["form"]
    if f == "product":
        return 1 + sum(complexity(x) for x in spec["params"]["factors"])
    if f == "constant":
        return 0
    if f == "linear":
        return 1
    return 2

@dataclass
class Candidate:
    spec: dict
    gain: float                      # held-out share of the residual energy removed (LOTO)
    improved_folds: int
    n_folds: int
    label: str = ""
    param_bounds: dict = field(default_factory=dict)
    grid_spec: dict | None = None    # the grid point it was refined from


def search(td: TargetData, cfg: SearchConfig = SearchConfig(), driver_info: dict | None = None,
           cv: bool = False) -> dict:
    """Rank the library on ``td`` and return {'best': Candidate | None, 'ranking': [...], 'drivers': ...}.
    ``cv``: also estimate the residual's structured share (cross-validated XGBoost; the ranking of
    driving signals needs one fit only)."""
    tests = td.fit_tests
    frames = {t: td.frames[t] for t in tests}
    sigs = available_signals(frames, exclude=set(td.exclude))
    if driver_info is None:
        driver_info = drivers(td, sigs, cfg, cv=cv)
    lead_sigs = [d["signal"] for d in driver_info["ranking"] if d["shap_share"] >= cfg.min_signal_share][:cfg.top_signals]
    rel = tuple(x for x in td.model_outputs if x in sigs)
    lib = build_library(frames, lead_sigs, cfg.library, mask_col="mask", no_rate=td.no_rate, relative_to=rel)
    mats, ys = _design(td, lib.specs, tests)
    nf = len(tests)
    need = max(1, int(np.ceil(nf / 2))) if nf >= 2 else 1
    gain, imp = loto_single(mats, ys) if nf >= 2 else (np.zeros(len(lib.specs)), np.zeros(len(lib.specs)))
    order = np.argsort(-gain)
    # leading singles (one per signal/form family) multiplied pairwise; plus the linear term of
    # each leading signal and of the model's own output (multiplicative, percentage changes)
    leading, seen = [], set()
    for j in order:
        s = lib.specs[j]
        fam = (s["signal"], s["form"])
        if fam in seen or s["form"] in ("constant", "product") or gain[j] <= 0:
            continue
        seen.add(fam)
        leading.append(s)
        if len(leading) >= cfg.library.max_products:
            break
    for s in lead_sigs + [x for x in td.model_outputs if x in sigs]:
        if (s, "linear") not in seen and s not in EVENT_CLOCKS:
            seen.add((s, "linear"))
            leading.append({"signal": s, "form": "linear", "params": {}})
    single_gain = {spec_key(sp["signal"], sp["form"], sp["params"]): float(g) for sp, g in zip(lib.specs, gain)}

    def family(sp):
        if sp["form"] != "product":
            return spec_key(sp["signal"], sp["form"], {})
        return " × ".join(sorted(f"{x['form']}({x['signal']})" for x in sp["params"]["factors"]))

    def score(specs):
        if not specs or nf < 2:
            return np.zeros(len(specs)), np.zeros(len(specs))
        m, _ = _design(td, specs, tests)
        return loto_single(m, ys)

    def refine_pool(specs, g, i, quota):
        out, fams = [], set()
        for k in np.argsort(-g):
            sp = specs[k]
            if i[k] < need or g[k] <= 0 or family(sp) in fams:
                continue
            fams.add(family(sp))
            c = Candidate(copy.deepcopy(sp), float(g[k]), int(i[k]), nf, grid_spec=copy.deepcopy(sp))
            c.spec, c.param_bounds = refine(c.spec, td, lib, tests)
            g2, i2 = score([c.spec])
            c.gain, c.improved_folds = float(g2[0]), int(i2[0])
            c.label = spec_key(c.spec["signal"], c.spec["form"], c.spec["params"])
            out.append(c)
            if len(out) >= quota:
                break
        return out

    # 1. the leading single candidates (one per signal/form family) refined
    singles = refine_pool(lib.specs, gain, imp, cfg.refine_top)
    # 2. products: pairwise products of the leading grid terms that beat both their factors, and
    #    products of the refined leaders with each other and with the linear leading signals
    prods_grid = products(leading, lib)
    g_pg, i_pg = score(prods_grid)
    keep = []
    for k, sp in enumerate(prods_grid):
        fg = max(single_gain.get(spec_key(x["signal"], x["form"], x["params"]), 0.0) for x in sp["params"]["factors"])
        if g_pg[k] > fg + cfg.product_margin:
            keep.append(k)
    lin = [x for x in leading if x["form"] == "linear"]
    prods_ref = products([c.spec for c in singles if c.spec["form"] != "product"] + lin, lib)
    g_pr, i_pr = score(prods_ref)
    prods = [prods_grid[k] for k in keep] + prods_ref
    p_gain, p_imp = np.r_[g_pg[keep], g_pr], np.r_[i_pg[keep], i_pr]
    prod_cands = refine_pool(prods, p_gain, p_imp, cfg.refine_top_products)
    ranking = [{"label": spec_key(sp["signal"], sp["form"], sp["params"]), "gain": float(g), "improved_folds": int(i)}
               for sp, g, i in zip(lib.specs + prods, np.r_[gain, p_gain], np.r_[imp, p_imp])]
    ranking.sort(key=lambda d: -d["gain"])
    # Occam: among the refined candidates, the simplest one whose held-out gain is within a
    # margin of the best wins (margin: product_margin of what it leaves, at least product_margin_abs)
    ok = [c for c in singles + prod_cands if c.improved_folds >= need]
    best = None
    if ok:
        top = max(ok, key=lambda c: c.gain)
        for c in sorted(ok, key=lambda c: (complexity(c.spec, rel), -c.gain)):
            if c.gain >= top.gain - max(cfg.product_margin_abs, cfg.product_margin * (1.0 - c.gain)):
                best = c
                break
    pool = singles + prod_cands
    return {"best": best, "ranking": ranking[:15], "drivers": driver_info, "library_size": len(lib.specs) + len(prods),
            "signals": sigs, "leading_signals": lead_sigs, "library": lib, "need_folds": need,
            "refined": [{"label": c.label, "gain": c.gain, "improved_folds": c.improved_folds} for c in pool],
            "relative_to": rel,
            "best_single": max((c for c in singles if c.improved_folds >= need and not is_interaction(c.spec, rel)),
                               key=lambda c: c.gain, default=None)}
