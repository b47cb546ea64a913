"""XGBoost importance of every candidate channel for a residual, then Pearson redundancy pruning.

Procedure (Section 3.1, Fig. 8):

1. Fit an XGBoost regressor of the residual on all candidate channels (seeded). Report the
   importance of each channel by ``weight`` (how often it splits a tree -- what the paper's
   Fig. 8 (a) text describes), ``gain`` (mean loss reduction of its splits) and ``cover``
   (mean number of samples its splits touch), each normalised to sum to 1.
2. Rank by ``importance_type`` (default ``gain``: a channel that splits often but explains little
   should not rank high); drop channels whose normalised importance is below
   ``min_importance`` (the paper drops its least important five).
3. Pearson pruning: for every pair of remaining channels with ``|rho| > corr_threshold``, drop the
   less important one (pairs are visited from the most important channel down, so a channel
   that was already dropped does not remove others).
4. The final list is what the residual model uses.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np
import pandas as pd

from phevcal.errors import PhevcalError

# The paper's final selections (Eq. 15 and 17), in canonical channel names. `coolant_dynamic_c`
# stands for T^cd, the physics (dynamic) coolant temperature the coolant model corrects.
PAPER_SELECTION = {
    "fuel": ["cyl_air_gps", "throttle_deg", "coolant_temp_c", "egr_flow_gps", "egr_valve_frac",
             "eng_speed_rpm"],
    "coolant": ["eng_speed_rpm", "intake_temp_c", "egr_temp_c", "oil_temp_c", "coolant_dynamic_c"],
}

IMPORTANCE_TYPES = ("weight", "gain", "cover")


@dataclass
class FeatureSelection:
    target: str
    importance_type: str
    corr_threshold: float
    min_importance: float
    table: list[dict]                  # one record per candidate, ranked
    corr_before: dict                  # {"channels": [...], "matrix": [[...]]}
    corr_after: dict
    dropped_low_importance: list[str]
    dropped_correlated: list[dict]     # {"channel", "because_of", "rho"}
    selected: list[str]
    paper: list[str] = field(default_factory=list)
    agreement: dict = field(default_factory=dict)
    seed: int = 0
    n_rows: int = 0

    def to_dict(self) -> dict:
        return asdict(self)


def xgb_importance(X: pd.DataFrame, y, *, seed: int = 0, n_estimators: int = 200,
                   max_depth: int = 4, learning_rate: float = 0.1) -> pd.DataFrame:
    """Normalised weight, gain and cover importance of every column of ``X`` for ``y``."""
    import xgboost as xgb

    y = np.asarray(y, float)
    if X.shape[0] != y.shape[0]:
        raise ValueError("X and y differ in length")
    model = xgb.XGBRegressor(n_estimators=n_estimators, max_depth=max_depth,
                             learning_rate=learning_rate, subsample=0.8, colsample_bytree=1.0,
                             random_state=seed, n_jobs=1, tree_method="hist")
    model.fit(X.to_numpy(float), y)
    booster = model.get_booster()
    names = list(X.columns)
    out = pd.DataFrame(index=names)
    for kind in IMPORTANCE_TYPES:
        sc = booster.get_score(importance_type=kind)  # keys f0, f1, ...
        v = np.array([sc.get(f"f{i}", 0.0) for i in range(len(names))], float)
        out[kind] = v / v.sum() if v.sum() > 0 else v
    out.index.name = "channel"
    return out


def pearson_prune(X: pd.DataFrame, ranked: list[str], threshold: float):
    """Drop, for each pair with |rho| > threshold, the less important (later in ``ranked``)."""
    corr = X[ranked].corr(method="pearson").fillna(0.0)
    kept, dropped = [], []
    for c in ranked:
        clash = [(k, float(corr.loc[c, k])) for k in kept if abs(corr.loc[c, k]) > threshold]
        if clash:
            k, rho = max(clash, key=lambda t: abs(t[1]))
            dropped.append({"channel": c, "because_of": k, "rho": rho})
        else:
            kept.append(c)
    return kept, dropped


def _corr_dict(X: pd.DataFrame, cols: list[str]) -> dict:
    c = X[cols].corr(method="pearson").fillna(0.0) if cols else pd.DataFrame()
    return {"channels": list(cols), "matrix": c.to_numpy().round(4).tolist()}


def select_features(frame: pd.DataFrame, target_col: str, candidates: list[str], *, target: str,
                    corr_threshold: float = 0.9, min_importance: float = 0.02,
                    importance_type: str = "gain", seed: int = 0, paper_names=None,
                    n_estimators: int = 200) -> FeatureSelection:
    """Run the whole selection on a frame holding the candidates and the residual ``target_col``."""
    if importance_type not in IMPORTANCE_TYPES:
        raise PhevcalError(f"unknown importance type '{importance_type}'",
                           fix=f"use one of {', '.join(IMPORTANCE_TYPES)}")
    if not 0.0 < corr_threshold <= 1.0:
        raise PhevcalError(f"--corr-threshold {corr_threshold} is outside (0, 1]",
                           fix="use a value such as 0.9")
    missing = [c for c in candidates + [target_col] if c not in frame.columns]
    if missing:
        raise PhevcalError(f"candidate channels missing from the data: {missing}", channel=missing[0],
                           fix="ingest logs that carry these channels, or drop them from the candidates")
    y = frame[target_col].to_numpy(float)
    if frame.shape[0] < 10:
        raise PhevcalError(f"only {frame.shape[0]} rows to select features on", channel=target_col,
                           fix="use a dataset with more (or longer) tests")
    if np.nanstd(y) < 1e-12:
        raise PhevcalError("the residual target is constant: nothing to explain", channel=target_col,
                           fix="check the measured channel (dead sensor?) and the physics model")
    # constant candidates carry no information (and no correlation): report them, never rank them
    X = frame[candidates].astype(float)
    const = [c for c in candidates if np.nanstd(X[c].to_numpy()) < 1e-12]
    live = [c for c in candidates if c not in const]
    imp = xgb_importance(X[live], y, seed=seed, n_estimators=n_estimators)
    for c in const:
        imp.loc[c] = 0.0
    imp = imp.sort_values(importance_type, ascending=False)
    ranked = list(imp.index)
    strong = [c for c in ranked if imp.loc[c, importance_type] >= min_importance and c in live]
    low = [c for c in ranked if c not in strong]
    kept, dropped = pearson_prune(X, strong, corr_threshold)
    table = []
    for r, c in enumerate(ranked, 1):
        status = "selected" if c in kept else ("dropped: correlated" if c in strong else
                                               ("dropped: constant" if c in const else "dropped: low importance"))
        table.append({"rank": r, "channel": c, "weight": float(imp.loc[c, "weight"]),
                      "gain": float(imp.loc[c, "gain"]), "cover": float(imp.loc[c, "cover"]),
                      "status": status})
    paper = list(paper_names if paper_names is not None else PAPER_SELECTION.get(target, []))
    both = [c for c in kept if c in paper]
    agreement = {"in_both": both, "only_ours": [c for c in kept if c not in paper],
                 "only_paper": [c for c in paper if c not in kept],
                 "paper_not_candidates": [c for c in paper if c not in candidates],
                 "jaccard": (len(both) / len(set(kept) | set(paper))) if (kept or paper) else 1.0}
    return FeatureSelection(target=target, importance_type=importance_type,
                            corr_threshold=corr_threshold, min_importance=min_importance,
                            table=table, corr_before=_corr_dict(X, strong), corr_after=_corr_dict(X, kept),
                            dropped_low_importance=low, dropped_correlated=dropped, selected=kept,
                            paper=paper, agreement=agreement, seed=seed, n_rows=int(frame.shape[0]))
