"""The OEM-style rule-based supervisory controller (charge-depleting / charge-sustaining).

One implementation, used by ``phevcal synth`` (the virtual test vehicle's VCU) and by the
control stage as the evaluation baseline.

Strategy (parameters in ``rule_based.toml``, documented there):

* **CD** (charge depleting) while SOC > target + ``cd_exit_margin``: drive electrically; the
  engine starts only for high demand or above the EV top speed. Once SOC falls to the margin the
  strategy latches into **CS** for the rest of the trip.
* **CS** (charge sustaining): the engine starts when wheel demand exceeds a threshold that rises
  with SOC above target, above a vehicle-speed threshold, or when SOC falls below the low band;
  it stops when demand and speed fall below lower thresholds (hysteresis) and SOC has recovered.
  Minimum on and off dwell times; after a cold start a running engine is held on while the
  vehicle moves and the coolant is below the warm-up temperature.
* Power split: engine off -> the battery supplies the demand (regeneration when negative).
  Engine on -> engine power = demand + a charge power proportional to the SOC deficit, at least
  a minimum load, at most the engine rating; the battery supplies (or absorbs) the rest.

Interface (docs/CONTRACTS.md)::

    rb = RuleBasedController(veh, params=None, dt_s=1.0)
    rb.reset(soc_target_frac=0.34, batch=None)
    p_bat_req_kw, mode_req = rb.act(obs)

``obs`` is a dict with at least ``demand_power_kw`` (wheel power demand), ``veh_speed_mps``,
``soc_frac`` and, optionally, ``coolant_temp_c`` (default warm), ``accel_mps2``, ``eng_on``
(unused: the controller keeps its own commanded state) and ``dt_s`` (overrides the
constructor's step). Values may be scalars or arrays of shape (B,): the controller is
vectorised over a batch of vehicles; with scalars it returns floats.

``mode_req``: with the engine commanded off, EV (``0``) and a battery request that covers what
EV needs (the plant delivers EV's actual need); with the engine on, ``None`` (scalar) / ``-1``
(batch): the plant picks the engine mode, and the battery request is the one that puts the
engine at the chosen power through the electric path's losses.
Extra outputs of the last call are in ``rb.last`` (``eng_on_cmd``, ``eng_power_req_kw``,
``cs_mode``).
"""

from __future__ import annotations

import copy
import tomllib
from pathlib import Path

import numpy as np

from phevcal.errors import PhevcalError

PARAMS_FILE = Path(__file__).with_name("rule_based.toml")


def load_params(path: str | Path | None = None) -> dict:
    """Read the controller's parameter TOML (default: the shipped ``rule_based.toml``)."""
    p = Path(path) if path is not None else PARAMS_FILE
    try:
        with open(p, "rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise PhevcalError("rule-based parameter file not found", file=p,
                           fix="pass an existing TOML (see phevcal/control/rule_based.toml)") from None
    except tomllib.TOMLDecodeError as e:
        raise PhevcalError(f"not valid TOML: {e}", file=p, fix="correct the TOML syntax") from None


def _merge(base: dict, over: dict, where: str = "") -> dict:
    out = copy.deepcopy(base)
    for k, v in over.items():
        if k not in out:
            raise PhevcalError(f"unknown rule-based parameter '{where}{k}'", channel=f"{where}{k}",
                               fix=f"use one of {sorted(out)} (see phevcal/control/rule_based.toml)")
        if isinstance(out[k], dict):
            if not isinstance(v, dict):
                raise PhevcalError(f"rule-based parameter '{where}{k}' must be a table",
                                   channel=f"{where}{k}", fix="give a table of values")
            out[k] = _merge(out[k], v, f"{where}{k}.")
        else:
            try:
                out[k] = float(v)
            except (TypeError, ValueError):
                raise PhevcalError(f"rule-based parameter '{where}{k}' must be a number, got {v!r}",
                                   channel=f"{where}{k}", fix="give a number") from None
    return out


def _veh_get(veh, paths, default):
    for path in paths:
        obj = veh
        try:
            for part in path.split("."):
                obj = getattr(obj, part)
            return float(obj)
        except (AttributeError, TypeError, ValueError):
            continue
    return float(default)


def _veh_engine_max_kw(veh) -> float:
    """Engine rating from the vehicle parameters (tolerant of the parameter-set layout)."""
    for path in ("engine.max_power_kw", "engine.power_max_kw", "engine_max_power_kw",
                 "eng_max_power_kw", "engine.rated_power_kw"):
        obj = veh
        try:
            for part in path.split("."):
                obj = getattr(obj, part)
            return float(obj)
        except (AttributeError, TypeError, ValueError):
            continue
    return 120.0  # Table 1 of the paper


def _ev_wheel_torque_fn(veh):
    """(wheel radius m, f(wheel speed rad/s) -> the most wheel torque MG2 alone gives, N m), or None when
    the vehicle parameters do not carry them."""
    try:
        r = float(veh.wheel_radius_m)
        ratio = float(veh.mot_ratio)
        mot = veh.mot_map
        eta = _veh_get(veh, ("driveline.gear_efficiency_frac",), 0.97)
    except (AttributeError, TypeError, ValueError):
        return None

    def f(wheel_radps):
        rpm = np.asarray(wheel_radps, float) * ratio * 60.0 / (2 * np.pi)
        return np.asarray(mot.max_torque_nm(rpm), float) * ratio * eta
    return r, f


class RuleBasedController:
    """CD/CS rule-based strategy with thresholds, hysteresis and dwell times (see module doc)."""

    def __init__(self, veh=None, params: dict | str | Path | None = None, dt_s: float = 1.0):
        base = load_params()
        if params is None:
            self.params = base
        elif isinstance(params, (str, Path)):
            self.params = _merge(base, load_params(params))
        else:
            self.params = _merge(base, dict(params))
        self._check(self.params)
        self.veh = veh
        self.dt_s = float(dt_s)
        self.eng_max_kw = _veh_engine_max_kw(veh) if veh is not None else 120.0
        self.aux_kw = _veh_get(veh, ("aux_load_kw", "vehicle.aux_load_kw", "spec.vehicle.aux_load_kw"), 0.4)
        self.eta_gear = _veh_get(veh, ("driveline.gear_efficiency_frac",), 0.97)
        self._ev_torque = _ev_wheel_torque_fn(veh)
        self.reset()

    @staticmethod
    def _check(p):
        e, s = p["engine_on"], p["soc"]
        for on, off in (("cs_demand_on_kw", "cs_demand_off_kw"), ("cd_demand_on_kw", "cd_demand_off_kw"),
                        ("cs_speed_on_mps", "cs_speed_off_mps"), ("cd_speed_on_mps", "cd_speed_off_mps")):
            if e[off] > e[on]:
                raise PhevcalError(f"engine_on.{off} ({e[off]}) is above engine_on.{on} ({e[on]})",
                                   channel=f"engine_on.{off}", fix="the stop threshold must lie below the start threshold")
        if not 0.0 < s["target_frac"] < 1.0:
            raise PhevcalError(f"soc.target_frac {s['target_frac']} outside (0, 1)", channel="soc.target_frac",
                               fix="give the target SOC as a fraction, e.g. 0.34")

    def reset(self, soc_target_frac: float | None = None, batch: int | None = None):
        """Start a trip: engine off, dwell timers satisfied, CD/CS decided at the first step."""
        self.soc_target_frac = float(self.params["soc"]["target_frac"] if soc_target_frac is None
                                     else soc_target_frac)
        self.batch = batch
        self._eng_on = None      # commanded engine state, arrays of shape (B,) once seen
        self._t_state = None     # time in the current on/off state (s)
        self._cs = None          # latched charge-sustaining flag
        self._low_soc = None     # latched "recharge" flag (SOC below low band)
        self.last = {}
        return self

    def _init_state(self, shape):
        self._eng_on = np.zeros(shape, dtype=bool)
        self._t_state = np.full(shape, 1e9)
        self._cs = np.zeros(shape, dtype=bool)
        self._low_soc = np.zeros(shape, dtype=bool)

    def act(self, obs: dict):
        """Return ``(p_bat_req_kw, mode_req)`` for one step (see module doc)."""
        p = self.params
        try:
            demand = np.asarray(obs["demand_power_kw"], dtype=float)
            speed = np.asarray(obs["veh_speed_mps"], dtype=float)
            soc = np.asarray(obs["soc_frac"], dtype=float)
        except KeyError as e:
            raise PhevcalError(f"rule-based controller observation lacks {e.args[0]!r}",
                               channel=str(e.args[0]),
                               fix="pass demand_power_kw, veh_speed_mps and soc_frac") from None
        scalar = demand.ndim == 0 and speed.ndim == 0 and soc.ndim == 0
        shape = np.broadcast_shapes(demand.shape, speed.shape, soc.shape)
        demand, speed, soc = (np.broadcast_to(x, shape) for x in (demand, speed, soc))
        coolant = np.broadcast_to(np.asarray(obs.get("coolant_temp_c", 90.0), dtype=float), shape)
        dt = float(obs.get("dt_s", self.dt_s))
        if self._eng_on is None or self._eng_on.shape != shape:
            self._init_state(shape)

        tgt = self.soc_target_frac
        ps, pe, pt, pw, pp = p["soc"], p["engine_on"], p["timing"], p["warmup"], p["power"]

        # CD -> CS latch.
        self._cs |= soc <= tgt + ps["cd_exit_margin_frac"]
        cs = self._cs
        # Low-SOC recharge latch with hysteresis.
        self._low_soc = np.where(self._low_soc, soc < tgt - ps["low_band_frac"] + ps["recover_band_frac"],
                                 soc < tgt - ps["low_band_frac"])

        cold = coolant < pw["hold_on_below_coolant_c"]
        on_thr = pe["cs_demand_on_kw"] + pe["soc_slope_kw_per_frac"] * (soc - tgt)
        on_thr = np.clip(on_thr, pe["demand_on_min_kw"], pe["demand_on_max_kw"])
        on_thr = on_thr - np.where(cold, pw["cold_demand_on_reduction_kw"], 0.0)
        off_thr = np.minimum(pe["cs_demand_off_kw"] + (on_thr - pe["cs_demand_on_kw"]), on_thr)
        on_thr = np.where(cs, on_thr, pe["cd_demand_on_kw"])
        off_thr = np.where(cs, off_thr, pe["cd_demand_off_kw"])
        v_on = np.where(cs, pe["cs_speed_on_mps"], pe["cd_speed_on_mps"])
        v_off = np.where(cs, pe["cs_speed_off_mps"], pe["cd_speed_off_mps"])

        # EV cannot deliver the wheel torque (MG2's torque limit at low speed): the engine must help,
        # whatever the dwell timer says (driver demand first, as a production VCU does).
        torque_short = np.zeros(shape, dtype=bool)
        if self._ev_torque is not None:
            w = speed / self._ev_torque[0]
            need = np.where(w > 0.1, demand * 1e3 / np.maximum(w, 0.1), 0.0)
            torque_short = need > pe["ev_torque_margin_frac"] * self._ev_torque[1](w)
        want_start = (demand > on_thr) | (speed > v_on) | (cs & self._low_soc) | torque_short
        want_stop = (demand < off_thr) & (speed < v_off) & ~(cs & self._low_soc)
        # After a cold start a running engine stays on while the vehicle moves.
        want_stop &= ~(cold & (speed > 0.5))

        self._t_state = self._t_state + dt
        on = self._eng_on
        can_switch_off = self._t_state >= pt["min_on_s"]
        can_switch_on = self._t_state >= pt["min_off_s"]
        want_stop &= ~torque_short
        new_on = np.where(on, ~(want_stop & can_switch_off), (want_start & can_switch_on) | torque_short)
        switched = new_on != on
        self._t_state = np.where(switched, 0.0, self._t_state)
        self._eng_on = new_on

        charge = np.clip(pp["charge_gain_kw_per_frac"] * (tgt - soc),
                         -pp["max_discharge_assist_kw"], pp["max_charge_kw"])
        charge = np.where(cs, charge, 0.0)  # CD: a running engine covers the demand only
        p_eng = np.clip(np.maximum(demand + charge, pp["min_engine_power_kw"]), 0.0, self.eng_max_kw)
        p_eng = np.where(new_on, p_eng, 0.0)
        # Battery power for that split: what the electric path must carry, with its losses
        # (shaft demand before the gears, machine+inverter path efficiency, accessories).
        eta = pp["path_efficiency_frac"]
        shaft = np.where(demand > 0, demand / self.eta_gear, demand * self.eta_gear)
        elec = shaft - p_eng
        p_bat_on = np.where(elec > 0, elec / eta, elec * eta) + self.aux_kw
        # Engine off: the request is an upper bound EV must fit under (the plant delivers what EV
        # needs when the request covers it); generous on both sides of zero.
        p_bat_off = np.where(shaft > 0, shaft / pp["ev_request_efficiency_frac"],
                             shaft * pp["regen_request_frac"]) + self.aux_kw + pp["ev_request_margin_kw"]
        p_bat = np.where(new_on, p_bat_on, p_bat_off)
        mode_req = np.where(new_on, -1, 0)

        self.last = {"eng_on_cmd": new_on.copy(), "eng_power_req_kw": p_eng, "cs_mode": cs.copy()}
        if scalar:
            self.last = {k: v.item() for k, v in self.last.items()}
            return float(p_bat), (0 if int(mode_req) == 0 else None)
        return p_bat, mode_req
