"""diagnose's re-fit keeps, per target, the re-fitted or the parent's residual model, whichever is
better on the validation tests (phevcal.diagnose.hybrid.keep_better)."""

from __future__ import annotations

import numpy as np
import pandas as pd

from phevcal.diagnose.hybrid import keep_better


class _Offset:
    """A residual model that predicts a constant offset (free-running), as the hybrid runs it."""

    def __init__(self, d):
        self.d, self.features = d, ["eng_speed_rpm"]

    def free_run_many(self, Xs, gates=None):
        return [np.full(len(x), self.d) for x in Xs]


def _test(tid, split, n=50):
    fr = pd.DataFrame({"coolant_meas_c": np.full(n, 80.0), "coolant_dynamic_c": np.full(n, 79.0),
                       "fuel_meas_gps": np.full(n, 1.0), "fuel_a_gps": np.full(n, 0.8), "eng_on": np.ones(n, bool),
                       "eng_speed_rpm": np.full(n, 2000.0)})
    return {"id": tid, "split": split, "frame": fr}


def test_the_better_model_on_validation_is_kept_per_target():
    after = [_test("a", "train"), _test("b", "validation"), _test("c", "test")]
    # coolant: the refit is off by 0.5 degC, the parent exact; fuel: the refit exact, the parent off
    refit = {"coolant": _Offset(0.5), "fuel": _Offset(0.2)}
    parent = {"coolant": _Offset(1.0), "fuel": _Offset(0.5)}
    models, rec = keep_better(after, refit, parent)
    assert models["coolant"] is parent["coolant"] and models["fuel"] is refit["fuel"]
    assert rec["coolant"]["kept"] == "parent" and rec["fuel"]["kept"] == "refit"
    assert rec["coolant"]["validation_mae"]["parent"] < rec["coolant"]["validation_mae"]["refit"]
    # without validation tests nothing is compared: the re-fit stands
    models, rec = keep_better([_test("a", "train")], refit, parent)
    assert models == refit and "note" in rec
