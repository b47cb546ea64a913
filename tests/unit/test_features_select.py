"""XGBoost + Pearson feature selection on a small synthetic frame with a known answer."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from phevcal.errors import PhevcalError
from phevcal.features import pearson_prune, select_features
from phevcal.features.figures import write_figures


def _frame(n=600, seed=0):
    rng = np.random.default_rng(seed)
    a = rng.normal(size=n)
    b = rng.normal(size=n)
    a_copy = a * 2.0 + 0.01 * rng.normal(size=n)   # redundant with a (rho ~ 1)
    noise = rng.normal(size=n)                        # irrelevant
    const = np.full(n, 3.0)
    y = 2.0 * a + 1.5 * np.sin(2 * b) + 0.05 * rng.normal(size=n)
    return pd.DataFrame({"a": a, "b": b, "a_copy": a_copy, "noise": noise, "const": const, "res": y})


def test_selection_finds_the_drivers_and_prunes_the_copy(tmp_path):
    df = _frame()
    sel = select_features(df, "res", ["a", "b", "a_copy", "noise", "const"], target="fuel",
                          corr_threshold=0.9, min_importance=0.02, paper_names=["a", "b", "c"])
    assert set(sel.selected) == {"b"} | ({"a"} if "a" in sel.selected else {"a_copy"})
    assert len(sel.selected) == 2
    assert "noise" in sel.dropped_low_importance and "const" in sel.dropped_low_importance
    d = sel.dropped_correlated
    assert len(d) == 1 and {d[0]["channel"], d[0]["because_of"]} == {"a", "a_copy"} and abs(d[0]["rho"]) > 0.9
    # every importance type reported, normalised
    for kind in ("weight", "gain", "cover"):
        assert sum(r[kind] for r in sel.table) == pytest.approx(1.0, abs=1e-6)
    assert [r["rank"] for r in sel.table] == list(range(1, 6))
    assert "c" in sel.agreement["only_paper"] and "b" in sel.agreement["in_both"]
    assert len(sel.corr_after["channels"]) == 2
    paths = write_figures(sel, tmp_path)
    assert len(paths) == 4 and all(p.stat().st_size > 1000 for p in paths)


def test_threshold_one_keeps_the_copy():
    df = _frame()
    sel = select_features(df, "res", ["a", "b", "a_copy"], target="fuel", corr_threshold=1.0,
                          min_importance=0.0)
    assert set(sel.selected) == {"a", "b", "a_copy"}


def test_pearson_prune_order():
    df = _frame()
    kept, dropped = pearson_prune(df, ["a_copy", "a", "b"], 0.9)
    assert kept == ["a_copy", "b"] and dropped[0]["channel"] == "a"


def test_bad_input():
    df = _frame()
    df["res"] = 1.0
    with pytest.raises(PhevcalError, match="constant"):
        select_features(df, "res", ["a", "b"], target="fuel")
    with pytest.raises(PhevcalError, match="missing"):
        select_features(_frame(), "res", ["a", "zz"], target="fuel")
