"""Turn a fitted term into a name and a physical statement an engineer can check.

The wording follows the *form* and the kind of signal (an event clock, a temperature, a load,
the fuel rate itself), never a list of known effects.
"""

from __future__ import annotations

from phevcal.physics.declared import Term

TARGET_WORDS = {"fuel_rate_gps": "fuel rate", "coolant_heat_kw": "coolant heat flow",
                "elec_load_kw": "electrical load on the battery", "eng_torque_loss_nm": "engine friction torque"}
_SUFFIX_UNITS = (("_gps", "g/s"), ("_kw", "kW"), ("_c", "°C"), ("_rpm", "rpm"), ("_nm", "N·m"),
                 ("_mps2", "m/s²"), ("_mps", "m/s"), ("_frac", "-"), ("_a", "A"), ("_s", "s"), ("_v", "V"))
CLOCK_WORDS = {"t_since_engine_start_s": "each engine start", "t_since_engine_stop_s": "each engine stop",
               "t_since_mode_change_s": "each mode change", "time_s": "the start of the test"}


def signal_unit(signal: str) -> str:
    for suf, u in _SUFFIX_UNITS:
        if signal.endswith(suf):
            return u
    return "-"


def basis_unit(spec: dict) -> str:
    f, s = spec["form"], spec.get("signal", "")
    if f in ("constant", "step_above", "exp_decay"):
        return ""
    if f == "product":
        us = [basis_unit(x) for x in spec["params"]["factors"]]
        return "·".join(u for u in us if u)
    u = signal_unit(s)
    if f == "rate":
        return f"{u}/s"
    if f == "integral":
        return f"{u}·s"
    return u


def coef_unit(target_unit: str, spec: dict) -> str:
    """Unit of a term's coefficient: target unit per basis unit ('-' when the basis carries the
    target's own unit, e.g. a percentage change of the fuel rate)."""
    bu = basis_unit(spec)
    if not bu or bu == "-":
        return target_unit
    parts = [u for u in bu.split("·") if u and u != "-"]
    if target_unit in parts:
        parts.remove(target_unit)
        if not parts:
            return "-"
    rest = "·".join(parts)
    den = f"({rest})" if ("·" in rest or "/" in rest) else rest
    return f"1/{den}" if target_unit in bu.split("·") else f"{target_unit}/{den}"


def _basis_text(spec: dict) -> str:
    f, s, p = spec["form"], spec.get("signal", ""), spec.get("params", {})
    u = signal_unit(s)
    if f == "constant":
        return "constant"
    if f == "linear":
        return s
    if f == "hinge_above":
        return f"max({s} − {p['knot']:.4g} {u}, 0)"
    if f == "hinge_below":
        return f"max({p['knot']:.4g} {u} − {s}, 0)"
    if f == "step_above":
        return f"[{s} > {p['threshold']:.4g} {u}]"
    if f == "exp_decay":
        return f"exp(−{s} / {p['tau_s']:.3g} s)"
    if f == "rate":
        return f"d{s}/dt"
    if f == "lag":
        return f"lag({s}, {p['tau_s']:.3g} s)"
    if f == "integral":
        return f"∫{s} dt"
    if f == "product":
        return " × ".join(_basis_text(x) for x in p["factors"])
    return f  # pragma: no cover


def _meaning(target: str, spec: dict, coef: float) -> str:
    f, s = spec["form"], spec.get("signal", "")
    more = "more" if coef > 0 else "less"
    tw = TARGET_WORDS[target]
    if f == "exp_decay" and s in CLOCK_WORDS:
        return f"a transient after {CLOCK_WORDS[s]} that the model lacks ({more} {tw}, decaying)"
    if f == "constant":
        if target == "elec_load_kw":
            return "a constant electrical load (an accessory) the model does not declare" if coef > 0 else \
                "a constant electrical source / overestimated load"
        return f"a constant offset of the {tw}"
    if f in ("hinge_above", "step_above"):
        p = spec["params"].get("knot", spec["params"].get("threshold"))
        kind = " (thermostat-like)" if target == "coolant_heat_kw" and s.endswith("_c") and coef < 0 else ""
        return f"{more} {tw} above {p:.4g} {signal_unit(s)} of {s}{kind}"
    if f == "hinge_below":
        return f"{more} {tw} below {spec['params']['knot']:.4g} {signal_unit(s)} of {s}"
    if f == "product":
        facs = spec["params"]["factors"]
        if any(x["signal"] == "fuel_rate_gps" and x["form"] == "linear" for x in facs) and target == "fuel_rate_gps":
            other = [x for x in facs if not (x["signal"] == "fuel_rate_gps" and x["form"] == "linear")]
            return (f"a multiplicative change of the fuel rate: {coef * 100:+.3g} % × "
                    + " × ".join(_basis_text(x) for x in other))
        return f"an interaction of {' and '.join(x['signal'] for x in facs)}"
    if f == "linear":
        return f"{tw} proportional to {s}"
    if f == "lag":
        return f"{tw} following {s} with a lag"
    if f == "rate":
        return f"{tw} proportional to the rate of change of {s} (a transient effect)"
    if f == "integral":
        return f"{tw} growing with the accumulated {s}"
    return ""


def name_for(target: str, spec: dict) -> str:
    short = {"fuel_rate_gps": "fuel", "coolant_heat_kw": "coolant_heat", "elec_load_kw": "elec_load",
             "eng_torque_loss_nm": "friction"}[target]
    if spec["form"] == "product":
        sig = "_x_".join(f"{x['form']}_{x['signal']}" for x in spec["params"]["factors"])
        return f"{short}_{sig}"
    return f"{short}_{spec['form']}" + (f"_{spec['signal']}" if spec.get("signal") else "")


def statement_for(target: str, term: Term, flags: list[str], param_cis: dict | None = None) -> str:
    spec = term.spec()
    cu = term.unit
    ci = f"95 % CI {term.ci_low:+.3g} … {term.ci_high:+.3g}"
    text = f"{TARGET_WORDS[target]} {term.coef:+.3g} {cu} × {_basis_text(spec)} ({ci}) — {_meaning(target, spec, term.coef)}"
    facs = spec["params"].get("factors", []) if spec["form"] == "product" else []
    is_fuel = [x for x in facs if x["signal"] == "fuel_rate_gps" and x["form"] == "linear"]
    if is_fuel and target == "fuel_rate_gps":
        rest = " × ".join(_basis_text(x) for x in facs if x not in is_fuel)
        text = (f"{TARGET_WORDS[target]} × (1 {term.coef:+.3g} × {rest}) ({ci}) — "
                f"{_meaning(target, spec, term.coef)}")
    for k, v in (param_cis or {}).items():
        text += f"; {k} 95 % CI {v[0]:.4g} … {v[1]:.4g}"
    if flags:
        text += ". Weak evidence: " + "; ".join(flags)
    return text
