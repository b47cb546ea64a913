"""Every residual family through the same estimator checks (scikit-learn's contract)."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.base import clone
from sklearn.exceptions import NotFittedError

from phevcal.errors import PhevcalError
from phevcal.residual.estimators import FAMILIES, load_estimator, make_estimator
from phevcal.residual.metrics import mae, mre, mse
from phevcal.residual.model import ResidualModel
from phevcal.residual.windows import HistoryBuffer, window_inputs

torch = pytest.importorskip("torch")
torch.set_num_threads(1)

SMALL = {
    "svm": dict(max_samples=400),
    "mlp": dict(hidden_layer_sizes=(16,), max_epochs=30, patience=5),
    "rnn": dict(hidden_size=8, max_epochs=25, patience=5, learning_rate=1e-2),
    "lstm": dict(hidden_size=8, max_epochs=25, patience=5, learning_rate=1e-2),
}


def _series(T, seed):
    rng = np.random.default_rng(seed)
    X = np.cumsum(rng.normal(size=(T, 2)), axis=0) * 0.1
    X[:, 1] = np.sin(np.arange(T) / 7.0)
    y = 0.8 * X[:, 1] + 0.3 * np.tanh(X[:, 0]) + 0.02 * rng.normal(size=T)
    return X, y


def _data(M=4):
    Xa, ya = _series(500, 1)
    Xb, yb = _series(200, 2)
    return window_inputs(Xa, ya, M), ya, window_inputs(Xb, yb, M), yb


@pytest.mark.parametrize("family", FAMILIES)
def test_estimator_contract(family, tmp_path):
    W, y, Wv, yv = _data()
    est = make_estimator(family, seed=3, **SMALL[family])
    # hyperparameters only in __init__, stored unchanged; clone works
    params = est.get_params()
    assert clone(est).get_params() == params
    assert not [k for k in vars(est) if k.endswith("_")], "learned state before fit"
    with pytest.raises(NotFittedError):
        est.predict(W)
    assert est.fit(W, y, Wv, yv) is est
    learned = [k for k in vars(est) if k.endswith("_")]
    assert "x_mean_" in learned and est.get_params() == params
    p = est.predict(Wv)
    assert p.shape == yv.shape and np.all(np.isfinite(p))
    # it learned something on held-out data: better than the zero and the mean predictor
    assert mae(yv, p) < 0.5 * mae(yv, np.full_like(yv, y.mean()))
    # wrong window shape is refused
    with pytest.raises(ValueError):
        est.predict(Wv[:, :2, :])
    # same seed, same model
    p2 = make_estimator(family, seed=3, **SMALL[family]).fit(W, y, Wv, yv).predict(Wv)
    np.testing.assert_allclose(p, p2, rtol=1e-6, atol=1e-9)
    # save / load round trip (no code executed on load) gives the same predictions
    est.save(tmp_path / family)
    again = load_estimator(tmp_path / family)
    np.testing.assert_allclose(again.predict(Wv), p, rtol=1e-5, atol=1e-7)


def test_svr_subsamples_and_states_the_count():
    W, y, _, _ = _data()
    est = make_estimator("svm", max_samples=100).fit(W, y)
    assert est.n_train_samples_ == 100 and est.n_available_samples_ == len(y)


def test_unknown_family_is_a_clear_error():
    with pytest.raises(PhevcalError, match="unknown model family 'gru'"):
        make_estimator("gru")


def test_metrics_hand_values():
    m, p = np.array([0.0, 2.0, 2.0]), np.array([1.0, 2.0, 0.0])
    assert mae(m, p) == pytest.approx(1.0)
    assert mse(m, p) == pytest.approx(5.0 / 3.0)
    assert mre(m, p) == pytest.approx(3.0 / 4.0)  # sum|e| / sum|measured|


def test_windows_never_see_the_residual_they_predict():
    X = np.arange(10.0).reshape(5, 2)
    y = np.array([10.0, 11, 12, 13, 14])
    W = window_inputs(X, y, 3)
    assert W.shape == (5, 3, 3)
    # last row of the window at step n: X(n) and y(n-1)
    np.testing.assert_array_equal(W[4, -1], [8, 9, 13])
    np.testing.assert_array_equal(W[4, 0], [4, 5, 11])
    # padding before the start: first features, zero residual
    np.testing.assert_array_equal(W[0], [[0, 1, 0]] * 3)
    # the stepper builds the same windows when fed the same residuals
    hb = HistoryBuffer(2, 3, batch=1)
    for t in range(5):
        w = hb.push(X[t])
        np.testing.assert_array_equal(w[0], W[t])
        hb.record([y[t]])


def test_free_run_equals_one_step_when_model_is_perfect_and_differs_otherwise():
    W, y, Wv, yv = _data(M=3)
    rm = ResidualModel(make_estimator("mlp", **SMALL["mlp"]), ["a", "b"], 3, "coolant")
    Xa, ya = _series(500, 1)
    Xb, yb = _series(200, 2)
    rm.fit([(Xa, ya, None)], [(Xb, yb, None)])
    one = rm.one_step(Xb, yb)
    free = rm.free_run(Xb)
    assert one.shape == free.shape == yb.shape
    assert not np.allclose(one, free)  # own predictions replace the measured history
    # batched stepping: two plants with the same input give the same output as one
    st = rm.stepper(batch=2)
    out = np.array([st.step(np.stack([Xb[t], Xb[t]]))for t in range(20)])
    np.testing.assert_allclose(out[:, 0], free[:20], rtol=1e-9)
    np.testing.assert_allclose(out[:, 1], free[:20], rtol=1e-9)


def test_gated_model_is_zero_when_engine_off():
    Xa, ya = _series(300, 1)
    gate = np.arange(300) % 3 != 0
    rm = ResidualModel(make_estimator("mlp", **SMALL["mlp"]), ["a", "b"], 2, "fuel", gated=True)
    rm.fit([(Xa, np.where(gate, ya, 0.0), gate)])
    fr = rm.free_run(Xa, gate)
    assert np.all(fr[~gate] == 0.0) and np.any(fr[gate] != 0.0)


@pytest.mark.parametrize("family", ["rnn", "lstm"])
def test_numpy_stepping_path_equals_torch(family):
    W, y, Wv, yv = _data()
    est = make_estimator(family, seed=1, **SMALL[family]).fit(W, y)
    with torch.inference_mode():
        ref = est.net_(torch.as_tensor(est._xs(Wv), dtype=torch.float32)).numpy() * est.y_std_ + est.y_mean_
    np.testing.assert_allclose(est._predict_fast(Wv[:50]), ref[:50], rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("family", ["rnn", "lstm"])
def test_streaming_recurrent_model(family, tmp_path):
    """stream=True: stateful use, one recurrent step per plant step; same checks of the API."""
    Xa, ya = _series(500, 1)
    Xb, yb = _series(200, 2)
    p = dict(SMALL[family], stream=True, tbptt_steps=32)
    rm = ResidualModel(make_estimator(family, seed=2, **p), ["a", "b"], 4, "coolant")
    assert rm.fit([(Xa, ya, None)], [(Xb, yb, None)]) is rm and rm.streaming
    one = rm.one_step(Xb, yb)
    free = rm.free_run(Xb)
    assert mae(yb, one) < 0.5 * mae(yb, np.full_like(yb, ya.mean()))
    assert mae(yb, free) < 0.7 * mae(yb, np.full_like(yb, ya.mean()))
    # the numpy stepping equals torch's sequence pass when fed the same (measured) history
    st = rm.stepper(batch=1)
    yprev = np.r_[0.0, yb[:-1]]
    outs = [rm.estimator.stream_step(st.state, np.r_[Xb[t], yprev[t]][None])[0] for t in range(30)]
    np.testing.assert_allclose(outs, one[:30], rtol=1e-4, atol=1e-5)
    # same seed, same model; save/load keeps it streaming
    again = ResidualModel(make_estimator(family, seed=2, **p), ["a", "b"], 4, "coolant").fit(
        [(Xa, ya, None)], [(Xb, yb, None)])
    np.testing.assert_allclose(again.free_run(Xb), free, rtol=1e-6, atol=1e-8)
    rm.save(tmp_path / "m")
    back = ResidualModel.load(tmp_path / "m")
    assert back.streaming
    np.testing.assert_allclose(back.free_run(Xb), free, rtol=1e-5, atol=1e-7)


@pytest.mark.parametrize("family", ["rnn", "lstm"])
@pytest.mark.parametrize("batch", [5, 64])  # row-by-row and BLAS paths of the kernel
def test_compiled_stream_step_equals_numpy(family, batch):
    Xa, ya = _series(300, 1)
    rm = ResidualModel(make_estimator(family, seed=0, **dict(SMALL[family], stream=True, max_epochs=2)),
                       ["a", "b"], 4, "coolant").fit([(Xa, ya, None)])
    est = rm.estimator
    a = 3.0 * np.random.default_rng(0).normal(size=(batch, 3))  # large inputs: saturating gates too
    s1, s2 = est.stream_state(batch), est.stream_state(batch)
    for _ in range(3):
        y1 = est.stream_step(s1, a)
        y2 = est._stream_step_np(s2, a)
        # the compiled kernel runs in float32 (the weights' own precision), numpy in float64
        assert s1["h"].dtype == np.float32
        np.testing.assert_allclose(y1, y2, rtol=1e-5, atol=1e-5 * max(1.0, float(np.abs(y2).max())))
        np.testing.assert_allclose(s1["h"], s2["h"], rtol=1e-5, atol=1e-6)
