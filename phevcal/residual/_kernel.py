"""Compiled (numba) one-step kernels for streaming RNN/LSTM inference inside the plant.

Same arithmetic as the numpy path of ``_TorchResidual.stream_step`` (tested equal); one call per
plant step for all B plants, without numpy's per-operation overhead.
"""

from __future__ import annotations

import math

import numpy as np

try:
    import numba
    HAVE_NUMBA = True
except Exception:  # pragma: no cover
    HAVE_NUMBA = False


def _dense_tanh(x_row, w, bias, out):
    """out = tanh(x_row @ w + bias), loops ordered so the inner one runs along w's rows (SIMD)."""
    n = w.shape[1]
    for j in range(n):
        out[j] = bias[j]
    for k in range(w.shape[0]):
        xk = x_row[k]
        for j in range(n):
            out[j] += xk * w[k, j]
    for j in range(n):
        out[j] = math.tanh(out[j])


def _gates(z, hrow, w_ih, w_hh, b, g):
    n = g.shape[0]
    for j in range(n):
        g[j] = b[j]
    for k in range(w_ih.shape[0]):
        zk = z[k]
        for j in range(n):
            g[j] += zk * w_ih[k, j]
    for k in range(w_hh.shape[0]):
        hk = hrow[k]
        for j in range(n):
            g[j] += hk * w_hh[k, j]


def _lstm_step(a, x_mean, x_std, w_in, b_in, w_ih, w_hh, b, w_out, b_out, h, c, y_out):
    B, C = a.shape
    H = w_hh.shape[0]
    xs = np.empty(C, dtype=a.dtype)
    z = np.empty(w_in.shape[1], dtype=a.dtype)
    g = np.empty(4 * H, dtype=a.dtype)
    for bi in range(B):
        for k in range(C):
            xs[k] = (a[bi, k] - x_mean[k]) / x_std[k]
        _dense_tanh(xs, w_in, b_in, z)
        _gates(z, h[bi], w_ih, w_hh, b, g)
        s = b_out[0]
        for j in range(H):
            ig = 1.0 / (1.0 + math.exp(-g[j]))
            fg = 1.0 / (1.0 + math.exp(-g[H + j]))
            gg = math.tanh(g[2 * H + j])
            og = 1.0 / (1.0 + math.exp(-g[3 * H + j]))
            cn = fg * c[bi, j] + ig * gg
            c[bi, j] = cn
            hn = og * math.tanh(cn)
            h[bi, j] = hn
            s += hn * w_out[j, 0]
        y_out[bi] = s


def _rnn_step(a, x_mean, x_std, w_in, b_in, w_ih, w_hh, b, w_out, b_out, h, c, y_out):
    B, C = a.shape
    H = w_hh.shape[0]
    xs = np.empty(C, dtype=a.dtype)
    z = np.empty(w_in.shape[1], dtype=a.dtype)
    g = np.empty(H, dtype=a.dtype)
    for bi in range(B):
        for k in range(C):
            xs[k] = (a[bi, k] - x_mean[k]) / x_std[k]
        _dense_tanh(xs, w_in, b_in, z)
        _gates(z, h[bi], w_ih, w_hh, b, g)
        s = b_out[0]
        for j in range(H):
            hn = math.tanh(g[j])
            h[bi, j] = hn
            s += hn * w_out[j, 0]
        y_out[bi] = s


if HAVE_NUMBA:
    _dense_tanh = numba.njit(cache=True, fastmath=True)(_dense_tanh)
    _gates = numba.njit(cache=True, fastmath=True)(_gates)
    lstm_step = numba.njit(cache=True, fastmath=True)(_lstm_step)
    rnn_step = numba.njit(cache=True, fastmath=True)(_rnn_step)
else:  # pragma: no cover
    lstm_step, rnn_step = None, None
