"""A residual model for one target: estimator + feature list + history length + gating.

``ResidualModel`` turns per-test arrays into windows (one-step mode, measured residual history)
or runs free (its own past predictions replace the measured residual), and offers a batched
``stepper`` for the plant. Free-running evaluation uses the same stepper as the plant, so the
error reported is the error the plant will have.

Gating: a fuel correction is applied only while the engine runs (``gate`` = a boolean per step,
from the plant's own ``eng_on``), and the corrected fuel rate is clipped at zero; training uses
only gated-on steps. Coolant corrections are not gated.

Domain guard (``guard=True``): the correction is applied only while every input lies within the
range it took in the training tests (widened by ``GUARD_MARGIN`` of that range); outside, the model
is not trusted to extrapolate and the correction is 0 (the physics alone). The range is recorded at
``fit`` (``domain_``) whether or not the guard is on; ``phevcal.residual.fit`` switches it on where
that lowers the free-running validation error.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from phevcal.residual.estimators import load_estimator
from phevcal.residual.windows import HistoryBuffer, window_inputs


GUARD_MARGIN = 0.05


class ResidualModel:
    def __init__(self, estimator, features: list[str], n_history: int, target: str,
                 gated: bool = False, unit: str = "", use_history: bool = True, guard: bool = False):
        self.use_history = bool(use_history)
        self.guard = bool(guard)
        self.domain_ = None
        self.estimator = estimator
        self.features = list(features)
        self.n_history = int(n_history)
        self.target = target
        self.gated = bool(gated)
        self.unit = unit

    # -- training ------------------------------------------------------------------------
    def _windows(self, tests):
        """tests: list of (X (T,F), y (T,), gate (T,) bool or None) -> windows, y."""
        Ws, ys = [], []
        for X, y, gate in tests:
            W = window_inputs(X, self._hist(y, gate), self.n_history)
            if self.gated and gate is not None:
                W, yy = W[gate], y[gate]
            else:
                yy = y
            Ws.append(W)
            ys.append(yy)
        if not Ws:
            return np.zeros((0, self.n_history, len(self.features) + 1)), np.zeros(0)
        return np.concatenate(Ws), np.concatenate(ys)

    def _hist(self, y, gate):
        """The residual the model sees as history: measured (gated off -> 0), or none at all."""
        y = np.asarray(y, float)
        if not self.use_history:
            return np.zeros_like(y)
        return np.where(gate, y, 0.0) if (self.gated and gate is not None) else y

    @property
    def streaming(self) -> bool:
        return bool(getattr(self.estimator, "stream", False))

    def _seqs(self, tests):
        out = []
        for X, y, gate in tests or []:
            X = np.asarray(X, float)
            g = np.ones(len(y), bool) if (gate is None or not self.gated) else np.asarray(gate, bool)
            ysrc = self._hist(y, g)
            yprev = np.r_[0.0, ysrc[:-1]]
            out.append((np.concatenate([X, yprev[:, None]], axis=1), np.asarray(y, float), g))
        return out

    def _fit_domain(self, tests):
        rows = []
        for X, _, gate in tests:
            X = np.asarray(X, float).reshape(len(X), -1)
            rows.append(X[np.asarray(gate, bool)] if (self.gated and gate is not None) else X)
        A = np.concatenate(rows) if rows else np.zeros((0, len(self.features)))
        if len(A):
            lo, hi = A.min(axis=0), A.max(axis=0)
            pad = GUARD_MARGIN * (hi - lo)
            self.domain_ = {"lo": (lo - pad).tolist(), "hi": (hi + pad).tolist()}

    def inside(self, X) -> np.ndarray:
        """Per row of X (n, F): True where every input lies within the training domain."""
        X = np.asarray(X, float).reshape(-1, len(self.features))
        if self.domain_ is None:
            return np.ones(len(X), bool)
        lo, hi = np.asarray(self.domain_["lo"]), np.asarray(self.domain_["hi"])
        return np.all((X >= lo) & (X <= hi), axis=1)

    def fit(self, train_tests, val_tests=None):
        self._fit_domain(train_tests)
        if self.streaming:
            self.estimator.fit_sequences(self._seqs(train_tests), self._seqs(val_tests), feed_back=self.use_history)
            return self
        W, y = self._windows(train_tests)
        Wv, yv = self._windows(val_tests) if val_tests else (None, None)
        self.estimator.fit(W, y, Wv, yv)
        return self

    # -- prediction ----------------------------------------------------------------------
    def one_step(self, X, y, gate=None) -> np.ndarray:
        """Residual prediction with the measured residual history (the paper's mode)."""
        ysrc = self._hist(y, gate)
        if self.streaming:
            A = self._seqs([(X, y, gate)])[0][0]
            out = self.estimator.predict_sequence(A)
        else:
            W = window_inputs(X, ysrc, self.n_history)
            out = self.estimator.predict(W)
        if self.gated and gate is not None:
            out = np.where(gate, out, 0.0)
        if self.guard:
            out = np.where(self.inside(X), out, 0.0)
        return out

    def free_run(self, X, gate=None) -> np.ndarray:
        """Residual prediction where the model's own past predictions are the history."""
        X = np.asarray(X, float)
        st = self.stepper(batch=1)
        out = np.empty(X.shape[0])
        for t in range(X.shape[0]):
            out[t] = st.step(X[t:t + 1], None if gate is None else np.asarray(gate[t:t + 1]))[0]
        return out

    def free_run_many(self, Xs: list, gates: list | None = None) -> list[np.ndarray]:
        """Free-run several tests at once (batched stepper; shorter tests padded at the end)."""
        if not Xs:
            return []
        B, T = len(Xs), max(len(x) for x in Xs)
        F = len(self.features)
        Xp = np.zeros((T, B, F))
        Gp = np.ones((T, B), bool)
        for b, x in enumerate(Xs):
            x = np.asarray(x, float).reshape(-1, F)
            Xp[:len(x), b] = x
            Xp[len(x):, b] = x[-1] if len(x) else 0.0
            if gates is not None and gates[b] is not None:
                Gp[:len(x), b] = gates[b]
        st = self.stepper(batch=B)
        out = np.empty((T, B))
        for t in range(T):
            out[t] = st.step(Xp[t], Gp[t] if gates is not None else None)
        return [out[:len(x), b].copy() for b, x in enumerate(Xs)]

    def stepper(self, batch: int = 1) -> "ResidualStepper":
        return ResidualStepper(self, batch)

    # -- persistence ---------------------------------------------------------------------
    def spec(self) -> dict:
        return {"target": self.target, "family": self.estimator.family, "features": self.features,
                "n_history": self.n_history, "gated": self.gated, "unit": self.unit,
                "streaming": self.streaming, "use_history": self.use_history,
                "guard": self.guard, "domain": self.domain_}

    def save(self, directory) -> list[str]:
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        files = self.estimator.save(d)
        (d / "spec.json").write_text(json.dumps(self.spec(), indent=2))
        return files + ["spec.json"]

    @classmethod
    def load(cls, directory) -> "ResidualModel":
        d = Path(directory)
        spec = json.loads((d / "spec.json").read_text())
        est = load_estimator(d)
        rm = cls(est, spec["features"], spec["n_history"], spec["target"], spec.get("gated", False),
                 spec.get("unit", ""), spec.get("use_history", True), spec.get("guard", False))
        rm.domain_ = spec.get("domain")
        return rm


class ResidualStepper:
    """Free-running residual model for B plants: ``step(x (B,F), gate (B,)) -> residual (B,)``."""

    def __init__(self, model: ResidualModel, batch: int):
        self.model = model
        self.B = int(batch)
        self.stream = model.streaming
        self.buf = HistoryBuffer(len(model.features), model.n_history, batch)
        self.reset()

    def reset(self):
        self.buf.reset()
        F = len(self.model.features)
        if self.stream:
            self.state = self.model.estimator.stream_state(self.B)
            self.a = np.zeros((self.B, F + 1))  # [X(n), Y(n-1)]: the last column is the fed-back output
        d = self.model.domain_
        self._lo = np.asarray(d["lo"], float) if d else None
        self._hi = np.asarray(d["hi"], float) if d else None

    def step(self, x, gate=None) -> np.ndarray:
        m = self.model
        if self.stream:
            a = self.a
            a[:, :-1] = np.asarray(x, dtype=np.float64).reshape(self.B, -1)
            y = m.estimator.stream_step(self.state, a)
        else:
            y = m.estimator._predict_fast(self.buf.push(x))
        if m.gated and gate is not None:
            y = np.where(np.asarray(gate, bool).reshape(-1), y, 0.0)
        if m.guard and self._lo is not None:
            xx = self.a[:, :-1] if self.stream else np.asarray(x, float).reshape(self.B, -1)
            y = np.where(np.all((xx >= self._lo) & (xx <= self._hi), axis=1), y, 0.0)
        if self.stream:
            self.a[:, -1] = y if m.use_history else 0.0
        else:
            self.buf.record(y if m.use_history else np.zeros_like(y))
        return y
