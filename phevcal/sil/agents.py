"""Agent strategies for the SIL controller process: RL-ECMS and conventional RL, from the agent
artifact (stable-baselines3 TD3, ``phevcal train-agent``) or from its ONNX export.

The controller rebuilds the agent's observation from CAN signals only, exactly as the training
environment (``phevcal.env.envs``) builds it from the plant:

RL-ECMS (Eq. 24): [P_avg/50, V_FX(1..n)/30, P_ICE/60, v/30, d_rem/d_total, (SOC - SOC_target)/0.05]
  P_avg   mean of the DemPwr values received over the last T_avg steps (not counting this one)
  V_FX    the n preview windows of T_FX/n s (the controller asks for them in EMS_Status)
  P_ICE   EngPwr (engine power of the last plant step); v VehSpd; d_total = RemDist at step 0
conventional RL: [v/30, a/3, (SOC - SOC_target)/0.05]

The action is held for ``decision_s`` (the agent's configuration) like the environment holds it.
RL-ECMS sends EquivFactor (clipped to [0.5, 2]); conventional RL sends EngPwrReq.
"""

from __future__ import annotations

import inspect
import json
from pathlib import Path

import numpy as np

from phevcal.errors import PhevcalError
from phevcal.sil.dbc import CMD_ENG_PWR, CMD_EF


def env_defaults() -> dict:
    """The RL-ECMS observation settings of phevcal.env.envs.RLECMSEnv (its constructor defaults)."""
    from phevcal.env.envs import RLECMSEnv

    p = inspect.signature(RLECMSEnv.__init__).parameters
    return {k: float(p[k].default) for k in ("t_avg_s", "t_fx_s", "n_fx")}


class ObservationBuilder:
    """CAN observation (decoded DBC signals) -> the agent's observation vector."""

    def __init__(self, strategy: str, soc_target_frac: float, dt_s: float, settings: dict | None = None):
        self.strategy = strategy
        self.soc_target = float(soc_target_frac)
        self.dt_s = float(dt_s)
        s = settings or env_defaults()
        self.n_avg = max(1, int(round(s["t_avg_s"] / self.dt_s)))
        self.n_fx = int(s["n_fx"])
        self.w = max(1, int(round(s["t_fx_s"] / self.n_fx / self.dt_s)))
        self.settings = s
        self.reset()

    @property
    def preview(self):
        return (self.n_fx, self.w * self.dt_s) if self.strategy == "rl-ecms" else (0, 1.0)

    def reset(self):
        self.demand: list[float] = []
        self.d_total = None

    def __call__(self, obs: dict) -> np.ndarray:
        dsoc = (obs["soc_frac"] - self.soc_target) / 0.05
        if self.strategy == "rl":
            o = np.array([obs["speed_mps"] / 30.0, obs["accel_mps2"] / 3.0, dsoc])
            return np.clip(o, -10.0, 10.0).astype(np.float32)
        k = len(self.demand)
        lo = max(0, k - self.n_avg)
        p_avg = float(np.mean(self.demand[lo:k])) if k > 0 else 0.0
        self.demand.append(float(obs["demand_power_kw"]))
        if self.d_total is None:
            self.d_total = float(obs["remaining_distance_m"])
        vfx = np.asarray(obs.get("preview_speed_mps", []), float)
        if vfx.size < self.n_fx:
            vfx = np.concatenate([vfx, np.zeros(self.n_fx - vfx.size)])
        o = np.concatenate([[p_avg / 50.0], vfx[:self.n_fx] / 30.0,
                            [obs["eng_power_kw"] / 60.0, obs["speed_mps"] / 30.0,
                             obs["remaining_distance_m"] / max(self.d_total, 1.0), dsoc]])
        return np.clip(o, -10.0, 10.0).astype(np.float32)


class AgentStrategy:
    """A policy (callable obs -> action) behind the SIL strategy protocol."""

    def __init__(self, policy, manifest: dict, name: str, dt_s: float = 1.0):
        cfg = manifest["config"]
        self.strategy = manifest["strategy"]
        if self.strategy not in ("rl-ecms", "rl"):
            raise PhevcalError(f"agent strategy '{self.strategy}' is not rl-ecms or rl", channel="--strategy",
                               fix="use an agent from 'phevcal train-agent'")
        self.policy = policy
        self.kind = CMD_EF if self.strategy == "rl-ecms" else CMD_ENG_PWR
        self.lo, self.hi = float(manifest["action_low"]), float(manifest["action_high"])
        self.hold = max(1, int(round(float(cfg.get("decision_s", 1.0)) / dt_s)))
        self.obs = ObservationBuilder(self.strategy, float(cfg.get("soc_target_frac", 0.34)), dt_s,
                                      manifest.get("observation_settings"))
        if int(manifest["observation_dim"]) != (5 + self.obs.n_fx if self.strategy == "rl-ecms" else 3):
            raise PhevcalError("the agent's observation size differs from this phevcal's environment",
                               channel="observation", fix="retrain the agent with this version of phevcal")
        self.preview = self.obs.preview
        self.name = name
        self.manifest = manifest

    def reset(self):
        self.obs.reset()
        self._k = 0
        self._a = None
        return self

    def command(self, obs):
        o = self.obs(obs)  # always: the observation keeps its own history (P_avg)
        if self._a is None or self._k % self.hold == 0:
            a = float(np.asarray(self.policy(o), float).reshape(-1)[0])
            self._a = float(np.clip(a, self.lo, self.hi))
        self._k += 1
        return self.kind, self._a, None


def _agent_dir(ref: str) -> Path:
    from phevcal import refs

    return refs.resolve("agents", ref)


def load_policy(ref: str, plant_handle):
    """(policy, manifest) from an agent artifact; refuses an agent trained on another plant."""
    from phevcal.env.agents import load_agent

    pol = load_agent(_agent_dir(ref), plant_handle)
    return pol, pol.manifest


def load_onnx_policy(path: str, plant_handle=None):
    """(policy, manifest) from an exported policy ONNX file (manifest in its metadata)."""
    import onnx

    from phevcal.export.onnx_export import session

    p = Path(path)
    if not p.exists():
        raise PhevcalError("ONNX policy not found", file=p, fix="export one: phevcal export --plant P --format onnx")
    model = onnx.load(str(p))
    meta = {m.key: m.value for m in model.metadata_props}
    if meta.get("phevcal_kind") != "policy":
        raise PhevcalError("not a phevcal policy ONNX (metadata phevcal_kind != policy)", file=p,
                           fix="pass a policy_*.onnx written by 'phevcal export'")
    man = json.loads(meta["manifest"])
    if plant_handle is not None and man["plant"]["sha256"] != plant_handle.sha256:
        raise PhevcalError(f"policy was trained on plant '{man['plant']['ref']}', not on '{plant_handle.ref}'",
                           file=p, channel="--plant", fix="run it on the plant the agent was trained on")
    sess = session(model)
    name = sess.get_inputs()[0].name

    def policy(o):
        return sess.run(None, {name: np.asarray(o, np.float32).reshape(1, -1)})[0]

    return policy, man


def make_agent_strategy(kind: str, ref: str, veh, plant_spec: str = "physics", dt_s: float = 1.0):
    from phevcal.sil.plants import plant_handle

    if not ref:
        raise PhevcalError(f"strategy '{kind}' needs an agent: {kind}:NAME[@VERSION] or onnx:PATH",
                           channel="--strategy", fix="train one with 'phevcal train-agent' or pass onnx:FILE")
    handle = plant_handle(plant_spec)
    if kind == "onnx":
        policy, man = load_onnx_policy(ref, handle)
    else:
        policy, man = load_policy(ref, handle)
        if kind in ("rl-ecms", "rl") and man["strategy"] != kind:
            raise PhevcalError(f"agent '{ref}' is a '{man['strategy']}' agent, not '{kind}'", channel="--strategy",
                               fix=f"use --strategy {man['strategy']}:{ref}")
    return AgentStrategy(policy, man, f"{kind}:{ref}", dt_s=dt_s)
