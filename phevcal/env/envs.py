"""Gymnasium environments over a plant: RL-ECMS (paper Eq. 24-25) and conventional RL (Section 4.2).

An episode is one drive cycle, from any initial SOC (``options={"soc0_frac": x}``; default the
SOC target 0.34, or uniformly within ``soc0_spread_frac`` of it when set, drawn from
``self.np_random``). The agent decides every ``decision_s`` seconds (a parameter; default 1 s, the
paper's); its action is held for the plant steps in between.

RL-ECMS (``RLECMSEnv``) -- observation (Eq. 24), normalised to O(1):

=====  ===============================================  ==============
index  quantity                                          scale
=====  ===============================================  ==============
0      P_avg: mean wheel demand power over past T_avg    kW / 50
1..n   V_FX: mean route speed in n_fx windows over the   (m/s) / 30
       next T_FX seconds (known route, as a digital map)
n+1    P_ICE: engine power of the last plant step        kW / 60
n+2    v: vehicle speed                                  (m/s) / 30
n+3    d_rem: remaining distance, fraction of the trip   -
n+4    dSOC = SOC - SOC_target                           frac / 0.05
=====  ===============================================  ==============

Action: lambda in [0.5, 2] (Eq. 25); the ECMS core (phevcal.control.ecms) turns it into the
power split at every plant step.

Conventional RL (``ConventionalRLEnv``): observation [v/30, a/3, dSOC/0.05]; action engine power
P_ICE in [0, P_ICE,max] kW, turned into the feasible battery-power candidate with the nearest
engine power (``split_for_engine_power``).

Reward (Eq. 25), integrated over the decision interval, for both::

    r = -reward_scale * sum_k [ mdot_fuel,k (L/s) + tau * varsigma_k ] * dt
    varsigma = dSOC**2 if dSOC < 0 else 0            (dSOC as a fraction)

``reward_scale`` (default 10, i.e. fuel in dL) multiplies both terms, so it does not move the
optimum; it only keeps per-decision rewards O(0.01..1) and returns O(1..100) for the critic.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from phevcal.control.ecms import LAMBDA_MAX, LAMBDA_MIN, CycleCandidates, battery_power_grid_kw
from phevcal.units import GASOLINE_DENSITY_GPL

TAU_RANGE = (0.0, 20.0)


class _PlantEnv(gym.Env):
    metadata = {"render_modes": []}

    def __init__(self, plant, veh, speed_mps, accel_mps2, *, demand_kw=None, soc_target_frac=0.34, tau=3.0,
                 decision_s=1.0, soc0_spread_frac=0.0, reward_scale=10.0, candidates=None, p_bat_grid_kw=None,
                 coolant0_c=90.0, ambient_c=25.0, record=False, soc_dot=None, power_feasible=None,
                 cycle_candidates=None):
        if not TAU_RANGE[0] <= tau <= TAU_RANGE[1]:
            raise ValueError(f"tau {tau} outside {TAU_RANGE}")
        self.plant, self.veh = plant, veh
        self.dt_s = float(plant.dt_s)
        self.speed = np.asarray(speed_mps, float)
        self.accel = np.asarray(accel_mps2, float)
        if demand_kw is None:
            from phevcal.evaluate.rollout import default_demand_fn
            demand_kw = default_demand_fn(veh)(self.speed, self.accel)
        self.demand = np.asarray(demand_kw, float)
        self.n = self.speed.size
        self.hold = max(1, int(round(decision_s / self.dt_s)))
        self.decision_s = self.hold * self.dt_s
        self.soc_target = float(soc_target_frac)
        self.tau = float(tau)
        self.spread = float(soc0_spread_frac)
        self.reward_scale = float(reward_scale)
        self.grid = battery_power_grid_kw(veh) if p_bat_grid_kw is None else np.asarray(p_bat_grid_kw, float)
        # the route is known: the ECMS candidates of every step are evaluated once (CycleCandidates)
        self.cc = cycle_candidates or CycleCandidates(veh, self.speed, self.accel, p_bat_grid_kw=self.grid,
                                                      soc_nominal_frac=soc_target_frac, candidates=candidates,
                                                      soc_dot=soc_dot, power_feasible=power_feasible,
                                                      dt_s=self.dt_s)
        self.coolant0_c, self.ambient_c = coolant0_c, ambient_c
        self.dist_total_m = float(np.sum(self.speed) * self.dt_s)
        self.dist_rem_m = np.cumsum((self.speed * self.dt_s)[::-1])[::-1]
        self.k = 0
        self.last_out: dict = {}
        self.record = bool(record)
        self.trace: list[dict] = []

    # ---- helpers
    def _soc(self):
        return float(np.asarray(self.last_out.get("soc_frac", self.soc0)).reshape(-1)[0])

    def _reset_plant(self, seed, options):
        super().reset(seed=seed)
        options = options or {}
        if "soc0_frac" in options:
            self.soc0 = float(options["soc0_frac"])
        elif self.spread > 0:
            self.soc0 = float(self.soc_target + self.np_random.uniform(-self.spread, self.spread))
        else:
            self.soc0 = self.soc_target
        self.plant.reset(soc_frac=self.soc0, coolant_temp_c=options.get("coolant0_c", self.coolant0_c),
                         ambient_temp_c=options.get("ambient_c", self.ambient_c))
        self.k = 0
        self.last_out = {}
        self.trace = []
        self.ep = {"fuel_g": 0.0, "return": 0.0, "steps": 0}

    def _advance(self, split_fn):
        """Run the plant for one decision interval; return (reward, info)."""
        r = 0.0
        fuel_g = 0.0
        for _ in range(self.hold):
            if self.k >= self.n:
                break
            p_req, mode, extra = split_fn(self.k)
            out = self.plant.step(self.speed[self.k], self.accel[self.k], p_req, mode)
            f = float(np.asarray(out["fuel_rate_gps"]).reshape(-1)[0])
            self.last_out = out
            if self.record:
                self.trace.append(dict(out, **extra))
            dsoc = self._soc() - self.soc_target
            pen = dsoc * dsoc if dsoc < 0 else 0.0
            r -= (f / GASOLINE_DENSITY_GPL + self.tau * pen) * self.dt_s
            fuel_g += f * self.dt_s
            self.k += 1
        r *= self.reward_scale
        self.ep["fuel_g"] += fuel_g
        self.ep["return"] += r
        self.ep["steps"] += 1
        info = {"fuel_g": fuel_g, "soc_frac": self._soc(), "t_index": self.k,
                "eng_power_kw": float(np.asarray(self.last_out.get("eng_power_kw", 0.0)).reshape(-1)[0])}
        info.update(extra)
        terminated = self.k >= self.n
        if terminated:
            info["episode_fuel_g"] = self.ep["fuel_g"]
            info["episode_return"] = self.ep["return"]
            info["final_soc_frac"] = self._soc()
        return r, terminated, info


class RLECMSEnv(_PlantEnv):
    """RL-ECMS: the agent sets the equivalence factor lambda (see module docstring)."""

    def __init__(self, *args, t_avg_s=30.0, t_fx_s=120.0, n_fx=4, **kw):
        super().__init__(*args, **kw)
        self.t_avg_s, self.t_fx_s, self.n_fx = float(t_avg_s), float(t_fx_s), int(n_fx)
        self.action_space = spaces.Box(LAMBDA_MIN, LAMBDA_MAX, shape=(1,), dtype=np.float32)
        self.observation_space = spaces.Box(-10.0, 10.0, shape=(5 + self.n_fx,), dtype=np.float32)
        # future-speed windows: window means of the route speed
        n_avg = max(1, int(round(self.t_avg_s / self.dt_s)))
        csum = np.concatenate([[0.0], np.cumsum(self.demand)])
        idx = np.arange(self.n)
        lo = np.maximum(0, idx - n_avg)
        self._p_avg = np.where(idx > 0, (csum[idx] - csum[lo]) / np.maximum(idx - lo, 1), 0.0)
        w = max(1, int(round(self.t_fx_s / self.n_fx / self.dt_s)))
        vpad = np.concatenate([self.speed, np.zeros(self.n_fx * w)])
        vs = np.concatenate([[0.0], np.cumsum(vpad)])
        self._vfx = np.stack([(vs[idx + (j + 1) * w] - vs[idx + j * w]) / w for j in range(self.n_fx)], axis=1)

    def _obs(self):
        k = min(self.k, self.n - 1)
        p_ice = float(np.asarray(self.last_out.get("eng_power_kw", 0.0)).reshape(-1)[0])
        o = np.concatenate([[self._p_avg[k] / 50.0], self._vfx[k] / 30.0,
                            [p_ice / 60.0, self.speed[k] / 30.0, self.dist_rem_m[k] / max(self.dist_total_m, 1.0),
                             (self._soc() - self.soc_target) / 0.05]])
        return np.clip(o, -10.0, 10.0).astype(np.float32)

    def reset(self, *, seed=None, options=None):
        self._reset_plant(seed, options)
        return self._obs(), {"soc_frac": self.soc0}

    def step(self, action):
        lam = float(np.clip(np.asarray(action, float).reshape(-1)[0], LAMBDA_MIN, LAMBDA_MAX))

        def split(k):
            o = self.cc.split(k, self._soc(), lam)
            return float(o["p_bat_req_kw"][0]), int(o["mode"][0]), {"lambda": lam}

        r, term, info = self._advance(split)
        return self._obs(), float(r), bool(term), False, info


class ConventionalRLEnv(_PlantEnv):
    """Conventional RL: the agent sets the engine power directly (state [v, a, dSOC])."""

    def __init__(self, *args, p_eng_max_kw=120.0, **kw):
        super().__init__(*args, **kw)
        self.p_eng_max_kw = float(p_eng_max_kw)
        self.action_space = spaces.Box(0.0, self.p_eng_max_kw, shape=(1,), dtype=np.float32)
        self.observation_space = spaces.Box(-10.0, 10.0, shape=(3,), dtype=np.float32)

    def _obs(self):
        k = min(self.k, self.n - 1)
        o = np.array([self.speed[k] / 30.0, self.accel[k] / 3.0, (self._soc() - self.soc_target) / 0.05])
        return np.clip(o, -10.0, 10.0).astype(np.float32)

    def reset(self, *, seed=None, options=None):
        self._reset_plant(seed, options)
        return self._obs(), {"soc_frac": self.soc0}

    def step(self, action):
        pe = float(np.clip(np.asarray(action, float).reshape(-1)[0], 0.0, self.p_eng_max_kw))

        def split(k):
            o = self.cc.nearest_engine_power(k, self._soc(), pe)
            return float(o["p_bat_req_kw"][0]), int(o["mode"][0]), {"p_eng_req_kw": pe}

        r, term, info = self._advance(split)
        return self._obs(), float(r), bool(term), False, info


class ObservationNoise(gym.ObservationWrapper):
    """State disturbance for Table 6: additive Gaussian noise on the *normalised* observation,
    std = pct/100 of each component's normalisation scale (so 20 % on v is 0.2 * 30 m/s = 6 m/s std),
    seeded (its own generator, ``seed``), drawn independently per component and decision."""

    def __init__(self, env, pct: float, seed: int = 0):
        super().__init__(env)
        self.pct = float(pct)
        self.rng = np.random.default_rng(seed)

    def observation(self, obs):
        noisy = obs + (self.pct / 100.0) * self.rng.standard_normal(obs.shape)
        return np.clip(noisy, self.observation_space.low, self.observation_space.high).astype(np.float32)
