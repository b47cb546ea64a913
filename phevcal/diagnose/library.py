"""The generic candidate library, built from the logs only.

Nothing here knows which effects a test vehicle carries: the candidates are the same
transformations of every available signal of the effect-state dict (docs/CONTRACTS.md):

* each channel (``linear``), its rate of change (``rate``), first-order lags at a grid of time
  constants (``lag``), its running integral since the test start (``integral``);
* event clocks: time since engine start, engine stop, mode change and test start
  (:func:`event_clocks`), linear and as exponential decays at a grid of time constants;
* hinge (above / below) and step (above) terms of every continuous channel at a grid of knots
  spread evenly over the channel's 5-95 % range in the data;
* pairwise products of the leading terms (:func:`products`), built after a first ranking;
* relative (percentage) variants: for a target whose own modelled value is a signal (the fuel
  rate m^q), each constant, hinge, step and event-clock decay also as ``model value × basis`` --
  a change of the target by a *fraction* of itself rather than by a fixed amount. The two
  parametrisations have the same number of parameters and compete on held-out evidence alone
  (:func:`phevcal.diagnose.search.complexity` counts them alike).

Every candidate is a basis spec ``{signal, form, params}`` of :mod:`phevcal.physics.declared`,
so that a chosen candidate becomes a declared term with no translation.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from phevcal.physics.declared import basis_series, spec_key

# effect-state signals the plant provides (docs/CONTRACTS.md); the library uses those present
STATE_SIGNALS = ("veh_speed_mps", "accel_mps2", "eng_speed_rpm", "eng_torque_nm", "eng_power_kw",
                 "eng_on", "coolant_temp_c", "oil_temp_c", "ambient_temp_c", "intake_temp_c",
                 "soc_frac", "bat_current_a", "bat_power_kw", "fuel_rate_gps", "mode")
EVENT_CLOCKS = ("t_since_engine_start_s", "t_since_engine_stop_s", "t_since_mode_change_s", "time_s")
# signals that are on/off or categorical: no hinges, rates or lags of them
DISCRETE = ("eng_on", "mode")
# how each channel is turned into candidate bases
CONTINUOUS_FORMS = ("linear", "rate", "lag", "integral", "hinge_above", "hinge_below", "step_above")
# forms that also enter relative to the target's modelled value (a percentage change)
RELATIVE_FORMS = ("constant", "hinge_above", "hinge_below", "step_above", "exp_decay")


def relative(spec: dict, signal: str) -> dict:
    """``signal × spec``: the relative (percentage) variant of a basis (``linear(signal)`` for the constant)."""
    lin = {"signal": signal, "form": "linear", "params": {}}
    if spec["form"] == "constant":
        return lin
    return {"signal": f"{signal}*{spec['signal']}", "form": "product",
            "params": {"factors": [lin, {"signal": spec["signal"], "form": spec["form"], "params": dict(spec["params"])}]}}


def relative_base(spec: dict, relative_to=()) -> dict | None:
    """The absolute basis of a relative variant (``None`` when ``spec`` is not one)."""
    if spec["form"] == "linear" and spec.get("signal") in relative_to:
        return {"signal": "", "form": "constant", "params": {}}
    if spec["form"] != "product" or len(spec["params"]["factors"]) != 2:
        return None
    a, b = spec["params"]["factors"]
    for x, y in ((a, b), (b, a)):
        if x["form"] == "linear" and x["signal"] in relative_to and y["form"] in RELATIVE_FORMS \
                and y["signal"] not in relative_to:
            return y
    return None


@dataclass(frozen=True)
class LibraryConfig:
    """Grids of the library (defaults chosen as spread-out, log-spaced grids, not per effect)."""

    taus_s: tuple = (5.0, 15.0, 40.0, 100.0, 300.0)   # event-clock decays
    lag_taus_s: tuple = (5.0, 30.0, 120.0)             # first-order lags of channels
    n_knots: int = 6                                   # hinge/step knots per channel
    knot_quantiles: tuple = (0.05, 0.95)
    forms: tuple = CONTINUOUS_FORMS
    max_products: int = 12                             # leading terms that are multiplied pairwise


NEVER_S = 1.0e6  # a clock with no such event since the test start (as the plant's PlantState)


def event_clocks(time_s: np.ndarray, eng_on: np.ndarray, mode: np.ndarray | None = None) -> dict:
    """Clocks since the last event, in seconds, as the plant counts them: the engine running at
    the first step counts as a start; before the first event of its kind a clock reads
    ``NEVER_S`` plus the time since the test start. ``time_s`` becomes the time since the test start."""
    t = np.asarray(time_s, dtype=float)
    t = t - t[0]
    on = np.asarray(eng_on, dtype=float) > 0.5

    def since(events: np.ndarray) -> np.ndarray:
        last = pd.Series(np.where(events, t, np.nan)).ffill().to_numpy()
        return np.where(np.isnan(last), NEVER_S + t, t - np.nan_to_num(last))

    prev = np.r_[False, on[:-1]]
    out = {"time_s": t,
           "t_since_engine_start_s": since(on & ~prev),
           "t_since_engine_stop_s": since(~on & prev)}
    if mode is not None:
        m = np.asarray(mode, dtype=float)
        out["t_since_mode_change_s"] = since(np.r_[False, m[1:] != m[:-1]])
    return out


def available_signals(frames: dict[str, pd.DataFrame], exclude=()) -> list[str]:
    """Signals present (and not constant) in every test, minus ``exclude``."""
    sigs = []
    for s in STATE_SIGNALS + EVENT_CLOCKS:
        if s in exclude or not all(s in f.columns for f in frames.values()):
            continue
        allv = np.concatenate([f[s].to_numpy(dtype=float) for f in frames.values()])
        if not np.all(np.isfinite(allv)) or np.nanstd(allv) <= 1e-12:
            continue
        sigs.append(s)
    return sigs


def _knots(values: np.ndarray, cfg: LibraryConfig) -> list[float]:
    lo, hi = np.quantile(values, cfg.knot_quantiles)
    if not hi > lo:
        return []
    return [float(k) for k in np.linspace(lo, hi, cfg.n_knots)]


@dataclass
class Library:
    specs: list = field(default_factory=list)   # basis specs
    bounds: dict = field(default_factory=dict)  # label -> {param: (lo, hi)} refinement bounds
    signals: list = field(default_factory=list)

    def labels(self) -> list[str]:
        return [spec_key(s["signal"], s["form"], s.get("params", {})) for s in self.specs]


def build_library(frames: dict[str, pd.DataFrame], signals: list[str], cfg: LibraryConfig = LibraryConfig(),
                  mask_col: str | None = None, no_rate=(), relative_to=()) -> Library:
    """All single-signal candidates for ``signals`` (knots from the masked rows of all tests), and
    their relative variants ``r × basis`` for each signal ``r`` of ``relative_to`` (the target's
    own modelled value)."""
    lib = Library(signals=list(signals))

    def add(signal, form, params=None, bounds=None):
        spec = {"signal": signal, "form": form, "params": dict(params or {})}
        lib.specs.append(spec)
        if bounds:
            lib.bounds[spec_key(signal, form, spec["params"])] = bounds

    add("", "constant")

    def ladder(grid, i):
        g = list(grid)
        step_lo = g[i] - g[i - 1] if i > 0 else g[1] - g[0] if len(g) > 1 else g[i] * 0.5
        step_hi = g[i + 1] - g[i] if i + 1 < len(g) else step_lo
        return (g[i] - step_lo, g[i] + step_hi)

    for s in signals:
        if s in EVENT_CLOCKS:
            if s == "time_s":  # a drift over the test; other clocks only decay (they read NEVER_S before an event)
                add(s, "linear")
            taus = sorted(cfg.taus_s)
            for i, tau in enumerate(taus):
                lo, hi = ladder(np.log(taus), i)
                add(s, "exp_decay", {"tau_s": tau}, {"tau_s": (float(np.exp(lo)), float(np.exp(hi)))})
            continue
        if s in DISCRETE:
            add(s, "linear")
            continue
        vals = np.concatenate([(f[s][f[mask_col] > 0] if mask_col else f[s]).to_numpy(dtype=float)
                               for f in frames.values()])
        if vals.size == 0:
            continue
        knots = _knots(vals, cfg)
        for form in cfg.forms:
            if form == "rate" and s in no_rate:
                continue
            if form in ("linear", "rate", "integral"):
                add(s, form)
            elif form == "lag":
                taus = sorted(cfg.lag_taus_s)
                for i, tau in enumerate(taus):
                    lo, hi = ladder(np.log(taus), i)
                    add(s, "lag", {"tau_s": tau}, {"tau_s": (float(np.exp(lo)), float(np.exp(hi)))})
            elif form in ("hinge_above", "hinge_below", "step_above") and len(knots) > 1:
                pname = "threshold" if form == "step_above" else "knot"
                for i, k in enumerate(knots):
                    add(s, form, {pname: round(k, 6)}, {pname: ladder(knots, i)})
    have = set(lib.labels())
    for r in relative_to:
        for spec in list(lib.specs):
            if spec["form"] not in RELATIVE_FORMS or spec.get("signal") in relative_to:
                continue
            rel = relative(spec, r)
            key = spec_key(rel["signal"], rel["form"], rel["params"])
            if key not in have:
                have.add(key)
                lib.specs.append(rel)
    return lib


def products(leading: list[dict], lib: Library) -> list[dict]:
    """Pairwise products of leading specs (different signals; no constant factor)."""
    out, seen = [], set()
    lead = [s for s in leading if s["form"] != "constant"]
    for i in range(len(lead)):
        for j in range(i + 1, len(lead)):
            a, b = lead[i], lead[j]
            if a["signal"] == b["signal"]:
                continue
            key = tuple(sorted((spec_key(a["signal"], a["form"], a["params"]),
                                spec_key(b["signal"], b["form"], b["params"]))))
            if key in seen:
                continue
            seen.add(key)
            out.append({"signal": f"{a['signal']}*{b['signal']}", "form": "product",
                        "params": {"factors": [dict(a, params=dict(a["params"])), dict(b, params=dict(b["params"]))]}})
    return out


_FRAME_DATA: dict = {}


def frame_data(f: pd.DataFrame) -> dict:
    """The numeric columns of a frame as float arrays (cached per frame object: the search builds
    design matrices over the same frames many times)."""
    hit = _FRAME_DATA.get(id(f))
    if hit is None or hit[0] is not f or hit[2] != tuple(f.columns):
        if len(_FRAME_DATA) > 256:
            _FRAME_DATA.clear()
        hit = (f, {c: f[c].to_numpy(dtype=float) for c in f.columns if f[c].dtype.kind in "fiub"}, tuple(f.columns))
        _FRAME_DATA[id(f)] = hit
    return hit[1]


def design_matrix(specs: list[dict], frames: dict[str, pd.DataFrame], dt_s: float) -> dict[str, np.ndarray]:
    """{test: (n_rows, n_specs) matrix} of basis values over each whole test."""
    out = {}
    for tid, f in frames.items():
        data = frame_data(f)
        n = len(f)
        cols = [basis_series(s, data, dt_s, n) for s in specs]
        out[tid] = np.column_stack(cols) if cols else np.zeros((n, 0))
    return out
