"""Supervisory controllers with one protocol (``reset(**kw)``, ``act(obs) -> (p_bat_req_kw, mode_req)``)
for the rollout: constant-lambda ECMS, DP policy replay, the rule-based baseline adapter, and the
engine-power-to-battery-power conversion used by conventional RL.
"""

from __future__ import annotations

import numpy as np

from phevcal.control.ecms import battery_power_grid_kw, ecms_split


class ECMSController:
    """Constant-lambda ECMS."""

    name = "ecms"

    def __init__(self, veh, lam=1.0, *, dt_s=1.0, p_bat_grid_kw=None, candidates=None, cycle_candidates=None):
        self.veh, self.lam, self.dt_s, self.candidates = veh, lam, float(dt_s), candidates
        self.cc = cycle_candidates
        self.grid = battery_power_grid_kw(veh) if p_bat_grid_kw is None else np.asarray(p_bat_grid_kw, float)
        self.last = {}

    def reset(self, **_):
        return self

    def act(self, obs):
        if self.cc is not None:   # known route: precomputed candidates of this step
            o = self.cc.split(int(obs["t_index"]), obs["soc_frac"], self.lam)
        else:
            o = ecms_split(self.veh, obs["veh_speed_mps"], obs["accel_mps2"], obs["soc_frac"], self.lam,
                           p_bat_grid_kw=self.grid, dt_s=self.dt_s, candidates=self.candidates)
        o["lambda"] = np.broadcast_to(np.asarray(self.lam, float), o["p_bat_kw"].shape)
        self.last = o
        return o["p_bat_req_kw"], o["mode"]


class DPController:
    """Closed-loop replay of a DP solution: at step t, the best candidate from the actual SOC."""

    name = "dp"

    def __init__(self, solution):
        self.sol = solution
        self.last = {}

    def reset(self, **_):
        return self

    def act(self, obs):
        t = int(obs["t_index"])
        soc = float(np.asarray(obs["soc_frac"]).reshape(-1)[0])
        on = bool(np.asarray(obs.get("eng_on", False)).reshape(-1)[0])   # previous step's engine state
        k = self.sol.decide(t, soc, on)
        self.last = {"index": k}
        return float(self.sol.p_req_kw[k]), int(self.sol.mode[t, k])


class RuleBasedAdapter:
    """phevcal.control.rule_based.RuleBasedController in the rollout protocol."""

    name = "rb"

    def __init__(self, veh, params=None, *, dt_s=1.0, soc_target_frac=None):
        from phevcal.control.rule_based import RuleBasedController
        self.rb = RuleBasedController(veh, params, dt_s=dt_s)
        self.soc_target_frac = soc_target_frac
        self.last = {}

    def reset(self, batch=None, **_):
        self.rb.reset(soc_target_frac=self.soc_target_frac, batch=batch)
        return self

    def act(self, obs):
        return self.rb.act(obs)


def split_for_engine_power(veh, speed_mps, accel_mps2, soc_frac, p_eng_req_kw, *, p_bat_grid_kw, candidates=None,
                           dt_s=1.0):
    """The feasible grid candidate whose engine power is nearest the requested one (conventional RL's
    action is engine power; the plant's input is the battery power that goes with it)."""
    if candidates is None:
        from phevcal.physics.quasi_static import evaluate_candidates as candidates
    v = np.atleast_1d(np.asarray(speed_mps, float))
    a = np.atleast_1d(np.asarray(accel_mps2, float))
    s = np.atleast_1d(np.asarray(soc_frac, float))
    pe = np.atleast_1d(np.asarray(p_eng_req_kw, float))
    b = max(v.size, a.size, s.size, pe.size)
    v, a, s, pe = (np.broadcast_to(x, (b,)) for x in (v, a, s, pe))
    grid = np.asarray(p_bat_grid_kw, float)[None, :]
    c = candidates(veh, v[:, None], a[:, None], grid, s[:, None])
    shape = (b, grid.shape[1])
    feas = np.broadcast_to(c["feasible"], shape)
    d = np.abs(np.broadcast_to(c["eng_power_kw"], shape) - pe[:, None])
    idx = np.argmin(np.where(feas, d, d + 1e9), axis=1)
    r = np.arange(b)
    out = {k: np.broadcast_to(c[k], shape)[r, idx] for k in ("p_bat_kw", "mode", "eng_power_kw", "fuel_rate_gps")}
    out["p_bat_req_kw"] = grid[0, idx]
    return out
