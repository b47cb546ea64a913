"""Feature selection of Section 3.1 / Fig. 8: XGBoost importance, then Pearson pruning."""

from phevcal.features.select import (PAPER_SELECTION, FeatureSelection, pearson_prune,
                                     select_features, xgb_importance)

__all__ = ["PAPER_SELECTION", "FeatureSelection", "pearson_prune", "select_features", "xgb_importance"]
