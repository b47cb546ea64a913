"""Compiled (numba) one-step kernels for streaming RNN/LSTM inference inside the plant.

Same arithmetic as the numpy path of ``_TorchResidual.stream_step``, in float32 (the precision the
torch weights were trained in; tested equal to the float64 numpy path to 1e-5); one call per plant
step for all B plants, without numpy's per-operation overhead. Every array passed is float32. tanh and the sigmoid go
through one exp each (libm's tanh cost more than all the rest); from 8 plants on, the two products
of the gate pre-activations are BLAS calls over the batch. Batched over 64 plants this took the LSTM
plant from 0.29x to 0.41x the physics-only plant's speed (bench_residual, same run, loaded
machine); float32 (BLAS sgemm, expf) took it further (see phevcal/residual/README.md).
"""

from __future__ import annotations

import math

import numpy as np

try:
    import numba
    HAVE_NUMBA = True
except Exception:  # pragma: no cover
    HAVE_NUMBA = False


_F = np.float32  # the kernel runs in float32: the precision the torch weights were trained in
_ONE, _TWO, _LIM_T, _LIM_S = _F(1.0), _F(2.0), _F(20.0), _F(40.0)


def _tanh(x):
    """tanh through one exp (exact identity; cheaper than libm's tanh). Clamped: |x| > 20 is +-1
    to float precision, and no exp overflows (fastmath assumes no infinities)."""
    x = min(max(x, -_LIM_T), _LIM_T)
    return _TWO / (_ONE + math.exp(-_TWO * x)) - _ONE


def _sigmoid(x):
    x = min(max(x, -_LIM_S), _LIM_S)
    return _ONE / (_ONE + math.exp(-x))


def _pre(a, x_mean, x_std, w_in, b_in, w_ih, w_hh, b, h):
    """Gate pre-activations of all B streams: tanh(((a - mean)/std) W_in + b_in) W_ih + h W_hh + b.

    Batched (B >= 8): two BLAS products over the whole batch; else row by row."""
    B, C = a.shape
    G = w_ih.shape[1]
    N = w_in.shape[1]
    Z = np.empty((B, N), dtype=np.float32)
    for bi in range(B):
        for j in range(N):
            Z[bi, j] = b_in[j]
        for k in range(C):
            xk = (a[bi, k] - x_mean[k]) / x_std[k]
            for j in range(N):
                Z[bi, j] += xk * w_in[k, j]
        for j in range(N):
            Z[bi, j] = _tanh(Z[bi, j])
    if B >= 8:
        g = np.dot(Z, w_ih) + np.dot(h, w_hh)
        for bi in range(B):
            for j in range(G):
                g[bi, j] += b[j]
        return g
    g = np.empty((B, G), dtype=np.float32)
    for bi in range(B):
        for j in range(G):
            g[bi, j] = b[j]
        for k in range(w_ih.shape[0]):
            zk = Z[bi, k]
            for j in range(G):
                g[bi, j] += zk * w_ih[k, j]
        for k in range(w_hh.shape[0]):
            hk = h[bi, k]
            for j in range(G):
                g[bi, j] += hk * w_hh[k, j]
    return g


def _lstm_step(a, x_mean, x_std, w_in, b_in, w_ih, w_hh, b, w_out, b_out, h, c, y_out):
    B = a.shape[0]
    H = w_hh.shape[0]
    g = _pre(a, x_mean, x_std, w_in, b_in, w_ih, w_hh, b, h)
    for bi in range(B):
        s = b_out[0]
        for j in range(H):
            cn = _sigmoid(g[bi, H + j]) * c[bi, j] + _sigmoid(g[bi, j]) * _tanh(g[bi, 2 * H + j])
            c[bi, j] = cn
            hn = _sigmoid(g[bi, 3 * H + j]) * _tanh(cn)
            h[bi, j] = hn
            s += hn * w_out[j, 0]
        y_out[bi] = s


def _rnn_step(a, x_mean, x_std, w_in, b_in, w_ih, w_hh, b, w_out, b_out, h, c, y_out):
    B = a.shape[0]
    H = w_hh.shape[0]
    g = _pre(a, x_mean, x_std, w_in, b_in, w_ih, w_hh, b, h)
    for bi in range(B):
        s = b_out[0]
        for j in range(H):
            hn = _tanh(g[bi, j])
            h[bi, j] = hn
            s += hn * w_out[j, 0]
        y_out[bi] = s


if HAVE_NUMBA:
    _tanh = numba.njit(cache=True, fastmath=True, inline="always")(_tanh)
    _sigmoid = numba.njit(cache=True, fastmath=True, inline="always")(_sigmoid)
    _pre = numba.njit(cache=True, fastmath=True)(_pre)
    lstm_step = numba.njit(cache=True, fastmath=True)(_lstm_step)
    rnn_step = numba.njit(cache=True, fastmath=True)(_rnn_step)
else:  # pragma: no cover
    lstm_step, rnn_step = None, None
