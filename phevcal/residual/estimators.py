"""The residual model zoo behind one scikit-learn-style estimator API.

Every estimator takes windows ``X`` of shape (n_samples, M, n_channels) -- see
:mod:`phevcal.residual.windows` -- and a target ``y`` of shape (n_samples,):

- hyperparameters only in ``__init__`` (stored unchanged, so ``sklearn.base.clone`` works);
- learned state ends with ``_``; ``fit`` returns ``self``; ``predict`` raises
  ``sklearn.exceptions.NotFittedError`` before ``fit``;
- standardisation of inputs and target is fitted inside ``fit``, i.e. on training data only;
- ``fit(X, y, X_val=None, y_val=None)``: the validation windows (whole validation tests) drive
  early stopping of the networks (MLP, RNN, LSTM); SVR has no iterations to stop;
- randomness comes from ``seed`` only (subsampling, initialisation, batch order); the same seed
  gives the same model.

Families: ``svm`` (sklearn SVR, RBF kernel, on the flattened window, subsampled to
``max_samples`` windows because its cost grows faster than the data; the count used is
``n_train_samples_``), ``mlp`` (sklearn MLPRegressor on the flattened window), ``rnn`` and
``lstm`` (torch: one input layer and one recurrent layer, as the paper states, then a linear
read-out of the last hidden state).

Saving executes no code on load: scikit-learn models go through skops with an allow-list of
types, torch weights through ``torch.load(weights_only=True)``; scalers and metadata are JSON.
"""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
from sklearn.base import BaseEstimator, RegressorMixin
from sklearn.exceptions import NotFittedError

from phevcal.errors import PhevcalError

FAMILIES = ("svm", "mlp", "rnn", "lstm")


def _check_windows(X, y=None):
    X = np.asarray(X, dtype=np.float64)
    if X.ndim != 3:
        raise ValueError(f"expected windows of shape (n_samples, M, n_channels), got {X.shape}")
    if not np.all(np.isfinite(X)):
        raise ValueError("input windows contain NaN or inf")
    if y is not None:
        y = np.asarray(y, dtype=np.float64).reshape(-1)
        if y.shape[0] != X.shape[0]:
            raise ValueError(f"X has {X.shape[0]} samples but y has {y.shape[0]}")
        if not np.all(np.isfinite(y)):
            raise ValueError("target contains NaN or inf")
    return X, y


class _ResidualEstimator(RegressorMixin, BaseEstimator):
    family = ""

    # -- scaling (train data only) -------------------------------------------------------
    def _fit_scaler(self, X, y):
        flat = X.reshape(-1, X.shape[-1])
        self.x_mean_ = flat.mean(axis=0)
        sd = flat.std(axis=0)
        self.x_std_ = np.where(sd > 1e-12, sd, 1.0)
        self.y_mean_ = float(y.mean())
        ysd = float(y.std())
        self.y_std_ = ysd if ysd > 1e-12 else 1.0
        self.n_channels_ = X.shape[-1]
        self.n_history_ = X.shape[1]

    def _xs(self, X):
        return (X - self.x_mean_) / self.x_std_

    def _check_fitted(self):
        if not hasattr(self, "x_mean_"):
            raise NotFittedError(f"{type(self).__name__} is not fitted yet; call fit(X, y) first")

    def _check_predict_input(self, X):
        self._check_fitted()
        X, _ = _check_windows(X)
        if X.shape[1:] != (self.n_history_, self.n_channels_):
            raise ValueError(f"windows of shape {X.shape[1:]} do not match the fitted "
                             f"({self.n_history_}, {self.n_channels_})")
        return X

    def predict(self, X):
        X = self._check_predict_input(X)
        return self._predict_fast(X)

    def _predict_fast(self, X):  # no checks; X already (N, M, C) float64
        raise NotImplementedError

    # -- persistence ---------------------------------------------------------------------
    def _scaler_dict(self):
        return {"x_mean": self.x_mean_.tolist(), "x_std": self.x_std_.tolist(),
                "y_mean": self.y_mean_, "y_std": self.y_std_,
                "n_channels": int(self.n_channels_), "n_history": int(self.n_history_)}

    def _load_scaler(self, d):
        self.x_mean_ = np.asarray(d["x_mean"], float)
        self.x_std_ = np.asarray(d["x_std"], float)
        self.y_mean_ = float(d["y_mean"])
        self.y_std_ = float(d["y_std"])
        self.n_channels_ = int(d["n_channels"])
        self.n_history_ = int(d["n_history"])

    def save(self, directory) -> list[str]:
        """Write the fitted model into ``directory``; return the file names written."""
        self._check_fitted()
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        meta = {"family": self.family, "params": self.get_params(), "scaler": self._scaler_dict(),
                "learned": self._learned_meta()}
        (d / "model.json").write_text(json.dumps(meta, indent=2, default=_jsonable))
        return ["model.json"] + self._save_weights(d)

    def _learned_meta(self):
        return {}


def _jsonable(o):
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, tuple):
        return list(o)
    return str(o)


# ----------------------------------------------------------------------------------------
# scikit-learn families
# ----------------------------------------------------------------------------------------
# skops: only these types may appear in a stored model (anything else is refused on load).
_SKOPS_TRUSTED = {
    "sklearn.svm._classes.SVR", "sklearn.neural_network._multilayer_perceptron.MLPRegressor",
    "numpy.ndarray", "numpy.dtype", "numpy.float64", "numpy.int64", "numpy.int32",
    "numpy.random.mtrand.RandomState", "builtins.tuple", "builtins.list", "builtins.dict",
    "sklearn.neural_network._stochastic_optimizers.AdamOptimizer",
    "sklearn.neural_network._stochastic_optimizers.SGDOptimizer",
    "numpy.core.multiarray._reconstruct", "numpy._core.multiarray._reconstruct",
    "sklearn.utils._bunch.Bunch", "builtins.slice",
}


def _skops_dump(model, path):
    import skops.io as sio
    sio.dump(model, path)


def _skops_load(path):
    import skops.io as sio
    untrusted = sio.get_untrusted_types(file=path)
    bad = [t for t in untrusted if t not in _SKOPS_TRUSTED]
    if bad:
        raise PhevcalError(f"stored scikit-learn model contains types outside the allow-list: {bad}",
                           file=path, fix="re-create the plant with 'phevcal fit-residual'")
    return sio.load(path, trusted=untrusted)


class SVRResidual(_ResidualEstimator):
    """Support vector regression (RBF) on the flattened, standardised window."""

    family = "svm"

    def __init__(self, C=3.0, epsilon=0.05, gamma="scale", max_samples=4000, seed=0):
        self.C = C
        self.epsilon = epsilon
        self.gamma = gamma
        self.max_samples = max_samples
        self.seed = seed

    def fit(self, X, y, X_val=None, y_val=None):
        from sklearn.svm import SVR
        X, y = _check_windows(X, y)
        self._fit_scaler(X, y)
        n = X.shape[0]
        rng = np.random.default_rng(self.seed)
        idx = np.sort(rng.choice(n, self.max_samples, replace=False)) if n > self.max_samples else np.arange(n)
        self.n_train_samples_ = int(idx.size)
        self.n_available_samples_ = int(n)
        Xs = self._xs(X[idx]).reshape(idx.size, -1)
        ys = (y[idx] - self.y_mean_) / self.y_std_
        self.model_ = SVR(C=self.C, epsilon=self.epsilon, gamma=self.gamma, kernel="rbf").fit(Xs, ys)
        return self

    def _predict_fast(self, X):
        Xs = self._xs(X).reshape(X.shape[0], -1)
        return self.model_.predict(Xs) * self.y_std_ + self.y_mean_

    def _learned_meta(self):
        return {"n_train_samples": self.n_train_samples_,
                "n_available_samples": self.n_available_samples_}

    def _save_weights(self, d):
        _skops_dump(self.model_, d / "model.skops")
        return ["model.skops"]

    def _load_weights(self, d, meta):
        self.model_ = _skops_load(d / "model.skops")
        self.n_train_samples_ = meta["learned"].get("n_train_samples")
        self.n_available_samples_ = meta["learned"].get("n_available_samples")


class MLPResidual(_ResidualEstimator):
    """Multi-layer perceptron (sklearn) on the flattened window; early stopping on validation tests."""

    family = "mlp"

    def __init__(self, hidden_layer_sizes=(64, 32), alpha=1e-4, learning_rate_init=1e-3,
                 batch_size=256, max_epochs=60, patience=8, seed=0):
        self.hidden_layer_sizes = hidden_layer_sizes
        self.alpha = alpha
        self.learning_rate_init = learning_rate_init
        self.batch_size = batch_size
        self.max_epochs = max_epochs
        self.patience = patience
        self.seed = seed

    def fit(self, X, y, X_val=None, y_val=None):
        from sklearn.neural_network import MLPRegressor
        X, y = _check_windows(X, y)
        self._fit_scaler(X, y)
        Xs = self._xs(X).reshape(X.shape[0], -1)
        ys = (y - self.y_mean_) / self.y_std_
        has_val = X_val is not None and len(X_val) > 0
        if has_val:
            Xv, yv = _check_windows(X_val, y_val)
            Xvs = self._xs(Xv).reshape(Xv.shape[0], -1)
        m = MLPRegressor(hidden_layer_sizes=tuple(self.hidden_layer_sizes), alpha=self.alpha,
                         learning_rate_init=self.learning_rate_init,
                         batch_size=min(self.batch_size, Xs.shape[0]), random_state=self.seed,
                         shuffle=True)
        best, best_loss, bad = None, np.inf, 0
        self.val_curve_ = []
        for epoch in range(int(self.max_epochs)):
            m.partial_fit(Xs, ys)
            if has_val:
                loss = float(np.mean((m.predict(Xvs) * self.y_std_ + self.y_mean_ - yv) ** 2))
                self.val_curve_.append(loss)
                if loss < best_loss - 1e-12:
                    best, best_loss, bad = copy.deepcopy(m), loss, 0
                else:
                    bad += 1
                    if bad >= self.patience:
                        break
        self.model_ = best if best is not None else m
        self.n_epochs_ = epoch + 1
        return self

    def _predict_fast(self, X):
        # forward pass from the learned weights (same result as MLPRegressor.predict, no checks)
        h = self._xs(X).reshape(X.shape[0], -1)
        W, b = self.model_.coefs_, self.model_.intercepts_
        for i in range(len(W) - 1):
            h = np.maximum(h @ W[i] + b[i], 0.0)
        out = (h @ W[-1] + b[-1]).reshape(-1)
        return out * self.y_std_ + self.y_mean_

    def _learned_meta(self):
        return {"n_epochs": self.n_epochs_}

    def _save_weights(self, d):
        _skops_dump(self.model_, d / "model.skops")
        return ["model.skops"]

    def _load_weights(self, d, meta):
        self.model_ = _skops_load(d / "model.skops")
        self.n_epochs_ = meta["learned"].get("n_epochs")


# ----------------------------------------------------------------------------------------
# torch families
# ----------------------------------------------------------------------------------------
def _torch_net(cell: str, n_in: int, hidden: int):
    import torch
    from torch import nn

    class Net(nn.Module):
        """One input layer, one recurrent layer, a linear read-out of the last hidden state."""

        def __init__(self):
            super().__init__()
            self.inp = nn.Linear(n_in, hidden)
            rec = nn.LSTM if cell == "lstm" else nn.RNN
            self.rec = rec(hidden, hidden, num_layers=1, batch_first=True)
            self.out = nn.Linear(hidden, 1)

        def forward(self, x):
            z = torch.tanh(self.inp(x))
            h, _ = self.rec(z)
            return self.out(h[:, -1, :]).squeeze(-1)

        def seq(self, x, state=None):
            """Every step's output over a sequence, starting from (and returning) the state."""
            z = torch.tanh(self.inp(x))
            h, state = self.rec(z, state)
            return self.out(h).squeeze(-1), state

    return Net()


class _BestWeights:
    """Early stopping on a validation loss: keep the best weights, stop after ``patience`` misses."""

    def __init__(self, patience: int):
        self.patience, self.best_loss, self.state, self.bad = patience, np.inf, None, 0

    def update(self, net, loss: float) -> bool:
        """Record ``loss`` for ``net``'s current weights; True when training should stop."""
        if loss < self.best_loss - 1e-12:
            self.state = {k: v.detach().clone() for k, v in net.state_dict().items()}
            self.best_loss, self.bad = loss, 0
            return False
        self.bad += 1
        return self.bad >= self.patience

    def restore(self, net) -> None:
        if self.state is not None:
            net.load_state_dict(self.state)


class _TorchResidual(_ResidualEstimator):
    cell = "lstm"

    def __init__(self, hidden_size=32, learning_rate=3e-3, batch_size=256, max_epochs=40,
                 patience=6, weight_decay=0.0, stream=False, tbptt_steps=64, seed=0):
        self.stream = stream
        self.tbptt_steps = tbptt_steps
        self.hidden_size = hidden_size
        self.learning_rate = learning_rate
        self.batch_size = batch_size
        self.max_epochs = max_epochs
        self.patience = patience
        self.weight_decay = weight_decay
        self.seed = seed

    def fit(self, X, y, X_val=None, y_val=None):
        import torch
        X, y = _check_windows(X, y)
        self._fit_scaler(X, y)
        torch.manual_seed(int(self.seed))
        gen = torch.Generator().manual_seed(int(self.seed))
        net = _torch_net(self.cell, X.shape[-1], int(self.hidden_size))
        opt = torch.optim.Adam(net.parameters(), lr=self.learning_rate, weight_decay=self.weight_decay)
        Xt = torch.as_tensor(self._xs(X), dtype=torch.float32)
        yt = torch.as_tensor((y - self.y_mean_) / self.y_std_, dtype=torch.float32)
        has_val = X_val is not None and len(X_val) > 0
        if has_val:
            Xv, yv = _check_windows(X_val, y_val)
            Xvt = torch.as_tensor(self._xs(Xv), dtype=torch.float32)
            yvt = torch.as_tensor((yv - self.y_mean_) / self.y_std_, dtype=torch.float32)
        early = _BestWeights(self.patience)
        self.val_curve_ = []
        n = Xt.shape[0]
        bs = int(min(self.batch_size, n))
        for epoch in range(int(self.max_epochs)):
            net.train()
            perm = torch.randperm(n, generator=gen)
            for i in range(0, n, bs):
                j = perm[i:i + bs]
                opt.zero_grad()
                loss = torch.mean((net(Xt[j]) - yt[j]) ** 2)
                loss.backward()
                opt.step()
            if has_val:
                net.eval()
                with torch.no_grad():
                    vl = float(torch.mean((net(Xvt) - yvt) ** 2)) * self.y_std_ ** 2
                self.val_curve_.append(vl)
                if early.update(net, vl):
                    break
        early.restore(net)
        net.eval()
        self.net_ = net
        self.n_epochs_ = epoch + 1
        return self

    def _predict_fast(self, X):
        # small batches (the plant's step): the same network in numpy, without torch's per-call
        # overhead; large batches: torch. Both are the same arithmetic (tested to agree).
        if X.shape[0] <= 256:
            return self._forward_np(self._xs(X)) * self.y_std_ + self.y_mean_
        import torch
        with torch.inference_mode():
            out = self.net_(torch.as_tensor(self._xs(X), dtype=torch.float32)).numpy()
        return out.astype(np.float64) * self.y_std_ + self.y_mean_

    def _np_weights(self):
        w = getattr(self, "_np_cache", None)
        if w is None or w[0] is not self.net_:
            sd = {k: v.detach().numpy().astype(np.float64) for k, v in self.net_.state_dict().items()}
            b = sd["rec.bias_ih_l0"] + sd["rec.bias_hh_l0"]
            w = (self.net_,) + tuple(np.ascontiguousarray(x) for x in (
                sd["inp.weight"].T, sd["inp.bias"], sd["rec.weight_ih_l0"].T, sd["rec.weight_hh_l0"].T, b,
                sd["out.weight"].T, sd["out.bias"]))
            self._np_cache = w
        return w[1:]

    def _forward_np(self, Xs):
        w_in, b_in, w_ih, w_hh, b, w_out, b_out = self._np_weights()
        B, M, _ = Xs.shape
        H = w_hh.shape[0]
        pre = np.tanh(Xs @ w_in + b_in) @ w_ih + b  # (B, M, G*H)
        h = np.zeros((B, H))
        if self.cell == "lstm":
            c = np.zeros((B, H))
            for t in range(M):
                g = pre[:, t] + h @ w_hh
                ifo = 1.0 / (1.0 + np.exp(-g[:, np.r_[0:2 * H, 3 * H:4 * H]]))
                c = ifo[:, H:2 * H] * c + ifo[:, :H] * np.tanh(g[:, 2 * H:3 * H])
                h = ifo[:, 2 * H:] * np.tanh(c)
        else:
            for t in range(M):
                h = np.tanh(pre[:, t] + h @ w_hh)
        return (h @ w_out + b_out).reshape(-1)

    def _learned_meta(self):
        return {"n_epochs": self.n_epochs_}

    def _save_weights(self, d):
        import torch
        torch.save(self.net_.state_dict(), d / "weights.pt")
        return ["weights.pt"]

    def _load_weights(self, d, meta):
        import torch
        state = torch.load(d / "weights.pt", weights_only=True, map_location="cpu")
        net = _torch_net(self.cell, self.n_channels_, int(self.hidden_size))
        net.load_state_dict(state)
        net.eval()
        self.net_ = net
        self.n_epochs_ = meta["learned"].get("n_epochs")


    # -- streaming (stateful) use: ``stream=True`` ------------------------------------------
    # The window of Eq. (15)/(17) is recomputed from a zero state at every step, which costs M
    # recurrent steps per plant step. In streaming use the same network carries its state from
    # the start of the test: each plant step is one recurrent step on [X(n), Y(n-1)]. It is
    # trained on whole tests by truncated back-propagation through time (``tbptt_steps``, the
    # history length the gradient sees), teacher-forced with the measured residual history, and
    # early-stopped on the free-running validation error.
    def fit_sequences(self, seqs, val_seqs=None, feed_back=True):
        """seqs: list of (A (T, C) inputs [X(k), Y(k-1)], y (T,), mask (T,) bool)."""
        import torch
        if not seqs:
            raise ValueError("no training sequences")
        A_all = np.concatenate([a for a, _, _ in seqs])
        y_all = np.concatenate([y[m] for _, y, m in seqs])
        self._fit_scaler(A_all[:, None, :], y_all)
        self.n_history_ = 1
        torch.manual_seed(int(self.seed))
        net = _torch_net(self.cell, A_all.shape[1], int(self.hidden_size))
        opt = torch.optim.Adam(net.parameters(), lr=self.learning_rate, weight_decay=self.weight_decay)
        B, T, C = len(seqs), max(len(a) for a, _, _ in seqs), A_all.shape[1]
        Ap = np.zeros((B, T, C))
        yp = np.zeros((B, T))
        mp = np.zeros((B, T))
        for b, (a, y, m) in enumerate(seqs):
            Ap[b, :len(a)] = self._xs(a)
            yp[b, :len(a)] = (y - self.y_mean_) / self.y_std_
            mp[b, :len(a)] = m
        At, yt, mt = (torch.as_tensor(v, dtype=torch.float32) for v in (Ap, yp, mp))
        L = int(self.tbptt_steps)
        early = _BestWeights(self.patience)
        self.val_curve_ = []
        self.net_ = net
        for epoch in range(int(self.max_epochs)):
            net.train()
            state = None
            for s0 in range(0, T, L):
                opt.zero_grad()
                out, state = net.seq(At[:, s0:s0 + L], state)
                m = mt[:, s0:s0 + L]
                loss = torch.sum((out - yt[:, s0:s0 + L]) ** 2 * m) / torch.clamp(torch.sum(m), min=1.0)
                loss.backward()
                opt.step()
                state = tuple(x.detach() for x in state) if isinstance(state, tuple) else state.detach()
            net.eval()
            self._np_cache = None
            if val_seqs:
                vl = self._free_run_mse(val_seqs, feed_back)
                self.val_curve_.append(vl)
                if early.update(net, vl):
                    break
        early.restore(net)
        net.eval()
        self._np_cache = None
        self.n_epochs_ = epoch + 1
        return self

    def _free_run_mse(self, seqs, feed_back=True):
        B, T = len(seqs), max(len(a) for a, _, _ in seqs)
        F = seqs[0][0].shape[1] - 1
        X = np.zeros((T, B, F))
        G = np.zeros((T, B), bool)
        Y = np.zeros((T, B))
        for b, (a, y, m) in enumerate(seqs):
            X[:len(a), b] = a[:, :F]
            G[:len(a), b] = m
            Y[:len(a), b] = y
        st = self.stream_state(B)
        last = np.zeros(B)
        err = 0.0
        n = 0
        for t in range(T):
            yh = self.stream_step(st, np.concatenate([X[t], last[:, None]], axis=1))
            yh = np.where(G[t], yh, 0.0)
            err += float(np.sum(((yh - Y[t]) ** 2)[G[t]]))
            n += int(G[t].sum())
            last = yh if feed_back else 0.0 * yh
        return err / max(n, 1)

    def predict_sequence(self, A):
        """One-step outputs over a whole sequence A (T, C) from a zero state (measured history)."""
        import torch
        self._check_fitted()
        with torch.inference_mode():
            out, _ = self.net_.seq(torch.as_tensor(self._xs(np.asarray(A, float))[None], dtype=torch.float32))
        return out.numpy()[0].astype(np.float64) * self.y_std_ + self.y_mean_

    def _compiled(self) -> bool:
        from phevcal.residual import _kernel
        return _kernel.HAVE_NUMBA and not getattr(self, "_force_numpy", False)

    def _np_weights32(self):
        base = self._np_weights()  # rebuilt whenever the weights change (fit resets _np_cache)
        w = getattr(self, "_np_cache32", None)
        if w is None or w[0] is not self._np_cache:
            w = (self._np_cache,) + tuple(np.ascontiguousarray(x, dtype=np.float32) for x in
                                          (self.x_mean_, self.x_std_) + tuple(base))
            self._np_cache32 = w
        return w[1:]

    def stream_state(self, batch: int) -> dict:
        H = int(self.hidden_size)
        dt = np.float32 if self._compiled() else np.float64  # the compiled kernel runs in float32
        return {"h": np.zeros((batch, H), dt), "c": np.zeros((batch, H), dt)}

    def stream_step(self, state: dict, a) -> np.ndarray:
        """One recurrent step for B streams: a (B, C) raw inputs -> outputs (B,); updates state.

        Uses the compiled kernel (phevcal.residual._kernel, fastmath, float32 -- the state then is
        float32) when numba is there, else numpy (float64); they agree to ~1e-5 (tested).
        """
        from phevcal.residual import _kernel
        if self._compiled() and state["h"].dtype == np.float32:
            xm, xs, w_in, b_in, w_ih, w_hh, b, w_out, b_out = self._np_weights32()
            a32 = np.ascontiguousarray(a, dtype=np.float32)
            y = np.empty(a32.shape[0], np.float32)
            fn = _kernel.lstm_step if self.cell == "lstm" else _kernel.rnn_step
            fn(a32, xm, xs, w_in, b_in, w_ih, w_hh, b, w_out, b_out, state["h"], state["c"], y)
            return y.astype(np.float64) * self.y_std_ + self.y_mean_
        return self._stream_step_np(state, a)

    def _stream_step_np(self, state: dict, a) -> np.ndarray:
        w_in, b_in, w_ih, w_hh, b, w_out, b_out = self._np_weights()
        H = w_hh.shape[0]
        g = np.tanh(((a - self.x_mean_) / self.x_std_) @ w_in + b_in) @ w_ih + b + state["h"] @ w_hh
        if self.cell == "lstm":
            i = 1.0 / (1.0 + np.exp(-g[:, :2 * H]))
            o = 1.0 / (1.0 + np.exp(-g[:, 3 * H:]))
            c = i[:, H:] * state["c"] + i[:, :H] * np.tanh(g[:, 2 * H:3 * H])
            h = o * np.tanh(c)
            state["c"] = c
        else:
            h = np.tanh(g)
        state["h"] = h
        return (h @ w_out + b_out).reshape(-1) * self.y_std_ + self.y_mean_


class RNNResidual(_TorchResidual):
    """Elman RNN (torch): input layer + one recurrent layer."""

    family = "rnn"
    cell = "rnn"


class LSTMResidual(_TorchResidual):
    """LSTM (torch): input layer + one LSTM layer (Eq. 12)."""

    family = "lstm"
    cell = "lstm"


ESTIMATORS = {"svm": SVRResidual, "mlp": MLPResidual, "rnn": RNNResidual, "lstm": LSTMResidual}


def make_estimator(family: str, **params):
    if family not in ESTIMATORS:
        raise PhevcalError(f"unknown model family '{family}'",
                           fix=f"use one of {', '.join(FAMILIES)} (or 'all')")
    return ESTIMATORS[family](**params)


def load_estimator(directory):
    """Load a model written by ``save``; executes no code from the directory."""
    d = Path(directory)
    meta = json.loads((d / "model.json").read_text())
    fam = meta.get("family")
    if fam not in ESTIMATORS:
        raise PhevcalError(f"unknown model family '{fam}' in stored model", file=d / "model.json",
                           fix="re-create the plant with 'phevcal fit-residual'")
    params = meta["params"]
    if "hidden_layer_sizes" in params:
        params["hidden_layer_sizes"] = tuple(params["hidden_layer_sizes"])
    est = ESTIMATORS[fam](**params)
    est._load_scaler(meta["scaler"])
    est._load_weights(d, meta)
    return est
