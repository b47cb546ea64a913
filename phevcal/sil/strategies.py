"""Controller-side strategies of the SIL bench (the plant side resolves commands: phevcal.sil.plants).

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
Agents (``rl-ecms:REF``, ``rl:REF``) load from their artifact (``phevcal train-agent``), ``onnx:PATH``
from an exported policy; see ``phevcal.sil.agents``.
"""

from __future__ import annotations

import numpy as np

from phevcal.errors import PhevcalError
from phevcal.sil.dbc import CMD_BAT_PWR, CMD_EF

SOC_TARGET_FRAC = 0.34  # the paper's HIL target (and phevcal evaluate's default)


def _f(x) -> float:
    return float(np.asarray(x, dtype=float).reshape(-1)[0])


def plant_vehicle(plant_spec: str):
    """The vehicle parameters a controller needs (from the same plant reference the bench uses)."""
    from phevcal.sil.plants import plant_handle

    return plant_handle(plant_spec).veh


def _obs_for_control(obs: dict) -> dict:
    o = dict(obs)
    o.setdefault("veh_speed_mps", obs.get("speed_mps"))
    return o


class RuleBasedStrategy:
    kind = CMD_BAT_PWR
    preview = (0, 1.0)  # (windows, window length s) the strategy needs

    def __init__(self, veh, params=None):
        from phevcal.control.rule_based import RuleBasedController

        self.name = "rule-based"
        self.ctl = RuleBasedController(veh, params)

    def reset(self):
        self.ctl.reset(soc_target_frac=SOC_TARGET_FRAC)
        return self

    def command(self, obs):
        p, mode = self.ctl.act(_obs_for_control(obs))
        return CMD_BAT_PWR, _f(p), (None if mode is None else int(_f(mode)))


class ConstantLambdaStrategy:
    kind = CMD_EF
    preview = (0, 1.0)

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
    preview = (0, 1.0)

    def __init__(self, veh, lam0=1.0, kp=5.0, ki=0.1):  # the defaults of phevcal.control.aecms
        from phevcal.control.aecms import PILambda

        self.pi = PILambda(lam0, kp, ki, SOC_TARGET_FRAC)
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


STRATEGIES = ("rule-based", "ecms[:LAMBDA]", "ecms:optimal", "a-ecms[:LAMBDA0,KP,KI]", "rl-ecms:AGENT", "rl:AGENT", "onnx:PATH")


def make_strategy(spec: str, veh, plant_spec: str = "physics"):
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

        return agents.make_agent_strategy(name, rest, veh, plant_spec)
    raise PhevcalError(f"unknown strategy '{spec}'", channel="--strategy", fix=f"use one of {list(STRATEGIES)}")
