"""Declared effects as data: what ``phevcal diagnose`` adds to the physics.

A :class:`DeclaredEffect` is a named sum of :class:`Term` s, each ``coef × basis(signals)``,
added to one effect key of the plant (docs/CONTRACTS.md, "effects"):

=====================  =====================================================
target key             meaning
=====================  =====================================================
``fuel_rate_gps``      added to the engine fuel rate (g/s), only while running
``coolant_heat_kw``    added to the net heat flow into the coolant (kW)
``elec_load_kw``       extra electrical load drawn from the battery (kW)
``eng_torque_loss_nm`` extra engine friction (N·m)
=====================  =====================================================

It is plain JSON (``to_dict`` / ``from_dict``), so a plant artifact carries it without code,
and it is a callable ``effect(s: dict) -> {target: value}`` that plugs into
``PhysicsPlant(effects=[...])``: ``s`` is the effect-state dict of the contract (scalars or
arrays of shape (B,)).

Basis forms (``params`` in brackets; ``x`` is the value of ``signal``):

============== ===================== ==================================================
form           params                basis
============== ===================== ==================================================
constant       –                     1
linear         –                     x
hinge_above    knot                  max(x − knot, 0)
hinge_below    knot                  max(knot − x, 0)
step_above     threshold             1 if x > threshold else 0
exp_decay      tau_s                 exp(−x / tau_s)   (x an event clock, s)
rate           –                     (x_k − x_{k−1}) / dt   (0 on the first step)
lag            tau_s                 first-order lag of x: y += min(dt/tau,1)·(x − y), y_0 = x_0
integral       –                     running Σ x·dt since reset (the current step included)
product        factors=[spec, spec]  product of the factor bases (each a {signal, form,
                                     params} dict; ``signal`` of the term is descriptive)
============== ===================== ==================================================

The fuel signal a term sees: ``fuel_rate_gps`` of the effect-state dict is the quasi-static map
fuel m^q at the step's engine operating point, *before* effects -- in the plant
(``PhysicsPlant.step``), in the residual room's replay and in the diagnosis' evaluator alike
(tests/unit/test_diagnose_effect_state.py). A percentage change of fuel (``coef × fuel_rate_gps ×
step(...)``) is therefore a percentage of m^q, not of the averaged m^a of Eq. (11) that the plant
reports. m^q is the right reference for a declared effect: it is a function of this step's speed
and torque only (no mean-value-model state, so the effect does not depend on the history the
MVM carries), it is what the quasi-static kernel of ECMS and DP computes, and it is what an
effect planted through synth's plug-ins sees, so a traced coefficient means the same thing in
every model that evaluates it.

``rate``, ``lag`` and ``integral`` keep state between steps; ``reset()`` clears it (the plant
calls it, when present, at ``reset``). :func:`basis_series` evaluates the same bases over a
whole time series at once (used by the diagnosis) and agrees with stepping.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from typing import Any, Mapping

import numpy as np

from phevcal.errors import PhevcalError

TARGET_KEYS = {
    "fuel_rate_gps": "g/s",
    "coolant_heat_kw": "kW",
    "elec_load_kw": "kW",
    "eng_torque_loss_nm": "N·m",
}
FORMS = ("constant", "linear", "hinge_above", "hinge_below", "step_above", "exp_decay",
         "product", "rate", "lag", "integral")
_REQUIRED_PARAMS = {"hinge_above": ("knot",), "hinge_below": ("knot",), "step_above": ("threshold",),
                    "exp_decay": ("tau_s",), "lag": ("tau_s",), "product": ("factors",)}
_STATEFUL = ("rate", "lag", "integral")


def _check_spec(signal: str, form: str, params: Mapping[str, Any], where: str) -> None:
    if form not in FORMS:
        raise PhevcalError(f"unknown term form '{form}'", channel=where,
                           fix=f"use one of {', '.join(FORMS)}")
    for p in _REQUIRED_PARAMS.get(form, ()):
        if p not in params:
            raise PhevcalError(f"term form '{form}' needs parameter '{p}'", channel=where,
                               fix=f"add params.{p}")
    if form in ("exp_decay", "lag") and not float(params["tau_s"]) > 0:
        raise PhevcalError(f"tau_s must be > 0 (got {params['tau_s']})", channel=where,
                           fix="give a positive time constant in seconds")
    if form == "product":
        facs = params["factors"]
        if not isinstance(facs, (list, tuple)) or len(facs) < 2:
            raise PhevcalError("a product term needs at least two factors", channel=where,
                               fix="params.factors = [{signal, form, params}, ...]")
        for i, f in enumerate(facs):
            _check_spec(f.get("signal", ""), f.get("form", ""), f.get("params", {}), f"{where}.factors[{i}]")
    elif form != "constant" and not signal:
        raise PhevcalError(f"term form '{form}' needs a signal", channel=where,
                           fix="name an effect-state signal, e.g. coolant_temp_c")


def spec_key(signal: str, form: str, params: Mapping[str, Any]) -> str:
    """A short human-readable label of a basis, e.g. ``hinge_above(coolant_temp_c, knot=88)``."""
    if form == "constant":
        return "1"
    if form == "product":
        return " × ".join(spec_key(f["signal"], f["form"], f.get("params", {})) for f in params["factors"])
    ps = ", ".join(f"{k}={_fmt(v)}" for k, v in sorted(params.items()))
    return f"{form}({signal}{', ' + ps if ps else ''})"


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


@dataclass
class Term:
    """One term ``coef × basis(signal; form, params)`` with its 95 % confidence interval."""

    signal: str
    form: str
    params: dict = field(default_factory=dict)
    coef: float = 0.0
    ci_low: float = float("nan")
    ci_high: float = float("nan")
    unit: str = ""

    def __post_init__(self):
        _check_spec(self.signal, self.form, self.params, f"term {self.signal or self.form}")

    @property
    def label(self) -> str:
        return spec_key(self.signal, self.form, self.params)

    def spec(self) -> dict:
        return {"signal": self.signal, "form": self.form, "params": dict(self.params)}

    def to_dict(self) -> dict:
        d = asdict(self)
        for k in ("coef", "ci_low", "ci_high"):
            d[k] = None if not math.isfinite(d[k]) else float(d[k])
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "Term":
        nan = float("nan")
        return cls(signal=d.get("signal", ""), form=d["form"], params=dict(d.get("params", {})),
                   coef=float(d.get("coef", 0.0)),
                   ci_low=nan if d.get("ci_low") is None else float(d["ci_low"]),
                   ci_high=nan if d.get("ci_high") is None else float(d["ci_high"]),
                   unit=d.get("unit", ""))


# --------------------------------------------------------------------------------------- bases
class _Basis:
    """Step-wise evaluator of one basis spec, with its own state for rate/lag/integral."""

    def __init__(self, signal: str, form: str, params: Mapping[str, Any]):
        self.signal, self.form, self.params = signal, form, dict(params)
        self.factors = ([_Basis(f.get("signal", ""), f["form"], f.get("params", {}))
                         for f in params["factors"]] if form == "product" else [])
        self.reset()

    def reset(self):
        self._prev = None
        for f in self.factors:
            f.reset()

    def _x(self, s: Mapping[str, Any]):
        if self.signal not in s:
            raise PhevcalError(f"declared effect needs signal '{self.signal}' which the plant does not provide",
                               channel=self.signal, fix="use a signal of the effect-state dict (docs/CONTRACTS.md)")
        return np.asarray(s[self.signal], dtype=float)

    def step(self, s: Mapping[str, Any]):
        f = self.form
        if f == "constant":
            return 1.0
        if f == "product":
            out = 1.0
            for fac in self.factors:
                out = out * fac.step(s)
            return out
        x = self._x(s)
        p = self.params
        if f == "linear":
            return x
        if f == "hinge_above":
            return np.maximum(x - float(p["knot"]), 0.0)
        if f == "hinge_below":
            return np.maximum(float(p["knot"]) - x, 0.0)
        if f == "step_above":
            return (x > float(p["threshold"])).astype(float)
        if f == "exp_decay":
            return np.exp(-np.maximum(x, 0.0) / float(p["tau_s"]))
        dt = float(s.get("dt_s", 1.0))
        if f == "rate":
            out = np.zeros_like(x) if self._prev is None else (x - self._prev) / dt
            self._prev = x.copy()
            return out
        if f == "lag":
            a = min(dt / float(p["tau_s"]), 1.0)
            self._prev = x.copy() if self._prev is None else self._prev + a * (x - self._prev)
            return self._prev.copy()
        if f == "integral":
            self._prev = x * dt if self._prev is None else self._prev + x * dt
            return self._prev.copy()
        raise AssertionError(f)  # pragma: no cover - forms are checked at construction


def basis_series(spec: Mapping[str, Any], data: Mapping[str, Any], dt_s: float = 1.0,
                 n: int | None = None) -> np.ndarray:
    """Evaluate a basis ``{signal, form, params}`` over a whole time series (1-D arrays in
    ``data``, one test, uniform step ``dt_s``); equals stepping a fresh basis along it."""
    signal, form, params = spec.get("signal", ""), spec["form"], spec.get("params", {})
    if form == "constant":
        if n is None:
            n = len(next(iter(data.values())))
        return np.ones(n)
    if form == "product":
        out = None
        for fac in params["factors"]:
            v = basis_series(fac, data, dt_s, n)
            out = v if out is None else out * v
        return out
    if signal not in data:
        raise PhevcalError(f"signal '{signal}' is not in the data", channel=signal,
                           fix="build the data with the effect-state signals (phevcal.diagnose.library)")
    x = np.asarray(data[signal], dtype=float)
    if form == "linear":
        return x.copy()
    if form == "hinge_above":
        return np.maximum(x - float(params["knot"]), 0.0)
    if form == "hinge_below":
        return np.maximum(float(params["knot"]) - x, 0.0)
    if form == "step_above":
        return (x > float(params["threshold"])).astype(float)
    if form == "exp_decay":
        return np.exp(-np.maximum(x, 0.0) / float(params["tau_s"]))
    if form == "rate":
        return np.diff(x, prepend=x[:1]) / dt_s
    if form == "integral":
        return np.cumsum(x) * dt_s
    if form == "lag":
        from scipy.signal import lfilter
        a = min(dt_s / float(params["tau_s"]), 1.0)
        if len(x) == 0:
            return x.copy()
        y, _ = lfilter([a], [1.0, -(1.0 - a)], x, zi=[(1.0 - a) * x[0]])
        return y
    raise AssertionError(form)  # pragma: no cover


# ------------------------------------------------------------------------------------ effects
@dataclass
class DeclaredEffect:
    """A traced effect added to the physics: ``{target: Σ coef_i × basis_i(s)}``."""

    name: str
    target: str
    statement: str = ""
    terms: list = field(default_factory=list)
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        if self.target not in TARGET_KEYS:
            raise PhevcalError(f"declared effect '{self.name}': unknown target '{self.target}'",
                               channel="target", fix=f"use one of {', '.join(TARGET_KEYS)}")
        self.terms = [t if isinstance(t, Term) else Term.from_dict(t) for t in self.terms]
        if not self.terms:
            raise PhevcalError(f"declared effect '{self.name}' has no terms", channel="terms",
                               fix="give at least one term")
        self._bases = [_Basis(t.signal, t.form, t.params) for t in self.terms]

    @property
    def unit(self) -> str:
        return TARGET_KEYS[self.target]

    def reset(self) -> None:
        for b in self._bases:
            b.reset()

    def __call__(self, s: Mapping[str, Any]) -> dict:
        total = 0.0
        for t, b in zip(self.terms, self._bases):
            total = total + t.coef * b.step(s)
        if self.target == "fuel_rate_gps" and "eng_on" in s:
            total = total * np.asarray(s["eng_on"], dtype=float)
        return {self.target: total}

    def series(self, data: Mapping[str, Any], dt_s: float = 1.0) -> np.ndarray:
        """The effect over a whole time series (the same gating as ``__call__``)."""
        n = len(next(iter(data.values())))
        total = np.zeros(n)
        for t in self.terms:
            total = total + t.coef * basis_series(t.spec(), data, dt_s, n)
        if self.target == "fuel_rate_gps" and "eng_on" in data:
            total = total * np.asarray(data["eng_on"], dtype=float)
        return total

    def to_dict(self) -> dict:
        return {"name": self.name, "target": self.target, "statement": self.statement,
                "unit": self.unit, "terms": [t.to_dict() for t in self.terms], "meta": dict(self.meta)}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "DeclaredEffect":
        for k in ("name", "target", "terms"):
            if k not in d:
                raise PhevcalError(f"declared effect is missing '{k}'", channel=k,
                                   fix="write effects with DeclaredEffect.to_dict()")
        return cls(name=d["name"], target=d["target"], statement=d.get("statement", ""),
                   terms=[Term.from_dict(t) for t in d["terms"]], meta=dict(d.get("meta", {})))

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, allow_nan=False)

    @classmethod
    def from_json(cls, text: str) -> "DeclaredEffect":
        return cls.from_dict(json.loads(text))


def effects_to_list(effects) -> list[dict]:
    return [e.to_dict() for e in effects]


def effects_from_list(items) -> list[DeclaredEffect]:
    return [DeclaredEffect.from_dict(d) for d in items]
