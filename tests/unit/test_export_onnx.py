"""ONNX export of residual models: onnxruntime matches the originals to 1e-5, windows and stepping."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")
torch.set_num_threads(1)

from phevcal.export.onnx_export import OnnxResidualStepper, residual_max_error, residual_to_onnx  # noqa: E402
from phevcal.residual.estimators import make_estimator  # noqa: E402
from phevcal.residual.model import ResidualModel  # noqa: E402
from phevcal.residual.windows import window_inputs  # noqa: E402

SMALL = {"svm": {"max_samples": 300}, "mlp": {"hidden_layer_sizes": (16, 8), "max_epochs": 8},
         "rnn": {"hidden_size": 8, "max_epochs": 3}, "lstm": {"hidden_size": 8, "max_epochs": 3}}


def _series(seed, T=400):
    """Three features on very different scales (rpm-, degC- and kW-like) and a residual that depends on them."""
    rng = np.random.default_rng(seed)
    X = np.stack([2000 + 800 * np.sin(np.arange(T) / 17) + 50 * rng.normal(size=T),
                  80 + 10 * np.cos(np.arange(T) / 40),
                  30 * rng.random(T)], axis=1)
    y = 1e-3 * (X[:, 0] - 2000) + 0.05 * (X[:, 1] - 80) + 0.02 * X[:, 2] + 0.1 * rng.normal(size=T)
    return X, y


@pytest.mark.parametrize("family", ["svm", "mlp", "rnn", "lstm"])
def test_onnx_matches_estimator_on_held_out_windows(family):
    M = 5
    X, y = _series(0)
    est = make_estimator(family, seed=0, **SMALL[family]).fit(window_inputs(X, y, M), y)
    Xt, yt = _series(1)  # held out
    Wt = window_inputs(Xt, yt, M)
    model = residual_to_onnx(est, target="fuel", unit="g/s", features=["eng_speed_rpm", "coolant_temp_c", "p_kw"])
    err = residual_max_error(model, est, Wt)
    scale = float(np.max(np.abs(est.predict(Wt))))
    assert scale > 0.1  # the model predicts something; the check is not trivially 0 == 0
    assert err <= 1e-5, err
    meta = {p.key: p.value for p in model.metadata_props}
    assert meta["target"] == "fuel" and meta["n_history"] == str(M) and "eng_speed_rpm" in meta["features"]


def test_a_perturbed_model_does_not_match():
    """The comparison can fail: a model with different weights gives different outputs."""
    M = 4
    X, y = _series(0)
    W = window_inputs(X, y, M)
    est = make_estimator("mlp", seed=0, **SMALL["mlp"]).fit(W, y)
    model = residual_to_onnx(est)
    est.y_mean_ += 1e-3
    assert residual_max_error(model, est, W) > 5e-4


@pytest.mark.parametrize("family", ["mlp", "lstm"])
def test_onnx_stepper_free_runs_like_the_plant(family):
    """Stepping the graph with its history as state = ResidualModel's free-running stepper (gated)."""
    M = 6
    X, y = _series(2)
    gate = np.sin(np.arange(X.shape[0]) / 9) > -0.3
    rm = ResidualModel(make_estimator(family, seed=0, **SMALL[family]), ["a", "b", "c"], M, "fuel", gated=True)
    rm.fit([(X, y, gate)])
    ref = rm.free_run(X[:150], gate[:150])
    st = OnnxResidualStepper(residual_to_onnx(rm.estimator, gated=True), batch=1)
    got = np.array([st.step(X[t:t + 1], gate[t:t + 1])[0] for t in range(150)])
    assert np.all(got[~gate[:150]] == 0.0)
    assert np.max(np.abs(got - ref)) <= 1e-5
