"""Controller-side strategies and the plant-side command resolver of the SIL bench.

The split of work follows the paper's RL-ECMS architecture (Fig. 9): the energy-management
controller decides a *supervisory* quantity and sends it over CAN; the vehicle's powertrain
controller turns it into the power split.

============  =========================  ===============================================
strategy      controller sends           plant side resolves
============  =========================  ===============================================
rule-based    BatPwrReq (+ ModeReq)      passes the battery power request to the plant
ecms[:L]      EquivFactor = L (const.)   ECMS core (``phevcal.control.ecms.ecms_split``)
a-ecms[:..]   EquivFactor from the PI    ECMS core
              law on SOC (A-ECMS)
rl-ecms:REF   EquivFactor from the       ECMS core
              agent's policy
onnx:PATH     whatever the ONNX policy   as above, by the declared command kind
              declares (EF or EngPwr)
============  =========================  ===============================================

Specs: ``ecms:1.25`` (lambda), ``a-ecms:1.0,5.0,0.1`` (lambda0, Kp, Ki per s).
Agents (``rl-ecms:REF``, ``rl:REF``) load from their artifact when phevcal's agent room provides
one; until then they are reported as not available.
"""

from __future__ import annotations

import numpy as np

from phevcal.errors import PhevcalError
from phevcal.sil.dbc import CMD_BAT_PWR, CMD_ENG_PWR, CMD_EF


def _f(x) -> float:
    return float(np.asarray(x, dtype=float).reshape(-1)[0])


def plant_vehicle(plant_spec: str):
    """The vehicle parameters a controller needs, without building the plant."""
    if plant_spec == "analytic":
        from phevcal.control import analytic

        return analytic.vehicle()
    if plant_spec in (None, "", "physics"):
        try:
            from phevcal.vehicles import load_vehicle
        except ImportError as e:
            raise PhevcalError(f"vehicle parameters not available yet ({e})", channel="--plant",
                               fix="use --plant analytic") from None
        return load_vehicle("paper_phev")
    from phevcal.sil.plants import make_plant

    return make_plant(plant_spec).veh


def _obs_for_control(obs: dict) -> dict:
    o = dict(obs)
    o.setdefault("veh_speed_mps", obs.get("speed_mps"))
    return o


class RuleBasedStrategy:
    kind = CMD_BAT_PWR

    def __init__(self, veh, params=None):
        from phevcal.control.rule_based import RuleBasedController

        self.name = "rule-based"
        self.ctl = RuleBasedController(veh, params)

    def reset(self):
        self.ctl.reset()
        return self

    def command(self, obs):
        p, mode = self.ctl.act(_obs_for_control(obs))
        return CMD_BAT_PWR, _f(p), (None if mode is None else int(_f(mode)))


class ConstantLambdaStrategy:
    kind = CMD_EF

    def __init__(self, lam: float):
        from phevcal.control.ecms import LAMBDA_MAX, LAMBDA_MIN

        if not LAMBDA_MIN <= lam <= LAMBDA_MAX:
            raise PhevcalError(f"ECMS equivalence factor {lam} outside [{LAMBDA_MIN}, {LAMBDA_MAX}]",
                               channel="--strategy", fix="use e.g. --strategy ecms:1.2")
        self.lam = float(lam)
        self.name = f"ecms:{self.lam:g}"

    def reset(self):
        return self

    def command(self, obs):
        return CMD_EF, self.lam, None


class AECMSStrategy:
    kind = CMD_EF

    def __init__(self, veh, lam0=1.0, kp=5.0, ki=0.1):
        from phevcal.control import _vehicle as V
        from phevcal.control.aecms import PILambda

        self.pi = PILambda(lam0, kp, ki, V.soc_target(veh))
        self.name = f"a-ecms:{lam0:g},{kp:g},{ki:g}"
        self.params = (float(lam0), float(kp), float(ki))

    def reset(self):
        self.pi.reset()
        return self

    def command(self, obs):
        return CMD_EF, _f(self.pi(obs["soc_frac"])), None


def _numbers(rest: str, n: int, spec: str) -> list[float]:
    try:
        vals = [float(x) for x in rest.split(",")] if rest else []
    except ValueError:
        raise PhevcalError(f"strategy '{spec}': parameters must be numbers", channel="--strategy",
                           fix="e.g. ecms:1.2 or a-ecms:1.0,5.0,0.1") from None
    if len(vals) > n:
        raise PhevcalError(f"strategy '{spec}' takes at most {n} numbers", channel="--strategy",
                           fix="e.g. ecms:1.2 or a-ecms:1.0,5.0,0.1")
    return vals


STRATEGIES = ("rule-based", "ecms[:LAMBDA]", "a-ecms[:LAMBDA0,KP,KI]", "rl-ecms:AGENT", "rl:AGENT", "onnx:PATH")


def make_strategy(spec: str, veh):
    """Controller-side strategy from its spec (see module doc)."""
    name, _, rest = spec.partition(":")
    if name in ("rule-based", "rule_based", "rb"):
        return RuleBasedStrategy(veh)
    if name == "ecms":
        vals = _numbers(rest, 1, spec)
        return ConstantLambdaStrategy(vals[0] if vals else 1.0)
    if name in ("a-ecms", "aecms"):
        vals = _numbers(rest, 3, spec)
        return AECMSStrategy(veh, *vals)
    if name in ("rl-ecms", "rl", "agent", "onnx"):
        from phevcal.sil import agents

        return agents.make_agent_strategy(name, rest, veh)
    raise PhevcalError(f"unknown strategy '{spec}'", channel="--strategy", fix=f"use one of {list(STRATEGIES)}")


# --------------------------------------------------------------------------- plant side


def resolve(plant, kind: int, value: float, mode_req, speed_mps, accel_mps2, soc_frac):
    """A command (kind, value, mode) -> the plant's input (p_bat_req_kw, mode_req)."""
    if kind == CMD_BAT_PWR:
        return float(value), mode_req
    if kind == CMD_EF:
        from phevcal.control.ecms import ecms_split

        o = ecms_split(plant.veh, speed_mps, accel_mps2, soc_frac, value, dt_s=plant.dt_s,
                       candidates=plant.candidates)
        return _f(o["p_bat_kw"]), (int(_f(o["mode"])) if mode_req is None else mode_req)
    if kind == CMD_ENG_PWR:
        # conventional RL: the engine delivers the request, the battery the rest of the demand
        return plant.demand_power_kw(speed_mps, accel_mps2) - float(value), mode_req
    raise ValueError(kind)
