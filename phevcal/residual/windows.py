"""Input windows of Eq. (15) and (17): selected features plus the residual history of length M.

For the prediction at step ``n`` the window holds ``M`` steps ``k = n-M+1 .. n``; step ``k``
carries the features ``X(k)`` and the residual of the step before, ``Y(k-1)``. So the model
sees the features up to now and the residual up to the previous step (the paper's
``[X, Y]^T(n-M) ... X^T(n)``), never the residual it is asked to predict. Before the start
of a test the history is padded with the first feature row and a zero residual; the plant
pads the same way at reset, so training and closed-loop stepping see the same inputs.
"""

from __future__ import annotations

import numpy as np


def feature_columns(row: dict, names, t_dyn, t_cor) -> list:
    """A residual model's inputs at one step, in order: ``coolant_dynamic_c`` is the physics coolant
    T^cd, ``coolant_temp_c`` the corrected one, any other name a plant output channel (scalars or
    arrays of a batch). The one rule for HybridPlant and ``residual.coupled.hybrid_replay``."""
    return [t_dyn if n == "coolant_dynamic_c" else (t_cor if n == "coolant_temp_c" else row[n]) for n in names]


def window_inputs(X: np.ndarray, y_prev_source: np.ndarray, n_history: int) -> np.ndarray:
    """Windows of shape (T, M, F+1) from features ``X`` (T, F) and residuals ``y`` (T,).

    ``y_prev_source[k]`` is the residual at step k; the window at step n uses
    ``y_prev_source[n-M .. n-1]`` (zero before the start).
    """
    X = np.asarray(X, dtype=np.float64)
    y = np.asarray(y_prev_source, dtype=np.float64)
    T, F = X.shape
    M = int(n_history)
    if M < 1:
        raise ValueError("n_history must be >= 1")
    yprev = np.zeros(T)
    yprev[1:] = y[:-1]
    A = np.concatenate([X, yprev[:, None]], axis=1)  # (T, F+1)
    pad = np.repeat(np.concatenate([X[:1], np.zeros((1, 1))], axis=1), M - 1, axis=0)
    Ap = np.concatenate([pad, A], axis=0)  # (T+M-1, F+1)
    w = np.lib.stride_tricks.sliding_window_view(Ap, (M, F + 1))[:, 0]  # (T, M, F+1)
    return np.ascontiguousarray(w)


class HistoryBuffer:
    """The window of the free-running model, kept step by step for B plants at once.

    ``push(x)`` adds the features of this step and the model's previous prediction, and
    returns the (B, M, F+1) window to predict from; ``record(y_hat)`` stores the prediction
    that the next step sees as its residual history.
    """

    def __init__(self, n_features: int, n_history: int, batch: int = 1):
        self.F, self.M, self.B = int(n_features), int(n_history), int(batch)
        self.reset()

    def reset(self):
        self.buf = None
        self.last = np.zeros(self.B)

    def push(self, x) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64).reshape(self.B, self.F)
        row = np.concatenate([x, self.last[:, None]], axis=1)
        if self.buf is None:
            first = np.concatenate([x, np.zeros((self.B, 1))], axis=1)
            self.buf = np.repeat(first[:, None, :], self.M, axis=1)
            self.buf[:, -1, :] = row
        else:
            self.buf[:, :-1, :] = self.buf[:, 1:, :]
            self.buf[:, -1, :] = row
        return self.buf

    def record(self, y_hat):
        self.last = np.asarray(y_hat, dtype=np.float64).reshape(self.B).copy()
