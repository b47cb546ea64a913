"""The diagnosis loop on hand-built residual frames with planted effects (no plant needed).

The "physics" here is a fixed fuel model; the truth adds a planted term and white noise.
The diagnosis sees only the frames; planted parameters lie between the library's grid points.
"""

import numpy as np
import pandas as pd
import pytest

from phevcal.diagnose.core import diagnose
from phevcal.diagnose.library import LibraryConfig, build_library, event_clocks
from phevcal.diagnose.residuals import TargetData, error_metrics, structure
from phevcal.diagnose.search import loto_single

TAUS = LibraryConfig().taus_s


def _tests(n_tests=4, n=900, seed=0):
    rng = np.random.default_rng(seed)
    out = {}
    for k in range(n_tests):
        t = np.arange(n, dtype=float)
        on = np.zeros(n)
        pos, state = 0, k % 2 == 0
        while pos < n:
            L = int(rng.integers(40, 160))
            on[pos:pos + L] = state
            state, pos = not state, pos + L
        p = np.clip(np.convolve(rng.normal(15, 14, n), np.ones(15) / 15, "same"), 0, 60) * on
        spd = np.clip(np.convolve(rng.normal(12, 8, n), np.ones(20) / 20, "same"), 0, 35)
        cool = 20 + 70 * (1 - np.exp(-t / (250 + 60 * k)))
        d = {"time_s": t, "eng_on": on, "eng_power_kw": p, "veh_speed_mps": spd, "coolant_temp_c": cool,
             "fuel_rate_gps": (0.08 * p + 0.1) * on, "ambient_temp_c": np.full(n, 20.0 + 3 * k)}
        d.update(event_clocks(t, on))
        out[f"T{k}"] = pd.DataFrame(d)
    return out


def _evaluator(tests, planted, noise=0.05, seed=1):
    rng = np.random.default_rng(seed)
    noises = {tid: rng.normal(0, noise, len(f)) for tid, f in tests.items()}
    calls = []

    def evaluate(effects):
        calls.append(len(effects))
        frames = {}
        for tid, f in tests.items():
            data = {c: f[c].to_numpy() for c in f.columns}
            truth = f["fuel_rate_gps"].to_numpy() + planted(data) * data["eng_on"] + noises[tid] * data["eng_on"]
            model = f["fuel_rate_gps"].to_numpy() + sum((e.series(data) for e in effects), np.zeros(len(f)))
            g = f.copy()
            g["residual"], g["mask"], g["measured"], g["predicted"] = truth - model, f["eng_on"], truth, model
            frames[tid] = g
        ids = list(tests)
        return {"fuel": TargetData("fuel", frames, 1.0, error_unit="g/s", fit_tests=ids[:-1],
                                   heldout_tests=ids[-1:], model_outputs=("fuel_rate_gps",))}
    evaluate.calls = calls
    return evaluate


def _heldout(res, stage):
    return [e for e in res["errors"] if e["stage"] == stage and e["split"] == "held_out"][0]


def test_event_clocks_by_hand():
    from phevcal.diagnose.library import NEVER_S
    t = np.arange(8.0)
    on = np.array([1, 1, 0, 0, 1, 1, 1, 0])
    c = event_clocks(t, on, mode=np.array([0, 0, 0, 1, 1, 2, 2, 2]))
    np.testing.assert_allclose(c["t_since_engine_start_s"], [0, 1, 2, 3, 0, 1, 2, 3])
    np.testing.assert_allclose(c["t_since_engine_stop_s"], [NEVER_S, NEVER_S + 1, 0, 1, 2, 3, 4, 0])
    np.testing.assert_allclose(c["t_since_mode_change_s"], [NEVER_S, NEVER_S + 1, NEVER_S + 2, 0, 1, 0, 1, 2])


def test_library_is_generic_and_loto_gain_by_hand():
    tests = _tests(n_tests=2, n=200)
    lib = build_library(tests, ["coolant_temp_c", "t_since_engine_start_s"], LibraryConfig())
    labels = lib.labels()
    assert "1" in labels and any(l.startswith("hinge_above(coolant_temp_c") for l in labels)
    assert sum(l.startswith("exp_decay(t_since_engine_start_s") for l in labels) == len(TAUS)
    # LOTO gain of one column by hand: coefficient from the other test
    x = {"a": np.array([[1.0], [2.0]]), "b": np.array([[1.0], [1.0]])}
    y = {"a": np.array([2.0, 4.0]), "b": np.array([1.0, 1.0])}
    g, imp = loto_single(x, y)
    # fold a: beta=1 from b -> sse_a = (2-1)^2+(4-2)^2=5; fold b: beta=2 -> sse_b=2; tot=20+2
    assert g[0] == pytest.approx(1 - 7 / 22)
    assert imp[0] == 1  # fold b: sse 2 == its energy 2, no improvement


def test_traces_post_start_decay_between_grid_points():
    tau, amp = 24.0, 0.3              # library taus are 15 and 40 around it
    assert not any(abs(tau - t) < 1 for t in TAUS)
    ev = _evaluator(_tests(), lambda d: amp * np.exp(-d["t_since_engine_start_s"] / tau))
    res = diagnose(ev)
    assert len(res["effects"]) == 1
    term = res["effects"][0].terms[0]
    assert term.signal == "t_since_engine_start_s" and term.form == "exp_decay"
    assert term.params["tau_s"] == pytest.approx(tau, rel=0.25)
    assert term.coef == pytest.approx(amp, rel=0.25)
    assert term.ci_low < term.coef < term.ci_high
    assert res["summaries"]["fuel"]["structured_share"] > 0.5
    assert _heldout(res, "after")["mse"] < 0.5 * _heldout(res, "before")["mse"]
    assert "engine start" in res["effects"][0].statement


def test_traces_temperature_hinge():
    ev = _evaluator(_tests(), lambda d: -0.05 * np.maximum(d["coolant_temp_c"] - 83.3, 0))
    res = diagnose(ev)
    t = res["effects"][0].terms[0]
    assert t.signal == "coolant_temp_c" and t.form == "hinge_above"
    assert t.params["knot"] == pytest.approx(83.3, abs=0.25 * 83.3 / 10)  # well within 25 %
    assert t.coef == pytest.approx(-0.05, rel=0.25)


def test_constant_offset_and_control():
    res = diagnose(_evaluator(_tests(), lambda d: 0.2 + 0 * d["time_s"]))
    assert [(e.terms[0].form, round(e.terms[0].coef, 1)) for e in res["effects"]] == [("constant", 0.2)]
    ctrl = diagnose(_evaluator(_tests(), lambda d: 0 * d["time_s"]))
    assert ctrl["effects"] == []
    assert ctrl["summaries"]["fuel"]["structured_share"] < 0.1


def test_term_fitting_one_test_only_is_rejected():
    # a pulse that exists in one fit test only: cross-validation by whole tests must reject it
    def planted(d):
        return np.where((d["ambient_temp_c"] == 23.0) & (d["time_s"] > 300), 0.4, 0.0)
    res = diagnose(_evaluator(_tests(), planted))
    assert all(e.terms[0].signal != "ambient_temp_c" for e in res["effects"])
    assert not any(e.terms[0].form == "step_above" and e.terms[0].signal == "time_s" for e in res["effects"])


def test_structure_summary_and_metrics():
    ev = _evaluator(_tests(n_tests=3), lambda d: 0.1 + 0 * d["time_s"])
    td = ev([])["fuel"]
    s = structure(td)
    assert s["bias"] == pytest.approx(0.1, abs=0.01)
    assert s["variance"] == pytest.approx(0.05 ** 2, rel=0.2)
    assert abs(s["autocorr_lag1"]) < 0.1
    m = error_metrics(np.array([1.0, 2.0, 0.0]), np.array([1.5, 1.5, 0.0]))
    assert m["mae"] == pytest.approx(1 / 3) and m["mse"] == pytest.approx(1 / 6) and m["mre"] == pytest.approx(1 / 3)


def test_coefficient_units_and_statement():
    from phevcal.diagnose.statement import coef_unit, statement_for
    from phevcal.physics.declared import Term
    lin_fuel = {"signal": "fuel_rate_gps", "form": "linear", "params": {}}
    step_p = {"signal": "eng_power_kw", "form": "step_above", "params": {"threshold": 27.0}}
    mult = {"signal": "x", "form": "product", "params": {"factors": [lin_fuel, step_p]}}
    assert coef_unit("g/s", mult) == "-"
    assert coef_unit("g/s", {"signal": "x", "form": "product", "params": {"factors": [
        lin_fuel, {"signal": "eng_power_kw", "form": "linear", "params": {}}]}}) == "1/kW"
    assert coef_unit("kW", {"signal": "coolant_temp_c", "form": "hinge_above", "params": {"knot": 88.0}}) == "kW/°C"
    assert coef_unit("g/s", {"signal": "eng_torque_nm", "form": "rate", "params": {}}) == "g/s/(N·m/s)"
    t = Term("x", "product", mult["params"], coef=0.12, ci_low=0.11, ci_high=0.13, unit="-")
    text = statement_for("fuel_rate_gps", t, [])
    assert "+12 %" in text and "eng_power_kw > 27" in text
    th = Term("coolant_temp_c", "hinge_above", {"knot": 88.0}, coef=-1.8, ci_low=-2.0, ci_high=-1.6, unit="kW/°C")
    assert "thermostat-like" in statement_for("coolant_heat_kw", th, ["few tests"])
    assert "Weak evidence: few tests" in statement_for("coolant_heat_kw", th, ["few tests"])


def test_free_run_guard_rejects_a_term_that_worsens_the_state():
    """A coolant term that explains the heat-flow residual but makes the free-running temperature
    worse on the fit tests is not kept (DiagnoseConfig.free_run_guard); without the guard it is."""
    from phevcal.diagnose.core import DiagnoseConfig

    tests = _tests()
    rng = np.random.default_rng(2)
    noises = {tid: rng.normal(0, 0.05, len(f)) for tid, f in tests.items()}

    def evaluate(effects):
        frames = {}
        for tid, f in tests.items():
            data = {c: f[c].to_numpy() for c in f.columns}
            add = sum((e.series(data) for e in effects), np.zeros(len(f)))
            g = f.copy()
            g["residual"] = 0.2 + noises[tid] - add
            g["mask"] = np.ones(len(f))
            # the state this "model" predicts drifts with whatever is added (integrated), so
            # the term that fits the rate residual makes the free-running state worse
            g["measured"] = f["coolant_temp_c"].to_numpy()
            g["predicted"] = g["measured"] + 0.5 + np.cumsum(add) * 0.05
            frames[tid] = g
        ids = list(tests)
        return {"coolant": TargetData("coolant", frames, 1.0, error_unit="°C", fit_tests=ids[:-1],
                                      heldout_tests=ids[-1:])}

    off = diagnose(evaluate, cfg=DiagnoseConfig(targets=("coolant",), free_run_guard=()))
    assert [e.terms[0].form for e in off["effects"]] == ["constant"]
    on = diagnose(evaluate, cfg=DiagnoseConfig(targets=("coolant",)))
    assert on["effects"] == []
    assert on["history"][0]["rejected"] and "would rise" in on["history"][0]["why"]
