"""The Table 2 comparison on small synthetic prepared tests with a learnable physics error."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from phevcal.errors import PhevcalError
from phevcal.residual.fit import fit_residuals

torch = pytest.importorskip("torch")
torch.set_num_threads(1)

FAST = {"svm": dict(max_samples=300), "mlp": dict(hidden_layer_sizes=(16,), max_epochs=20),
        "rnn": dict(hidden_size=8, max_epochs=8, learning_rate=1e-2),
        "lstm": dict(hidden_size=8, max_epochs=8, learning_rate=1e-2)}
FEATS = {"coolant": ["eng_speed_rpm", "coolant_dynamic_c"], "fuel": ["eng_speed_rpm", "coolant_temp_c"]}


def _test(i, split, T=240):
    rng = np.random.default_rng(i)
    t = np.arange(T)
    spd = 1500 + 1000 * np.sin(t / (9 + i)) ** 2
    on = np.sin(t / 13.0 + i) > -0.5
    spd = np.where(on, spd, 0.0)
    t_dyn = 20 + 70 * (1 - np.exp(-t / 120.0))
    t_meas = t_dyn - 6 * np.exp(-t / 60.0) + 0.002 * spd * on + 0.1 * rng.normal(size=T)
    m_d = np.where(on, spd / 1000.0, 0.0)
    m_q = np.where(on, spd / 1100.0, 0.0)
    m_a = 0.5 * (m_d + m_q)
    fuel = np.where(on, m_a * (1 + 0.004 * (90 - t_meas)) + 0.3 + 0.02 * rng.normal(size=T), 0.0)
    fr = pd.DataFrame({"eng_speed_rpm": spd, "coolant_dynamic_c": t_dyn, "coolant_meas_c": t_meas,
                       "fuel_meas_gps": fuel, "fuel_d_gps": m_d, "fuel_q_gps": m_q, "fuel_a_gps": m_a,
                       "eng_on": on})
    return {"id": f"t{i}", "cycle": split, "split": split, "frame": fr}


def _tests():
    return [_test(1, "train"), _test(2, "train"), _test(3, "validation"), _test(4, "test")]


def test_comparison_records_and_improvement():
    res = fit_residuals(_tests(), families=["mlp", "lstm"], features=FEATS, n_history=3, hyper=FAST)
    recs = res["comparison"]
    keys = {"target", "model", "mode", "split", "mae", "mse", "mre", "unit"}
    assert all(set(r) == keys for r in recs)
    models = {r["model"] for r in recs}
    assert models == {"dynamic", "quasi_static", "average", "mlp", "lstm"}
    assert {r["mode"] for r in recs} == {"one_step", "free_run"}
    assert {r["split"] for r in recs} == {"train", "validation", "test"}

    def get(target, model, mode="free_run", split="test"):
        return next(r for r in recs if (r["target"], r["model"], r["mode"], r["split"]) ==
                    (target, model, mode, split))
    # the structured error is learnable: corrected beats physics on the held-out test, free-running
    best_c = res["chosen"]["coolant"]
    assert get("coolant", best_c)["mae"] < 0.5 * get("coolant", "dynamic")["mae"]
    best_f = res["chosen"]["fuel"]
    assert get("fuel", best_f)["mae"] < 0.6 * get("fuel", "average")["mae"]
    # chosen on validation, not on test
    val = {m: get("fuel", m, split="validation")["mae"] for m in ("mlp", "lstm")}
    assert best_f == min(val, key=val.get)
    assert get("fuel", "dynamic")["unit"] == "g/s" and get("coolant", "dynamic")["unit"] == "degC"


def test_svr_and_rnn_run_and_subsample_count_is_stated():
    res = fit_residuals(_tests(), families=["svm", "rnn"], targets=["coolant"], features=FEATS,
                        n_history=2, hyper=FAST)
    assert res["info"]["coolant"]["svm"]["n_train_samples"] == 300
    assert res["info"]["coolant"]["svm"]["n_available_samples"] == 480


def test_bad_inputs():
    tests = _tests()
    with pytest.raises(PhevcalError, match="unknown model 'gru'"):
        fit_residuals(tests, families=["gru"], features=FEATS)
    no_val = [t for t in tests if t["split"] != "validation"]
    with pytest.raises(PhevcalError, match="validation split has no tests"):
        fit_residuals(no_val, families=["mlp"], features=FEATS)
    with pytest.raises(PhevcalError, match="oil_temp_c"):
        fit_residuals(tests, families=["mlp"], features={**FEATS, "coolant": ["oil_temp_c"]})
    for t in tests:
        t["frame"]["fuel_meas_gps"] = 1.0
    with pytest.raises(PhevcalError, match="constant"):
        fit_residuals(tests, families=["mlp"], features=FEATS)


def _shifted(i, split, hot):
    """Like _test, but the 'hot' tests sit at a regime the training tests never reach (coolant 95-99
    degC) where the measured error changes sign: a model trained on the warm-up extrapolates wrongly."""
    t = _test(i, split)
    fr = t["frame"]
    if hot:
        fr["coolant_dynamic_c"] = 95.0 + 4.0 * np.sin(np.arange(len(fr)) / 30.0)
        fr["coolant_meas_c"] = fr["coolant_dynamic_c"] + 0.3
    return t


def test_domain_guard_leaves_physics_alone_outside_the_training_inputs(tmp_path):
    from phevcal.residual.model import ResidualModel
    tests = [_shifted(1, "train", False), _shifted(2, "train", False), _shifted(3, "validation", True),
             _shifted(4, "test", True)]
    off = fit_residuals(tests, families=["mlp"], targets=["coolant"], features=FEATS, n_history=3, hyper=FAST,
                        history="off", guard="off")
    auto = fit_residuals(tests, families=["mlp"], targets=["coolant"], features=FEATS, n_history=3, hyper=FAST,
                         history="off", guard="auto")

    def get(res, model, split="test"):
        return next(r["mae"] for r in res["comparison"] if (r["model"], r["mode"], r["split"]) ==
                    (model, "free_run", split))
    inf = auto["info"]["coolant"]["mlp"]
    # chosen on validation: there the unguarded model extrapolates and is worse than the physics
    assert inf["validation_free_run_mae_by_guard"]["off"] > get(auto, "dynamic", "validation")
    assert inf["guard"] is True
    # on the test split (wholly outside the training range) the guarded model is the physics itself
    assert get(auto, "mlp") == pytest.approx(get(auto, "dynamic"))
    assert get(off, "mlp") > get(auto, "mlp")
    # within the training range the guard changes nothing
    assert get(auto, "mlp", "train") == pytest.approx(get(off, "mlp", "train"))
    # the guard and its domain travel with the saved model
    rm = auto["models"]["coolant"]["mlp"]
    rm.save(tmp_path / "m")
    back = ResidualModel.load(tmp_path / "m")
    assert back.guard and back.domain_ == rm.domain_
    X = tests[3]["frame"][FEATS["coolant"]].to_numpy(float)
    assert not back.inside(X).any() and np.all(back.free_run(X) == 0.0)
    with pytest.raises(PhevcalError, match="unknown --guard"):
        fit_residuals(tests, families=["mlp"], features=FEATS, guard="maybe")
