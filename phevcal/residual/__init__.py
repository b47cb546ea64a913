"""Residual (data-driven error-correction) models of Section 3.1: SVM, MLP, RNN, LSTM.

See :mod:`phevcal.residual.estimators` (the zoo), :mod:`.windows` (Eq. 15, 17 inputs),
:mod:`.model` (one target: one-step / free-running / batched stepping), :mod:`.metrics`
(MAE, MSE, MRE), :mod:`.targets` (residual targets from logs + physics replay) and
:mod:`.fit` (the Table 2 comparison).
"""
